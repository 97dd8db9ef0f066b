"""Frames per second of the video pipeline against bare ``mujoco.Renderer.render()``.

Usage::

    python scripts/bench_video.py [--size 640x360] [--frames 240] [--camera overview]
                                  [--run-dir DIR] [--repeats 3]

Without ``--run-dir`` it writes a kinematic run of the ``paper`` scenario into a
temporary directory first. Then, on the same model and at the same size, it
times (each ``--repeats`` times, interleaved; the median is reported):

* ``bare``: ``set_state`` + ``Renderer.update_scene`` + ``Renderer.render()``
  with the pipeline's render flags (no shadows, no reflections) and camera, no
  overlays, no HUD, no encoding: the reference;
* ``bare (model flags)``: the same with the model's own flags (shadows and
  floor reflection on), for information;
* ``pipeline``: :func:`rendezvous.viz.video.render_video` to an MP4 (overlays, HUD,
  H.264 encoding; from the first frame to the encoder closed);
* ``pipeline_no_fill``: the same without the translucent sensing-disk fill (its
  cost: the union geometry on the helper thread and the blended pixels);

and prints the frames per second of each, the CPU milliseconds per frame
(this process and ffmpeg), and the ratio pipeline / bare by wall clock and by
CPU time (target >= 0.8). On the CPU (llvmpipe) rendering keeps both cores of
a 2-core machine busy, so the wall-clock ratio drops whenever anything else
runs; the CPU-time ratio is the steadier figure. Compare numbers of one
invocation only.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402

from rendezvous.viz.render import RunReplay, SceneRenderer, Style  # noqa: E402
from rendezvous.viz.video import parse_size, render_video  # noqa: E402


def _cpu_s() -> float:
    """CPU seconds of this process and its finished children (ffmpeg)."""
    me = resource.getrusage(resource.RUSAGE_SELF)
    ch = resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + ch.ru_utime + ch.ru_stime


def bare_fps(replay: RunReplay, *, width: int, height: int, camera: str, frames: int,
             model_flags: bool) -> tuple[float, float]:
    """(frames per second, CPU ms per frame) of state + update_scene + render()."""
    plan = replay.plan(fps=30.0, speed=4.0)
    frames = min(frames, plan.n_frames)
    # SceneRenderer only for its model copy, lighting and camera track; its renderer
    # is not used.
    sr = SceneRenderer(replay, plan, width=width, height=height, cameras=[camera],
                       style=Style(hud=False))
    try:
        model = sr.model
        data = mujoco.MjData(model)
        cam = sr._cameras[0]
        option = sr._option
        with mujoco.Renderer(model, height=height, width=width) as ren:
            if not model_flags:
                ren.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
                ren.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False

            def frame(k: int) -> None:
                replay.set_state(data, int(plan.sample[k]))
                view, _ = sr._view(cam, k)
                ren.update_scene(data, camera=view, scene_option=option)
                ren.render()

            frame(0)
            t0, c0 = time.perf_counter(), _cpu_s()
            for k in range(frames):
                frame(k)
            return frames / (time.perf_counter() - t0), (_cpu_s() - c0) / frames * 1e3
    finally:
        sr.close()


def pipeline_fps(run_dir: Path, out: Path, *, size, camera: str, frames: int,
                 style: Style | None = None) -> tuple[float, float]:
    """(frames per second, CPU ms per frame incl. ffmpeg) of render_video's loop."""
    res = render_video(run_dir, out, cameras=[camera], size=size, max_frames=frames, style=style)
    return res.render_fps, res.loop_cpu_s / res.frames * 1e3


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--size", default="640x360", help="panel size WxH (default 640x360)")
    p.add_argument("--frames", type=int, default=240, help="frames per measurement")
    p.add_argument("--camera", default="overview")
    p.add_argument("--run-dir", help="an existing run directory (default: a paper run)")
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args(argv)
    w, h = parse_size(args.size)
    with tempfile.TemporaryDirectory(prefix="bench-video-") as tmp:
        tmp = Path(tmp)
        if args.run_dir:
            run_dir = Path(args.run_dir)
        else:
            from rendezvous.run.loop import run
            from rendezvous.scenario import load_scenario

            run_dir = tmp / "run"
            duration = max(10.0, args.frames * 4.0 / 30.0 + 1.0)
            run(load_scenario("paper", overrides=[f"duration_s={duration}"]),
                backend="kinematic", out=run_dir)
        replay = RunReplay(run_dir)
        runs: dict[str, list[tuple[float, float]]] = {
            "bare": [], "pipeline": [], "pipeline_no_fill": [], "bare_model_flags": []}
        for _ in range(args.repeats):
            runs["bare"].append(bare_fps(replay, width=w, height=h, camera=args.camera,
                                         frames=args.frames, model_flags=False))
            runs["pipeline"].append(pipeline_fps(run_dir, tmp / "bench.mp4", size=(w, h),
                                                 camera=args.camera, frames=args.frames))
            runs["pipeline_no_fill"].append(
                pipeline_fps(run_dir, tmp / "bench.mp4", size=(w, h), camera=args.camera,
                             frames=args.frames, style=Style(disk_alpha=0.0)))
            runs["bare_model_flags"].append(
                bare_fps(replay, width=w, height=h, camera=args.camera,
                         frames=max(30, args.frames // 4), model_flags=True))
        fps = {k: statistics.median(x[0] for x in v) for k, v in runs.items()}
        cpu = {k: statistics.median(x[1] for x in v) for k, v in runs.items()}
    load = os.getloadavg()[0]
    print(f"size {w}x{h}, camera {args.camera}, {args.frames} frames x {args.repeats} "
          f"repeats (median), MUJOCO_GL={os.environ.get('MUJOCO_GL')}, {os.cpu_count()} CPUs, "
          f"load average {load:.2f}")
    for k, v in runs.items():
        print(f"  {k:18s} {fps[k]:6.1f} fps  {cpu[k]:6.1f} CPU ms/frame   fps runs: "
              f"{', '.join(f'{x[0]:.1f}' for x in v)}")
    print(f"  ratio pipeline / bare = {fps['pipeline'] / fps['bare']:.2f} by wall clock, "
          f"{cpu['bare'] / cpu['pipeline']:.2f} by CPU time (target >= 0.8)")
    print(f"  without the sensing-disk fill: {fps['pipeline_no_fill'] / fps['bare']:.2f} by wall "
          f"clock, {cpu['bare'] / cpu['pipeline_no_fill']:.2f} by CPU time")
    return 0


if __name__ == "__main__":
    sys.exit(main())
