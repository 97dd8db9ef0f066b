"""One sweep run -> its row: the ``process`` engine's job (:func:`run_one`) and the
``batch`` engine's form of it (:func:`run_batched`, ``run_one.batched``), which
write the same rows (rendezvous.lab.sweep describes a row)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..core.diagnostics import TIP_KEYS
from ..errors import OutputError, RendezvousError, ScenarioError

__all__ = ["run_one", "run_batched"]


ROW_KEYS = ("effort_torque_sq", *TIP_KEYS)
"""Row columns after the metrics and diagnostics, in the order they were added:
``effort_torque_sq``, the mean over robots of the integral of tau_L^2 + tau_R^2 over the
run, N^2 m^2 s (MuJoCo; null on the kinematic backend; what ``rendezvous compare``
reports as effort); the tip-over keys of :data:`rendezvous.core.diagnostics.TIP_KEYS`
(MuJoCo; null on the kinematic backend). A table written before a key was added is
resumed with it (its older rows hold null)."""


def _load(task: dict, overrides):
    """The task's scenario with ``overrides``: from the document the sweep hashed
    (``document``, rendezvous.lab.inputs), else read from ``scenario``."""
    from ..scenario.files import load_scenario, scenario_from_document

    if task.get("document") is not None:
        return scenario_from_document(task["document"], source=task.get("source", "<sweep>"),
                                      overrides=list(overrides), seed=task["seed"])
    return load_scenario(task["scenario"], overrides=list(overrides), seed=task["seed"])


def _task_row(task: dict):
    """The row's head and the task's scenario (None, and the row ``invalid``, if refused)."""
    row: dict = {"run_id": task["run_id"], "seed": task["seed"]}
    row.update({k: v for k, v in task["values"]})
    row.update(status="ok", message="", success=False)
    try:
        sc = _load(task, task["overrides"])
        if task.get("init", "scenario") != "scenario":  # the start of `compare --init`
            from ..env import InitConfig, sample_initial_poses

            poses = sample_initial_poses(
                sc.for_backend("mujoco"), rng=np.random.RandomState(task["seed"]),
                config=InitConfig(followers_behind=task["init"] == "behind"))
            task["overrides"] = list(task["overrides"]) + [
                f"robots[{i}].{k}={float(v)!r}" for i, pose in enumerate(poses)
                for k, v in zip(("x_m", "y_m", "theta_rad"), pose, strict=True)]
            sc = _load(task, task["overrides"])
        sc = sc.for_backend(task["backend"])
    except RendezvousError as e:
        row.update(status="invalid", message=str(e))
        return row, None
    return row, sc


def _finish_row(task: dict, row: dict, sc, work, *, flip=None) -> dict:
    """The row of a run: ``work()`` gives its (plant, trajectory) (or raises); ``flip()``,
    when given, the flip check's (shifted, reference) outcomes (else they are run here)."""
    from ..errors import SimulationError
    from ..run.interrupt import interrupt_in
    from ..run.loop import metrics_of
    from ..run.rundir import write_run_dir

    policy = task.get("policy", "nf")
    try:
        plant, traj = work()
        metrics = metrics_of(sc, traj)
        if task.get("run_dir"):
            built = getattr(plant, "built", None)
            write_run_dir(Path(task["run_dir"]), sc, traj, metrics, backend=task["backend"],
                          model_xml=built.xml if built is not None else None, policy=policy)
    except OutputError as e:  # the run directory cannot be written: retried next time
        row.update(status="error", message=f"{type(e).__name__}: {e}")
        return row
    except (RendezvousError, SimulationError) as e:
        row.update(status="invalid" if isinstance(e, ScenarioError) else "fault",
                   message=str(e))
        return row
    except Exception as e:  # noqa: BLE001 - a row, not a crashed sweep
        stop = interrupt_in(e)  # a signal inside a compiled kernel comes out as SystemError
        if stop is not None:
            raise stop from None
        row.update(status="error", message=f"{type(e).__name__}: {e}")
        return row
    if traj.fault is not None:
        row.update(status="fault", message=str(traj.fault))
    row.update(metrics)
    effort = getattr(plant, "effort", None)  # MuJoCo: the exact integral over motor ticks
    row["effort_torque_sq"] = float(np.mean(effort())) if callable(effort) else None
    row["success"] = bool(row["status"] == "ok" and metrics["first_broken_guarantee"] is None)
    if task.get("flip_shift_m"):
        row.update(_flip_check(task, sc, row["success"], flip=flip))
    return row


