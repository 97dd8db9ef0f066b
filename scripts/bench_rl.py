"""Throughput of the vectorized environments over the whole size curve, in env-steps/s (one
world advancing one control period = one env-step), VMAS and bare MuJoCo side by side.

    .venv/bin/python scripts/bench_rl.py [--threads 1,2] [--sizes 256,1024,4096,16384,65536]
                                         [--mujoco-sizes 8,64,256] [--repeats 3]

About 15 minutes on 2 cores. The kinematic table is printed for each thread count of
``--threads`` (default 1 and the CPUs), torch's thread count set to the same and
printed; the MuJoCo table runs on the largest. Every ratio comes from one run, its sides interleaved
(each repeat times every row of a size, so a load that comes and goes hits them
alike); each timing is the best of ``--repeats``.

Kinematic (``vector_env("paper", backend="kinematic")``, N = 6 robots), at each B:

* ``random``: uniform random actions (a pool of 8 batches drawn beforehand, cycled),
  per-world auto-reset on; per step the env computes every robot's limits, the exact
  unicycle, sensing with hysteresis and the switch, the local observation (8 arrays:
  heading, wheel speeds, K = 5 neighbour slots with masks, informed flags, goal
  offsets, the avoidance bit), the reward (four shaped terms) and termination
  (broken initial edge, collision), and resets the worlds that ended;
* ``nf law``: the same with the batched nf law (``vector_policy``) computing the
  actions from the observation in the loop;
* ``faults``: random actions with position noise (0.02 m), dropout (10 %), a 2-period
  sensing delay and a 1-period actuation delay;
* ``vmas``: VMAS (``pip install torch vmas`` beside this package; not a dependency), B
  worlds of 6 ``DiffDrive`` agents in a minimal scenario (dt = 0.1 s, one substep, no
  collisions: kinematics only), observations of own position, velocity, rotation and
  the others' relative positions, reward minus the distance to the origin, no
  termination, random actions from a pool drawn beforehand: its bare step. Skipped,
  with a note, when ``vmas`` cannot be imported. ``OMP_WAIT_POLICY=PASSIVE`` unless set:
  torch's OpenMP threads otherwise spin at every barrier, and on a machine other jobs
  load a descheduled thread stalls every operation (VMAS at 1,024 worlds on 2 threads:
  18k env-steps/s spinning, 85k passive, 178k on 1 thread, measured here).

MuJoCo (``vector_env("paper", backend="mujoco")``, random starts), at each B, with the
batched nf law in the loop (no world ends in the timed window):

* ``batched``: the vector env (every world's compiled period in one compiled loop
  over the worlds, on ``--threads`` threads);
* ``python loop``: the loop it replaces (each world's dm_control ``env.step`` in turn,
  then the observations stacked; the env's code before this change);
* ``bare Batch.step``: ``mujoco.batch.Batch`` on the worlds' models, ctrl written before
  each ``Batch.step()`` (one physics step a call: the motors change the torque every
  physics step), the torques of every physics step of the closed loop (replayed
  through the numpy reference plant); the script checks that every world ends in the
  closed loop's final state, bit for bit. Wall and CPU time (the process's, all
  threads).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch loads (docstring)
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import rendezvous.env as renv  # noqa: E402
from rendezvous.env.vector import vector_policy  # noqa: E402

FAULTS = ["perturbations.sensing.position_noise_m=0.02",
          "perturbations.sensing.dropout_probability=0.1",
          "perturbations.sensing.delay_steps=2", "perturbations.actuation.delay_steps=1"]
STEPS = {256: 300, 1024: 150, 4096: 50, 16384: 15, 65536: 5}


def _timed(fn):
    """(wall s, CPU s of this process, all threads) of ``fn()``."""
    w0, c0 = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - w0, time.process_time() - c0


def bench_kinematic(num_envs: int, steps: int, threads: int, *, policy=False, faults=False):
    """A closure timing ``steps`` vector steps, and the env-steps it makes."""
    venv = renv.vector_env("paper", num_envs=num_envs, num_threads=threads,
                           overrides=FAULTS if faults else None)
    rng = np.random.default_rng(0)
    pool = [venv.sample_actions(rng) for _ in range(8)]
    pol = vector_policy(venv) if policy else None
    obs, _ = venv.reset(seed=0)
    venv.step(pol(obs) if pol else pool[0])  # compile / warm up

    def once() -> None:
        nonlocal obs
        for k in range(steps):
            obs, *_ = venv.step(pol(obs) if pol else pool[k % 8])

    return once, num_envs * steps


def bench_vmas(num_envs: int, n_agents: int, steps: int):
    """As :func:`bench_kinematic` for VMAS, or None when it is not installed."""
    try:
        import torch
        import vmas
        from vmas.simulator.core import Agent, World
        from vmas.simulator.dynamics.diff_drive import DiffDrive
        from vmas.simulator.scenario import BaseScenario
    except ImportError:
        return None

    class Scenario(BaseScenario):
        def make_world(self, batch_dim, device, **kwargs):
            world = World(batch_dim, device, dt=0.1, substeps=1)
            for i in range(n_agents):
                world.add_agent(Agent(name=f"robot_{i}", collide=False, u_range=[1, 1],
                                      u_multiplier=[1, 1], dynamics=DiffDrive(world)))
            return world

        def reset_world_at(self, env_index=None):
            for agent in self.world.agents:
                shape = (self.world.batch_dim, 2) if env_index is None else (2,)
                agent.set_pos(torch.rand(shape, device=self.world.device) * 4 - 2,
                              batch_index=env_index)

        def observation(self, agent):
            rel = [other.state.pos - agent.state.pos for other in self.world.agents
                   if other is not agent]
            return torch.cat([agent.state.pos, agent.state.vel, agent.state.rot] + rel, dim=-1)

        def reward(self, agent):
            return -torch.linalg.vector_norm(agent.state.pos, dim=-1)

    env = vmas.make_env(Scenario(), num_envs=num_envs, device="cpu", continuous_actions=True,
                        seed=0)
    env.reset()
    gen = torch.Generator().manual_seed(0)
    pool = [[torch.rand((num_envs, 2), generator=gen) * 2 - 1 for _ in range(n_agents)]
            for _ in range(8)]
    env.step(pool[0])

    def once() -> None:
        for k in range(steps):
            env.step(pool[k % 8])

    return once, num_envs * steps


def kinematic_table(sizes, threads: int, repeats: int) -> None:
    print("| worlds B | random actions | nf law in the loop | faults on (random) | VMAS bare "
          "step | random / VMAS | nf law / VMAS | faults / random |")
    print("|---|---|---|---|---|---|---|---|")
    for b in sizes:
        steps = STEPS.get(b, max(3, 300_000 // b))
        rows = {"random": bench_kinematic(b, steps, threads),
                "nf": bench_kinematic(b, max(2, steps // 3), threads, policy=True),
                "faults": bench_kinematic(b, steps, threads, faults=True)}
        vm = bench_vmas(b, 6, steps)
        if vm is not None:
            rows["vmas"] = vm
        best = dict.fromkeys(rows, float("inf"))
        for _ in range(repeats):
            for key, (once, _) in rows.items():
                best[key] = min(best[key], _timed(once)[0])
        rate = {k: rows[k][1] / best[k] for k in rows}
        v = rate.get("vmas")

        def ratio(x, y):
            return f"{x / y:.2f}" if y else "-"

        print(f"| {b:,} | {rate['random']:,.0f} | {rate['nf']:,.0f} | {rate['faults']:,.0f} | "
              f"{f'{v:,.0f}' if v else '-'} | {ratio(rate['random'], v)} | "
              f"{ratio(rate['nf'], v)} | {ratio(rate['faults'], rate['random'])} |", flush=True)
        del rows


# ----------------------------------------------------------------------------- MuJoCo


def _loop_step(venv, actions):
    """One step of the Python loop the batched MuJoCo env replaces (its code before)."""
    from rendezvous.core.batch_kernels import TERMINATION_CODES
    from rendezvous.env.vector_base import OBS_KEYS

    a = venv._check_actions(actions)
    reward = np.empty((venv.num_envs, venv.n_agents))
    code = np.zeros(venv.num_envs, dtype=np.int64)
    obs = []
    for b, env in enumerate(venv.envs):
        ts = env.step(a[b])
        obs.append(ts.observation)
        reward[b] = float(ts.reward)
        if ts.last() and ts.discount == 0.0:
            code[b] = TERMINATION_CODES.index(env.task.termination_reason)
        elif ts.last():
            code[b] = 3
    final = {k: np.stack([o[k] for o in obs]) for k in OBS_KEYS}
    terminated, truncated, done, info = venv._book(reward, code, final)
    out = {k: v.copy() for k, v in final.items()} if done.any() else final
    for b in np.flatnonzero(done):
        first = venv.envs[b].reset().observation
        for k in OBS_KEYS:
            out[k][b] = first[k]
    return out, reward, terminated, truncated, info


def _torques(venv, b: int, state0, cmds):
    """(steps, nu) ctrl of every physics step of world b's closed loop (numpy reference),
    from its state ``state0[b]`` (qpos, qvel, act, qacc_warmstart) at the reset."""
    import mujoco
    from bench_batch import replay_torques

    from rendezvous.env.dmc import RendezvousPhysics

    sc = venv.scenario
    phys = RendezvousPhysics.from_scenario(sc, rng=np.random.default_rng(sc.seed),
                                           fast_path=False)
    plant = phys.plant
    plant.reset()
    d = phys.data.ptr
    d.qpos[:], d.qvel[:], d.act[:], d.qacc_warmstart[:] = state0[b]
    mujoco.mj_forward(phys.model.ptr, d)
    plant._good = plant._snapshot()
    return replay_torques(plant, [c[b] for c in cmds])[0]


def mujoco_size(b: int, threads: int, repeats: int) -> dict:
    """Best wall and CPU seconds of the three MuJoCo rows at B = ``b``, and the env-steps."""
    import mujoco.batch

    steps = max(10, min(60, 3000 // b))
    venv = renv.vector_env("paper", num_envs=b, backend="mujoco", random_init=True,
                           time_limit=120.0, num_threads=threads)
    pol = vector_policy(venv)
    obs, _ = venv.reset(seed=0)
    state0 = [(e.physics.data.qpos.copy(), e.physics.data.qvel.copy(),
               e.physics.data.act.copy(), e.physics.data.qacc_warmstart.copy())
              for e in venv.envs]
    cmds = []
    for _ in range(steps):  # the closed loop once, its commands kept
        act = pol(obs)
        cmds.append(venv._commands(venv._check_actions(act)))
        obs, _, term, trunc, _ = venv.step(act)
        assert not (term | trunc).any(), "a world ended in the timed window"
    q_end = np.stack([e.physics.data.qpos.copy() for e in venv.envs])
    ctrl = np.stack([_torques(venv, w, state0, cmds) for w in range(b)], axis=1)
    batch = mujoco.batch.Batch(venv.envs[0].physics.model.ptr, b, nthread=threads)
    batch.set_models([e.physics.model.ptr for e in venv.envs])
    fields = [batch.bind(k) for k in ("qpos", "qvel", "act", "qacc_warmstart")]
    bctrl, btime = batch.bind("ctrl"), batch.bind("time")

    def closed(step):
        """Reset (untimed), then the closure timing ``steps`` steps of ``step``."""
        o = [venv.reset(seed=0)[0]]

        def run():
            for _ in range(steps):
                o[0], *_ = step(pol(o[0]))
        return run

    def bare():
        for w, st in enumerate(state0):
            for f, v in zip(fields, st, strict=True):
                f[w] = v
        btime[:] = 0.0

        def run():
            for s in range(len(ctrl)):
                bctrl[:] = ctrl[s]
                batch.step()
        return run

    def ends_as_closed_loop(q):
        np.testing.assert_array_equal(q, q_end)  # the same trajectories, bit for bit

    res = {"batched": [], "loop": [], "bare": []}
    for _ in range(repeats):
        res["batched"].append(_timed(closed(venv.step)))
        ends_as_closed_loop(np.stack([e.physics.data.qpos for e in venv.envs]))
        res["loop"].append(_timed(closed(lambda a: _loop_step(venv, a))))
        ends_as_closed_loop(np.stack([e.physics.data.qpos for e in venv.envs]))
        res["bare"].append(_timed(bare()))
        ends_as_closed_loop(fields[0])
    venv.close()
    out = {k: (min(r[0] for r in v), min(r[1] for r in v)) for k, v in res.items()}
    out["env_steps"] = b * steps
    return out


def mujoco_table(sizes, threads: int, repeats: int) -> None:
    print("| worlds B | batched env-steps/s | python loop | bare Batch.step | batched / "
          "loop | batched / bare, wall | batched / bare, per CPU second |")
    print("|---|---|---|---|---|---|---|")
    for b in sizes:
        r = mujoco_size(b, threads, repeats)
        rate = {k: r["env_steps"] / r[k][0] for k in ("batched", "loop", "bare")}
        print(f"| {b} | {rate['batched']:,.0f} | {rate['loop']:,.0f} | {rate['bare']:,.0f} | "
              f"{rate['batched'] / rate['loop']:.2f} | {r['batched'][0] / r['bare'][0]:.2f} | "
              f"{r['batched'][1] / r['bare'][1]:.2f} |", flush=True)


def main(argv=None) -> int:
    from rendezvous.core.parallel import default_threads

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", default=",".join(sorted({"1", str(default_threads())})),
                    help="thread counts of the kinematic table (ours and torch's)")
    ap.add_argument("--sizes", default="256,1024,4096,16384,65536")
    ap.add_argument("--mujoco-sizes", default="8,64,256")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    threads = [int(t) for t in args.threads.split(",")]
    try:
        import torch
    except ImportError:
        torch = None
    load = os.getloadavg()
    print(f"env-steps/s (one world, one control period), best of {args.repeats}; paper: N = 6 "
          f"robots; {os.cpu_count()} CPUs, load average before {load[0]:.2f} {load[1]:.2f} "
          f"{load[2]:.2f}; OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY')}")
    if args.sizes:
        for t in threads:
            if torch is not None:
                torch.set_num_threads(t)
            print(f"\nkinematic vs VMAS, our threads: {t}, torch threads: "
                  f"{torch.get_num_threads() if torch is not None else '-'}\n")
            kinematic_table([int(s) for s in args.sizes.split(",")], t, args.repeats)
        if bench_vmas(8, 6, 1) is None:
            print("\nVMAS is not installed (pip install torch vmas beside this package): no "
                  "side-by-side column.")
    if args.mujoco_sizes:
        print(f"\nMuJoCo, batched nf law in the loop, {max(threads)} threads\n")
        mujoco_table([int(s) for s in args.mujoco_sizes.split(",")], max(threads),
                     args.repeats)
    load = os.getloadavg()
    print(f"\nload average after {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
