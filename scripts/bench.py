#!/usr/bin/env python3
"""Closed-loop and controller benchmarks; prints ratios, side by side in one run.

    .venv/bin/python scripts/bench.py [--sim-s 10] [--quick] [--reps 3]

1. MuJoCo backend (rendering off) at N in {6, 24, 100, 200} (``paper`` for N = 6,
   ``swarm`` otherwise): wall time per simulated second, real-time factor, and the
   ratio closed loop / bare ``mj_step`` on the same compiled model for the same
   number of steps. The bare baseline is MuJoCo alone simulating the very same
   trajectory: the closed loop's motor torques of every physics step (captured by
   replaying its commands through the numpy reference plant, which is
   bit-identical), stepped by ``mujoco.rollout`` (``mj_step`` in C, no Python per
   step); the script checks that it ends in the closed loop's final state, bit for
   bit. For context: ``mj_step`` on the team at rest (cheaper, since a team at rest
   makes fewer contacts) and the numpy reference loop (``fast_path=False``).
2. The controller alone (sensing + batched law, proximity graph) at N in
   {6, 100, 1000, 5000}: time per control step of the compiled path and of the
   numpy reference, against a per-robot reference loop (``control_local`` once per
   robot); the fitted scaling exponent of the compiled path.
3. The ``paper`` scenario, 120 s simulated, headless: real-time factor.

Every timing is the best of ``--reps`` repetitions (the machine's other load only
ever adds time). Compilation happens in a warm-up run first (cached on disk).
"""

from __future__ import annotations

import argparse
import sys
import time

import mujoco
import numpy as np

from rendezvous.core.control import batch_law, control_local
from rendezvous.core.sensing import Sensing
from rendezvous.run.loop import make_plant, simulate
from rendezvous.scenario import load_scenario


def _scenario(n: int, sim_s: float):
    if n == 6:
        sc = load_scenario("paper", overrides=[f"duration_s={sim_s}"])
    else:
        sc = load_scenario("swarm", overrides=[f"swarm.n={n}", f"duration_s={sim_s}"])
    return sc.for_backend("mujoco")


def _closed_loop(sc, fast: bool):
    rng = np.random.default_rng(0)
    plant = make_plant(sc, "mujoco", rng=rng, fast_path=fast)
    t0 = time.perf_counter()
    traj = simulate(sc, plant, rng=rng, fast_path=fast)
    return time.perf_counter() - t0, plant, traj


def _torques_per_step(sc, traj) -> np.ndarray:
    """(steps, nu) the ctrl of every physics step of ``traj``'s run."""
    rng = np.random.default_rng(0)
    plant = make_plant(sc, "mujoco", rng=rng, fast_path=False)
    plant.reset()
    act = np.asarray(plant.built.actuator_ids)
    ctrl = []
    step = plant.driver.step

    def logged(**kw):
        tau = step(**kw)
        row = np.zeros(plant.model.nu)
        row[act] = tau
        ctrl.extend([row] * plant._m)
        return tau

    plant.driver.step = logged
    for cmd in traj.arrays["cmd_applied"][:-1]:
        plant.step(cmd)
    return np.array(ctrl), plant.data.qpos.copy()


def _bare_rollout(model, ctrl) -> tuple[float, np.ndarray]:
    import mujoco.rollout

    d = mujoco.MjData(model)
    mujoco.mj_forward(model, d)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    state0 = np.zeros(mujoco.mj_stateSize(model, spec))
    mujoco.mj_getState(model, d, state0, spec)
    out = np.zeros((1, len(ctrl), len(state0)))
    t0 = time.perf_counter()
    mujoco.rollout.rollout(model, d, state0, ctrl[None], state=out)
    wall = time.perf_counter() - t0
    return wall, out[0, -1]


def _bare_at_rest(model, steps: int) -> float:
    d = mujoco.MjData(model)
    t0 = time.perf_counter()
    for _ in range(steps):
        mujoco.mj_step(model, d)
    return time.perf_counter() - t0


def bench_mujoco(ns, sim_s: float, reps: int) -> None:
    print(f"## MuJoCo closed loop ({sim_s:g} s simulated each, best of {reps})\n")
    print("| N | wall s per sim s | real-time factor | bare mj_step, same trajectory, s per "
          "sim s | closed loop / bare | bare at rest s per sim s | closed loop / bare at rest "
          "| numpy reference loop / bare |")
    print("|---|---|---|---|---|---|---|---|")
    for n in ns:
        sc = _scenario(n, sim_s)
        _closed_loop(_scenario(n, min(sim_s, 0.1)), True)  # warm-up: compile / load
        loop, plant, traj = min((_closed_loop(sc, True) for _ in range(reps)),
                                key=lambda x: x[0])
        ref = min(_closed_loop(sc, False)[0] for _ in range(max(1, reps - 1)))
        steps = int(round(sim_s / plant.physics_dt_s))
        ctrl, qpos_end = _torques_per_step(sc, traj)
        np.testing.assert_array_equal(qpos_end, plant.data.qpos)  # the same trajectory
        bare = [_bare_rollout(plant.model, ctrl) for _ in range(reps)]
        replay = min(b[0] for b in bare)
        nq = plant.model.nq
        np.testing.assert_array_equal(bare[0][1][1:1 + nq], plant.data.qpos)  # time, qpos
        rest = min(_bare_at_rest(plant.model, steps) for _ in range(reps))
        print(f"| {n} | {loop / sim_s:.4f} | {sim_s / loop:.1f} | {replay / sim_s:.4f} | "
              f"{loop / replay:.2f} | {rest / sim_s:.4f} | {loop / rest:.2f} | "
              f"{ref / replay:.2f} |", flush=True)


