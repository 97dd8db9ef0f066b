"""The replay of a run directory: :class:`RunReplay` sets a recorded sample's MuJoCo state.

Replay
------
:class:`RunReplay` reads a run directory (see :mod:`rendezvous.run.loop`). When
``trajectory.npz`` holds ``qpos`` (T, nq) and ``nq`` matches the model, each
sample's full MuJoCo state is used. Otherwise (kinematic-backend runs) each
robot's free joint is set from ``pose`` (x, y, yaw; z from the model's initial
qpos) and its wheel angles are integrated from the path (no slip). The model is
``DIR/model.xml`` when present, else rebuilt from ``DIR/scenario.toml`` with
:func:`rendezvous.sim.model.build_model`. Rendering never simulates, so the same
run renders to the same pixels every time.
"""

from __future__ import annotations

from pathlib import Path

from . import gl as _gl  # noqa: F401 - sets MUJOCO_GL: must run before mujoco is imported

# isort: split
import mujoco
import numpy as np

from ..errors import RenderError, RendezvousError
from ..run.rundir import read_run
from ..scenario import Scenario
from .plan import FramePlan, plan_frames, video_end_time
from .style import _FOLLOWER_CYCLE, _NAMED_FOLLOWERS, _OKABE_ITO, _hex

__all__ = ["RunReplay"]


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2.0 * np.pi) - np.pi


