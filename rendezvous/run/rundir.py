"""The run directory: the one module that writes and reads the run contract.

A run writes::

    DIR/scenario.toml     the fully resolved scenario (reloading it reproduces the run)
    DIR/trajectory.npz    the recorded arrays (rendezvous.run.loop)
    DIR/metrics.json      rendezvous.core.metrics and rendezvous.core.diagnostics
    DIR/run.json          backend, policy, seed, versions, status, fault and its time,
                          perturbations (active, and those the backend ignores)
    DIR/model.xml         the compiled MuJoCo model (MuJoCo backend)

:func:`write_run_dir` writes it; :func:`read_run` reads it back (figures, video
replay, the lab). The directory is written as a whole (:mod:`rendezvous.run.outdir`):
built in a hidden sibling, its manifest written last (:mod:`rendezvous.run.manifest`),
then swapped in, so a folder always holds exactly one run; a folder that holds
anything rendezvous cannot prove it wrote is refused. Single files are written
atomically (a temporary file in the same folder, then a rename): a crash leaves
the last complete file, never a truncated one. :func:`atomic_write_bytes` /
:func:`atomic_write_text` / :func:`atomic_savez` are the package's one atomic
writer, :func:`dumps_json` its one JSON encoder (strict JSON: NaN and infinities
are written as null).

``run.json`` ``status``: ``ok`` (the run reached ``duration_s``), ``fault`` (the
plant or the controller stopped it: ``fault``, ``fault_time_s``) or
``interrupted`` (SIGINT/SIGTERM: ``interrupted_by``); ``simulated_time_s`` is the
last recorded time in every case.
"""

from __future__ import annotations

import json
import math
import platform
import shutil
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import __version__
from ..errors import RendezvousError
from ..limits import read_at_most
from ..scenario import Scenario, load_scenario
from .atomic import atomic_write, atomic_write_bytes, atomic_write_text
from .outdir import staged_dir

__all__ = ["RUN_FILES", "RESULT_VERSION", "RunData", "read_run", "check_arrays", "write_run_dir",
           "write_run_files", "atomic_write", "atomic_write_bytes", "atomic_write_text",
           "atomic_savez", "dumps_json", "strict_json", "RunDirError"]

RUN_FILES = ("scenario.toml", "trajectory.npz", "metrics.json", "run.json", "model.xml")
"""The files of the run contract (model.xml for the MuJoCo backend only)."""
RESULT_VERSION = 1
"""The version of what a run computes from its inputs: raise it with any change of the code
that changes a run's recording or metrics. It is in ``run.json`` and in every sweep run id
and table identity (rendezvous.lab.inputs), so a sweep never serves rows of older code."""


# ----------------------------------------------------------------------------- atomic files


def atomic_savez(path: Path | str, arrays: dict[str, np.ndarray]) -> None:
    """``numpy.savez_compressed`` of ``arrays`` to ``path``, atomically.

    Arrays that a run's recorder streamed to disk (``arrays.spooled_file(key)``,
    rendezvous.run.record) are copied into the archive from their files in pieces, so
    writing a large recording takes no more memory than a small one (compressed at
    zlib level 1: these archives are large, and level 6 takes about 3 times longer).
    """
    spooled = getattr(arrays, "spooled_file", None)
    if spooled is None or not any(spooled(k) for k in arrays):
        atomic_write(path, lambda f: np.savez_compressed(f, **arrays))
        return

    def write(f) -> None:
        with zipfile.ZipFile(f, mode="w", compression=zipfile.ZIP_DEFLATED, allowZip64=True,
                             compresslevel=1) as zf:
            for key, value in arrays.items():
                entry = spooled(key)
                with zf.open(f"{key}.npy", "w", force_zip64=True) as member:
                    if entry is None:
                        np.lib.format.write_array(member, np.asanyarray(value),
                                                  allow_pickle=False)
                        continue
                    file, dtype, shape = entry
                    np.lib.format.write_array_header_1_0(member, {
                        "descr": np.lib.format.dtype_to_descr(np.dtype(dtype)),
                        "fortran_order": False, "shape": tuple(shape)})
                    with open(file, "rb") as src:
                        shutil.copyfileobj(src, member, 16 * 2**20)

    atomic_write(path, write)


