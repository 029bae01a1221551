"""Replay a recorded session (or a HOT sequence) behind the real device interface.

- ``ReplayCamera``: a session's depth images / point clouds at a chosen rate or the session's
  own timing; a HOT sequence directory as ``drivers.replay.HotReplayCamera`` does.
- ``ReplayGlove``: a session's raw counts; a HOT sequence's forces through the inverse
  calibration as ``drivers.replay.HotReplayGlove`` does.

These are the devices behind the ``replay:PATH`` source spec (``sessions.sources``). They live
here, not in ``drivers``, because reading a session needs ``sessions.reader``. Configs:
``drivers.replay.ReplayCameraConfig`` / ``ReplayGloveConfig``. Frames get fresh host times
(time.monotonic_ns() at publication); ``t_device_ns`` is the frame's recorded device time.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from drivers.camera import DepthFrame, PointFrame
from drivers.device import DeviceNotFound
from drivers.glove import GloveFrame
from drivers.replay import HotReplayCamera, HotReplayGlove

from .format import SessionFormatError, sniff
from .reader import Session


class _SessionSource:
    """Mixin: serve the ``stream`` ("glove" or "camera") of a session file."""

    stream = ""
    _session: Session | None = None

    def _open_file(self, path: Path) -> None:
        try:
            sniff(path)
        except SessionFormatError:
            raise DeviceNotFound(f"replay source {path} is neither a session file nor a HOT "
                                 f"directory") from None
        s = Session(path)
        st = getattr(s, self.stream)
        if st is None or not len(st):
            s.close()
            raise DeviceNotFound(f"session {path} holds no {self.stream} frames")
        self._session = s
        self._n = len(st)
        self._times_ns = st.t_host_ns

    def _close(self) -> None:
        s, self._session = self._session, None
        if s is not None:
            s.close()

    def _source_type(self) -> str:
        return "session" if self._session is not None else "hot"


class ReplayCamera(_SessionSource, HotReplayCamera):
    """Depth/point frames from a session file or a HOT sequence directory.

    rate_hz: publication rate (None: a session's recorded timing; 30 fps for HOT). HOT point
    clouds are float32 PointFrames in the HOT normalised frame; sessions serve what they hold.
    """

    stream = "camera"

    def _frame(self, i: int, t_host_ns: int, seq: int):
        if self._session is None:
            return super()._frame(i, t_host_ns, seq)
        fr = self._session.camera.frame(i)
        if isinstance(fr, DepthFrame):
            return DepthFrame(fr.depth, fr.intrinsics, t_host_ns, fr.t_device_ns, seq)
        return PointFrame(np.asarray(fr.points, dtype=np.float32), t_host_ns, fr.t_device_ns, seq,
                          fr.frame)


class ReplayGlove(_SessionSource, HotReplayGlove):
    """Glove frames from a session's raw counts, or from a HOT sequence's ``force`` (through the
    inverse calibration, times ``force_scale``). rate_hz None: a session's recorded timing
    (40 Hz for HOT)."""

    stream = "glove"

    def _frame(self, i: int, t_host_ns: int, seq: int) -> GloveFrame:
        if self._session is None:
            return super()._frame(i, t_host_ns, seq)
        return GloveFrame(np.array(self._session.glove.raw(i), dtype=np.uint16), t_host_ns, seq)
