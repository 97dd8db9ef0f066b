"""Throughput of the vectorized environments, in env-steps/s (one world advancing one
control period = one env-step), with VMAS side by side when it is installed.

    .venv/bin/python scripts/bench_rl.py            # about 1-2 minutes on 2 cores

Rows:

* ``kinematic``: ``vector_env("paper", backend="kinematic")``, B = 1,024 worlds of
  6 robots, uniform random actions (a pool of 8 batches drawn beforehand, cycled),
  per-world auto-reset on; the env step alone, then with the batched nf law
  (``vector_policy``) computing the actions in the loop.
* ``mujoco``: ``vector_env("paper", backend="mujoco")``, B = 64 worlds (a loop over
  the worlds' MuJoCo plants), random actions.
* ``vmas``: VMAS (``pip install torch vmas``; not a dependency of this package), B =
  1,024 worlds of 6 ``DiffDrive`` agents (dt = 0.1 s, one substep, no collisions:
  kinematic only), observations of own state and the others' relative positions,
  random actions (a pool drawn beforehand), the env step alone. Skipped, with a
  note, when ``vmas`` cannot be imported.

Best of 3 repeats each, interleaved (each repeat times every row, so a
load that comes and goes hits them alike); ratios are against VMAS when it ran.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import rendezvous.env as renv  # noqa: E402
from rendezvous.env.vector import vector_policy  # noqa: E402


def bench_vector(backend: str, num_envs: int, steps: int, policy: bool):
    """A closure timing ``steps`` vector steps (s), and the env-steps it makes."""
    venv = renv.vector_env("paper", num_envs=num_envs, backend=backend)
    rng = np.random.default_rng(0)
    pool = [venv.sample_actions(rng) for _ in range(8)]
    pol = vector_policy(venv) if policy else None
    obs, _ = venv.reset(seed=0)
    venv.step(pol(obs) if pol else pool[0])  # compile / warm up

    def once() -> float:
        nonlocal obs
        t0 = time.perf_counter()
        for k in range(steps):
            obs, *_ = venv.step(pol(obs) if pol else pool[k % 8])
        return time.perf_counter() - t0

    return once, num_envs * steps


def bench_vmas(num_envs: int, n_agents: int, steps: int):
    """As :func:`bench_vector` for VMAS, or None when it is not installed."""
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

    def once() -> float:
        t0 = time.perf_counter()
        for k in range(steps):
            env.step(pool[k % 8])
        return time.perf_counter() - t0

    return once, num_envs * steps


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=300, help="vector steps per repeat (kinematic)")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    benches = {
        ("kinematic, random actions", 1024): bench_vector("kinematic", 1024, args.steps, False),
        ("kinematic, batched nf law in the loop", 1024):
            bench_vector("kinematic", 1024, max(20, args.steps // 3), True),
        ("mujoco, random actions", 64):
            bench_vector("mujoco", 64, max(10, args.steps // 10), False),
    }
    vmas_bench = bench_vmas(1024, 6, args.steps)
    if vmas_bench is not None:
        benches[("vmas 6 DiffDrive agents, random actions", 1024)] = vmas_bench
    best = dict.fromkeys(benches, float("inf"))
    for _ in range(args.repeats):  # interleaved: each repeat times every environment
        for key, (once, _) in benches.items():
            best[key] = min(best[key], once())
    rates = {key: benches[key][1] / best[key] for key in benches}
    vm = rates.get(("vmas 6 DiffDrive agents, random actions", 1024))
    threads = os.cpu_count()
    print(f"env-steps/s (one world, one control period), best of {args.repeats}, "
          f"{threads} CPUs; paper: N = 6 robots")
    print()
    print("| environment | worlds | env-steps/s | / VMAS |")
    print("|---|---|---|---|")
    for (name, b), rate in rates.items():
        ratio = f"{rate / vm:.3g}" if vm else "-"
        print(f"| {name} | {b} | {rate:,.0f} | {ratio} |")
    if vm is None:
        print()
        print("VMAS is not installed (pip install torch vmas): no side-by-side row.")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
