"""MuJoCo Warp on its CPU device follows the MuJoCo C trajectory of ``paper``.

The torques of every physics step of a 2 s closed-loop C run (the numpy reference
plant, bit-identical to the compiled one, with its driver's output logged) drive
MuJoCo Warp from the same initial state; every robot's chassis stays within
1e-3 m of the C trajectory at every control step (float32 against float64).
Takes about 20 s with Warp's kernel cache warm; the first run on a machine
compiles the kernels (30-100 s).
"""

from __future__ import annotations

import numpy as np
import pytest

from rendezvous.run.backends import make_plant
from rendezvous.run.pipeline import Pipeline
from rendezvous.scenario import load_scenario
from rendezvous.sim.plants.warp import rollout, unavailable

REASON = unavailable()
pytestmark = [pytest.mark.slow, pytest.mark.skipif(REASON is not None, reason=REASON or "")]

SIM_S = 2.0


def _c_run(sc):
    """The closed loop on the C library: (ctrl (S, nu) of every physics step,
    chassis xy (K, N, 2) after every control step, the plant at t = 0)."""
    rng = np.random.default_rng(sc.seed)
    plant = make_plant(sc, "mujoco", rng=rng, fast_path=False)
    pipe = Pipeline(sc, rng=rng)
    plant.reset()
    act = np.asarray(plant.built.actuator_ids)
    start = make_plant(sc, "mujoco", rng=np.random.default_rng(sc.seed))
    start.reset()
    rows, xy = [], []
    tick = plant.driver.step

    def logged(**kw):  # the driver's torque of each motor tick, held for its physics steps
        tau = tick(**kw)
        row = np.zeros(plant.model.nu)
        row[act] = tau
        rows.extend([row] * plant._m)
        return tau

    plant.driver.step = logged
    dt = sc.timing.control_dt_s
    for k in range(int(round(SIM_S / dt))):
        plant.step(pipe.step(plant.pose(), k * dt).cmd_applied)
        xy.append(plant.pose()[:, :2])
    return np.array(rows), np.array(xy), start


def test_warp_follows_the_c_trajectory_of_paper():
    sc = load_scenario("paper").for_backend("mujoco")
    ctrl, xy_c, start = _c_run(sc)
    per = int(round(sc.timing.control_dt_s / sc.timing.physics_dt_s))
    qpos = rollout(start.model, start.data, ctrl, every=per, device="cpu")[:, 0]
    adr = start.built.free_qpos_adr
    xy_w = np.stack([qpos[:, adr], qpos[:, adr + 1]], axis=-1)  # (K, N, 2)
    assert xy_w.shape == xy_c.shape
    moved = np.linalg.norm(xy_c[-1] - xy_c[0], axis=-1)
    assert moved.min() > 0.05  # every robot drove (the leader at its top speed)
    err = np.linalg.norm(xy_w - xy_c, axis=-1)  # (K, N) m
    assert err.max() < 1e-3, err.max(axis=0)


def test_warp_plant_with_its_driver_kernel_follows_the_c_plant():
    """The same commands (a C closed loop's) on the C plant and on MuJoCo Warp with the
    motor driver as a Warp kernel (float32, encoder quantization included)."""
    from rendezvous.sim.plants.warp import rollout_driven

    sc = load_scenario("paper").for_backend("mujoco")
    rng = np.random.default_rng(sc.seed)
    plant = make_plant(sc, "mujoco", rng=rng)
    pipe = Pipeline(sc, rng=rng)
    start = make_plant(sc, "mujoco", rng=np.random.default_rng(sc.seed))
    start.reset()
    plant.reset()
    dt = sc.timing.control_dt_s
    cmds, xy_c = [], []
    for k in range(int(round(SIM_S / dt))):
        cmd = pipe.step(plant.pose(), k * dt).cmd_applied
        plant.step(cmd)
        cmds.append(cmd)
        xy_c.append(plant.pose()[:, :2])
    qpos = rollout_driven(start, np.array(cmds), device="cpu")[:, 0]
    adr = start.built.free_qpos_adr
    xy_w = np.stack([qpos[:, adr], qpos[:, adr + 1]], axis=-1)
    err = np.linalg.norm(xy_w - np.array(xy_c), axis=-1)
    assert np.linalg.norm(xy_c[-1] - xy_c[0], axis=-1).min() > 0.05
    assert err.max() < 1e-3, err.max(axis=0)
