"""Off-screen rendering and videos (rendezvous.viz.render and .video, `rendezvous video`).

Small sizes on the CPU (EGL through Mesa llvmpipe). Skipped, with the reason,
only when EGL cannot create a GL context at all.
"""

from __future__ import annotations

import hashlib
import math
import os
import shutil

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported (conftest does too)

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from rendezvous.errors import RenderError, UnknownNameError  # noqa: E402
from rendezvous.run.loop import run  # noqa: E402
from rendezvous.scenario import load_scenario  # noqa: E402
from rendezvous.viz import render  # noqa: E402

W, H = 160, 90  # panel size of the tests
FPS, SPEED = 10.0, 1.0  # 2 s run -> 20 frames


@pytest.fixture(scope="module")
def gl():
    try:
        return render.probe_gl()
    except RenderError as e:
        pytest.skip(f"no OpenGL context for off-screen rendering: {e}")


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("video") / "run"
    run(load_scenario("paper", overrides=["duration_s=2.0"]), backend="kinematic", out=out)
    return out


@pytest.fixture(scope="module")
def replay(run_dir, gl):
    return render.RunReplay(run_dir)


@pytest.fixture(scope="module")
def renderer(replay):
    plan = replay.plan(fps=FPS, speed=SPEED)
    with render.SceneRenderer(replay, plan, width=W, height=H) as sr:
        yield sr


def _frames(path):
    import imageio.v3 as iio

    return list(iio.imiter(path, plugin="FFMPEG"))


