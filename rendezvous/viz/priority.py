"""Background priority of the helper threads and of the encoder (ffmpeg).

Used by :mod:`rendezvous.viz.renderer` (the overlay prefetch thread) and by
:mod:`rendezvous.viz.video` (the HUD thread and the ffmpeg process); it sits below
both so that neither imports the other back.
"""

from __future__ import annotations

import os
import threading

__all__ = ["BACKGROUND_NICE", "lower_priority"]


BACKGROUND_NICE = 10
"""Niceness increment of the encoder (ffmpeg) and of the HUD and overlay threads:
on a CPU renderer (llvmpipe) rendering is the bottleneck, and they run in its idle
time instead of competing with its rasterizer threads."""


def lower_priority(tid: int | None = None) -> None:
    """Raise the niceness of process or thread ``tid`` (default: the calling thread;
    on Linux niceness is per thread, and threads started later inherit it) by
    :data:`BACKGROUND_NICE`; silently nothing where the platform does not allow it.

    Not ``SCHED_IDLE``: under other load (a sweep on the same cores) an idle-class
    encoder would all but stop, and the bounded queues would stall the video."""
    try:
        if tid is None:
            tid = threading.get_native_id()
        now = os.getpriority(os.PRIO_PROCESS, tid)
        os.setpriority(os.PRIO_PROCESS, tid, min(19, now + BACKGROUND_NICE))
    except (AttributeError, OSError):
        pass
