"""The frame plan: which recorded sample each video frame shows (:func:`plan_frames`).

numpy only (no GL).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import RenderError, number_text

__all__ = ["FramePlan", "plan_frames", "video_end_time", "check_frames", "AFTER_RENDEZVOUS_S",
           "MAX_VIDEO_FRAMES"]

MAX_VIDEO_FRAMES = 100_000
"""The most frames of one video (55 min at 30 fps; the CPU renders about 20 a second)."""


@dataclass(frozen=True)
class FramePlan:
    """Which recorded sample each video frame shows.

    Frame k shows simulated time ``times[k] = t0 + k * speed / fps`` for
    k = 0 .. n - 1 with ``n = max(1, floor(duration * fps / speed + 1e-6))``,
    ``duration = end - t[0]`` (end: the last record, or an earlier end time); the state is the last
    recorded sample at or before that time (``sample[k]``). The video then lasts
    ``n / fps`` s = duration / speed (to within one frame).

    Attributes:
      fps: frames per second of the video.
      speed: simulated seconds per video second.
      times: (n,) simulated time of each frame, s.
      sample: (n,) index into the run's arrays.
    """

    fps: float
    speed: float
    times: np.ndarray
    sample: np.ndarray

    @property
    def n_frames(self) -> int:
        return len(self.times)

    @property
    def dt_s(self) -> float:
        """Simulated time between two frames, s."""
        return self.speed / self.fps


def _check_positive(field: str, value) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise RenderError(f"{field}: must be a number > 0, got {value!r}") from None
    except OverflowError:  # an int beyond the largest float
        raise RenderError(f"{field}: must be a finite number > 0, got "
                          f"{number_text(value)}") from None
    if not (math.isfinite(v) and v > 0):
        raise RenderError(f"{field}: must be a finite number > 0, got {value!r}")
    return v


AFTER_RENDEZVOUS_S = 5.0
"""A video ends this long (simulated) after the team gathered, by default."""


def video_end_time(t: np.ndarray, until, *, rendezvous_s: float | None) -> float:
    """The simulated time a video ends at, s.

    Args:
      t: (T,) recorded times, s.
      until: ``"rendezvous"`` (default of the videos: :data:`AFTER_RENDEZVOUS_S`
        after ``rendezvous_s``, or the end of the record when the team never
        gathered), ``"end"`` (the whole record) or a time in s (capped at the record).
      rendezvous_s: when the team gathered (metrics ``time_to_rendezvous_s``), or None.
    """
    t = np.asarray(t, dtype=float)
    last = float(t[-1])
    if until == "end":
        return last
    if until == "rendezvous":
        if rendezvous_s is None or not math.isfinite(float(rendezvous_s)):
            return last
        return min(last, float(rendezvous_s) + AFTER_RENDEZVOUS_S)
    end = _check_positive("until", until)
    if end <= float(t[0]):
        raise RenderError(f"until: must be after the first record (t = {float(t[0]):g} s), "
                          f"got {until!r}")
    return min(last, end)


def check_frames(duration_s: float, *, fps, speed) -> int:
    """The frames of a video of ``duration_s`` simulated seconds at ``fps`` and ``speed``
    (:class:`FramePlan`), counted before anything is allocated.

    Raises:
      RenderError: fps or speed not a finite number > 0, or more than
        :data:`MAX_VIDEO_FRAMES` frames (naming --fps, --speed and --until).
    """
    fps = _check_positive("fps", fps)
    speed = _check_positive("speed", speed)
    frames = max(0.0, float(duration_s)) * fps / speed + 1e-6
    if not frames <= MAX_VIDEO_FRAMES:  # (inf and NaN too)
        raise RenderError(f"frames: {float(duration_s):g} s simulated x fps {fps:g} / speed "
                          f"{speed:g} = {frames:.3g} frames; at most {MAX_VIDEO_FRAMES:,} "
                          "(lower --fps, raise --speed, or end earlier with --until)")
    return max(1, math.floor(frames))


def plan_frames(t: np.ndarray, *, fps: float, speed: float, end_s: float | None = None,
                start_s: float | None = None) -> FramePlan:
    """The :class:`FramePlan` of recorded times ``t`` (T,) s at ``fps`` and ``speed``,
    from ``start_s`` (default: the first record) up to ``end_s`` (default: the last
    record; :func:`video_end_time`), at most :data:`MAX_VIDEO_FRAMES` frames
    (:func:`check_frames`)."""
    fps = _check_positive("fps", fps)
    speed = _check_positive("speed", speed)
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or len(t) == 0:
        raise RenderError(f"t: must be a non-empty 1-D array of times, got shape {t.shape}")
    t0 = float(t[0]) if start_s is None else min(max(float(start_s), float(t[0])),
                                                  float(t[-1]))
    duration = float((t[-1] if end_s is None else min(float(end_s), t[-1])) - t0)
    n = check_frames(duration, fps=fps, speed=speed)
    times = t0 + np.arange(n) * (speed / fps)
    tol = 1e-9 * max(1.0, abs(float(t[-1])))
    sample = np.clip(np.searchsorted(t, times + tol, side="right") - 1, 0, len(t) - 1)
    return FramePlan(fps=fps, speed=speed, times=times, sample=sample.astype(np.int64))
