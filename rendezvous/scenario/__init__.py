"""Scenarios: TOML files validated into frozen dataclasses (units in the field names).

- :mod:`.spec`: the dataclasses (:class:`Scenario` and its parts), the backend names.
- :mod:`.tables`: the typed-table helpers and the schema of each table.
- :mod:`.parse`: validation (:func:`parse_scenario`), swarm expansion.
- :mod:`.document`: ``--set`` overrides on raw documents, TOML out.
- :mod:`.files`: the shipped scenarios, reading and loading a file.
- :mod:`.perturb`: the perturbations a scenario may carry (friction, motor, sensing, ...).
- :mod:`.robot`: physical figures of a robot (presets, with sources).
- :mod:`.swarm`: seeded large teams (the ``swarm`` scenario).
- ``presets/``: the shipped scenarios (``paper.toml`` is the commented reference).

This layer imports only :mod:`rendezvous.core` and :mod:`rendezvous.errors`.
"""

from .document import apply_overrides, to_toml  # noqa: F401
from .files import load_scenario, read_document, shipped_scenarios  # noqa: F401
from .parse import parse_scenario  # noqa: F401
from .spec import (  # noqa: F401
    BACKEND_NAMES,
    Constants,
    Controller,
    Goal,
    RobotConfig,
    Scenario,
    Timing,
)

__all__ = ["BACKEND_NAMES", "Goal", "Constants", "Timing", "Controller", "RobotConfig",
           "Scenario", "load_scenario", "parse_scenario", "read_document", "shipped_scenarios",
           "apply_overrides", "to_toml"]
