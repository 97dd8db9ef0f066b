#!/usr/bin/env python3
"""Closed-loop and controller benchmarks; prints ratios, side by side in one run.

    .venv/bin/python scripts/bench.py [--sim-s 10] [--quick] [--reps 3]
    nice -n 10 .venv/bin/python scripts/bench.py --large [--large-ns 500,1000,2000]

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
4. (``--large``, alone) ``swarm`` on MuJoCo at N in {500, 1000, 2000}, each N in a
   fresh process (the package imported, the kernels compiled, once, before):
   set-up from the scenario to the first step (load + generate the
   scenario, compose + compile the physics model, calibrate the rolling radius and
   make the plant, the pipeline and the first control step), wall and CPU time;
   the closed loop (recording every step, and every 10th) against bare ``mj_step``
   on the same trajectory (``mujoco.rollout`` of the replayed torques, checked bit
   for bit); the process's peak RSS after set-up and the closed loop (before the
   bare replay). The machine's load average is printed with the table.

Every timing is the best of ``--reps`` repetitions (the machine's other load only
ever adds time). Compilation happens in a warm-up run first (cached on disk).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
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


def _large_child(n: int, sim_s: float, reps: int) -> dict:
    """One row of the large table, in this (fresh) process (loops: best of ``reps``)."""
    from rendezvous.run.backends import mujoco_plant_parts
    from rendezvous.sim.plants.mujoco import MujocoPlant

    warm = _scenario(6, 0.02)  # compile / load the kernels once (not set-up of any N)
    simulate(warm, make_plant(warm, "mujoco", rng=np.random.default_rng(0)),
             rng=np.random.default_rng(0))
    _scenario(100, 0.02)  # and import what large teams use (scipy.spatial): not set-up
    w0, c0 = time.perf_counter(), time.process_time()
    sc = load_scenario("swarm", overrides=[f"swarm.n={n}", f"duration_s={sim_s}"])
    sc = sc.for_backend("mujoco")
    w1 = time.perf_counter()
    rng = np.random.default_rng(sc.seed)
    built, kwargs = mujoco_plant_parts(sc, rng)
    w2 = time.perf_counter()
    plant = MujocoPlant(built=built, **kwargs)  # calibrates the rolling radius
    w3 = time.perf_counter()
    first = load_scenario("swarm", overrides=[f"swarm.n={n}",
                                              f"duration_s={sc.timing.control_dt_s}"])
    simulate(first.for_backend("mujoco"), plant, rng=rng)  # the pipeline, the first step
    w4, c4 = time.perf_counter(), time.process_time()
    loops, cpus, ends = {1: np.inf, 10: np.inf}, {1: np.inf, 10: np.inf}, {}
    for every in (10, 1) * reps:  # every 1 last: its trajectory is replayed below
        t, c = time.perf_counter(), time.process_time()
        traj = simulate(sc, plant, rng=np.random.default_rng(sc.seed), log_every=every)
        loops[every] = min(loops[every], time.perf_counter() - t)
        cpus[every] = min(cpus[every], time.process_time() - c)
        ends[every] = plant.data.qpos.copy()
    np.testing.assert_array_equal(ends[10], ends[1])  # recording does not change the run
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    steps = int(round(sim_s / plant.physics_dt_s))
    qpos_end = plant.data.qpos.copy()
    ctrl, qpos_ref = _torques_per_step(sc, traj)
    np.testing.assert_array_equal(qpos_ref, qpos_end)  # the same trajectory
    import mujoco.rollout

    bare = bare_cpu = np.inf
    for _ in range(reps):
        d = mujoco.MjData(plant.model)
        mujoco.mj_forward(plant.model, d)
        spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        state0 = np.zeros(mujoco.mj_stateSize(plant.model, spec))
        mujoco.mj_getState(plant.model, d, state0, spec)
        t, c = time.perf_counter(), time.process_time()
        mujoco.rollout.rollout(plant.model, d, state0, ctrl[None])  # d ends in the last state
        bare = min(bare, time.perf_counter() - t)
        bare_cpu = min(bare_cpu, time.process_time() - c)
        np.testing.assert_array_equal(d.qpos, qpos_end)
    return {"n": n, "setup_s": w4 - w0, "setup_cpu_s": c4 - c0, "scenario_s": w1 - w0,
            "model_s": w2 - w1, "plant_s": w3 - w2, "first_step_s": w4 - w3,
            "loop_ms": 1e3 * loops[1] / steps, "loop10_ms": 1e3 * loops[10] / steps,
            "bare_ms": 1e3 * bare / steps, "loop_cpu_ms": 1e3 * cpus[1] / steps,
            "loop10_cpu_ms": 1e3 * cpus[10] / steps, "bare_cpu_ms": 1e3 * bare_cpu / steps,
            "peak_mb": peak_mb, "ngeom": plant.model.ngeom, "nbody": plant.model.nbody}


def bench_large(ns, sim_s: float, reps: int) -> None:
    load0 = os.getloadavg()
    print(f"## MuJoCo, large teams (`swarm`, {sim_s:g} s simulated, each N in a fresh "
          f"process, loops best of {reps}; load average at start {load0[0]:.2f} / "
          f"{load0[1]:.2f} / {load0[2]:.2f} on {os.cpu_count()} cores)\n")
    print("| N | set-up s (CPU s) | scenario / model / plant + calibration / first step s | "
          "closed loop ms per physics step (CPU) | bare mj_step, same trajectory, ms (CPU) | "
          "closed loop / bare (CPU) | --log-every 10 / bare (CPU) | peak RSS MB |")
    print("|---|---|---|---|---|---|---|---|")
    for n in ns:
        out = subprocess.run([sys.executable, __file__, "--large-child", str(n), "--sim-s",
                              str(sim_s), "--reps", str(reps)],
                             capture_output=True, text=True, check=False)
        if out.returncode != 0:
            print(f"| {n} | failed: {out.stderr.strip().splitlines()[-1:]} |", flush=True)
            continue
        r = json.loads(out.stdout.strip().splitlines()[-1])
        print(f"| {n} | {r['setup_s']:.2f} ({r['setup_cpu_s']:.2f}) | {r['scenario_s']:.2f} / "
              f"{r['model_s']:.2f} / {r['plant_s']:.2f} / {r['first_step_s']:.2f} | "
              f"{r['loop_ms']:.2f} ({r['loop_cpu_ms']:.2f}) | {r['bare_ms']:.2f} "
              f"({r['bare_cpu_ms']:.2f}) | {r['loop_ms'] / r['bare_ms']:.2f} "
              f"({r['loop_cpu_ms'] / r['bare_cpu_ms']:.2f}) | "
              f"{r['loop10_ms'] / r['bare_ms']:.2f} ({r['loop10_cpu_ms'] / r['bare_cpu_ms']:.2f})"
              f" | {r['peak_mb']:.0f} |", flush=True)
    load1 = os.getloadavg()
    print(f"\nload average at the end {load1[0]:.2f} / {load1[1]:.2f} / {load1[2]:.2f}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sim-s", type=float, default=10.0, help="simulated seconds per N")
    ap.add_argument("--quick", action="store_true", help="small sizes only")
    ap.add_argument("--reps", type=int, default=3, help="repetitions (the best is kept)")
    ap.add_argument("--large", action="store_true",
                    help="only the large-team MuJoCo table (N = --large-ns; default 2 s "
                         "simulated, best of 2)")
    ap.add_argument("--large-ns", default="500,1000,2000", help="team sizes of --large")
    ap.add_argument("--large-child", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.large_child is not None:
        print(json.dumps(_large_child(args.large_child, args.sim_s, args.reps)))
        return 0
    if args.large:
        given = argv if argv is not None else sys.argv
        sim_s = args.sim_s if "--sim-s" in given else 2.0
        bench_large([int(x) for x in args.large_ns.split(",")], sim_s,
                    args.reps if "--reps" in given else 2)
        return 0
    bench_mujoco([6, 24] if args.quick else [6, 24, 100, 200], args.sim_s, args.reps)
    bench_controller([6, 100] if args.quick else [6, 100, 1000, 5000])
    if not args.quick:
        bench_paper(args.reps)
    return 0


if __name__ == "__main__":
    sys.exit(main())