def strict_json(obj):
    """``obj`` with numpy scalars and arrays as Python values and every non-finite
    float (NaN, +-inf) as None: what :func:`json.dumps` can write as strict JSON."""
    if isinstance(obj, dict):
        return {str(k): strict_json(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [strict_json(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return strict_json(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def dumps_json(obj, *, indent: int | None = 2) -> str:
    """Strict JSON of ``obj`` (:func:`strict_json`; never NaN or Infinity), with a
    final newline when indented."""
    text = json.dumps(strict_json(obj), indent=indent, allow_nan=False)
    return text + "\n" if indent is not None else text


# ----------------------------------------------------------------------------- write


def _status(traj) -> str:
    if getattr(traj, "interrupted", None) is not None:
        return "interrupted"
    return "ok" if traj.fault is None else "fault"


def write_run_dir(
    out: Path,
    scenario: Scenario,
    traj,
    metrics: dict,
    *,
    backend: str,
    model_xml: str | None = None,
    policy: str = "nf",
) -> Path:
    """Write the run directory ``out`` as a whole (arguments of :func:`write_run_files`).

    ``out`` is built beside and swapped in (:mod:`rendezvous.run.outdir`): a run
    directory already there is replaced, a folder holding anything else is refused.

    Raises:
      OutputError: ``out`` cannot be written or holds another kind of output.
    """
    with staged_dir(out, kind="run") as stage:
        write_run_files(stage.path, scenario, traj, metrics, backend=backend,
                        model_xml=model_xml, policy=policy)
    return Path(out)


def write_run_files(
    out: Path,
    scenario: Scenario,
    traj,
    metrics: dict,
    *,
    backend: str,
    model_xml: str | None = None,
    policy: str = "nf",
) -> None:
    """Write the files of a run directory into the (new, empty) folder ``out``.

    Args:
      out: the folder (created).
      scenario: the resolved scenario of the run.
      traj: the :class:`rendezvous.run.loop.Trajectory` (arrays, fault, fast_path).
      metrics: the metrics (``metrics.json``).
      backend: the backend name.
      model_xml: the compiled MuJoCo model (MuJoCo backend).
      policy: the policy's name (``run.json``).
    """
    out = Path(out)
    atomic_write_text(out / "scenario.toml", scenario.to_toml())
    if model_xml is not None:
        atomic_write_text(out / "model.xml", model_xml)
    atomic_savez(out / "trajectory.npz", traj.arrays)
    atomic_write_text(out / "metrics.json", dumps_json(metrics))
    t = traj.arrays.get("t")
    info = {
        "scenario": scenario.name,
        "backend": backend,
        "policy": policy,
        "seed": scenario.seed,
        "n_robots": scenario.n,
        "status": _status(traj),
        "fault": None if traj.fault is None else str(traj.fault),
        "fault_time_s": None if traj.fault is None else traj.fault.time_s,
        "interrupted_by": _signal_name(getattr(traj, "interrupted", None)),
        "simulated_time_s": float(t[-1]) if t is not None and len(t) else 0.0,
        "duration_s": scenario.duration_s,
        "fast_path": bool(traj.fast_path),
        "rendezvous_version": __version__,
        "result_version": RESULT_VERSION,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "perturbations": list(scenario.perturbations.active()),
        "ignored_perturbations": (list(scenario.perturbations.plant_only())
                                  if backend == "kinematic" else []),
    }
    if backend == "mujoco":
        import mujoco

        info["mujoco"] = mujoco.__version__
    atomic_write_text(out / "run.json", dumps_json(info))


def _signal_name(signum) -> str | None:
    if signum is None:
        return None
    import signal

    try:
        return signal.Signals(signum).name
    except ValueError:
        return str(signum)


# ----------------------------------------------------------------------------- read


class RunDirError(RendezvousError):
    """A run directory that cannot be read (the message names the file and what is wrong)."""


@dataclass(frozen=True)
class RunData:
    """A run directory, read back (units: s, m, rad).

    Attributes:
      path: the directory.
      scenario: the resolved :class:`~rendezvous.scenario.Scenario` (scenario.toml).
      arrays: every array of trajectory.npz, loaded.
      info: run.json ({} when absent or unreadable).
      metrics: metrics.json (None when absent or unreadable).
      model_xml: model.xml (None when absent).
    """

    path: Path
    scenario: Scenario
    arrays: dict = field(repr=False)
    info: dict = field(default_factory=dict)
    metrics: dict | None = None
    model_xml: str | None = field(default=None, repr=False)

    @property
    def backend(self) -> str:
        """The run's backend (run.json), or ``"unknown"``."""
        return str(self.info.get("backend", "unknown"))

    @property
    def t(self) -> np.ndarray:
        """(T,) s."""
        return np.asarray(self.arrays["t"], dtype=float)

    @property
    def pose(self) -> np.ndarray:
        """(T, N, 3) x (m), y (m), theta (rad)."""
        return np.asarray(self.arrays["pose"], dtype=float)

    @property
    def n(self) -> int:
        return int(self.arrays["pose"].shape[1])

    def _get(self, key: str, default, dtype):
        a = self.arrays.get(key)
        return np.asarray(default if a is None else a, dtype=dtype)

    @property
    def informed(self) -> np.ndarray:
        """(N,) bool."""
        return self._get("informed", self.scenario.informed(), bool)

    @property
    def body_radius(self) -> np.ndarray:
        """(N,) m."""
        return self._get("body_radius", self.scenario.body_radii(), float)

    @property
    def goal(self) -> np.ndarray:
        """(3,) x* (m), y* (m), theta* (rad)."""
        g = self.scenario.goal
        return self._get("goal", [g.x_m, g.y_m, g.theta_rad], float)

    @property
    def edges(self) -> np.ndarray:
        """(E, 2) initial edges (child, parent)."""
        return self._get("edges", self.scenario.initial_edges(), np.intp).reshape(-1, 2)

    @property
    def collision_avoidance(self) -> np.ndarray:
        """(T,) bool (all True for runs that did not record it)."""
        a = self.arrays.get("collision_avoidance")
        return np.ones(len(self.t), dtype=bool) if a is None else np.asarray(a, dtype=bool)

    def avoidance_off_time(self) -> float | None:
        """First time collision avoidance is off after being on (s); None if it never is."""
        on = self.collision_avoidance
        if not len(on) or np.all(on):
            return None
        return float(self.t[int(np.argmax(~on))])

    @property
    def adjacency(self) -> np.ndarray | None:
        """(T, N, N) bool, j in N_i, or None (runs with N > 64: :meth:`pair_series`)."""
        a = self.arrays.get("adjacency")
        return None if a is None else np.asarray(a, dtype=bool)

    def pair_series(self, key: str):
        """A pairwise array stored sparse (N > 64; rendezvous.run.record): ``(pairs (M, 2)
        int32, values (M,) or None for a boolean relation, offsets (T + 1,) int64)``,
        sample t holding rows offsets[t]:offsets[t + 1]; None when the run has none."""
        pairs, offsets = self.arrays.get(f"{key}_pairs"), self.arrays.get(f"{key}_offsets")
        if pairs is None or offsets is None:
            return None
        return (np.asarray(pairs).reshape(-1, 2), self.arrays.get(f"{key}_values"),
                np.asarray(offsets, dtype=np.int64))

    def pairs_at(self, key: str, index: int):
        """``(pairs (K, 2), values (K,) or None)`` of sample ``index`` of a pairwise array,
        dense or sparse (a symmetric quantity lists (i, j) and (j, i)); None if absent."""
        series = self.pair_series(key)
        if series is None:
            a = self.arrays.get(key)
            if a is None:
                return None
            m = np.asarray(a[index])
            pairs = np.argwhere(m).astype(np.int32)
            return pairs, (None if m.dtype == bool else m[pairs[:, 0], pairs[:, 1]])
        pairs, values, offsets = series
        lo, hi = int(offsets[index]), int(offsets[index + 1])
        return pairs[lo:hi], None if values is None else np.asarray(values[lo:hi])

    def dense_pairs(self, key: str, *, max_bytes: int = 2**30) -> np.ndarray | None:
        """(T, N, N) of a pairwise array (``contact_force`` float, ``adjacency`` bool),
        densified from its sparse form for a run with N > 64; None if absent.

        Raises:
          RunDirError: the dense array would exceed ``max_bytes`` (T N^2 entries).
        """
        series = self.pair_series(key)
        if series is None:
            a = self.arrays.get(key)
            return None if a is None else np.asarray(a)
        pairs, values, offsets = series
        t, n = len(offsets) - 1, self.n
        itemsize = 1 if values is None else 8
        if t * n * n * itemsize > max_bytes:
            raise RunDirError(f"{self.path}: {key} densified would take "
                              f"{t * n * n * itemsize / 1e9:.1f} GB ({t} samples of {n} x {n});"
                              f" read it with pair_series() (pairs and values) instead")
        out = np.zeros((t, n, n), dtype=bool if values is None else float)
        rows = np.repeat(np.arange(t), np.diff(offsets))
        out[rows, pairs[:, 0], pairs[:, 1]] = True if values is None else np.asarray(values)
        return out

    @property
    def names(self) -> tuple[str, ...]:
        """(N,) robot names (r0, r1, ... when scenario.toml has another team size)."""
        if self.scenario.n == self.n:
            return tuple(r.name for r in self.scenario.robots)
        return tuple(f"r{i}" for i in range(self.n))


MAX_JSON_BYTES = 64 * 2**20
"""The largest run.json / metrics.json read (larger: read as absent)."""
MAX_TRAJECTORY_BYTES = 8 * 2**30
"""The most bytes the arrays of one trajectory.npz may hold once loaded (the largest run
:data:`~rendezvous.run.backends.RUN_LIMITS` lets start records about 3.2 GB)."""

_PER_SAMPLE = {  # key: the shape after the sample axis T (N: the team size)
    "pose": ("N", 3), "cmd": ("N", 2), "cmd_limited": ("N", 2), "cmd_applied": ("N", 2),
    "phi": ("N",), "collision_avoidance": (), "adjacency": ("N", "N"), "lambda2": (),
    "wheel_ref": ("N", 2), "wheel_speed": ("N", 2), "wheel_speed_estimate": ("N", 2),
    "torque": ("N", 2), "slip": ("N", 2), "contact_force": ("N", "N"), "wall_force": ("N",),
    "torque_saturated": ("N", 2), "tilt": ("N",), "qpos": (None,),
}
_PER_ROBOT = ("informed", "k_v", "k_w", "body_radius")
_PAIRWISE = ("adjacency", "contact_force")


def _read_json(path: Path):
    try:
        data = read_at_most(path, MAX_JSON_BYTES)
        return None if data is None else json.loads(data)
    except (OSError, ValueError, RecursionError):  # (RecursionError: nested too deep)
        return None


def _npz_sizes(traj: Path) -> int:
    """The bytes the arrays of ``traj`` hold once loaded, read from their headers (no
    data is read: a small compressed file can declare a huge array).

    Raises:
      RunDirError: not an npz of plain arrays, or larger than :data:`MAX_TRAJECTORY_BYTES`.
    """
    total = 0
    with zipfile.ZipFile(traj) as zf:
        for info in zf.infolist():
            if not info.filename.endswith(".npy"):
                continue
            with zf.open(info) as f:
                version = np.lib.format.read_magic(f)
                read = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                        else np.lib.format.read_array_header_2_0)
                shape, _, dtype = read(f)
            if dtype.hasobject:
                raise RunDirError(f"{traj}: array {info.filename[:-4]!r} holds Python objects "
                                  "(a run's arrays are numbers)")
            total += math.prod(shape) * dtype.itemsize
    if total > MAX_TRAJECTORY_BYTES:
        raise RunDirError(f"{traj}: its arrays would take {total / 1e9:.3g} GB; at most "
                          f"{MAX_TRAJECTORY_BYTES / 1e9:.3g} GB (rendezvous.run.rundir."
                          "MAX_TRAJECTORY_BYTES)")
    return total


def _shape_text(shape) -> str:
    return "(" + ", ".join(str(d) for d in shape) + ("," if len(shape) == 1 else "") + ")"


def check_arrays(arrays: dict, *, n_scenario: int, where: str = "trajectory.npz") -> None:
    """Check the arrays of a trajectory against the run contract (:mod:`rendezvous.run.loop`):
    real numbers; ``t`` (T,) with T >= 1, finite and non-decreasing; ``pose`` (T, N, 3) with
    N >= 1; every per-sample array (T, ...), every per-robot one (N,), ``goal`` (3,),
    ``edges`` (E, 2) of robot indices, the sparse pairwise arrays consistent. Arrays the
    contract does not name are not checked (nothing reads them).

    Raises:
      RunDirError: naming ``where``, the array and what is wrong.
    """
    def bad(key: str, what: str) -> RunDirError:
        return RunDirError(f"{where}: {key}: {what}")

    for key, a in arrays.items():
        if a.dtype.kind not in "biuf":
            raise bad(key, f"must hold real numbers, got dtype {a.dtype}")
    t, pose = arrays["t"], arrays["pose"]
    if t.ndim != 1 or len(t) == 0:
        raise bad("t", f"must have shape (T,) with T >= 1, got {_shape_text(t.shape)}")
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) < 0):
        raise bad("t", "must be finite and non-decreasing (the recorded times, s)")
    samples = len(t)
    if pose.ndim != 3 or pose.shape[0] != samples or pose.shape[2] != 3 or pose.shape[1] < 1:
        raise bad("pose", f"must have shape (T, N, 3) with T = {samples} (the samples of t) "
                          f"and N >= 1, got {_shape_text(pose.shape)}")
    n = pose.shape[1]
    for key, rest in _PER_SAMPLE.items():
        a = arrays.get(key)
        if a is None:
            continue
        want = (samples, *(n if d == "N" else d for d in rest))
        if a.ndim != len(want) or any(w is not None and w != d for w, d in zip(want, a.shape,
                                                                               strict=False)):
            shown = _shape_text(tuple("nq" if w is None else w for w in want))
            raise bad(key, f"must have shape {shown} (T = {samples} samples of t, N = {n} "
                           f"robots of pose), got {_shape_text(a.shape)}")
    for key in _PER_ROBOT:
        a = arrays.get(key)
        if a is not None and a.shape != (n,):
            raise bad(key, f"must have shape ({n},) (N robots of pose), got "
                           f"{_shape_text(a.shape)}")
    goal = arrays.get("goal")
    if goal is not None and (goal.shape != (3,) or not np.all(np.isfinite(goal))):
        raise bad("goal", f"must be 3 finite numbers (x*, y*, theta*), got shape "
                          f"{_shape_text(goal.shape)}")
    edges = arrays.get("edges")
    if edges is not None:
        if edges.size and (edges.ndim != 2 or edges.shape[1] != 2):
            raise bad("edges", f"must have shape (E, 2), got {_shape_text(edges.shape)}")
        if edges.size and (edges.dtype.kind not in "iu" or edges.min() < 0 or edges.max() >= n):
            raise bad("edges", f"must hold robot indices in [0, {n - 1}], got "
                               f"{edges.min()} .. {edges.max()}")
    for key in _PAIRWISE:
        pairs, offsets = arrays.get(f"{key}_pairs"), arrays.get(f"{key}_offsets")
        if pairs is None and offsets is None:
            continue
        if pairs is None or offsets is None:
            raise bad(key, f"a sparse pairwise array needs both {key}_pairs and {key}_offsets")
        if pairs.size and (pairs.ndim != 2 or pairs.shape[1] != 2 or pairs.dtype.kind not in "iu"
                           or pairs.min() < 0 or pairs.max() >= n):
            raise bad(f"{key}_pairs", f"must be (M, 2) robot indices in [0, {n - 1}], got "
                                      f"shape {_shape_text(pairs.shape)}")
        m = pairs.size // 2
        if (offsets.shape != (samples + 1,) or offsets.dtype.kind not in "iu"
                or offsets[0] != 0 or offsets[-1] != m or np.any(np.diff(offsets) < 0)):
            raise bad(f"{key}_offsets", f"must be {samples + 1} non-decreasing indices from 0 "
                                        f"to {m} (the rows of {key}_pairs), got shape "
                                        f"{_shape_text(offsets.shape)}")
        values = arrays.get(f"{key}_values")
        if values is not None and values.shape != (m,):
            raise bad(f"{key}_values", f"must have shape ({m},) (one per pair), got "
                                       f"{_shape_text(values.shape)}")
    if n != n_scenario:
        missing = [k for k in ("informed", "body_radius", "edges", "goal") if k not in arrays]
        if missing:
            raise RunDirError(f"{where}: pose has {n} robots and scenario.toml {n_scenario}, "
                              f"and there is no {', '.join(missing)} to read instead")


def read_run(run_dir: Path | str, *, need: tuple[str, ...] = ("t", "pose")) -> RunData:
    """Read the run directory ``run_dir``.

    Args:
      run_dir: a directory written by :func:`write_run_dir`.
      need: arrays trajectory.npz must hold.

    Raises:
      RunDirError: a missing file (named, with a hint when the directory itself
        does not exist), an unreadable trajectory.npz (or one whose arrays would take
        more than :data:`MAX_TRAJECTORY_BYTES`), a missing array, or arrays that break
        the run contract (:func:`check_arrays`).
      ScenarioError: scenario.toml is not a valid scenario.
    """
    path = Path(run_dir)
    missing = [f for f in ("trajectory.npz", "scenario.toml") if not (path / f).is_file()]
    if missing:
        what = " and ".join(missing)
        hint = "" if path.is_dir() else " (the directory does not exist)"
        raise RunDirError(f"{path}: missing {what}{hint}; a run directory holds trajectory.npz "
                          "and scenario.toml (written by `rendezvous run`)")
    scenario = load_scenario(path / "scenario.toml")
    traj = path / "trajectory.npz"
    try:
        _npz_sizes(traj)
        with np.load(traj) as z:
            arrays = {k: z[k] for k in z.files}
    except RunDirError:
        raise
    except Exception as e:  # noqa: BLE001 - truncated, corrupt (zlib, CRC), not an npz
        raise RunDirError(f"{traj}: cannot be read ({type(e).__name__}: {e})") from None
    absent = [k for k in need if k not in arrays]
    if absent:
        raise RunDirError(f"{traj}: missing array(s) {', '.join(absent)}")
    if "t" in arrays and "pose" in arrays:
        check_arrays(arrays, n_scenario=scenario.n, where=str(traj))
    xml = path / "model.xml"
    info = _read_json(path / "run.json")
    metrics = _read_json(path / "metrics.json")
    return RunData(path=path, scenario=scenario, arrays=arrays,
                   info=info if isinstance(info, dict) else {},
                   metrics=metrics if isinstance(metrics, dict) else None,
                   model_xml=xml.read_text() if xml.is_file() else None)