def run_one(task: dict) -> dict:
    """Run one sweep run (in a worker process) and return its row.

    Args:
      task: ``scenario``, ``document`` and ``source`` (the scenario as the sweep read
        it; None: read ``scenario``), ``backend``, ``overrides`` (list), ``seed``,
        ``run_id``, ``values`` (list of [key, value]), ``run_dir`` (str or None).
    """
    from ..run.loop import make_plant, simulate

    row, sc = _task_row(task)
    if sc is None:
        return row

    def work():
        rng = np.random.default_rng(sc.seed)
        plant = make_plant(sc, task["backend"], rng=rng)
        return plant, simulate(sc, plant, rng=rng, policy=task.get("policy", "nf"))

    return _finish_row(task, row, sc, work)


def _given(plant, traj, err):
    def work():
        if err is not None:
            raise err
        return plant, traj

    return work


class _ReferenceRuns:
    """The flip check's reference-loop runs (numpy path, one world at a time) on a thread of
    their own, beside the batch: the batch's compiled loops free the GIL, which this
    Python-bound loop takes, so the two keep both cores busy. A daemon thread, so that
    Ctrl-C or a closed generator does not wait for its run to end."""

    def __init__(self):
        import queue
        import threading

        self._todo: queue.SimpleQueue = queue.SimpleQueue()
        self._done: dict = {}
        self._cond = threading.Condition()
        self._stop = False
        self._thread = threading.Thread(target=self._loop, name="flip-reference", daemon=True)
        self._thread.start()

    def submit(self, key, task: dict, sc) -> None:
        self._todo.put((key, task, sc))

    def _loop(self) -> None:
        while True:
            item = self._todo.get()
            if item is None or self._stop:
                return
            key, task, sc = item
            try:
                out = (True, _outcome(task, sc, fast_path=False))
            except BaseException as e:  # noqa: BLE001 - raised where the row is made
                out = (False, e)
            with self._cond:
                self._done[key] = out
                self._cond.notify_all()

    def ready(self, key) -> bool:
        """Whether run ``key`` is done."""
        with self._cond:
            return key in self._done

    def result(self, key) -> bool:
        """The outcome of run ``key`` (waits for it; raises what the run raised)."""
        with self._cond:
            self._cond.wait_for(lambda: key in self._done)
            ok, value = self._done.pop(key)
        if not ok:
            raise value
        return value

    def close(self) -> None:
        self._stop = True
        self._todo.put(None)