class RunReplay:
    """The recorded states of a run directory, ready to be rendered.

    Args:
      run_dir: a directory written by :func:`rendezvous.run.loop.run`.

    Attributes:
      run_dir: the directory.
      scenario: the resolved :class:`~rendezvous.scenario.Scenario`.
      backend: backend of the run ("kinematic", "mujoco", or "unknown").
      model: the ``MjModel`` rendered (from model.xml, or rebuilt).
      names: (N,) robot names.
      t: (T,) time, s. pose: (T, N, 3) x m, y m, theta rad.
      informed: (N,) bool. body_radius: (N,) m. goal: (3,) x m, y m, theta* rad.
      collision_avoidance: (T,) bool.
      adjacency: (T, N, N) bool, j in N_i, or None (runs with N > 64).
      edges: (E, 2) initial edges (child, parent).
      uses_qpos: the full MuJoCo state of each sample is replayed.
      duration_s: recorded span t[-1] - t[0], s.
    """

    def __init__(self, run_dir: str | Path):
        run_dir = Path(run_dir)
        self.run_dir = run_dir
        traj_path = run_dir / "trajectory.npz"
        if not run_dir.is_dir() or not traj_path.is_file():
            raise RenderError(f"{run_dir}: not a run directory (no trajectory.npz); write one "
                              f"with `rendezvous run`")
        try:
            data = read_run(run_dir)  # the one reader of the run contract
        except RendezvousError as e:
            raise RenderError(str(e)) from None
        self.data = data
        self.scenario: Scenario = data.scenario
        arrays = data.arrays
        self.t, self.pose = data.t, data.pose
        n = data.n
        sc = self.scenario
        if sc.n != n:
            raise RenderError(f"{run_dir}: scenario.toml has {sc.n} robots, trajectory.npz {n}")
        self.names = data.names
        self.informed, self.body_radius, self.goal = data.informed, data.body_radius, data.goal
        self.collision_avoidance = data.collision_avoidance
        self.adjacency = data.adjacency
        self.edges = data.edges.astype(np.int64)
        self.nav = sc.nav_params()
        self.backend = self._backend()
        self.model, self.model_source = self._model()
        self._handles()
        qpos = arrays.get("qpos")
        self.uses_qpos = (qpos is not None and qpos.ndim == 2 and qpos.shape[0] == len(self.t)
                          and qpos.shape[1] == self.model.nq)
        self._qpos = np.asarray(qpos, dtype=float) if self.uses_qpos else None
        self._wheel_angle = None if self.uses_qpos else self._integrate_wheels()

    # -- loading

    def _backend(self) -> str:
        return self.data.backend

    def _model(self) -> tuple[mujoco.MjModel, str]:
        xml_path = self.run_dir / "model.xml"
        if self.data.model_xml is not None:
            self.model_xml = self.data.model_xml
            try:
                return mujoco.MjModel.from_xml_string(self.model_xml), str(xml_path)
            except ValueError as e:
                raise RenderError(f"{xml_path}: MuJoCo cannot load it: {e}") from None
        from ..run.backends import build_scenario_model

        built = build_scenario_model(self.scenario)
        self.model_xml = built.xml
        return built.model, "rebuilt from scenario.toml"

    def _handles(self) -> None:
        m = self.model
        free, wheels = [], []
        for name in self.names:
            jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"{name}/root")
            if jid < 0:
                raise RenderError(f"{self.model_source}: no free joint {name}/root for robot "
                                  f"{name!r}")
            free.append(int(m.jnt_qposadr[jid]))
            adr = []
            for wheel in ("left_wheel", "right_wheel"):
                wid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"{name}/{wheel}")
                adr.append(int(m.jnt_qposadr[wid]) if wid >= 0 else -1)
            wheels.append(adr)
        self._free_adr = np.array(free, dtype=np.int64)
        self._wheel_adr = np.array(wheels, dtype=np.int64)
        self._z0 = m.qpos0[self._free_adr + 2].copy()

    def _integrate_wheels(self) -> np.ndarray:
        """(T, N, 2) wheel angles (left, right), rad, of rolling without slip along the path."""
        phys = self.scenario.physics()
        r = np.array([p.wheel_radius_m for p in phys])
        half_track = 0.5 * np.array([p.track_m for p in phys])
        p = self.pose
        d = np.diff(p, axis=0)
        ds = d[..., 0] * np.cos(p[:-1, :, 2]) + d[..., 1] * np.sin(p[:-1, :, 2])
        dth = _wrap(d[..., 2])
        step = np.stack([(ds - dth * half_track) / r, (ds + dth * half_track) / r], axis=-1)
        out = np.zeros((len(self.t), p.shape[1], 2))
        np.cumsum(step, axis=0, out=out[1:])
        out += self.model.qpos0[np.maximum(self._wheel_adr, 0)][None]
        return out

    # -- state

    @property
    def n(self) -> int:
        return len(self.names)

    @property
    def duration_s(self) -> float:
        return float(self.t[-1] - self.t[0])

    @property
    def rendezvous_s(self) -> float | None:
        """When the team gathered (metrics.json ``time_to_rendezvous_s``), or None."""
        m = self.data.metrics or {}
        v = m.get("time_to_rendezvous_s")
        return float(v) if isinstance(v, int | float) else None

    def plan(self, *, fps: float, speed: float, until="end",
             start: float | None = None) -> FramePlan:
        """Frames from ``start`` (s; default the first record) up to ``until``
        (:func:`rendezvous.viz.plan.video_end_time`)."""
        end = video_end_time(self.t, until, rendezvous_s=self.rendezvous_s)
        return plan_frames(self.t, fps=fps, speed=speed, end_s=end, start_s=start)

    def set_state(self, data: mujoco.MjData, i: int) -> None:
        """Write sample ``i`` into ``data`` and compute what rendering reads (no dynamics)."""
        m = self.model
        if self._qpos is not None:
            data.qpos[:] = self._qpos[i]
        else:
            data.qpos[:] = m.qpos0
            x, y, th = self.pose[i, :, 0], self.pose[i, :, 1], self.pose[i, :, 2]
            a = self._free_adr
            data.qpos[a] = x
            data.qpos[a + 1] = y
            data.qpos[a + 2] = self._z0
            data.qpos[a + 3] = np.cos(th / 2.0)
            data.qpos[a + 4] = 0.0
            data.qpos[a + 5] = 0.0
            data.qpos[a + 6] = np.sin(th / 2.0)
            ok = self._wheel_adr >= 0
            data.qpos[self._wheel_adr[ok]] = self._wheel_angle[i][ok]
        data.time = float(self.t[i])
        mujoco.mj_kinematics(m, data)
        mujoco.mj_comPos(m, data)
        mujoco.mj_camlight(m, data)

    # -- what the HUD and the overlays read

    def edges_at(self, i: int) -> np.ndarray:
        """(E', 2) directed edges (child, parent) in use at sample ``i``.

        The recorded neighbour sets when there are any (N <= 64), else the
        initial edges that are shorter than R.
        """
        if self.adjacency is not None:
            return np.argwhere(self.adjacency[i])
        if len(self.edges) == 0:
            return self.edges
        xy = self.pose[i, :, :2]
        d = np.linalg.norm(xy[self.edges[:, 0]] - xy[self.edges[:, 1]], axis=1)
        return self.edges[d < self.nav.sensing_radius_m]

    def stats(self, i: int) -> dict:
        """HUD figures of sample ``i``: t_s, avoidance (bool), min_pair_m, longest_edge_m.

        ``min_pair_m`` is the smallest centre distance of any pair (None for N = 1);
        ``longest_edge_m`` the longest edge in use (None without edges).
        """
        xy = self.pose[i, :, :2]
        n = len(xy)
        min_pair = None
        if 1 < n <= 1000:
            iu = np.triu_indices(n, 1)
            min_pair = float(np.linalg.norm(xy[iu[0]] - xy[iu[1]], axis=1).min())
        elif n > 1000:  # O(N log N) instead of N^2 / 2 pairs
            from scipy.spatial import cKDTree

            min_pair = float(cKDTree(xy).query(xy, k=2)[0][:, 1].min())
        e = self.edges_at(i)
        longest = None
        if len(e):
            longest = float(np.linalg.norm(xy[e[:, 0]] - xy[e[:, 1]], axis=1).max())
        return {"t_s": float(self.t[i]), "avoidance": bool(self.collision_avoidance[i]),
                "min_pair_m": min_pair, "longest_edge_m": longest}

    def robot_colours(self) -> np.ndarray:
        """(N, 4) RGBA of each robot's trail: as rendezvous.viz.figures."""
        out, k = [], 0
        many = int(np.sum(~self.informed)) > _NAMED_FOLLOWERS
        for i in range(self.n):
            if self.informed[i]:
                out.append(_hex("#1f1f1f"))
            elif many:
                out.append(_hex(_OKABE_ITO["blue"]))
            else:
                out.append(_hex(_OKABE_ITO[_FOLLOWER_CYCLE[k % len(_FOLLOWER_CYCLE)]]))
                k += 1
        return np.array(out, dtype=np.float32)