def _team(n: int, rng):
    side = int(np.ceil(np.sqrt(n)))
    grid = np.stack(np.meshgrid(np.arange(side), np.arange(side)), -1).reshape(-1, 2)[:n]
    p = grid * 1.2 + rng.normal(0.0, 0.1, (n, 2)) - 20.0
    return np.column_stack([p, rng.uniform(-np.pi, np.pi, n)])


def _controller_step(n: int, params, compiled: bool, reps: int) -> float:
    rng = np.random.default_rng(0)
    pose = _team(n, rng)
    informed = np.zeros(n, bool)
    informed[0] = True
    sensing = Sensing(n=n, informed=informed, topology="proximity", radius_m=2.0,
                      hysteresis_m=0.05, compiled=compiled)
    law = batch_law(params, informed=informed, k_v=np.full(n, 3.0), k_w=np.full(n, 2.0),
                    compiled=compiled)
    g = sensing.update(pose[:, :2])
    law(pose, g.nbr_idx, g.nbr_mask, g.col_mask)
    best = np.inf
    for _ in range(3):
        t0 = time.perf_counter()
        for _ in range(reps):
            g = sensing.update(pose[:, :2])
            law(pose, g.nbr_idx, g.nbr_mask, g.col_mask)
        best = min(best, (time.perf_counter() - t0) / reps)
    return best


def bench_controller(ns) -> None:
    print("\n## Controller alone (sensing + batched law, proximity graph, grid of 1.2 m)\n")
    print("| N | compiled ms per step | numpy reference ms per step | per-robot loop ms "
          "per step | reference / compiled | loop / compiled |")
    print("|---|---|---|---|---|---|")
    params = load_scenario("paper").control_params()
    times = []
    for n in ns:
        reps = max(3, 1200 // n)
        fast = _controller_step(n, params, True, reps)
        ref = _controller_step(n, params, False, max(2, reps // 4))
        times.append(fast)
        rng = np.random.default_rng(0)
        pose = _team(n, rng)
        informed = np.zeros(n, bool)
        informed[0] = True
        sensing = Sensing(n=n, informed=informed, topology="proximity", radius_m=2.0,
                          hysteresis_m=0.05)
        t0 = time.perf_counter()
        g = sensing.update(pose[:, :2])
        for i in range(n):  # each robot alone with its local measurements
            sel = g.pairs[:, 0] == i
            control_local(heading=pose[i, 2], informed=bool(informed[i]),
                          rel_positions=pose[g.pairs[sel, 1], :2] - pose[i, :2],
                          in_neighbour_set=g.in_nbr[sel], in_collision_set=g.in_col[sel],
                          position=pose[i, :2], k_v=3.0, k_w=2.0, params=params)
        loop = time.perf_counter() - t0
        print(f"| {n} | {fast * 1e3:.3f} | {ref * 1e3:.3f} | {loop * 1e3:.1f} | "
              f"{ref / fast:.1f} | {loop / fast:.0f} |", flush=True)
    big = [k for k, n in enumerate(ns) if n >= 1000]
    if len(big) >= 2:
        a, b = big[0], big[-1]
        expo = np.log(times[b] / times[a]) / np.log(ns[b] / ns[a])
        print(f"\nScaling exponent of the compiled path, N = {ns[a]} -> {ns[b]}: {expo:.2f}")


def bench_paper(reps: int) -> None:
    sc = load_scenario("paper").for_backend("mujoco")
    wall = min(_closed_loop(sc, True)[0] for _ in range(reps))
    print(f"\n## paper, {sc.duration_s:g} s simulated on MuJoCo: {wall:.2f} s wall, "
          f"{sc.duration_s / wall:.1f}x real time (best of {reps})")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sim-s", type=float, default=10.0, help="simulated seconds per N")
    ap.add_argument("--quick", action="store_true", help="small sizes only")
    ap.add_argument("--reps", type=int, default=3, help="repetitions (the best is kept)")
    args = ap.parse_args(argv)
    bench_mujoco([6, 24] if args.quick else [6, 24, 100, 200], args.sim_s, args.reps)
    bench_controller([6, 100] if args.quick else [6, 100, 1000, 5000])
    if not args.quick:
        bench_paper(args.reps)
    return 0


if __name__ == "__main__":
    sys.exit(main())
