"""Random search over the nf policy's gains through the vectorized environment.

    .venv/bin/python scripts/train_random_search.py [--generations 4] [--steps 600]

A population of gain vectors (the informed robot's k_v, the followers' k_v, every
robot's k_w) is evaluated in one ``vector_env`` call per control step: world
b = candidate c on random start s (``--starts`` starts per candidate, the same
starts every generation), the batched nf law (``vector_policy``, gains per world)
computing every robot's action from its own observation. A candidate's fitness is
the mean return of its first episode on each start (reward summed until the world
terminates or truncates). Each generation draws the candidates log-normally around
the best so far (the first candidate is the best itself) and keeps the best.
Numpy only: no new dependency. Prints the fitness, the gains and the throughput.

Plugging a real trainer: the loop below is all a trainer needs: ``obs`` (a dict of
(B, N, ...) arrays; ``gymnasium.spaces.flatten`` or a concatenation of the keys
gives a vector per robot), ``actions`` (B, N, 2) in ``venv.action_low`` ..
``venv.action_high``, ``reward`` (B, N), ``terminated`` / ``truncated`` (B,), and
``info["final_observation"]`` for bootstrapping at truncation (worlds auto-reset
in the same step). Replace ``vector_policy`` with a network mapping each robot's
observation row to its action (parameters shared across robots, decentralized
execution), and the fitness with the trainer's loss. Trainers that speak
PettingZoo use ``rendezvous.env.parallel_env`` (one agent per robot); single-agent
Gymnasium ones ``gymnasium.make("rendezvous/Paper-v0")``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import rendezvous.env as renv  # noqa: E402
from rendezvous.env.vector import vector_policy  # noqa: E402


def evaluate(venv, policy, gains: np.ndarray, starts: int, steps: int, seed: int):
    """Fitness (C,) of C gain vectors (C, 3), each on ``starts`` random starts."""
    n_cand = len(gains)
    informed = venv.scenario.informed()
    k_v = np.where(informed[None, :], gains[:, :1], gains[:, 1:2])  # (C, N)
    k_w = np.broadcast_to(gains[:, 2:3], k_v.shape)
    policy.k_v = np.ascontiguousarray(np.repeat(k_v, starts, axis=0))
    policy.k_w = np.ascontiguousarray(np.repeat(k_w, starts, axis=0))
    obs, _ = venv.reset(seed=[seed + b % starts for b in range(venv.num_envs)])
    ret = np.zeros(venv.num_envs)
    live = np.ones(venv.num_envs, dtype=bool)
    for _ in range(steps):
        obs, reward, terminated, truncated, _ = venv.step(policy(obs))
        ret += np.where(live, reward[:, 0], 0.0)  # team reward: every robot the same
        live &= ~(terminated | truncated)
    return ret.reshape(n_cand, starts).mean(axis=1)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--candidates", type=int, default=64)
    ap.add_argument("--starts", type=int, default=4, help="random starts per candidate")
    ap.add_argument("--generations", type=int, default=4)
    ap.add_argument("--steps", type=int, default=600, help="control steps per episode")
    ap.add_argument("--sigma", type=float, default=0.5, help="log-normal step of the gains")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    worlds = args.candidates * args.starts
    venv = renv.vector_env(args.scenario, num_envs=worlds, backend="kinematic",
                           random_init=True, time_limit=args.steps * 0.02 + 1.0)
    policy = vector_policy(venv)
    sc = venv.scenario
    informed = sc.informed()
    best = np.array([sc.k_v()[informed].mean(), sc.k_v()[~informed].mean(), sc.k_w().mean()])
    rng = np.random.default_rng(args.seed)
    best_fit = -np.inf
    total_steps, total_wall = 0, 0.0
    print(f"random search over (k_v informed, k_v followers, k_w) on {args.scenario}: "
          f"{args.candidates} candidates x {args.starts} starts = {worlds} worlds, "
          f"{args.steps} steps per episode")
    for gen in range(args.generations):
        cand = best[None, :] * np.exp(args.sigma * rng.normal(size=(args.candidates, 3)))
        cand[0] = best
        t0 = time.perf_counter()
        fit = evaluate(venv, policy, cand, args.starts, args.steps, seed=args.seed)
        wall = time.perf_counter() - t0
        total_steps += worlds * args.steps
        total_wall += wall
        i = int(np.argmax(fit))
        if fit[i] > best_fit:
            best, best_fit = cand[i].copy(), float(fit[i])
        print(f"generation {gen}: best return {fit[i]:.3f} (mean {fit.mean():.3f}), "
              f"gains so far k_v={best[0]:.3g}/{best[1]:.3g} k_w={best[2]:.3g}; "
              f"{worlds * args.steps / wall:,.0f} env-steps/s")
    print(f"{total_steps:,} env-steps in {total_wall:.1f} s: "
          f"{total_steps / total_wall:,.0f} env-steps/s with the nf law in the loop")
    print(f"best gains: k_v (informed) = {best[0]:.4g}, k_v (followers) = {best[1]:.4g}, "
          f"k_w = {best[2]:.4g}; mean return {best_fit:.3f} over {args.starts} starts")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
