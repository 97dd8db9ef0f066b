#!/usr/bin/env python3
"""Many worlds at once: batched MuJoCo rollouts against one world at a time; prints ratios.

    nice -n 10 .venv/bin/python scripts/bench_batch.py [--sim-s 2] [--reps 3] [--threads 2]
                                                       [--sizes 1,8,64,512]

Worlds: the ``paper`` scenario on MuJoCo with a per-seed wheel friction spread
(``perturbations.friction.wheel_mu_spread=0.2``), so every world has its own
model and its own trajectory; seeds 0..63, repeated past 64 worlds (a repeated
seed shares its model). Every timing is the best of ``--reps`` (the machine's
other load only ever adds time), the two sides of a ratio interleaved; each ratio
is given by wall time and by CPU time of the process (all its threads): on a
shared machine the CPU ratio is the robust one (the scheduler's autogroups give
this process a share of the cores whatever its thread count, so wall-clock
thread scaling shows only on an otherwise idle machine). Compilation happens in
a warm-up first.

1. Throughput, world-steps/s (physics steps of all worlds per wall second):
   the single-world fast path (``simulate`` of one world, compiled pipeline and
   period) against :func:`rendezvous.run.batch.simulate_batch` at each size, on
   ``--threads`` threads; the ratio batch / single.
2. Closed-loop batch against bare ``mujoco.batch.Batch.step`` on the same
   trajectories, at the largest size up to 64: the torques of every physics step
   of every world (captured by replaying each world's commands through the numpy
   reference plant, which is bit-identical) are written into ``ctrl`` before each
   ``Batch.step()`` (one physics step a call, since the motors change the torque
   every step), on the same threads and per-world models (``set_models``); the
   script checks that every world ends in the closed loop's final state, bit for
   bit. Also ``Batch.step(nstep=k)`` with the torque held over a control period
   (not the same trajectory: the least a Batch call can cost).
3. The batched ideal-unicycle backend is not timed here (scripts/bench_rl.py times it
   in the vector environments).
"""

from __future__ import annotations

import argparse
import os
import time

import mujoco
import mujoco.batch
import numpy as np

from rendezvous.run.backends import make_plant, make_plants
from rendezvous.run.batch import simulate_batch
from rendezvous.run.loop import simulate
from rendezvous.scenario import load_scenario

DISTINCT = 64


def _scenarios(b: int, sim_s: float):
    return [load_scenario("paper", overrides=[f"duration_s={sim_s!r}",
                                              "perturbations.friction.wheel_mu_spread=0.2"],
                          seed=s % DISTINCT).for_backend("mujoco") for s in range(b)]


def _timed(fn, *a, **kw):
    """(wall s, CPU s of this process, all threads; result) of ``fn(*a, **kw)``."""
    w0, c0 = time.perf_counter(), time.process_time()
    out = fn(*a, **kw)
    return time.perf_counter() - w0, time.process_time() - c0, out


def _single(sc):
    rng = np.random.default_rng(sc.seed)
    plant = make_plant(sc, "mujoco", rng=rng)
    return _timed(simulate, sc, plant, rng=rng)


def _batch(scs, plants, threads):
    rngs = [np.random.default_rng(sc.seed) for sc in scs]
    return _timed(simulate_batch, scs, plants, rngs, threads=threads)


def _torques(sc, traj):
    """(steps, nu) ctrl of every physics step of ``traj``'s run (numpy reference replay)."""
    rng = np.random.default_rng(sc.seed)
    plant = make_plant(sc, "mujoco", rng=rng, fast_path=False)
    plant.reset()
    return replay_torques(plant, traj.arrays["cmd_applied"][:-1])


def replay_torques(plant, cmds):
    """(steps, nu) ctrl of every physics step of ``plant`` (a numpy-reference MuJoCo plant,
    at its start) stepped with the commands ``cmds`` (T, N, 2), and its final qpos."""
    act = np.asarray(plant.built.actuator_ids)
    rows = []
    step = plant.driver.step

    def logged(**kw):
        tau = step(**kw)
        row = np.zeros(plant.model.nu)
        row[act] = tau
        rows.extend([row] * plant._m)
        return tau

    plant.driver.step = logged
    for cmd in cmds:
        plant.step(cmd)
    return np.array(rows), plant.data.qpos.copy()


