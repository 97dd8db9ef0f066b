"""Videos of a run directory: H.264 MP4 (or GIF, or VP9 WebM) streamed through imageio-ffmpeg.

:func:`render_video` replays the recorded states of ``RUN_DIR`` (it never
simulates: two videos of one run are identical) with
:class:`rendezvous.viz.renderer.SceneRenderer` and streams the frames to ffmpeg.

Frames: frame k shows simulated time t_k = t0 + k * speed / fps for
k = 0 .. n - 1, n = max(1, floor(duration * fps / speed)), duration = end - t0,
where the video ends 5 s after the team gathered (metrics
``time_to_rendezvous_s``; the end of the record when it never did; ``until``
chooses another end); the state shown is the last recorded sample at or before
t_k (:func:`rendezvous.viz.plan.plan_frames`). The ``paper`` run on MuJoCo
(gathered at 97.5 s) at 30 fps and speed 4 gives 769 frames, a 25.6 s video.

Pipeline: the calling thread owns the GL context and renders the MuJoCo scene
with its overlays; a writer thread draws the HUD and feeds ffmpeg, which
encodes in its own process (it releases the GIL while it writes to the pipe).
A bounded queue (``queue_frames``) between them keeps memory flat in the video
length: no more than that many frames are ever held.

Interruption: Ctrl-C or an error mid-render stops rendering; the frames already
rendered are still written and ffmpeg is closed in a ``finally``, so ``out`` is
a playable video of what was rendered (the run directory is only read, never
touched). The exception is re-raised with a note (PEP 678) saying how many
frames were written.

GIF (``out`` ending in ``.gif``, for READMEs): ffmpeg's ``paletteuse`` with one
palette computed beforehand from a few frames (first, quarter, middle, three
quarters, last) and the overlay colours, so frames still stream.
"""

from __future__ import annotations

import dataclasses
import math
import os
import queue
import re
import shutil
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import RenderError
from .plan import FramePlan, check_frames
from .priority import BACKGROUND_NICE, lower_priority  # noqa: F401 - re-exported
from .renderer import SceneRenderer
from .replay import RunReplay
from .style import Style, edge_colour

__all__ = [
    "VIDEO_SUFFIXES",
    "check_video_out",
    "DEFAULTS",
    "GIF_DEFAULTS",
    "MAX_FRAME_PIXELS",
    "MAX_QUEUE_FRAMES",
    "VideoResult",
    "check_video_options",
    "parse_size",
    "render_video",
]

VIDEO_SUFFIXES = (".mp4", ".gif", ".webm")
DEFAULTS = {"size": (640, 360), "fps": 30.0, "speed": 4.0}
"""MP4 defaults: 640x360 panels, 30 fps, 4x time-lapse (CPU rendering runs ~20 fps)."""
GIF_DEFAULTS = {"size": (400, 224), "fps": 10.0, "speed": 12.0}
"""GIF defaults: small and short, for a README."""

MAX_FRAME_PIXELS = 3840 * 2160
"""The most pixels of one frame (every panel): rendering holds about 70 bytes a pixel
(the GL buffers, the frames in the queue, the HUD), about 1 GB at 4K."""
MAX_QUEUE_FRAMES = 64
"""The most frames buffered between rendering and encoding (``queue_frames``)."""

_MP4_CRF = 20
_MP4_PRESET = "veryfast"
# veryfast with a cheaper motion search and no sub-partitions: about 2.8 ms a frame
# of CPU at 640x360 instead of 4.4 ms, for files about 25% larger (x264 is deterministic
# for one input and one thread count, so two videos of one run are byte-identical).
_MP4_X264 = "ref=1:bframes=2:subme=1:me=dia:trellis=0:partitions=none"
_GIF_PALETTE_FRAMES = (0.0, 0.25, 0.5, 0.75, 1.0)
_WEBM_CRF = 34  # VP9 constant quality: small clips (rendezvous report), still sharp