def _sha(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


# ----------------------------------------------------------------------------- frame plan


def test_frame_count_is_floor_duration_fps_over_speed():
    t = np.arange(6001) * 0.02  # 0 .. 120 s
    plan = render.plan_frames(t, fps=30, speed=4)
    assert plan.n_frames == 900
    np.testing.assert_allclose(plan.times, np.arange(900) * 4 / 30)
    # the shown sample is the last one at or before t_k
    assert np.all(t[plan.sample] <= plan.times + 1e-9)
    assert np.all(t[np.minimum(plan.sample + 1, 6000)] > plan.times - 1e-9)
    # non-integer: floor
    assert render.plan_frames(np.linspace(0, 2.0, 101), fps=10, speed=3).n_frames == 6
    # float noise in the last time does not lose a frame
    assert render.plan_frames(np.array([0.0, 1.9999999999]), fps=30, speed=4).n_frames == 15
    assert render.plan_frames(np.array([0.0]), fps=30, speed=4).n_frames == 1


def test_plan_rejects_bad_rates():
    with pytest.raises(RenderError, match=r"fps: must be a finite number > 0, got 0"):
        render.plan_frames(np.arange(3.0), fps=0, speed=1)
    with pytest.raises(RenderError, match=r"speed: must be a finite number > 0"):
        render.plan_frames(np.arange(3.0), fps=30, speed=float("nan"))


# ----------------------------------------------------------------------------- frames


def test_frames_are_uint8_and_not_blank(renderer):
    frame = renderer.render(5)
    assert frame.dtype == np.uint8 and frame.shape == (H, W, 3)
    assert frame.std() > 10
    packed = frame.astype(np.int64) @ np.array([1 << 16, 1 << 8, 1])
    assert len(np.unique(packed)) > 200


def test_identical_state_gives_identical_pixels(renderer, replay):
    a = renderer.render(7)
    renderer.render(12)
    b = renderer.render(7)
    assert np.array_equal(a, b)
    # a second renderer, writing the overlays one mjv_initGeom at a time, agrees
    with render.SceneRenderer(replay, renderer.plan, width=W, height=H, bulk_geoms=False) as sr2:
        assert np.array_equal(a, sr2.render(7))


def test_overlays_are_drawn(renderer):
    bare = render.SceneRenderer(renderer.replay, renderer.plan, width=W, height=H,
                                style=render.Style(hud=False, disk_alpha=0, rim_alpha=0,
                                                   trail_s=0))
    with bare:
        plain = bare.render(10)
        n_model = bare._renderer.scene.ngeom
    panels = renderer.render_panels(10)
    scene = renderer._renderer.scene
    assert scene.ngeom > n_model + 50  # disk fill, trails, edges, markers
    decor_meshes = sum(1 for i in range(scene.ngeom)
                       if scene.geoms[i].type == mujoco.mjtGeom.mjGEOM_MESH
                       and scene.geoms[i].category == mujoco.mjtCatBit.mjCAT_DECOR)
    # the rims (one per robot) and the rendezvous circle are ring meshes
    assert decor_meshes == renderer.replay.n + 1
    assert renderer.dropped_geoms == 0
    assert not np.array_equal(plain, panels.images[0])


def test_ring_meshes_match_the_triangle_rims(replay):
    """The rim meshes draw what the triangle strips drew (same place, same width; the
    strips with the meshes' 64 segments, so that only place and width can differ)."""
    plan = replay.plan(fps=FPS, speed=SPEED)
    style = render.Style(hud=False, disk_alpha=0, trail_s=0, disk_segments=64)
    with render.SceneRenderer(replay, plan, width=W, height=H, style=style) as sr:
        meshes = sr.render(10)
        sr._ring_meshes = {}  # the fallback: triangle strips
        strips = sr.render(10)
    def box(img):  # 3x3 box blur: sub-pixel shifts of a 1.5 px line average out
        f = np.pad(img.astype(float), ((1, 1), (1, 1), (0, 0)), mode="edge")
        return sum(f[i:i + img.shape[0], j:j + img.shape[1]] for i in range(3)
                   for j in range(3)) / 9.0

    assert np.abs(box(meshes) - box(strips)).max() < 40.0
    assert np.abs(meshes.astype(int) - strips.astype(int)).mean() < 2.0


def test_side_by_side_cameras(replay):
    plan = replay.plan(fps=FPS, speed=SPEED)
    with render.SceneRenderer(replay, plan, width=W, height=H,
                              cameras=["overview", "tracking"]) as sr:
        frame = sr.render(3)
    assert frame.shape == (H, 2 * W, 3)
    assert not np.array_equal(frame[:, :W], frame[:, W:])


def test_overview_camera_frames_the_team(renderer, replay):
    for k in (0, renderer.plan.n_frames - 1):
        panels = renderer.render_panels(k)
        uv = panels.labels[0]
        assert uv is not None and np.all(np.isfinite(uv))
        assert np.all((uv[:, 0] > 0) & (uv[:, 0] < W) & (uv[:, 1] > 0) & (uv[:, 1] < H))


def test_unknown_camera_lists_valid_names(replay):
    plan = replay.plan(fps=FPS, speed=SPEED)
    with pytest.raises(UnknownNameError) as e:
        render.SceneRenderer(replay, plan, width=W, height=H, cameras=["nope"])
    assert str(e.value) == "unknown camera 'nope'; valid: arena, overview, tracking"


def test_offscreen_buffer_grows_for_large_frames(replay):
    plan = replay.plan(fps=FPS, speed=SPEED)
    assert replay.model.vis.global_.offwidth == 1920
    with render.SceneRenderer(replay, plan, width=2000, height=64,
                              style=render.Style(hud=False)) as sr:
        assert sr.model.vis.global_.offwidth >= 2000
        assert sr.render_panels(0).images[0].shape == (64, 2000, 3)
    assert replay.model.vis.global_.offwidth == 1920  # the replay's model is not touched


def test_check_gl_refuses_another_backend(gl):
    other = "osmesa" if gl != "osmesa" else "egl"
    with pytest.raises(RenderError, match=rf"gl: '{other}' was requested but mujoco was "
                                          rf"imported with MUJOCO_GL='{gl}'"):
        render.check_gl(other)
    with pytest.raises(RenderError, match=r"gl: unknown OpenGL backend 'vulkan'; valid: egl, "
                                          r"osmesa, glfw"):
        render.check_gl("vulkan")


def _cover_count(points, p0, p1, p2):
    """How many triangles contain each point (M, 2) (barycentric test, edges included)."""
    def cross(a, b, p):
        return ((b[:, 0] - a[:, 0])[None] * (p[:, None, 1] - a[None, :, 1])
                - (b[:, 1] - a[:, 1])[None] * (p[:, None, 0] - a[None, :, 0]))
    c1, c2, c3 = cross(p0, p1, points), cross(p1, p2, points), cross(p2, p0, points)
    inside = ((c1 >= -1e-12) & (c2 >= -1e-12) & (c3 >= -1e-12)) | (
        (c1 <= 1e-12) & (c2 <= 1e-12) & (c3 <= 1e-12))
    nondegenerate = np.abs((p1[:, 0] - p0[:, 0]) * (p2[:, 1] - p0[:, 1])
                           - (p1[:, 1] - p0[:, 1]) * (p2[:, 0] - p0[:, 0])) > 1e-12
    return (inside & nondegenerate[None]).sum(axis=1)


@pytest.mark.parametrize("layout", ["cluster", "line", "coincident", "single"])
def test_union_of_disks_tiles_the_union_once(layout):
    rng = np.random.default_rng(3)
    xy = {"cluster": rng.normal(0.0, 0.8, (6, 2)),
          "line": np.column_stack([np.arange(5) * 1.5, np.zeros(5)]),
          "coincident": np.zeros((3, 2)),
          "single": np.zeros((1, 2))}[layout]
    R = 2.0
    p0, p1, p2 = render.union_of_disks(xy, R, segments=64)
    pts = rng.uniform(xy.min(0) - R, xy.max(0) + R, (4000, 2))
    near = np.min(np.linalg.norm(pts[:, None] - xy[None], axis=2), axis=1)
    count = _cover_count(pts, p0, p1, p2)
    clear = np.abs(near - R) > 0.01  # away from the rim (the 64-gon sags 5 mm inside it)
    assert np.all(count[clear & (near < R)] >= 1)
    assert np.all(count[clear & (near > R)] == 0)
    # no overlap: points on the shared edges of two pieces are the only double counts
    assert np.mean(count[clear] > 1) < 0.01


# ----------------------------------------------------------------------------- replay


def test_kinematic_replay_sets_free_joints_from_pose(replay):
    import mujoco

    assert not replay.uses_qpos
    data = mujoco.MjData(replay.model)
    i = len(replay.t) - 1
    replay.set_state(data, i)
    bid = [mujoco.mj_name2id(replay.model, mujoco.mjtObj.mjOBJ_BODY, f"{n}/chassis")
           for n in replay.names]
    np.testing.assert_allclose(data.xpos[bid, :2], replay.pose[i, :, :2], atol=1e-9)
    yaw = np.arctan2(data.xmat[bid, 3], data.xmat[bid, 0])
    np.testing.assert_allclose(np.cos(yaw - replay.pose[i, :, 2]), 1.0, atol=1e-9)
    # wheels turn as the robots roll
    wheel = replay._wheel_adr[0, 0]
    replay.set_state(data, 0)
    q0 = data.qpos[wheel]
    replay.set_state(data, i)
    assert abs(data.qpos[wheel] - q0) > 0.5


def test_replay_uses_recorded_qpos_when_nq_matches(run_dir, replay, tmp_path):
    import mujoco

    d = tmp_path / "run"
    shutil.copytree(run_dir, d)
    with np.load(d / "trajectory.npz") as z:
        arrays = dict(z)
    data = mujoco.MjData(replay.model)
    qpos = np.empty((len(replay.t), replay.model.nq))
    for i in range(len(replay.t)):
        replay.set_state(data, i)
        qpos[i] = data.qpos
    qpos[:, replay._free_adr] += 1.0  # shift every robot by 1 m in x: visible in xpos
    np.savez(d / "trajectory.npz", **arrays, qpos=qpos)
    shifted = render.RunReplay(d)
    assert shifted.uses_qpos
    shifted.set_state(data, 3)
    bid = mujoco.mj_name2id(shifted.model, mujoco.mjtObj.mjOBJ_BODY, f"{replay.names[0]}/chassis")
    assert data.xpos[bid, 0] == pytest.approx(replay.pose[3, 0, 0] + 1.0)
    # another model size: falls back to the poses
    np.savez(d / "trajectory.npz", **arrays, qpos=qpos[:, :-1])
    assert not render.RunReplay(d).uses_qpos


def test_not_a_run_directory(tmp_path):
    with pytest.raises(RenderError, match=r"not a run directory \(no trajectory.npz\)"):
        render.RunReplay(tmp_path)


# ----------------------------------------------------------------------------- videos


def test_mp4_decodes_with_planned_count_and_size(run_dir, gl, tmp_path):
    from rendezvous.viz.video import render_video

    out = tmp_path / "v.mp4"
    res = render_video(run_dir, out, size=(W, H), fps=FPS, speed=SPEED)
    expected = math.floor(2.0 * FPS / SPEED)
    assert res.complete and res.frames == res.frames_planned == expected
    frames = _frames(out)
    assert len(frames) == expected
    assert all(f.shape == (H, W, 3) and f.dtype == np.uint8 for f in frames)
    import imageio.v3 as iio

    meta = iio.immeta(out, plugin="FFMPEG")
    assert meta["codec"] == "h264" and meta["fps"] == pytest.approx(FPS)


def test_two_videos_of_one_run_are_identical(run_dir, gl, tmp_path):
    from rendezvous.viz.video import render_video

    a, b = tmp_path / "a.mp4", tmp_path / "b.mp4"
    render_video(run_dir, a, size=(W, H), fps=FPS, speed=SPEED, max_frames=8)
    render_video(run_dir, b, size=(W, H), fps=FPS, speed=SPEED, max_frames=8)
    assert _sha(a) == _sha(b)


def test_error_mid_render_leaves_playable_partial_video_and_run_data(run_dir, gl, tmp_path):
    from rendezvous.viz.video import render_video

    before = {p.name: _sha(p) for p in run_dir.iterdir() if p.is_file()}

    def fail(k, t):
        if k == 7:
            raise RuntimeError("injected failure")

    out = tmp_path / "partial.mp4"
    with pytest.raises(RuntimeError, match="injected failure") as e:
        render_video(run_dir, out, size=(W, H), fps=FPS, speed=SPEED, on_frame=fail)
    assert any("7 of 20 frames written" in n for n in e.value.__notes__)
    frames = _frames(out)
    assert len(frames) == 7 and frames[0].shape == (H, W, 3)
    assert {p.name: _sha(p) for p in run_dir.iterdir() if p.is_file()} == before


def test_ctrl_c_mid_render_leaves_playable_partial_video(run_dir, gl, tmp_path):
    from rendezvous.viz.video import render_video

    def interrupt(k, t):
        if k == 4:
            raise KeyboardInterrupt

    out = tmp_path / "ctrlc.mp4"
    with pytest.raises(KeyboardInterrupt):
        render_video(run_dir, out, size=(W, H), fps=FPS, speed=SPEED, on_frame=interrupt)
    assert len(_frames(out)) == 4


def test_gif(run_dir, gl, tmp_path):
    import imageio.v3 as iio

    from rendezvous.viz.video import render_video

    out = tmp_path / "v.gif"
    res = render_video(run_dir, out, size=(W, H), fps=5.0, speed=1.0)
    frames = list(iio.imiter(out))
    assert len(frames) == res.frames == 10
    assert frames[0].shape[:2] == (H, W)


def test_video_option_errors(run_dir, gl, tmp_path):
    from rendezvous.viz.video import parse_size, render_video

    with pytest.raises(RenderError, match=r"out: '.*v.avi' must end with one of .mp4, .gif"):
        render_video(run_dir, tmp_path / "v.avi")
    with pytest.raises(RenderError, match=r"size: H.264 \(yuv420p\) needs an even width and "
                                          r"height, got 161x90"):
        render_video(run_dir, tmp_path / "v.mp4", size=(161, 90))
    with pytest.raises(RenderError, match=r"size: expected WIDTHxHEIGHT in pixels"):
        parse_size("640by360")
    assert parse_size("640x360") == (640, 360)


# ----------------------------------------------------------------------------- CLI


def test_cli_video_of_a_run_dir_and_of_a_scenario(run_dir, gl, tmp_path, capsys):
    from rendezvous.cli import main

    out = tmp_path / "cli.mp4"
    args = ["--size", f"{W}x{H}", "--fps", "5", "--speed", "2", "--quiet"]
    assert main(["video", str(run_dir), "--out", str(out), *args]) == 0
    assert len(_frames(out)) == 5
    assert main(["video", str(run_dir), "--out", str(out), "--camera", "nope"]) == 2
    assert "unknown camera 'nope'; valid: arena, overview, tracking" in capsys.readouterr().err
    rd = tmp_path / "scen"
    out2 = tmp_path / "scen.mp4"
    assert main(["video", "paper", "--backend", "kinematic", "--set", "duration_s=1.0",
                 "--run-dir", str(rd), "--out", str(out2), *args]) == 0
    assert f"run directory: {rd}" in capsys.readouterr().out
    assert (rd / "trajectory.npz").is_file()
    assert len(_frames(out2)) == 2


# ----------------------------------------------------------------------------- MuJoCo runs


def test_mujoco_run_dir_renders(gl, tmp_path, run_dir):
    from rendezvous.viz.video import render_video

    d = tmp_path / "mj"
    run(load_scenario("paper", overrides=["duration_s=0.4"]), backend="mujoco", out=d)
    rep = render.RunReplay(d)
    with np.load(d / "trajectory.npz") as z:
        qpos = z["qpos"]
    assert qpos.shape == (21, rep.model.nq)  # MuJoCo runs record the full state ...
    assert rep.uses_qpos  # ... and the replay poses the bodies from it, sample by sample
    data = mujoco.MjData(rep.model)
    rep.set_state(data, 13)
    np.testing.assert_array_equal(data.qpos, qpos[13])
    assert not render.RunReplay(run_dir).uses_qpos  # a kinematic run is posed from `pose`
    res = render_video(d, tmp_path / "mj.mp4", size=(W, H), fps=FPS, speed=0.1)
    assert len(_frames(tmp_path / "mj.mp4")) == res.frames == 40