def run_batched(tasks: list[dict], *, threads: int | None = None):
    """:func:`run_one` of every task, as batches of worlds (rendezvous.lab.batch); yields
    the rows, a batch at a time (``run_one.batched``: the ``batch`` engine's form).

    A flip-checked run's shifted twin joins the batch, next to its run (each world is its
    single run, bit for bit); its reference-loop twin runs on a thread beside the batch
    (:class:`_ReferenceRuns`). The rows are those of :func:`run_one`."""
    from .batch import WorldJob, simulate_jobs

    heads, jobs, job_task, head_of, twin_of, done = [], [], [], {}, {}, set()
    refs = None
    for task in tasks:
        row, sc = _task_row(task)
        if sc is None:
            yield row
            continue
        h = len(heads)
        heads.append(row)
        job_task.append(task)
        head_of[len(jobs)] = h
        jobs.append(WorldJob(sc, task["backend"], task.get("policy", "nf")))
        if task.get("flip_shift_m"):
            try:
                shifted = _shifted(task, sc)
            except RendezvousError:  # as run_one: the check raises where the row is made
                continue
            twin_of[h] = len(jobs)
            jobs.append(WorldJob(shifted, task["backend"], task.get("policy", "nf")))
            if refs is None:
                refs = _ReferenceRuns()
            refs.submit(h, task, sc)
    job_of = {h: j for j, h in head_of.items()}
    head_of_twin = {j: h for h, j in twin_of.items()}
    runs: dict = {}  # head -> (plant, traj, err) of the run and, flip-checked, of its twin

    def row_of(h):
        (plant, traj, err), *twin = runs.pop(h)
        flip = None
        if twin:
            t_plant, t_traj, t_err = twin[0]

            def flip():
                if t_err is not None:
                    raise t_err
                return _succeeds(jobs[twin_of[h]].scenario, t_traj), refs.result(h)

        return _finish_row(job_task[h], heads[h], jobs[job_of[h]].scenario,
                           _given(plant, traj, err), flip=flip)

    def ready(h):
        got = runs.get(h, ())
        return len(got) == (2 if h in twin_of else 1) and (h not in twin_of or refs.ready(h))

    try:
        for j, plant, traj, err in simulate_jobs(jobs, threads=threads):
            h = head_of[j] if j in head_of else head_of_twin[j]
            got = (plant, traj, err)
            runs[h] = (got, *runs.get(h, ())) if j in head_of else (*runs.get(h, ()), got)
            # the rows whose runs are all done; a reference run still going does not hold
            # the next batch back (its row comes later)
            for k in [k for k in runs if ready(k)]:
                row = row_of(k)
                done.add(k)
                yield row
        for k in sorted(runs):  # the last reference runs
            row = row_of(k)
            done.add(k)
            yield row
    except Exception as e:  # noqa: BLE001 - rows, not a crashed sweep
        for h in range(len(heads)):
            if h not in done:
                yield _finish_row(job_task[h], heads[h], jobs[job_of[h]].scenario,
                                  _given(None, None, e))
    finally:
        if refs is not None:
            refs.close()


run_one.batched = run_batched


def _succeeds(sc, traj) -> bool:
    """The rule of ``success``: the run breaks no guarantee (and did not fault)."""
    from ..run.loop import metrics_of

    return bool(traj.fault is None and metrics_of(sc, traj)["first_broken_guarantee"] is None)


def _outcome(task: dict, sc, *, fast_path: bool) -> bool:
    """Whether a run of ``sc`` breaks no guarantee (:func:`_succeeds`)."""
    from ..run.loop import make_plant, simulate

    rng = np.random.default_rng(sc.seed)
    plant = make_plant(sc, task["backend"], rng=rng, fast_path=fast_path)
    traj = simulate(sc, plant, rng=rng, policy=task.get("policy", "nf"), fast_path=fast_path)
    return _succeeds(sc, traj)


def _shifted(task: dict, sc):
    """The flip check's twin of ``sc``: every initial x moved by ``flip_shift_m``."""
    shift = float(task["flip_shift_m"])
    moved = [f"robots[{i}].x_m={float(x) + shift!r}" for i, x in enumerate(sc.poses()[:, 0])]
    return _load(task, list(task["overrides"]) + moved).for_backend(task["backend"])


def _flip_check(task: dict, sc, success: bool, *, flip=None) -> dict:
    """The outcome with every initial x moved by ``flip_shift_m`` and on the reference loop
    (``flip()``: both, computed elsewhere; else run here, one after the other)."""
    if flip is not None:
        a, b = flip()
    else:
        a = _outcome(task, _shifted(task, sc), fast_path=True)
        b = _outcome(task, sc, fast_path=False)
    return {"success_shifted": a, "success_reference": b,
            "outcome_flipped": bool(a != success or b != success)}