def _bare(plants, ctrl, threads, nstep: int = 1):
    """Batch.step over the worlds' own models; ctrl (steps, B, nu) written before each call."""
    batch = mujoco.batch.Batch(plants[0].model, len(plants), nthread=threads)
    batch.set_models([p.model for p in plants])
    batch.reset()
    qpos, bctrl = batch.bind("qpos"), batch.bind("ctrl")

    def go():
        for s in range(0, len(ctrl), nstep):
            bctrl[:] = ctrl[s]
            batch.step(nstep=nstep)
        return qpos.copy()

    return _timed(go)


def _best(runs):
    """min wall, min CPU of (wall, cpu, result) runs, and the first result."""
    return min(r[0] for r in runs), min(r[1] for r in runs), runs[0][2]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sim-s", type=float, default=2.0)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--sizes", default="1,8,64,512")
    args = ap.parse_args()
    sizes = [int(s) for s in args.sizes.split(",")]
    load = os.getloadavg()
    print(f"# bench_batch: paper on MuJoCo, {args.sim_s:g} s simulated, {args.threads} threads, "
          f"best of {args.reps}; load average before: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} "
          f"on {os.cpu_count()} CPUs\n")
    warm = _scenarios(2, 0.1)
    _single(warm[0])
    _batch(warm, make_plants(warm, "mujoco", rngs=[np.random.default_rng(s.seed) for s in warm]),
           args.threads)
    sc0 = _scenarios(1, args.sim_s)[0]
    phys_steps = int(round(args.sim_s / sc0.timing.physics_dt_s))
    print("| worlds B | batch world-steps/s (wall) | single-world fast path (wall) | "
          "batch / single, wall | batch / single, per CPU second |")
    print("|---|---|---|---|---|")
    kept = None
    for b in sizes:
        scs = _scenarios(b, args.sim_s)
        plants = make_plants(scs, "mujoco", rngs=[np.random.default_rng(s.seed) for s in scs])
        single, batch = [], []
        for _ in range(args.reps):  # interleaved: the other load drifts over minutes
            single.append(_single(sc0))
            batch.append(_batch(scs, plants, args.threads))
        s_wall, s_cpu, _ = _best(single)
        wall, cpu, trajs = _best(batch)
        rate = b * phys_steps / wall
        print(f"| {b} | {rate:,.0f} | {phys_steps / s_wall:,.0f} | "
              f"{rate * s_wall / phys_steps:.2f} | {b * s_cpu / cpu:.2f} |", flush=True)
        if b <= 64 and (kept is None or b > len(kept[0])):
            kept = (scs, plants, trajs)
    scs, plants, trajs = kept
    b = len(scs)
    caught = [_torques(sc, tr) for sc, tr in zip(scs, trajs, strict=True)]
    ctrl = np.stack([c[0] for c in caught], axis=1)  # (steps, B, nu)
    for (_, q), p in zip(caught, plants, strict=True):
        np.testing.assert_array_equal(q, p.data.qpos)  # the replay is the closed loop
    k = int(round(sc0.timing.control_dt_s / sc0.timing.physics_dt_s))
    closed, bare, held = [], [], []
    for _ in range(args.reps):
        closed.append(_batch(scs, plants, args.threads))
        bare.append(_bare(plants, ctrl, args.threads))
        held.append(_bare(plants, ctrl, args.threads, nstep=k))
    c_wall, c_cpu, _ = _best(closed)
    b_wall, b_cpu, q_end = _best(bare)
    np.testing.assert_array_equal(q_end, np.stack([p.data.qpos for p in plants]))
    h_wall, h_cpu, _ = _best(held)
    print(f"\n| B = {b} | wall s | CPU s | world-steps/s (wall) | closed-loop batch / this, "
          "wall | per CPU second |")
    print("|---|---|---|---|---|---|")
    for name, w, c in (
            ("closed-loop batch (pipeline, drivers, checks, contact forces, record)", c_wall,
             c_cpu),
            ("bare Batch.step, same trajectories (ctrl each physics step; final states "
             "bit-identical)", b_wall, b_cpu),
            (f"bare Batch.step(nstep={k}), torque held over a control period", h_wall, h_cpu)):
        print(f"| {name} | {w:.3f} | {c:.3f} | {b * phys_steps / w:,.0f} | {c_wall / w:.2f} | "
              f"{c_cpu / c:.2f} |")
    print("\nThe batched ideal-unicycle backend: timed by scripts/bench_rl.py (vector envs).")
    load = os.getloadavg()
    print(f"\nload average after: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")


if __name__ == "__main__":
    main()
