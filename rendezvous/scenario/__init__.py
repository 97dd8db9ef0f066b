"""Scenarios: TOML files validated into frozen dataclasses (units in the field names).

- :mod:`.schema`: the dataclasses, parsing and validation, overrides, TOML out.
- :mod:`.perturb`: the perturbations a scenario may carry (friction, motor, sensing, ...).
- :mod:`.robot`: physical figures of a robot (presets, with sources).
- :mod:`.swarm`: seeded large teams (the ``swarm`` scenario).
- ``presets/``: the shipped scenarios (``paper.toml`` is the commented reference).

This layer imports only :mod:`rendezvous.core` and :mod:`rendezvous.errors`.
"""

from .schema import (  # noqa: F401
    Constants,
    Controller,
    Goal,
    RobotConfig,
    Scenario,
    Timing,
    apply_overrides,
    load_scenario,
    parse_scenario,
    read_document,
    shipped_scenarios,
    to_toml,
)

__all__ = ["Goal", "Constants", "Timing", "Controller", "RobotConfig", "Scenario",
           "load_scenario", "parse_scenario", "read_document", "shipped_scenarios",
           "apply_overrides", "to_toml"]
