"""Mutation testing of the core, the sweep's bookkeeping, the env's action mapping and
(issue 29) what a user's conclusion rests on beyond them: perturbations, the pipeline,
sensing, the policies, compare, the env adapters, the recorder and the run folder, the
MuJoCo plant's numpy path.

    .venv/bin/python scripts/mutation.py                  # every module of the scope
    .venv/bin/python scripts/mutation.py control motor    # some modules (names below)
    .venv/bin/python scripts/mutation.py --report         # the score of what has run
    .venv/bin/python scripts/mutation.py --survivors      # rerun the unexplained survivors

Runs ``mutmut run`` (mutmut 3, configured in pyproject.toml ``[tool.mutmut]``: which
files, which fast tests) on the function patterns of the scope, one module after
another, then prints the score per module over the non-equivalent mutants: killed
(a test failed, or timed out) / (all mutants - those listed as equivalent in
``scripts/mutation_equivalent.toml``, each with its reason). A survivor that is not
listed is printed: kill it with a test, or list it with the reason it cannot be
killed. ``make mutation`` runs this under ``nice -n 10``; it is not part of
``make test`` (a full pass takes a long time on 2 cores: the docs' Development page,
"Mutation testing").
"""

from __future__ import annotations

import argparse
import fnmatch
import json
import os
import subprocess
import sys
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
EQUIVALENT = ROOT / "scripts" / "mutation_equivalent.toml"

