"""The devices a calibration job opens, and reading rest frames from a started glove.

Every calibration procedure builds its devices here and nowhere else, from the table of source
specs (``drivers.sources``). That table serves the drivers' own devices; a caller one layer up
passes ``sessions.sources.open_camera`` as ``opener`` so that ``replay:SESSION.h5`` works too. ``emulated`` is the virtual
calibration bench (``calib.bench``: a virtual glove on a pty whose automatic operator applies the
requested loads), not the plain virtual glove: a calibration needs a glove that obeys the plan.
"""
from __future__ import annotations

import time
from typing import Callable

import numpy as np

from drivers import sources as _sources
from drivers.errors import DeviceError

from .bench import open_bench_glove
from .tare import TareError, record_frames

DEFAULT_BAUD = 921600
SETTLE_AFTER_OPEN_S = 0.1
"""Pause after starting a glove before its frames count (the first frames of a fresh serial
link can be a partial packet away from the stream)."""


def open_glove(spec: str, baud: int = DEFAULT_BAUD):
    """A started glove device for a port path, a pyserial URL or ``emulated`` (the bench)."""
    if spec == "emulated":
        dev = open_bench_glove()
    else:
        dev = _sources.open_glove(spec, baudrate=baud)
    dev.start()
    time.sleep(SETTLE_AFTER_OPEN_S)
    return dev


def open_camera(spec: str, frames: int, opener: Callable[..., object] = _sources.open_camera):
    """A camera device (not started) for ``spec`` (oak[:ID] | replay:PATH | synthetic), to read
    ``frames`` frames from; None for 'none'. ``opener(spec, **kw)`` builds it from the table."""
    # the synthetic camera pre-renders a cycle of images: only as many as we read
    kw = {"cycle": frames} if spec.startswith("synthetic") else {}
    return opener(spec, **kw)


def collect_frames(glove, seconds: float, progress: Callable[[float], None] | None = None,
                   cancelled: Callable[[], bool] | None = None,
                   chunk_s: float = 0.25) -> np.ndarray:
    """Raw frames (N, 24, 48) uint16 that a started glove delivers during the next ``seconds``
    (frames queued before the call are dropped). ``progress(fraction)`` is called after each
    ``chunk_s`` of recording; ``cancelled()`` true stops with a TareError."""
    glove.read_available()       # only frames from now on
    if getattr(glove, "error", None) is not None:
        raise DeviceError(str(glove.error))
    if progress is None and cancelled is None:
        return record_frames(glove, seconds)
    chunks, done = [], 0.0
    while done < seconds - 1e-9:
        if cancelled is not None and cancelled():
            raise TareError("cancelled")
        dt = min(chunk_s, seconds - done)
        chunks.append(record_frames(glove, dt))
        done += dt
        if progress is not None:
            progress(done / seconds)
    return np.concatenate(chunks)
