"""Reapply, one at a time in a scratch copy, the wrong implementations of issue 18's
table and of issue 29 (beyond the core) and run the fast tests on each: every one must
be caught.

    .venv/bin/python scripts/reapply_changes.py            # every change
    .venv/bin/python scripts/reapply_changes.py 3 5        # some (numbers below)
    .venv/bin/python scripts/reapply_changes.py --list

Each change is a literal replacement in one or two source files (the script checks it
applies exactly once). The tests run are the fast tier (``-m "not slow"``) of the files
that test the changed code, with ``-x`` (the first failure is enough); the output gives,
per change, caught or not, the first failing test and the wall time.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

TARGETS = "tests/test_perturb_targets.py"

# (what, [(file, old, new), ...], test files)
CHANGES = [
    ("follower gradient sign (navigation.py)",
     [("rendezvous/core/navigation.py",
       "        hess = np.where(empty[:, None, None], 0.0, hess)\n    return phi, grad, hess",
       "        hess = np.where(empty[:, None, None], 0.0, hess)\n    return phi, -grad, hess")],
     ["tests/test_navigation.py", "tests/test_control.py"]),
    ("each wheel clipped alone instead of the common factor (motor.py)",
     [("rendezvous/sim/motor.py",
       "    return wl * factor, wr * factor, factor",
       "    return np.clip(wl, -wmax, wmax), np.clip(wr, -wmax, wmax), factor")],
     ["tests/test_motor.py"]),
    ("theta_d_dot dropped from omega in control.py alone",
     [("rendezvous/core/control.py",
       "    omega = -k_w * err + theta_d_dot", "    omega = -k_w * err")],
     ["tests/test_control.py"]),
    ("theta_d_dot dropped in control.py and its compiled twin",
     [("rendezvous/core/control.py",
       "    omega = -k_w * err + theta_d_dot", "    omega = -k_w * err"),
      ("rendezvous/core/kernels.py",
       "        cmd[i, 1] = -k_w[i] * err + tdd", "        cmd[i, 1] = -k_w[i] * err")],
     ["tests/test_control.py"]),
    ('sweep row success = status == "ok" (guarantees ignored)',
     [("rendezvous/lab/sweep_run.py",
       'row["success"] = bool(row["status"] == "ok" and metrics["first_broken_guarantee"] '
       'is None)',
       'row["success"] = bool(row["status"] == "ok")')],
     ["tests/test_sweep_report.py", "tests/test_sweep.py"]),
    ("heatmap success rate inverted (the summary's cells)",
     [("rendezvous/lab/summary.py",
       '        rate = k / len(rs)\n',
       '        rate = 1.0 - k / len(rs)\n')],
     ["tests/test_sweep_report.py", "tests/test_sweep.py"]),
    ("heatmap success rate inverted (the figure only)",
     [("rendezvous/lab/summary.py", "            grid[i, j] = rate\n",
       "            grid[i, j] = 1.0 - rate\n")],
     ["tests/test_sweep_report.py", "tests/test_sweep.py"]),
    ("off-by-one in max_runs",
     [("rendezvous/lab/sweep.py", "        todo = seed_major(todo, runs)[:max_runs]",
       "        todo = seed_major(todo, runs)[:max_runs + 1]")],
     ["tests/test_sweep_report.py", "tests/test_sweep.py"]),
    ("off-by-one in max_runs (one short)",
     [("rendezvous/lab/sweep.py", "        todo = seed_major(todo, runs)[:max_runs]",
       "        todo = seed_major(todo, runs)[:max_runs - 1]")],
     ["tests/test_sweep_report.py", "tests/test_sweep.py"]),
    ("env action mapped through abs() before the motor (the command)",
     [("rendezvous/env/dmc.py", "        physics.set_command(applied)",
       "        physics.set_command(np.abs(applied))")],
     ["tests/test_env_actions.py"]),
    ("env action mapped through abs() before the motor (the action)",
     [("rendezvous/env/dmc.py", "        a = np.clip(a, -1.0, 1.0)\n        if self.action_mode",
       "        a = np.abs(np.clip(a, -1.0, 1.0))\n        if self.action_mode")],
     ["tests/test_env_actions.py"]),
    # ---- issue 29: beyond the core (perturbations, pipeline, sensing, policies, compare,
    # env adapters, record / rundir, the MuJoCo plant's patches, engines and workers)
    ("friction scale on every robot when the perturbation names some (perturb.py)",
     [("rendezvous/scenario/perturb.py",
       "    mu = np.where(_mask(n, fr.robots), mu * fr.wheel_mu_scale, mu)",
       "    mu = mu * fr.wheel_mu_scale")],
     [TARGETS]),
    ("friction spread of half the width (perturb.py)",
     [("rendezvous/scenario/perturb.py",
       "uniform(1.0 - fr.wheel_mu_spread,\n" + " " * 54 + "1.0 + fr.wheel_mu_spread, n)",
       "uniform(1.0 - fr.wheel_mu_spread / 2,\n" + " " * 54
       + "1.0 + fr.wheel_mu_spread / 2, n)")],
     [TARGETS]),
    ("stall torque scaled on every robot (perturb.py)",
     [("rendezvous/scenario/perturb.py", "        if m_mo[i] and mo.stall_torque_scale != 1.0:",
       "        if mo.stall_torque_scale != 1.0:")],
     [TARGETS]),
    ("no-load speed scaled on every robot (perturb.py)",
     [("rendezvous/scenario/perturb.py", "        if m_mo[i] and mo.no_load_speed_scale != 1.0:",
       "        if mo.no_load_speed_scale != 1.0:")],
     [TARGETS]),
    ("wheel-speed limit scaled on every robot (perturb.py)",
     [("rendezvous/scenario/perturb.py",
       "        if m_mo[i] and mo.wheel_speed_limit_scale != 1.0:",
       "        if mo.wheel_speed_limit_scale != 1.0:")],
     [TARGETS]),
    ("torque limit on every robot when the motor table names some (perturb.py)",
     [("rendezvous/scenario/perturb.py",
       "        scale = np.where(m_mo, mo.torque_limit_scale, 1.0)",
       "        scale = np.full(n, mo.torque_limit_scale)")],
     [TARGETS]),
    ("torque limit of the believed stall torque, not the model's (perturb.py)",
     [("rendezvous/scenario/perturb.py",
       "        torque_limit = np.array([r.stall_torque_nm for r in model]) * scale",
       "        torque_limit = np.array([r.stall_torque_nm for r in robots]) * scale")],
     [TARGETS]),
    ("wheel-radius mismatch seen by the driver on every robot (perturb.py)",
     [("rendezvous/scenario/perturb.py",
       "        wheel_radius_scale=np.where(m_mi, mi.wheel_radius_scale, 1.0),",
       "        wheel_radius_scale=np.full(n, mi.wheel_radius_scale),")],
     [TARGETS]),
    ("track mismatch on every robot (perturb.py)",
     [("rendezvous/scenario/perturb.py", "        if m_mi[i] and mi.track_scale != 1.0:",
       "        if mi.track_scale != 1.0:")],
     [TARGETS]),
    ("mass scaled on every robot (perturb.py)",
     [("rendezvous/scenario/perturb.py", "        if m_bo[i] and bo.mass_scale != 1.0:",
       "        if bo.mass_scale != 1.0:")],
     [TARGETS]),
    ("inertia scaled on every robot (perturb.py)",
     [("rendezvous/scenario/perturb.py",
       "        inertia_scale=np.where(m_bo, bo.inertia_scale, 1.0),",
       "        inertia_scale=np.full(n, bo.inertia_scale),")],
     [TARGETS]),
    ("stuck wheel always the left one (perturb.py)",
     [("rendezvous/scenario/perturb.py",
       "    stuck = ((sw.robot, sw.wheel_index, sw.time_s),) if sw.robot >= 0 else ()",
       "    stuck = ((sw.robot, 0, sw.time_s),) if sw.robot >= 0 else ()")],
     [TARGETS]),
    ("heading noise drawn with the position noise's std (pipeline.py)",
     [("rendezvous/run/pipeline.py", "                0.0, self._sp.heading_noise_rad, self.n))",
       "                0.0, self._sp.position_noise_m, self.n))")],
     [TARGETS]),
    ("position noise std taken per distance, not per axis (sensing.py)",
     [("rendezvous/core/sensing.py",
       "            rel = rel + self._noise_rng.normal(0.0, self.noise, size=rel.shape)",
       "            rel = rel + self._noise_rng.normal(0.0, self.noise / np.sqrt(2.0), "
       "size=rel.shape)")],
     [TARGETS]),
    ("dropout keeps with the probability instead of losing (sensing.py)",
     [("rendezvous/core/sensing.py",
       "            lost = self._drop_rng.random(len(cand)) < self.dropout",
       "            lost = self._drop_rng.random(len(cand)) > self.dropout")],
     [TARGETS]),
    ("sensing delay one period too long (pipeline.py)",
     [("rendezvous/run/pipeline.py",
       "        self._seen: deque = deque(maxlen=self._sp.delay_steps + 1)",
       "        self._seen: deque = deque(maxlen=self._sp.delay_steps + 2)")],
     [TARGETS]),
    ("actuation delay one period short (pipeline.py)",
     [("rendezvous/run/pipeline.py",
       "        return self._queue.popleft() if len(self._queue) > self.actuation_delay_steps",
       "        return self._queue.popleft() if len(self._queue) >= self.actuation_delay_steps")],
     [TARGETS]),
    ("floor patch: squared distance against the radius (mujoco.py, numpy path)",
     [("rendezvous/sim/plants/mujoco.py", "        inside = d2 < pat[:, 2] ** 2",
       "        inside = d2 < pat[:, 2]")],
     [TARGETS, "tests/test_fast_path.py"]),
    ("floor patch: squared distance against the radius (_fastloop.py, compiled path)",
     [("rendezvous/sim/plants/_fastloop.py",
       "                if dx * dx + dy * dy < patches[k, 2] ** 2 and patches[k, 3] < mu:",
       "                if dx * dx + dy * dy < patches[k, 2] and patches[k, 3] < mu:")],
     [TARGETS, "tests/test_fast_path.py"]),
    ("floor patch: centre read as (y, x) (mujoco.py, numpy path)",
     [("rendezvous/sim/plants/mujoco.py",
       "        d2 = np.sum((xy[..., None, :] - pat[:, :2]) ** 2, axis=-1)  # (N, 2, P)",
       "        d2 = np.sum((xy[..., None, :] - pat[:, 1::-1]) ** 2, axis=-1)  # (N, 2, P)")],
     [TARGETS]),
    ("consensus stops on the squared distance (baselines.py)",
     [("rendezvous/policies/baselines.py", "    moving = dist > stop\n",
       "    moving = dist * dist > stop\n")],
     ["tests/test_policy_thresholds.py"]),
    ("Ji-Egerstedt leader stops only strictly inside its stop radius (ji_egerstedt.py)",
     [("rendezvous/policies/ji_egerstedt.py", "        lead[gd <= cfg.stop_radius_m] = 0.0",
       "        lead[gd < cfg.stop_radius_m] = 0.0")],
     ["tests/test_policy_thresholds.py"]),
    ("barrier leader's stop radius about its centre, not its offset point (baselines.py)",
     [("rendezvous/policies/baselines.py",
       "        far = np.linalg.norm(goal, axis=1) > cfg.stop_radius_m",
       "        far = np.linalg.norm(view.goal_rel[:, :2], axis=1) > cfg.stop_radius_m")],
     ["tests/test_policy_thresholds.py"]),
    ("compare counts success from converged alone (compare.py)",
     [("rendezvous/lab/compare.py",
       '    success = bool(metrics["first_broken_guarantee"] is None and not '
       'metrics["nan_detected"]\n                   and fault is None)',
       '    success = bool(metrics["converged"])')],
     ["tests/test_compare_rule.py"]),
    ("compare's intervals over every policy's episodes (compare.py)",
     [("rendezvous/lab/compare.py", "            lo, hi = wilson_interval(k, n)",
       "            lo, hi = wilson_interval(k, len(results))")],
     ["tests/test_compare_rule.py"]),
    ("PettingZoo neighbour_in_set taken from neighbour_mask (parallel.py)",
     [("rendezvous/env/parallel.py",
       '                "neighbour_in_set": np.array(obs["neighbour_in_set"][i]),',
       '                "neighbour_in_set": np.array(obs["neighbour_mask"][i]),')],
     ["tests/test_env_adapters.py"]),
    ("kinematic vector env's wheel speeds with omega L, not omega L / 2 (batch_kernels.py)",
     [("rendezvous/core/batch_kernels.py", "            half = 0.5 * track[i] * cmd[b, i, 1]",
       "            half = track[i] * cmd[b, i, 1]")],
     ["tests/test_env_adapters.py"]),
    ("kinematic vector env's wheel actions: omega over 2 L (kinematic_vector.py)",
     [("rendezvous/env/kinematic_vector.py",
       "        return np.stack([0.5 * r * (wl + wr), r * (wr - wl) / track], axis=-1)",
       "        return np.stack([0.5 * r * (wl + wr), 0.5 * r * (wr - wl) / track], axis=-1)")],
     ["tests/test_env_adapters.py"]),
    ("MuJoCo vector env re-seeds every world with the first seed (mujoco_vector.py)",
     [("rendezvous/env/mujoco_vector.py", "                env.task.reseed(seeds[b])",
       "                env.task.reseed(seeds[0])")],
     ["tests/test_env_adapters.py"]),
    ("run folder's avoidance-off time is the first sample (rundir.py)",
     [("rendezvous/run/rundir.py", "        return float(self.t[int(np.argmax(~on))])",
       "        return float(self.t[0])")],
     ["tests/test_rundir_derived.py"]),
    ("recorder drops the last step when log_every does not divide the steps (record.py)",
     [("rendezvous/run/record.py", "        return k % self._log_every == 0 or k == self._steps",
       "        return k % self._log_every == 0")],
     ["tests/test_rundir_derived.py"]),
    ("process pool refills with the last task instead of the next (executor.py)",
     [("rendezvous/lab/executor.py",
       "                            pending.add(pool.submit(fn, nxt))",
       "                            pending.add(pool.submit(fn, task))")],
     ["tests/test_batch.py::test_compare_engine_batch_gives_the_process_episodes"]),
    ("batch engine seeds every world of a batch with the first world's seed (lab/batch.py)",
     [("rendezvous/lab/batch.py",
       "            rngs = [np.random.default_rng(sc.seed) for sc in scs]",
       "            rngs = [np.random.default_rng(scs[0].seed) for sc in scs]")],
     ["tests/test_batch.py::test_simulate_jobs_gives_every_world_its_own_single_run"]),
    ("batch engine drops the last world of every batch (lab/batch.py)",
     [("rendezvous/lab/batch.py", "            idx = members[start:start + batch_size]",
       "            idx = members[start:start + batch_size - 1]")],
     ["tests/test_batch.py::test_simulate_jobs_gives_every_world_its_own_single_run"]),
    ("compare's action size summed over the robots, not over (v, omega) (compare.py)",
     [("rendezvous/lab/compare.py",
       "mean_sq_action=float(np.mean(np.sum(act ** 2, axis=-1))) if len(act) else 0.0,",
       "mean_sq_action=float(np.mean(np.sum(act ** 2, axis=-2))) if len(act) else 0.0,")],
     ["tests/test_compare_rule.py"]),
    ("recorder holds a streamed relation in memory until the end (record.py)",
     [("rendezvous/run/record.py", "        self.buffered += a.nbytes",
       "        self.buffered = a.nbytes")],
     ["tests/test_recorder_store.py"]),
    ("recorder stores a team of exactly dense_max_n robots sparse (record.py)",
     [("rendezvous/run/record.py", "                if value.n <= self.dense_max_n:",
       "                if value.n < self.dense_max_n:")],
     ["tests/test_recorder_store.py"]),
    ("batch engine's flip check steps the run itself as its shifted twin (sweep_run.py)",
     [("rendezvous/lab/sweep_run.py",
       '            jobs.append(WorldJob(shifted, task["backend"], task.get("policy", "nf")))',
       '            jobs.append(WorldJob(sc, task["backend"], task.get("policy", "nf")))')],
     ["tests/test_batch.py::test_batch_engine_flip_check_steps_the_shifted_twin_and_the_"
      "reference_loop"]),
    ("batch engine's flip check runs its reference twin on the fast path (sweep_run.py)",
     [("rendezvous/lab/sweep_run.py",
       "                out = (True, _outcome(task, sc, fast_path=False))",
       "                out = (True, _outcome(task, sc, fast_path=True))")],
     ["tests/test_batch.py::test_batch_engine_flip_check_steps_the_shifted_twin_and_the_"
      "reference_loop"]),
    ("sensing's avoidance switch measures the informed robots together (sensing.py)",
     [("rendezvous/core/sensing.py",
       "            d = np.linalg.norm(np.asarray(positions)[self.informed] - self.goal, axis=1)",
       "            d = np.linalg.norm(np.asarray(positions)[self.informed] - self.goal)")],
     ["tests/test_graph_sensing.py"]),
    ("faulty sensing remembers every candidate, not the kept (sensing.py)",
     [("rendezvous/core/sensing.py", "            memory = keep\n            in_graph = keep",
       "            memory = np.ones_like(keep)\n            in_graph = keep")],
     ["tests/test_graph_sensing.py"]),
    ("the ziggurat's sign taken from the wrong bit (streams.py)",
     [("rendezvous/core/streams.py", "    return 1.0 - 2.0 * np.float64(np.int64(r & _ONE))",
       "    return 1.0 - 2.0 * np.float64(np.int64((r >> _ONE) & _ONE))")],
     ["tests/test_streams.py"]),
]


def scratch_copy() -> Path:
    dst = Path(tempfile.mkdtemp(prefix="rendezvous-reapply-"))
    keep = ("rendezvous", "tests", "models", "scripts", "pyproject.toml")
    for name in keep:
        src = ROOT / name
        if src.is_dir():
            shutil.copytree(src, dst / name, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copy2(src, dst / name)
    return dst


def apply(copy: Path, edits) -> None:
    for rel, old, new in edits:
        path = copy / rel
        text = path.read_text()
        if text.count(old) != 1:
            raise SystemExit(f"{rel}: the change does not apply once (found {text.count(old)})")
        path.write_text(text.replace(old, new))


def run_change(k: int) -> tuple[bool, str, float]:
    what, edits, tests = CHANGES[k - 1]
    copy = scratch_copy()
    try:
        apply(copy, edits)
        t0 = time.monotonic()
        env = dict(os.environ, PYTHONPATH=str(copy))  # the copy, whatever is installed
        proc = subprocess.run([sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider",
                               "-m", "not slow", *tests], cwd=copy, capture_output=True,
                              text=True, env=env)
        wall = time.monotonic() - t0
        failed = re.findall(r"^FAILED (\S+)", proc.stdout, flags=re.M)
        return proc.returncode != 0, failed[0] if failed else proc.stdout.strip()[-200:], wall
    finally:
        shutil.rmtree(copy, ignore_errors=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("changes", nargs="*", type=int, help="numbers of --list (default: all)")
    ap.add_argument("--list", action="store_true")
    args = ap.parse_args(argv)
    if args.list:
        for k, (what, _, tests) in enumerate(CHANGES, 1):
            print(f"{k:2d}. {what}  [{', '.join(tests)}]")
        return 0
    picks = args.changes or list(range(1, len(CHANGES) + 1))
    print("| change | caught by the fast tests | first failing test | wall s |")
    print("|---|---|---|---|")
    missed = 0
    for k in picks:
        caught, first, wall = run_change(k)
        missed += not caught
        print(f"| {CHANGES[k - 1][0]} | {'yes' if caught else '**no**'} | "
              f"`{first if caught else '-'}` | {wall:.0f} |", flush=True)
    return 1 if missed else 0


if __name__ == "__main__":
    sys.exit(main())