# module name -> (file, mutant-name patterns of the functions in scope)
SCOPE: dict[str, tuple[str, tuple[str, ...]]] = {
    "navigation": ("rendezvous/core/navigation.py", ("rendezvous.core.navigation.*",)),
    "control": ("rendezvous/core/control.py", ("rendezvous.core.control.*",)),
    "kinematics": ("rendezvous/core/kinematics.py", ("rendezvous.core.kinematics.*",)),
    "motor": ("rendezvous/sim/motor.py", ("rendezvous.sim.motor.*",)),
    "metrics": ("rendezvous/core/metrics.py", ("rendezvous.core.metrics.*",)),
    "diagnostics": ("rendezvous/core/diagnostics.py", ("rendezvous.core.diagnostics.*",)),
    # the sweep's bookkeeping: run ids and the expansion of a spec into runs (sweep.py),
    # the results table (table.py) and the summary's cell statistics (summary.py). Left
    # out: spec parsing and validation (load_sweep, _check_*), the driver and the engines
    # (run_sweep, _run_locked, executor, sweep_run: they start worker processes, which
    # mutmut's in-process switch cannot reach), the file plumbing (fsync, appends),
    # the summary's report text and its two matplotlib figures
    "sweep": ("rendezvous/lab/sweep.py", tuple(
        f"rendezvous.lab.sweep.x_{f}__mutmut_*" for f in (
            "run_id", "_literal", "columns", "expand_runs", "_points", "_round",
            "lost_row"))),
    "table": ("rendezvous/lab/table.py", tuple(
        f"rendezvous.lab.table.x_{f}__mutmut_*" for f in (
            "csv_line", "read_table", "read_results", "rewrite_table"))),
    "summary": ("rendezvous/lab/summary.py", tuple(
        f"rendezvous.lab.summary.x_{f}__mutmut_*" for f in (
            "_cell_table", "_stats", "_values_of", "_fmt"))),
    "env_actions": ("rendezvous/env/dmc.py", (
        "rendezvous.env.dmc.xǁRendezvousTaskǁaction_to_command__mutmut_*",
        "rendezvous.env.dmc.xǁRendezvousTaskǁcommand_to_action__mutmut_*")),
    "local_view": ("rendezvous/policies/base.py",
                   ("rendezvous.policies.base.x_local_view__mutmut_*",)),
    # ---- issue 29: what a user's conclusion rests on beyond the core
    # the plant-side perturbations (the schema's validation, parse_perturbations and the
    # _check_* helpers, is its own module below: it decides what is refused, not what runs)
    "perturb": ("rendezvous/scenario/perturb.py", tuple(
        f"rendezvous.scenario.perturb.{f}__mutmut_*" for f in (
            "x_plant_perturbation", "x__mask", "x_substream", "xǁPerturbationsǁactive",
            "xǁPerturbationsǁplant_only", "xǁStuckWheelǁwheel_index"))),
    "perturb_schema": ("rendezvous/scenario/perturb.py", tuple(
        f"rendezvous.scenario.perturb.x_{f}__mutmut_*" for f in (
            "parse_perturbations", "_parse_patches", "_check_number", "_check_int",
            "_check_range", "_check_choice", "_check_table", "_check_keys",
            "_check_robot_ref", "_check_robots"))),
    "pipeline": ("rendezvous/run/pipeline.py", ("rendezvous.run.pipeline.*",)),
    "sensing": ("rendezvous/core/sensing.py", ("rendezvous.core.sensing.*",)),
    "policy_base": ("rendezvous/policies/base.py", (
        "rendezvous.policies.base.x_neighbour_rows__mutmut_*",
        "rendezvous.policies.base.xǁTeamǁ*", "rendezvous.policies.base.xǁObservationǁ*")),
    "policy_registry": ("rendezvous/policies/__init__.py", ("rendezvous.policies.x*",)),
    "nf": ("rendezvous/policies/nf.py", ("rendezvous.policies.nf.*",)),
    "baselines": ("rendezvous/policies/baselines.py", ("rendezvous.policies.baselines.*",)),
    "ji_egerstedt": ("rendezvous/policies/ji_egerstedt.py",
                     ("rendezvous.policies.ji_egerstedt.*",)),
    "robust": ("rendezvous/policies/robust.py", ("rendezvous.policies.robust.*",)),
    # compare's rule, counts, intervals and tables; left out: the driver (compare,
    # _compare: the executor), the figure (compare_figure, _figure: Matplotlib)
    "compare": ("rendezvous/lab/compare.py", tuple(
        f"rendezvous.lab.compare.x_{f}__mutmut_*" for f in (
            "episode_seeds", "score_run", "_episode_result", "_stats", "summarize"))),
    # compare's tables and the dm_control harness (run_episode), measured apart
    "compare_tables": ("rendezvous/lab/compare.py", tuple(
        f"rendezvous.lab.compare.x_{f}__mutmut_*" for f in (
            "_check_config", "run_episode", "episode_scenario", "_pm", "format_markdown",
            "_csv", "_episode_rows", "write_outputs"))),
    # the env adapters; left out: render / close (the GL context)
    "parallel": ("rendezvous/env/parallel.py", tuple(
        f"rendezvous.env.parallel.{f}__mutmut_*" for f in (
            "xǁRendezvousParallelEnvǁ__init__", "xǁRendezvousParallelEnvǁobservation_space",
            "xǁRendezvousParallelEnvǁaction_space", "xǁRendezvousParallelEnvǁ_check_agent",
            "xǁRendezvousParallelEnvǁreset", "xǁRendezvousParallelEnvǁstep",
            "xǁRendezvousParallelEnvǁ_split", "xǁRendezvousParallelEnvǁ_infos",
            "xǁRendezvousParallelEnvǁstate", "xǁAgentPolicyǁ*", "x_parallel_env",
            "x_agent_policy"))),
    "vector": ("rendezvous/env/vector.py", ("rendezvous.env.vector.*",)),
    "vector_base": ("rendezvous/env/vector_base.py", ("rendezvous.env.vector_base.*",)),
    "kinematic_vector": ("rendezvous/env/kinematic_vector.py", tuple(
        f"rendezvous.env.kinematic_vector.xǁKinematicVectorEnvǁ{f}__mutmut_*" for f in (
            "_new_obs", "_sense", "_reset_worlds", "reset", "actions_to_commands",
            "commands_to_actions", "step", "poses"))),
    # the constructor's argument plumbing (the kernels' argument tuples), measured apart
    "kinematic_vector_init": ("rendezvous/env/kinematic_vector.py", (
        "rendezvous.env.kinematic_vector.xǁKinematicVectorEnvǁ__init____mutmut_*",)),
    # what the recorder stores and the run folder's reader derives; left out: the
    # recording's size checks and estimates (estimate_recording, check_recording,
    # Recorder._start: issue 28's resource bounds), the spool's file lifecycle
    # (RecordedArrays, flush, close), the writer's file plumbing (atomic_savez,
    # write_run_dir, write_run_files, dumps_json) and the validation of a folder read
    # from disk (check_arrays, read_run, _read_json, _npz_sizes: what is refused, pinned
    # by the property tests of tests/test_fuzz.py and tests/test_hostile.py)
    "record": ("rendezvous/run/record.py", tuple(
        f"rendezvous.run.record.{f}__mutmut_*" for f in (
            "x_samples_of", "xǁRecorderǁdue", "xǁRecorderǁadd", "xǁRecorderǁadd_sample",
            "xǁRecorderǁarrays", "xǁ_Sparseǁadd", "xǁ_Fixedǁadd", "xǁ_Fixedǁarray",
            "xǁ_Raggedǁadd", "xǁ_Raggedǁarray"))),
    "rundir": ("rendezvous/run/rundir.py", tuple(
        f"rendezvous.run.rundir.{f}__mutmut_*" for f in (
            "x__status", "xǁRunDataǁ_get", "xǁRunDataǁavoidance_off_time",
            "xǁRunDataǁpair_series", "xǁRunDataǁpairs_at", "xǁRunDataǁdense_pairs"))),
    # the MuJoCo plant's numpy path (the reference loop and what it applies and reports);
    # left out: the compiled path's set-up (_init_fast_path, _fast_args, _step_fast,
    # _after_fast, batch_args: their kernels are numba code mutmut does not mutate)
    "mujoco_plant": ("rendezvous/sim/plants/mujoco.py", tuple(
        f"rendezvous.sim.plants.mujoco.xǁMujocoPlantǁ{f}__mutmut_*" for f in (
            "_step_period", "_pair_values", "_no_jam_in_period", "_apply_stuck",
            "_apply_patches", "effort", "wheel_mu", "slip", "_add_contact_forces",
            "contact_forces", "_contact_pairs_now", "record", "set_poses", "pose", "reset",
            "_fail", "_check", "step"))),
}

