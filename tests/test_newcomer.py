"""A newcomer's first hour (issue 12): the first compile says so, a clean install
and the CLI print no warning of ours, the figures and videos read well.

Each test reproduces a blemish measured before the change: a 0 % bar with an ETA of
29 hours while the kernels compiled, an "avoidance-off disk (0 m)" legend entry on
MuJoCo runs, labels sitting on the robots, robots about 10 px across, videos whose
last ~17 s show a team standing still.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from rendezvous.run.loop import run
from rendezvous.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
ENV = dict(os.environ, PYTHONPATH=str(ROOT), MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))


def cli(*args: str, env=None, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rendezvous.cli", *args], env=env or ENV,
                          capture_output=True, text=True, timeout=timeout)


@pytest.mark.slow
def test_the_first_compile_says_so_and_later_runs_do_not(tmp_path):
    """An empty numba cache: the first run compiles and says so; a second run loads the
    kernels and says nothing of compiling. stderr is a pipe here, as in a log: no
    carriage-return bar updates."""
    from rendezvous.run.progress import COMPILE_NOTICE

    env = dict(ENV, NUMBA_CACHE_DIR=str(tmp_path / "numba"))
    args = ("run", "paper", "--backend", "kinematic", "--set", "duration_s=0.2",
            "--out", str(tmp_path / "r"))
    first = cli(*args, env=env)
    assert first.returncode == 0, first.stderr
    assert COMPILE_NOTICE in first.stderr
    assert "once per installation" in COMPILE_NOTICE and "10 s" not in COMPILE_NOTICE
    second = cli(*args, env=env)
    assert second.returncode == 0 and "compiling" not in second.stderr
    assert "\r" not in first.stderr + second.stderr


def test_a_bar_in_a_log_writes_a_line_now_and_then(monkeypatch, capsys):
    """stderr not a terminal: progress_bar gives lines at most every LOG_EVERY_S (none for
    a short task, a last line at close after a long one), never a carriage return."""
    from rendezvous.run import progress

    clock = [100.0]
    monkeypatch.setattr(progress.time, "monotonic", lambda: clock[0])
    quick = progress.progress_bar(total=50, desc="quick", unit="step")
    assert isinstance(quick, progress.LineProgress)
    for _ in range(50):
        clock[0] += 0.1
        quick.update()
    quick.close()
    assert capsys.readouterr().err == ""
    slow = progress.progress_bar(total=400, desc="slow", unit="frame", initial=100)
    for _ in range(300):
        clock[0] += 0.25  # 75 s in all: lines at 30 s and 60 s, then the last at close
        slow.update()
    slow.close()
    slow.close()
    err = capsys.readouterr().err
    assert "\r" not in err
    assert err.splitlines() == ["slow: 220/400 frames (55 %), 30 s",
                                "slow: 340/400 frames (85 %), 60 s",
                                "slow: 400/400 frames (100 %), 75 s"]


def test_importing_the_env_headless_says_nothing_about_displays():
    """No DISPLAY, MUJOCO_GL unset: dm_control tried GLFW first and printed
    "GLFWError: (65550) ... DISPLAY environment variable is missing"."""
    env = {k: v for k, v in ENV.items() if k not in ("MUJOCO_GL", "DISPLAY", "WAYLAND_DISPLAY")}
    code = ("import rendezvous.env as e; env = e.load('paper', time_limit=0.1); "
            "env.reset(); import os; print(os.environ['MUJOCO_GL'])")
    res = subprocess.run([sys.executable, "-W", "default", "-c", code], env=env,
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert res.stderr == "", res.stderr
    assert res.stdout.strip() == "egl"


def test_the_cli_prints_no_warning_of_ours(tmp_path):
    """Headless, MUJOCO_GL unset: dm_control's import used to try GLFW and warn about a
    missing X11 DISPLAY."""
    env = {k: v for k, v in ENV.items() if k not in ("MUJOCO_GL", "DISPLAY")}
    env["PYTHONWARNINGS"] = "default"  # every warning shown, none silenced
    for args in (["scenarios"],
                 ["compare", "--policies", "nf", "--episodes", "1", "--time-limit", "0.2",
                  "--quiet", "--out", str(tmp_path / "c")]):
        res = subprocess.run([sys.executable, "-W", "default", "-m", "rendezvous.cli", *args],
                             env=env, capture_output=True, text=True, timeout=300)
        assert res.returncode == 0 and res.stderr == "", res.stderr


def test_the_package_metadata_uses_no_deprecated_form():
    """setuptools >= 77 warns (three times per install) for `license = {text = ...}`
    and for license classifiers; the SPDX string form prints nothing."""
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())
    proj = meta["project"]
    assert isinstance(proj["license"], str)
    assert not any(c.startswith("License ::") for c in proj.get("classifiers", []))
    assert any(r.startswith("setuptools>=77") for r in meta["build-system"]["requires"])


def test_no_avoidance_off_disk_when_avoidance_never_switches_off(tmp_path):
    from rendezvous.viz import figures

    def legend(switch_radius_m: float) -> list[str]:
        sc = load_scenario("paper", overrides=["duration_s=1.0",
                                               f"constants.switch_radius_m={switch_radius_m}"])
        d = tmp_path / f"r{switch_radius_m}"
        run(sc, backend="kinematic", out=d)
        ax = figures.trajectories(d)
        try:
            return [t.get_text() for t in ax.get_legend().get_texts()]
        finally:
            ax.figure.clear()

    assert not any("avoidance-off" in s for s in legend(0.0))  # the MuJoCo adaptation
    assert any(s.startswith("avoidance-off disk (1.5 m)") for s in legend(1.5))


@pytest.fixture(scope="module")
def converged_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("paper") / "run"
    res = run(load_scenario("paper"), backend="kinematic", out=d)
    assert res.metrics["converged"]
    return d, res.metrics["time_to_rendezvous_s"]


def test_a_video_ends_a_few_seconds_after_rendezvous(converged_run):
    import inspect

    from rendezvous.viz.plan import AFTER_RENDEZVOUS_S
    from rendezvous.viz.replay import RunReplay
    from rendezvous.viz.video import render_video

    d, ttr = converged_run
    replay = RunReplay(d)
    plan = replay.plan(fps=30.0, speed=4.0, until="rendezvous")
    assert AFTER_RENDEZVOUS_S <= 10.0
    assert plan.n_frames == math.floor((ttr + AFTER_RENDEZVOUS_S) * 30.0 / 4.0 + 1e-6)
    assert plan.times[-1] <= ttr + AFTER_RENDEZVOUS_S < 120.0
    assert replay.plan(fps=30.0, speed=4.0, until="end").n_frames == 900
    assert inspect.signature(render_video).parameters["until"].default == "rendezvous"


@pytest.fixture(scope="module")
def mujoco_start(tmp_path_factory):
    d = tmp_path_factory.mktemp("mj") / "run"
    run(load_scenario("paper", overrides=["duration_s=0.2"]), backend="mujoco", out=d)
    return d


def _body_px(sr, xy, radius_m) -> np.ndarray:
    """Body radii in pixels: the projected distance from each centre to a point of
    its rim (the camera of the last rendered panel)."""
    c = sr.project(np.column_stack([xy, np.full(len(xy), 0.2)]))
    rim = sr.project(np.column_stack([xy[:, 0] + radius_m, xy[:, 1], np.full(len(xy), 0.2)]))
    return c, np.hypot(*(rim - c).T)


def test_the_overview_camera_frames_the_team_so_bodies_read(mujoco_start):
    from rendezvous.viz.renderer import SceneRenderer
    from rendezvous.viz.replay import RunReplay

    replay = RunReplay(mujoco_start)
    plan = replay.plan(fps=30.0, speed=4.0)
    with SceneRenderer(replay, plan, width=640, height=360) as sr:
        sr.render_panels(0)
        _, r_px = _body_px(sr, replay.pose[0, :, :2], float(replay.body_radius[0]))
    assert 2 * r_px.min() >= 16.0  # was about 10 px across


GATHERED = ("robots=[{name='leader', x_m=-0.5, y_m=0.0, informed=true, k_v=60.0}, "
            "{name='f1', x_m=-0.75, y_m=0.0}, {name='f2', x_m=-0.625, y_m=0.25}, "
            "{name='f3', x_m=-0.625, y_m=-0.25}, {name='f4', x_m=-0.875, y_m=0.25}, "
            "{name='f5', x_m=-0.875, y_m=-0.25}]")
"""Six robots 0.25 m apart, as the team stands at the end of a run."""


def test_labels_sit_beside_the_robots_not_on_them(tmp_path):
    """Label pixels (a frame with labels minus the same frame without) never fall on
    a robot's body, here in a gathered team."""
    from rendezvous.viz.render import Style
    from rendezvous.viz.renderer import SceneRenderer
    from rendezvous.viz.replay import RunReplay

    d = tmp_path / "gathered"
    run(load_scenario("paper", overrides=["duration_s=0.1", GATHERED]), backend="mujoco", out=d)
    replay = RunReplay(d)
    plan = replay.plan(fps=30.0, speed=4.0)
    frames = {}
    for labels in (True, False):
        with SceneRenderer(replay, plan, width=640, height=360,
                           style=Style(labels=labels, key=False)) as sr:
            frames[labels] = sr.render(0).astype(int)
            centres, r_px = _body_px(sr, replay.pose[0, :, :2], float(replay.body_radius[0]))
    drawn = np.abs(frames[True] - frames[False]).sum(axis=2) > 30
    assert drawn.sum() > 100  # names were drawn
    v, u = np.nonzero(drawn)
    for (cu, cv), r in zip(centres, r_px, strict=True):
        assert not np.any((u - cu) ** 2 + (v - cv) ** 2 < r * r), "a label covers a robot"
