"""What a sweep's runs depend on, hashed: the identity of its rows and of its table.

A sweep run is a pure function of the scenario's document (the scenario file and
every file it includes: :func:`rendezvous.scenario.files.read_sources`), the
backend, the run's overrides (the spec's ``set``, ``--set``, the parameter values),
its seed, policy and layout, the MuJoCo model files (MuJoCo backend) and the code's
:data:`~rendezvous.run.rundir.RESULT_VERSION`. :func:`sweep_inputs` hashes all of
these but the run's own into one digest, which every run id holds
(:func:`rendezvous.lab.sweep.run_id`) and the table's ``sweep.json`` records: change
a file (or the code's result version) and the ids change, and a table started with
other inputs is refused, never mixed (:func:`rendezvous.lab.table.check_table_meta`).
The runs themselves are made from the document that was hashed (each task carries
it), so a file edited while a sweep runs changes none of its rows.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

from ..run.rundir import RESULT_VERSION
from ..scenario.files import read_sources, shipped_scenarios

__all__ = ["SweepInputs", "sweep_inputs", "RESULT_VERSION"]


@dataclass(frozen=True)
class SweepInputs:
    """The inputs every run of a sweep shares, and their digest.

    Attributes:
      document: the scenario's TOML document, its includes merged (what the runs load).
      source: the scenario file.
      files: ``(label, sha256)`` of the scenario file, each file it includes and (MuJoCo)
        the model files, in the order read.
      digest: sha256 (hex) of the document, the model files and the result version.
      result_version: :data:`~rendezvous.run.rundir.RESULT_VERSION`.
    """

    document: dict
    source: str
    files: tuple[tuple[str, str], ...]
    digest: str
    result_version: int = RESULT_VERSION

    def as_meta(self) -> dict:
        """What ``sweep.json`` records of them."""
        return {"digest": self.digest, "result_version": self.result_version,
                "files": dict(self.files)}


def _label(path: Path, top: Path) -> str:
    shipped = {p.resolve(): name for name, p in shipped_scenarios().items()}
    if path.resolve() in shipped:
        return f"{shipped[path.resolve()]} (shipped scenario)"
    try:
        return path.resolve().relative_to(top.resolve().parent).as_posix()
    except ValueError:
        return str(path)


def sweep_inputs(scenario: str, backend: str) -> SweepInputs:
    """Read and hash what every run of a sweep over ``scenario`` on ``backend`` shares.

    Raises:
      ScenarioError, UnknownNameError: the scenario (or a file it includes) cannot be read.
    """
    doc, source, files = read_sources(scenario)
    top = files[0][0]
    named = [(_label(p, top), hashlib.sha256(data).hexdigest()) for p, data in files]
    models = []
    if backend == "mujoco":
        from ..sim.compose import ARENA_XML, ROBOT_XML

        models = [(f"models/{p.name} (the robot's model)", hashlib.sha256(p.read_bytes())
                   .hexdigest()) for p in (ARENA_XML, ROBOT_XML)]
    key = json.dumps({"document": doc, "models": [h for _, h in models],
                      "result_version": RESULT_VERSION}, sort_keys=True, default=str)
    return SweepInputs(doc, source, tuple(named + models),
                       hashlib.sha256(key.encode()).hexdigest())