SURVIVED = {0}
NO_TESTS = {5, 33}  # no selected test runs the function: counted as survived
NOT_RUN = {None, 2, 34}  # not checked yet, interrupted, skipped


def detected(code) -> bool:
    """A test failed (1), pytest stopped on an error (3), the tests timed out (24, 36,
    152, 255) or the mutant crashed the process (a negative signal number)."""
    return code not in SURVIVED | NO_TESTS | NOT_RUN


def _mutmut() -> list[str]:
    """mutmut's command line, on this interpreter (whatever its name)."""
    return [sys.executable, "-c", "import sys; from mutmut.__main__ import cli; sys.exit(cli())"]


def survivors(modules: list[str]) -> list[str]:
    """The survivors of the last runs that mutation_equivalent.toml does not explain."""
    eq = equivalent()
    out = []
    for name in modules:
        path, patterns = SCOPE[name]
        out += sorted(k for k, v in _results(path).items()
                      if v in SURVIVED | NO_TESTS and k not in eq
                      and any(fnmatch.fnmatch(k, p) for p in patterns))
    return out


def run(modules: list[str], max_children: int, *, only_survivors: bool = False
        ) -> dict[str, float]:
    walls = {}
    for name in modules:
        _, patterns = SCOPE[name]
        if only_survivors:
            patterns = tuple(survivors([name]))
            if not patterns:
                continue
        t0 = time.monotonic()
        print(f"== mutmut run: {name}", flush=True)
        subprocess.run([*_mutmut(), "run", "--max-children", str(max_children), *patterns],
                       cwd=ROOT, check=False, stdout=subprocess.DEVNULL)
        walls[name] = time.monotonic() - t0
        print(f"   {walls[name]:.0f} s wall", flush=True)
    return walls


def _results(path: str) -> dict[str, int | None]:
    meta = ROOT / "mutants" / (path + ".meta")
    if not meta.exists():
        return {}
    return json.loads(meta.read_text())["exit_code_by_key"]


