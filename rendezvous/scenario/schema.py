"""The old home of the scenario schema, kept as a thin facade for old imports.

The code now lives in :mod:`.spec` (the dataclasses), :mod:`.tables` and
:mod:`.parse` (validation), :mod:`.document` (overrides, TOML out) and
:mod:`.files` (shipped presets, loading); import it from :mod:`rendezvous.scenario`.
"""

from __future__ import annotations

from .document import apply_overrides, to_toml
from .files import load_scenario, read_document, shipped_scenarios
from .parse import parse_scenario
from .spec import BACKEND_NAMES, Constants, Controller, Goal, RobotConfig, Scenario, Timing

__all__ = [
    "BACKEND_NAMES",
    "Goal",
    "Constants",
    "Timing",
    "Controller",
    "RobotConfig",
    "Scenario",
    "load_scenario",
    "parse_scenario",
    "read_document",
    "shipped_scenarios",
    "apply_overrides",
    "to_toml",
]
