"""The recorder's settings and its status snapshot (plain data, no behaviour beyond a line).

``RecorderConfig`` is stored verbatim in every session's ``config`` attribute (key
``recorder``); its field names are part of the session format and do not change.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field

from .writer import WriterConfig


LIVE_READER_FLUSH_INTERVAL_S = 0.1
"""Flush cadence of a recording that is followed live (the GUI's near-live reconstruction): a
reader sees new frames only after a flush, so the default 0.25 s would cap it at 4 frames/s."""


@dataclass
class RecorderConfig:
    """Recorder settings (stored in the session's config attribute). Times in seconds."""

    flush_interval_s: float = 0.25     # <= 1 s: at most this (+ one write batch) is lost in a crash
    write_interval_s: float = 0.1      # batch frames this long before writing
    first_frame_timeout_s: float = 5.0  # wait this long for the camera's first frame
    reconnect_interval_s: float = 1.0
    max_pending_camera: int = 256      # camera frames queued for the writer before dropping
    max_pending_glove: int = 20000
    time_offset_ns: int = 0            # used only for the live skew figure
    duration_s: float | None = None    # stop by itself after this long (None: until stop())
    disk_reserve_bytes: int | None = None   # stop cleanly when less is free; None: 4 MB + 2 s of data
    writer: WriterConfig = field(default_factory=WriterConfig)


@dataclass
class StreamStatus:
    frames: int = 0            # frames written to the file
    received: int = 0          # frames received from the device
    rate_hz: float = 0.0
    dropped: int = 0           # frames lost, each once: the sum of ``lost``
    gaps: int = 0              # gap events (sequence jumps not explained by counted drops)
    state: str = "-"           # the device's state, or ended | failed
    lost: dict = field(default_factory=dict)   # frames lost per cause (record_streams.LOSS_CAUSES)
    not_recorded: int = 0      # received but not storable (camera missed the first-frame timeout)
    note: str | None = None    # why, when something is wrong with this stream


@dataclass
class RecorderStatus:
    state: str                         # idle | starting | recording | stopping | stopped | failed
    path: str                          # file being written (``.partial`` while recording)
    final_path: str
    elapsed_s: float
    file_bytes: int
    streams: dict[str, StreamStatus]
    skew_ms: float | None              # latest camera frame vs nearest glove frame
    max_skew_ms: float | None
    events: int
    error: str | None

    def to_dict(self) -> dict:
        return asdict(self)

    def line(self) -> str:
        """One human line: elapsed, per-stream rate/frames/drops, skew, size."""
        m, s = divmod(int(self.elapsed_s), 60)
        parts = [f"{self.state} {m:02d}:{s:02d}"]
        for name, st in self.streams.items():
            unit = "Hz" if name == "glove" else "fps"
            parts.append(f"{name} {st.rate_hz:5.1f} {unit} {st.frames} fr {st.dropped} drop"
                         + ("" if st.state in ("streaming", "-") else f" [{st.state}]")
                         + (f" [{st.note}]" if st.note else ""))
        if self.skew_ms is not None:
            parts.append(f"skew {self.skew_ms:+.1f} ms")
        parts.append(f"{self.file_bytes / 1e6:.1f} MB")
        if self.error:
            parts.append(f"ERROR: {self.error}")
        return " | ".join(parts)