@dataclass(frozen=True)
class VideoResult:
    """What :func:`render_video` wrote.

    Attributes:
      path: the video file.
      run_dir: the run directory it shows.
      frames: frames written.
      frames_planned: frames of the plan (equal to ``frames`` when complete).
      size: (width, height) of the video in pixels (all panels).
      fps: frames per second of the video.
      speed: simulated seconds per video second.
      wall_s: wall-clock time of the whole call (loading, GL context, encoding), s.
      loop_s: wall-clock time from the first frame rendered to the encoder closed, s.
      loop_cpu_s: CPU time of this process and of ffmpeg over ``loop_s``, s (all
        threads; what the pipeline costs a machine, whatever else runs on it).
      dropped_geoms: overlay geoms left out because the scene was full (0 normally).
    """

    path: Path
    run_dir: Path
    frames: int
    frames_planned: int
    size: tuple[int, int]
    fps: float
    speed: float
    wall_s: float
    loop_s: float
    loop_cpu_s: float = math.nan
    dropped_geoms: int = 0

    @property
    def complete(self) -> bool:
        return self.frames == self.frames_planned

    @property
    def render_fps(self) -> float:
        """Frames per wall-clock second of the pipeline (render, HUD, encode; ``loop_s``)."""
        return self.frames / self.loop_s if self.loop_s > 0 else math.inf


# ----------------------------------------------------------------------------- checks


def parse_size(text: str) -> tuple[int, int]:
    """``"640x360"`` -> (640, 360); raises RenderError naming the expected form."""
    m = re.fullmatch(r"\s*(\d+)\s*[xX\u00d7]\s*(\d+)\s*", str(text))
    if not m:
        raise RenderError(f"size: expected WIDTHxHEIGHT in pixels, e.g. 640x360, got {text!r}")
    return int(m.group(1)), int(m.group(2))


def _check_out(out) -> tuple[Path, str]:
    path = Path(out)
    suffix = path.suffix.lower()
    if suffix not in VIDEO_SUFFIXES:
        raise RenderError(f"out: {str(path)!r} must end with one of {', '.join(VIDEO_SUFFIXES)}")
    if path.is_dir():
        raise RenderError(f"out: {str(path)!r} is a directory; give a file name")
    return path, suffix[1:]


def check_video_out(out, run_dir, *, flag: str = "--out", replaced: bool = False):
    """Check where the video ``out`` of ``run_dir`` goes, before anything is rendered (or
    run, with ``replaced``: ``run_dir`` is about to be written): a run directory's own
    video, or a file in a folder that is no output; a file rendezvous cannot prove it
    wrote, a symbolic link, a place elsewhere inside the run directory are refused
    (rendezvous.run.manifest). Returns the checked FileSlot."""
    from ..errors import OutputError
    from ..run.manifest import check_file_slot, resolve_out

    path, _ = _check_out(out)
    src, where = resolve_out(run_dir), resolve_out(path)
    if src in where.parents and where.parent != src:
        raise OutputError(f"{flag} {path}: is inside the run directory {run_dir}; its video "
                          f"goes into {run_dir} itself or outside it")
    return check_file_slot(path, kind="video", flag=flag,
                           replaced=run_dir if replaced else None)


def _check_video_size(size, n_cameras: int, kind: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in size)
    except (TypeError, ValueError):
        raise RenderError(f"size: must be (width, height) in pixels, got {size!r}") from None
    if w < 16 or h < 16:
        raise RenderError(f"size: width and height must be >= 16 pixels, got {w}x{h}")
    if kind == "mp4" and (w % 2 or h % 2):
        raise RenderError(f"size: H.264 (yuv420p) needs an even width and height, got {w}x{h}")
    if w * n_cameras > 8192 or h > 8192:
        raise RenderError(f"size: {w * n_cameras}x{h} (all panels) exceeds 8192 pixels per side")
    if w * n_cameras * h > MAX_FRAME_PIXELS:
        raise RenderError(f"size: {w * n_cameras}x{h} (all panels) is {w * n_cameras * h:,} "
                          f"pixels a frame; at most {MAX_FRAME_PIXELS:,} (3840x2160: rendering "
                          "holds about 70 bytes a pixel)")
    return w, h