def equivalent() -> dict[str, str]:
    """{mutant name: why no test can tell it from the code} (mutation_equivalent.toml)."""
    if not EQUIVALENT.exists():
        return {}
    out = {}
    for group in tomllib.loads(EQUIVALENT.read_text()).get("equivalent", []):
        for name in group["mutants"]:
            out[name] = group["reason"]
    return out


def report(modules: list[str]) -> bool:
    eq = equivalent()
    rows, survivors, stale = [], [], []
    tot = {"mutants": 0, "equivalent": 0, "killed": 0, "unchecked": 0}
    for name in modules:
        path, patterns = SCOPE[name]
        res = {k: v for k, v in _results(path).items()
               if any(fnmatch.fnmatch(k, p) for p in patterns)}
        n = len(res)
        killed = sum(detected(v) for v in res.values())
        unchecked = sum(v in NOT_RUN for v in res.values())
        equiv = [k for k, v in res.items() if k in eq and v in SURVIVED | NO_TESTS]
        stale += [k for k, v in res.items() if k in eq and detected(v)]
        survivors += sorted(k for k, v in res.items()
                            if k not in eq and v in SURVIVED | NO_TESTS)
        denom = n - len(equiv) - unchecked
        score = killed / denom if denom else float("nan")
        rows.append((name, n, len(equiv), killed, denom - killed, unchecked, score))
        tot["mutants"] += n
        tot["equivalent"] += len(equiv)
        tot["killed"] += killed
        tot["unchecked"] += unchecked
    print("| module | mutants | equivalent | killed | survived | not run | score |")
    print("|---|---|---|---|---|---|---|")
    for name, n, e, k, s, u, score in rows:
        print(f"| {name} | {n} | {e} | {k} | {s} | {u} | {100 * score:.1f} % |")
    denom = tot["mutants"] - tot["equivalent"] - tot["unchecked"]
    total = tot["killed"] / denom if denom else float("nan")
    print(f"| all | {tot['mutants']} | {tot['equivalent']} | {tot['killed']} | "
          f"{denom - tot['killed']} | {tot['unchecked']} | **{100 * total:.1f} %** |")
    kept: dict[str, int] = {}
    for name in modules:
        path, patterns = SCOPE[name]
        for k, v in _results(path).items():
            if k in eq and v in SURVIVED | NO_TESTS and any(fnmatch.fnmatch(k, p)
                                                             for p in patterns):
                kept[eq[k]] = kept.get(eq[k], 0) + 1
    if kept:
        print("\n| equivalent survivors kept | why |\n|---|---|")
        for reason, count in sorted(kept.items(), key=lambda kv: -kv[1]):
            print(f"| {count} | {reason} |")
    if survivors:
        print(f"\n{len(survivors)} survivors not listed in {EQUIVALENT.name} "
              "(`mutmut show NAME` gives the change):")
        for k in survivors:
            print("  ", k)
    if stale:
        print(f"\nlisted as equivalent but killed (remove from {EQUIVALENT.name}):")
        for k in stale:
            print("  ", k)
    return not survivors and not stale


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("modules", nargs="*", help=f"of: {', '.join(SCOPE)} (default: all)")
    ap.add_argument("--report", action="store_true", help="only print the score")
    ap.add_argument("--survivors", action="store_true",
                    help="rerun only the survivors not listed as equivalent (after new tests)")
    ap.add_argument("--max-children", type=int, default=os.cpu_count() or 2)
    args = ap.parse_args(argv)
    bad = [m for m in args.modules if m not in SCOPE]
    if bad:
        ap.error(f"unknown module {bad[0]!r}; valid: {', '.join(SCOPE)}")
    modules = args.modules or list(SCOPE)
    if not args.report:
        t0 = time.monotonic()
        run(modules, args.max_children, only_survivors=args.survivors)
        print(f"== {time.monotonic() - t0:.0f} s wall in all")
    return 0 if report(modules) else 1


if __name__ == "__main__":
    sys.exit(main())
