"""Optional dependencies of the environments (the ``rl`` extra: PettingZoo, Gymnasium)."""

from __future__ import annotations

import importlib

from ..errors import RendezvousError, install_hint

__all__ = ["MissingExtraError", "require", "available"]


class MissingExtraError(RendezvousError, ImportError):
    """An optional package is not installed (the message names the extra to install)."""


def available(module: str) -> bool:
    """Whether ``module`` can be imported."""
    try:
        importlib.import_module(module)
    except ImportError:
        return False
    return True


def require(module: str, *, extra: str = "rl", what: str = ""):
    """Import ``module``, or raise :class:`MissingExtraError` naming the extra to install."""
    try:
        return importlib.import_module(module)
    except ImportError as e:
        need = f" for {what}" if what else ""
        raise MissingExtraError(f"{module} is needed{need}: {install_hint(extra)}") from e
