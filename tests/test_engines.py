"""Executors without a cluster: the workers' model cache, engine arguments, how the
Ray engine picks what to join, and its node-local check of a run-directory path."""

from __future__ import annotations

import os
import socket

import numpy as np
import pytest

from rendezvous.errors import ScenarioError, UnknownNameError
from rendezvous.lab.compare import HarnessConfig, compare
from rendezvous.lab.executor import InlineExecutor, ProcessExecutor, make_executor
from rendezvous.lab.ray_engine import (
    DEFAULT_TIMEOUT_S,
    TIMEOUT_ENV,
    probe_dir,
    ray_timeout_s,
    resolve_address,
)
from rendezvous.limits import WORKERS_PER_CPU
from rendezvous.run.backends import active_model_cache, model_cache
from rendezvous.run.loop import make_plant, simulate
from rendezvous.scenario import load_scenario

# A patch (the plant changes its model's friction over it), per-robot mu drawn from the
# seed, a wheel-radius mismatch (the build calibrates r_eff) and sensing noise (the run's
# generator is used after the build).
PERTURBED = ["duration_s=6", "perturbations.friction.wheel_mu_spread=0.1",
             "perturbations.friction.patches=[{x_m=-3.0, y_m=0.0, radius_m=1.5, mu=0.05}]",
             "perturbations.mismatch.wheel_radius_scale=1.05",
             "perturbations.sensing.position_noise_m=0.01"]


def _run(sc, policy="nf"):
    rng = np.random.default_rng(sc.seed)
    plant = make_plant(sc, "mujoco", rng=rng)
    return simulate(sc, plant, rng=rng, policy=policy).arrays


@pytest.mark.parametrize("overrides", [PERTURBED, ["duration_s=4"]])
def test_cached_models_give_the_runs_an_uncached_build_gives(overrides):
    sc = load_scenario("paper", overrides=overrides, seed=3).for_backend("mujoco")
    ref = _run(sc)
    assert active_model_cache() is None
    with model_cache() as cache:
        first, second = _run(sc), _run(sc)
        other = _run(load_scenario("paper", overrides=overrides, seed=4).for_backend("mujoco"))
        assert (cache.misses, cache.hits) == (2, 1)
    assert active_model_cache() is None
    for key, value in ref.items():
        assert np.array_equal(value, first[key], equal_nan=True), key
        assert np.array_equal(value, second[key], equal_nan=True), key
    if overrides is PERTURBED:  # another seed draws other friction and noise
        assert not np.array_equal(ref["pose"], other["pose"])


def test_compare_builds_each_episode_model_once_per_worker():
    cfg = HarnessConfig(policies=("nf", "consensus", "barrier"), episodes=2, seed=1,
                        time_limit_s=1.0, jobs=1)
    with model_cache() as cache:
        res = compare(cfg, progress=False)
    assert (cache.misses, cache.hits) == (2, 4)
    again = compare(cfg, progress=False)  # the inline executor keeps its own cache
    strip = [{k: v for k, v in r.metrics.items() if k != "wall_time_s"} for r in res.episodes]
    assert strip == [{k: v for k, v in r.metrics.items() if k != "wall_time_s"}
                     for r in again.episodes]


def test_engine_arguments_are_checked():
    with pytest.raises(UnknownNameError, match="valid: batch, process, ray"):
        make_executor("dask")
    with pytest.raises(ScenarioError) as e:
        make_executor("process", workers=2, address="127.0.0.1:6379")
    assert e.value.field == "address" and "--engine ray" in str(e.value)
    assert isinstance(make_executor("process", workers=4, jobs=1), InlineExecutor)


def test_workers_are_capped_at_a_multiple_of_the_cpus_with_a_warning_above_them(capsys):
    """Before: --workers had no cap (8 worker processes of 130 MB on 2 cores, silently)."""
    cpus = os.cpu_count() or 1
    most = WORKERS_PER_CPU * cpus
    with pytest.raises(ScenarioError, match=rf"^workers: must be an integer in \[1, {most}\] "
                                            rf"\({WORKERS_PER_CPU} x the {cpus} CPUs"):
        make_executor("process", workers=most + 1)
    ex = make_executor("process", workers=cpus)
    assert ex.workers == cpus and capsys.readouterr().err == ""  # at the CPU count: no word
    ex = make_executor("batch", workers=cpus + 1)
    assert ex.workers == cpus + 1
    err = capsys.readouterr().err
    assert err == (f"rendezvous: warning: {cpus + 1} worker threads on {cpus} CPU"
                   f"{'s' if cpus != 1 else ''}: they share the cores (each job runs about "
                   f"{(cpus + 1) / cpus:.1f}x slower)\n")


def test_the_ray_bound_comes_from_the_option_then_the_environment_then_60_s():
    assert ray_timeout_s(None, environ={}) == DEFAULT_TIMEOUT_S == 60.0
    assert ray_timeout_s(None, environ={TIMEOUT_ENV: "12.5"}) == 12.5
    assert ray_timeout_s(5, environ={TIMEOUT_ENV: "12.5"}) == 5.0  # the option wins
    for bad in ("soon", "0", "nan", "1e9"):
        with pytest.raises(ScenarioError, match=f"^{TIMEOUT_ENV}: must be"):
            ray_timeout_s(None, environ={TIMEOUT_ENV: bad})
    for bad in (0.5, float("inf"), True, "5"):
        with pytest.raises(ScenarioError, match="^--ray-timeout: must be"):
            ray_timeout_s(bad, environ={})


def test_ray_address_resolution(tmp_path):
    """An address wins, then RAY_ADDRESS, then what `ray start` recorded if it answers;
    otherwise a local Ray (None). 'local' always means a local Ray."""
    with socket.socket() as live:
        live.bind(("127.0.0.1", 0))
        live.listen()
        up = f"127.0.0.1:{live.getsockname()[1]}"
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            down = f"127.0.0.1:{s.getsockname()[1]}"  # bound, not listening: refuses
            assert resolve_address("10.0.0.5:6379", environ={"RAY_ADDRESS": up}) == \
                "10.0.0.5:6379"
            assert resolve_address(None, environ={"RAY_ADDRESS": down}, recorded=up) == down
            assert resolve_address(None, environ={}, recorded=up) == up
            assert resolve_address(None, environ={}, recorded=down) is None  # a stale record
            assert resolve_address(None, environ={"RAY_ADDRESS": ""}, recorded=None) is None
            assert resolve_address("local", environ={"RAY_ADDRESS": up}, recorded=up) is None


def test_node_local_directory_check(tmp_path):
    token = ".rendezvous-probe-abc"
    assert "does not exist" in probe_dir(str(tmp_path / "missing"), token)
    assert "not the driver's directory" in probe_dir(str(tmp_path), token)
    (tmp_path / token).write_bytes(b"")
    assert probe_dir(str(tmp_path), token) is None
    assert sorted(p.name for p in tmp_path.iterdir()) == [token]  # the probe cleans up


def _worker_env(_):
    return {k: os.environ.get(k) for k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS",
                                           "MUJOCO_GL")}


def test_pool_workers_start_with_one_blas_thread_and_mujoco_gl(monkeypatch):
    """The pool spawns its workers when jobs are submitted, not when it is made: the
    environment must hold then (BLAS threads spin on a shared machine otherwise)."""
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.delenv("OPENBLAS_NUM_THREADS", raising=False)
    seen = list(ProcessExecutor(2).map_unordered(_worker_env, range(4)))
    assert seen == [{"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MUJOCO_GL": "egl"}] * 4
    assert "OPENBLAS_NUM_THREADS" not in os.environ  # the driver's is left as it was