def check_video_options(*, out, cameras=("overview",), size=None, fps=None, speed=None,
                        until="rendezvous", duration_s: float | None = None,
                        queue_frames: int = 6) -> tuple[tuple[int, int], float, float]:
    """Validate the options of :func:`render_video` before anything is run or rendered.

    Args:
      out, cameras, size, fps, speed, until, queue_frames: as :func:`render_video`
        (``size`` may be ``"WxH"``).
      duration_s: the longest record the video may show, s (a scenario's ``duration_s``):
        its frames are counted against :data:`~rendezvous.viz.plan.MAX_VIDEO_FRAMES`.

    Returns:
      ((width, height) of a panel, fps, speed), the defaults of the format filled in.

    Raises:
      RenderError: naming the option and its valid range.
    """
    _, kind = _check_out(out)
    defaults = GIF_DEFAULTS if kind == "gif" else DEFAULTS
    cameras = _check_cameras(cameras)
    if isinstance(size, str):
        size = parse_size(size)
    size = _check_video_size(defaults["size"] if size is None else size, len(cameras), kind)
    fps = defaults["fps"] if fps is None else fps
    speed = defaults["speed"] if speed is None else speed
    if isinstance(queue_frames, bool) or not isinstance(queue_frames, int) or not (
            1 <= queue_frames <= MAX_QUEUE_FRAMES):
        raise RenderError(f"queue_frames: must be an integer in [1, {MAX_QUEUE_FRAMES}], got "
                          f"{queue_frames!r}")
    if duration_s is not None:
        end = duration_s if until in ("rendezvous", "end") else min(duration_s, float(until))
        check_frames(end, fps=fps, speed=speed)
    else:
        check_frames(0.0, fps=fps, speed=speed)  # fps and speed
    return size, float(fps), float(speed)


def _check_cameras(cameras) -> list[str]:
    if isinstance(cameras, str):
        cameras = [c.strip() for c in cameras.split(",")]
    cameras = [str(c) for c in cameras if str(c)]
    if not cameras:
        raise RenderError("cameras: give at least one camera name")
    return cameras


# ----------------------------------------------------------------------------- encoder


