"""Every robot and every label stays clear of the HUD, in every frame, without looking.

The HUD's panels (stats box, colour key, title) used to cover robots: f5 under the
stats box at 29.9 s of a two-camera video, half of f5 hidden at 13.3 s of the demo's
MP4, f1's label touching the panel in frame 0 of the README's GIF. Here every frame of
``paper`` (MuJoCo), ``paper-tree`` and a 50-robot swarm is laid out at the README's
sizes and cameras (:meth:`SceneRenderer.layout`: the robots projected through MuJoCo's
own scene camera, the labels placed as drawn, the HUD's boxes), and no body disc, no
label box may touch a HUD box or leave the panel.
"""

from __future__ import annotations

import numpy as np
import pytest

from rendezvous.viz import framing

SIZES = [  # (panel width, height, cameras, fps, speed): the README's videos
    (640, 360, ("overview",), 30.0, 4.0),  # `make demo`'s MP4, `rendezvous video` default
    (400, 224, ("overview",), 8.0, 12.0),  # media/paper.gif
    (320, 360, ("overview", "tracking"), 30.0, 4.0),  # --cameras overview,tracking 640x360
    (640, 360, ("arena",), 30.0, 4.0),
]


def _touches(u, v, r, box) -> bool:
    nu, nv = min(max(u, box[0]), box[2]), min(max(v, box[1]), box[3])
    return (nu - u) ** 2 + (nv - v) ** 2 < r * r


def _overlap(a, b) -> bool:
    return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]


def hidden(layout, width, height) -> list[str]:
    """What a frame's layout hides or cuts off, as readable strings."""
    bad = []
    for c, p in enumerate(layout):
        for j, ((u, v), r) in enumerate(zip(p["centres"], p["radii"], strict=True)):
            if not (np.isfinite(u) and r <= u <= width - r and r <= v <= height - r):
                bad.append(f"panel {c}: robot {j} at ({u:.0f}, {v:.0f}) leaves the panel")
            bad += [f"panel {c}: robot {j} at ({u:.0f}, {v:.0f}) under HUD box {b}"
                    for b in p["hud"] if _touches(u, v, r, b)]
        for lb in p["labels"]:
            bad += [f"panel {c}: label {lb} under HUD box {b}" for b in p["hud"]
                    if _overlap(lb, b)]
            if not (0 <= lb[0] and lb[2] <= width and 0 <= lb[1] and lb[3] <= height):
                bad.append(f"panel {c}: label {lb} leaves the panel")
    return bad


@pytest.fixture(scope="module")
def runs(tmp_path_factory, mujoco_paper_run):
    from rendezvous.run.loop import run
    from rendezvous.scenario import load_scenario

    tmp = tmp_path_factory.mktemp("framing")
    out = {"paper": mujoco_paper_run.run_dir}
    for name, over in (("paper-tree", []), ("swarm", ["swarm.n=50"])):
        out[name] = tmp / name
        run(load_scenario(name, overrides=over), backend="kinematic", out=out[name])
    return out


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["paper", "paper-tree", "swarm"])
@pytest.mark.parametrize("size", SIZES, ids=[f"{w}x{h}-{'+'.join(c)}" for w, h, c, *_ in SIZES])
def test_no_robot_and_no_label_is_under_the_hud_in_any_frame(runs, scenario, size):
    from rendezvous.viz.renderer import SceneRenderer
    from rendezvous.viz.replay import RunReplay

    w, h, cameras, fps, speed = size
    replay = RunReplay(runs[scenario])
    plan = replay.plan(fps=fps, speed=speed)
    bad, labelled = [], 0
    with SceneRenderer(replay, plan, width=w, height=h, cameras=cameras) as sr:
        for k in range(plan.n_frames):
            lay = sr.layout(k)
            bad += [f"frame {k}: {b}" for b in hidden(lay, w, h)]
            labelled += sum(len(p["labels"]) for p in lay)
    assert not bad, f"{len(bad)} problems, first: {bad[:5]}"
    if replay.n <= 8 and "arena" not in cameras:  # names are drawn for small teams: in a
        # following view nearly every robot gets one (the arena view is too far out for
        # six names side by side)
        assert labelled >= 0.9 * replay.n * plan.n_frames * len(cameras)


def test_free_rects_and_the_best_one_for_a_wide_team():
    # a 400 x 224 panel with a stats box top left and a title top right
    boxes = [(6, 6, 240, 80), (268, 6, 394, 22)]
    rects = framing.free_rects(400, 224, boxes)
    assert (0.0, 80.0, 400.0, 224.0) in rects  # the band under both
    assert (240.0, 22.0, 400.0, 224.0) in rects  # right of the stats box, under the title
    assert all(not framing._overlaps(r, b) for r in rects for b in boxes)
    # a wide team (half extents 4 x 1 m) fits best in the full-width band, a tall one
    # (1 x 4 m) right of the stats box
    wide = framing.best_free_rect(400, 224, boxes, extent_m=(4.0, 1.0), margin_px=(10, 10))
    tall = framing.best_free_rect(400, 224, boxes, extent_m=(1.0, 4.0), margin_px=(10, 10))
    assert wide == (0.0, 80.0, 400.0, 224.0)
    assert tall == (240.0, 22.0, 400.0, 224.0)
    assert framing.best_free_rect(400, 224, [], extent_m=(1, 1), margin_px=(0, 0)) == \
        (0.0, 0.0, 400.0, 224.0)


def test_overview_track_puts_the_team_in_the_rectangle_by_hand():
    # one frame: two robots at (0, 0) and (2, 0), margin 0.5 m: the box is x in [-0.5, 2.5],
    # y in [-0.5, 0.5]; rect (100, 60, 300, 180) in a 400 x 240 panel with 20 px of room:
    # half extents available 80 x 40 px, needed 1.5 x 0.5 m: 1.5 / 80 = 0.01875 m/px
    xy = np.array([[[0.0, 0.0], [2.0, 0.0]]])
    look, half = framing.overview_track(xy, width=400, height=240, rect=(100, 60, 300, 180),
                                        margin_m=0.5, margin_px=(20, 20), min_half_m=0.1,
                                        smooth=0, fovy_deg=45.0, label_z_m=0.0)
    mpp = 1.5 / 80.0
    assert half[0] == pytest.approx(mpp * 240 / 2)
    # the box centre (1, 0) is drawn at the rectangle's centre (200, 120): the panel's
    # centre (200, 120) too here, so the camera looks at (1, 0)
    np.testing.assert_allclose(look[0], [1.0, 0.0])
    # shifted rectangle: centre (250, 90), 50 px right of and 30 px above the panel's
    look, half = framing.overview_track(xy, width=400, height=240, rect=(150, 30, 350, 150),
                                        margin_m=0.5, margin_px=(20, 20), min_half_m=0.1,
                                        smooth=0, fovy_deg=45.0, label_z_m=0.0)
    np.testing.assert_allclose(look[0], [1.0 - 50 * mpp, 0.0 - 30 * mpp])
    # labels 0.2 m up are nearer the camera: the view at the floor is that much higher
    _, lifted = framing.overview_track(xy, width=400, height=240, rect=(100, 60, 300, 180),
                                       margin_m=0.5, margin_px=(20, 20), min_half_m=0.1,
                                       smooth=0, fovy_deg=45.0, label_z_m=0.2)
    assert lifted[0] == pytest.approx(mpp * 120 + 0.2 * np.tan(np.radians(22.5)))