class _Encoder:
    """An imageio-ffmpeg writer generator: ``write(frame)``, ``close()`` (idempotent)."""

    def __init__(self, path: Path, *, size: tuple[int, int], fps: float, kind: str,
                 palette: np.ndarray | None = None):
        import imageio_ffmpeg

        self.path = path
        self.size = size
        self._tmp = None
        self._gen = None
        if kind == "mp4":
            gen = imageio_ffmpeg.write_frames(
                str(path), size, fps=fps, codec="libx264", pix_fmt_in="rgb24",
                pix_fmt_out="yuv420p", quality=None, macro_block_size=1,
                ffmpeg_log_level="error",
                output_params=["-crf", str(_MP4_CRF), "-preset", _MP4_PRESET,
                               "-x264-params", _MP4_X264, "-movflags", "+faststart"])
        elif kind == "webm":  # VP9 on one thread: the same frames give the same bytes
            gen = imageio_ffmpeg.write_frames(
                str(path), size, fps=fps, codec="libvpx-vp9", pix_fmt_in="rgb24",
                pix_fmt_out="yuv420p", quality=None, macro_block_size=1,
                ffmpeg_log_level="error",
                output_params=["-b:v", "0", "-crf", str(_WEBM_CRF), "-deadline", "good",
                               "-cpu-used", "4", "-row-mt", "0", "-threads", "1",
                               "-fflags", "+bitexact", "-flags", "+bitexact"])
        else:
            from PIL import Image

            self._tmp = Path(tempfile.mkdtemp(prefix="rendezvous-gif-"))
            pal = self._tmp / "palette.png"
            if not re.fullmatch(r"[\w/.\-]+", str(pal)):
                raise RenderError(f"gif: temporary palette path {str(pal)!r} has characters "
                                  f"ffmpeg's filter syntax would need escaped")
            Image.fromarray(palette).save(pal)
            gen = imageio_ffmpeg.write_frames(
                str(path), size, fps=fps, codec="gif", pix_fmt_in="rgb24", pix_fmt_out="pal8",
                quality=None, macro_block_size=1, ffmpeg_log_level="error",
                output_params=["-vf", f"movie={pal}[p];[in][p]paletteuse=dither=bayer:"
                                      f"bayer_scale=4:diff_mode=rectangle", "-loop", "0"])
        try:
            gen.send(None)  # starts ffmpeg
        except (OSError, RuntimeError) as e:
            self.close()
            raise RenderError(f"cannot start ffmpeg (imageio-ffmpeg) for {path}: {e}") from e
        self._gen = gen
        proc = (gen.gi_frame.f_locals.get("p") if gen.gi_frame is not None else None)
        if proc is not None:
            lower_priority(proc.pid)

    def write(self, frame: np.ndarray) -> None:
        w, h = self.size
        if frame.shape != (h, w, 3) or frame.dtype != np.uint8:
            raise RenderError(f"frame: expected ({h}, {w}, 3) uint8, got {frame.shape} "
                              f"{frame.dtype}")
        try:
            self._gen.send(np.ascontiguousarray(frame))
        except OSError as e:  # imageio-ffmpeg reports a dead ffmpeg as OSError
            raise RenderError(f"ffmpeg stopped while writing {self.path}: {e}") from e

    def close(self) -> None:
        gen, self._gen = self._gen, None
        try:
            if gen is not None:
                gen.close()
        finally:
            if self._tmp is not None:
                shutil.rmtree(self._tmp, ignore_errors=True)
                self._tmp = None


def _gif_palette(sr: SceneRenderer) -> np.ndarray:
    """(16, 16, 3) uint8 palette from a few frames and the overlay colours."""
    from PIL import Image

    n = sr.plan.n_frames
    ks = sorted({min(n - 1, round(f * (n - 1))) for f in _GIF_PALETTE_FRAMES})
    frames = [sr.render(k) for k in ks]
    eps = sr.replay.nav.epsilon
    ramp = (edge_colour(np.linspace(eps, 1.0, 32), eps) * 255).astype(np.uint8)
    trails = (sr.replay.robot_colours()[:, :3] * 255).astype(np.uint8)
    swatch = np.concatenate([ramp, trails])
    strip = np.repeat(np.repeat(swatch[None], 8, axis=0), 8, axis=1)  # (8, 8 * m, 3)
    w = frames[0].shape[1]
    strip = np.asarray(Image.fromarray(strip).resize((w, 8 * max(1, len(swatch) // 4))))
    montage = Image.fromarray(np.concatenate(frames + [strip], axis=0))
    q = montage.quantize(colors=256, method=Image.Quantize.MEDIANCUT,
                         dither=Image.Dither.NONE)
    pal = np.array(q.getpalette()[: 3 * 256], dtype=np.uint8).reshape(-1, 3)
    used = len(np.unique(np.asarray(q)))
    pal = pal[:max(1, used)]
    pal = np.concatenate([pal, np.repeat(pal[-1:], 256 - len(pal), axis=0)])
    return pal.reshape(16, 16, 3)


# ----------------------------------------------------------------------------- pipeline


def _cpu_s() -> float:
    """CPU seconds of this process and of its children that have exited (ffmpeg)."""
    import resource

    me = resource.getrusage(resource.RUSAGE_SELF)
    ch = resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + ch.ru_utime + ch.ru_stime


class _Writer(threading.Thread):
    """Draws the HUD and feeds the encoder from a bounded queue (no GL here)."""

    _STOP = object()

    def __init__(self, sr: SceneRenderer, enc: _Encoder, *, maxsize: int, bar):
        super().__init__(name="rendezvous-video-writer", daemon=True)
        self.sr, self.enc, self.bar = sr, enc, bar
        self.q: queue.Queue = queue.Queue(maxsize=maxsize)
        self.written = 0
        self.error: BaseException | None = None

    def run(self) -> None:
        lower_priority()
        try:
            while True:
                item = self.q.get()
                if item is self._STOP:
                    break
                self.enc.write(self.sr.compose(item))
                self.written += 1
                if self.bar is not None:
                    self.bar.update(1)
        except BaseException as e:  # noqa: BLE001 - handed to the rendering thread
            self.error = e
        finally:
            try:
                self.enc.close()
            except BaseException as e:  # noqa: BLE001
                if self.error is None:
                    self.error = e

    def put(self, item) -> None:
        """Queue ``item``; raise the writer's error if it stopped."""
        while True:
            if self.error is not None:
                raise self.error
            if not self.is_alive():
                raise RenderError("video writer stopped unexpectedly")
            try:
                self.q.put(item, timeout=0.2)
                return
            except queue.Full:
                continue

    def finish(self) -> None:
        """Let the writer write what is queued, close ffmpeg, and wait for it."""
        while self.is_alive():
            try:
                self.q.put(self._STOP, timeout=0.2)
                break
            except queue.Full:
                continue
        self.join()


def render_video(
    run_dir: str | Path,
    out: str | Path,
    *,
    cameras: Sequence[str] | str = ("overview",),
    size: tuple[int, int] | None = None,
    fps: float | None = None,
    speed: float | None = None,
    style: Style | None = None,
    gl: str | None = None,
    progress: bool = False,
    on_frame: Callable[[int, float], None] | None = None,
    queue_frames: int = 6,
    max_frames: int | None = None,
    until="rendezvous",
    start: float | None = None,
) -> VideoResult:
    """Render the video of the run directory ``run_dir`` into ``out`` (.mp4 or .gif).

    Args:
      run_dir: a directory written by :func:`rendezvous.run.loop.run`.
      out: the video file; its suffix picks the format (``.mp4``: H.264, ``.gif``).
      cameras: one name or several (panels side by side, e.g. ``"overview,tracking"``);
        see :mod:`rendezvous.viz.renderer` for what each shows. Unknown names raise
        :class:`~rendezvous.errors.UnknownNameError` listing the valid ones.
      size: (width, height) of each panel, px; default 640x360 (GIF: 400x224).
        Even for MP4. The video is ``len(cameras) * width`` wide.
      fps: frames per second; default 30 (GIF: 10).
      speed: simulated seconds per video second; default 4 (GIF: 12).
      style: overlay and HUD look (:class:`rendezvous.viz.style.Style`).
      gl: required OpenGL backend ("egl", "osmesa"); None: the active one.
      progress: show a progress bar of the frames written
        (rendezvous.run.progress.progress_bar).
      on_frame: called as ``on_frame(k, t_k)`` on the rendering thread before
        frame k is rendered; an exception from it stops the video like Ctrl-C
        (what was rendered is kept).
      queue_frames: frames buffered between rendering and encoding (>= 1).
      max_frames: render only the first this many frames of the plan (None: all).
      until: where the video ends: ``"rendezvous"`` (default: 5 s of simulated time
        after the team gathered, the whole run when it never did), ``"end"`` (the
        whole run) or a simulated time, s (:func:`rendezvous.viz.plan.video_end_time`).
      start: the simulated time of the first frame, s (default: the first record; a
        clip of a few seconds, as ``rendezvous report`` makes them).

    Returns:
      A :class:`VideoResult`.

    Raises:
      RenderError: bad options, no GL context, ffmpeg failure.
      UnknownNameError: an unknown camera.
      Anything ``on_frame`` raises, or KeyboardInterrupt, after the partial video
      is closed, with a note giving the frames written.
    """
    t_start = time.perf_counter()
    from ..run.manifest import begin_file, end_file

    path, kind = _check_out(out)
    slot = check_video_out(path, run_dir, flag="out")
    cameras = _check_cameras(cameras)
    size, fps, speed = check_video_options(out=out, cameras=cameras, size=size, fps=fps,
                                           speed=speed, queue_frames=queue_frames)
    replay = RunReplay(run_dir)
    plan: FramePlan = replay.plan(fps=fps, speed=speed, until=until, start=start)
    n = plan.n_frames
    if max_frames is not None:
        if int(max_frames) < 1:
            raise RenderError(f"max_frames: must be >= 1, got {max_frames!r}")
        n = min(n, int(max_frames))
    w, h = size
    # ffmpeg writes a hidden file beside the video (an absolute path: never read as an
    # option), moved onto it at the end; both listed in the owner's manifest meanwhile
    temp = slot.path.with_name(f".{slot.path.name}.partial-{os.getpid()}{slot.path.suffix}")
    begin_file(slot, temp)
    written = False
    try:
        res = _render(replay, plan, temp, kind=kind, size=size, cameras=cameras, style=style,
                      gl=gl, progress=progress, on_frame=on_frame, queue_frames=queue_frames,
                      n=n, shown=path, t_start=t_start)
        written = True
    except BaseException as e:
        written = getattr(e, "_frames_written", 0) > 0
        raise
    finally:
        end_file(slot, temp, keep=written)
    return dataclasses.replace(res, path=path)


def _render(replay, plan, path: Path, *, kind, size, cameras, style, gl, progress, on_frame,
            queue_frames, n, shown: Path, t_start: float) -> VideoResult:
    """Render ``n`` frames of ``plan`` into the file ``path`` (the video ``shown``)."""
    w, h = size
    with SceneRenderer(replay, plan, width=w, height=h, cameras=cameras, style=style,
                       gl=gl) as sr:
        palette = _gif_palette(sr) if kind == "gif" else None
        enc = _Encoder(path, size=(w * len(cameras), h), fps=plan.fps, kind=kind,
                       palette=palette)
        bar = None
        if progress:
            from ..run.progress import progress_bar

            bar = progress_bar(total=n, unit="frame", desc=shown.name, leave=False)
        writer = _Writer(sr, enc, maxsize=int(queue_frames), bar=bar)
        writer.start()
        t_loop, cpu_loop = time.perf_counter(), _cpu_s()
        try:
            with sr.prefetch(n):  # overlays of the next frames computed meanwhile
                for k in range(n):
                    if on_frame is not None:
                        on_frame(k, float(plan.times[k]))
                    writer.put(sr.render_panels(k))
        except BaseException as e:
            writer.finish()
            if bar is not None:
                bar.close()
            e._frames_written = writer.written if writer.error is None else 0
            e.add_note(f"video: {writer.written} of {n} frames written to {shown} (playable); "
                       f"run data in {replay.run_dir} kept" if e._frames_written else
                       f"video: no video was written ({shown} is as it was); run data in "
                       f"{replay.run_dir} kept")
            raise
        writer.finish()
        if bar is not None:
            bar.close()
        if writer.error is not None:
            raise writer.error
        return VideoResult(path=path, run_dir=replay.run_dir, frames=writer.written,
                           frames_planned=n, size=(w * len(cameras), h), fps=plan.fps,
                           speed=plan.speed, wall_s=time.perf_counter() - t_start,
                           loop_s=time.perf_counter() - t_loop,
                           loop_cpu_s=_cpu_s() - cpu_loop, dropped_geoms=sr.dropped_geoms)
