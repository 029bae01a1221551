"""The taxel tare as one procedure: rest frames (from a glove or a recording) -> a calibration
with the baseline, the taxel mask and optionally drift tracking.

``capture calibrate tare`` and the GUI's calibration tab both build a ``TareJob`` and call
``run_tare`` (through ``sessions.calibrate.run_tare``, which also reads session recordings), so
they use the same base rest levels, drift settings and source string and cannot diverge.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from drivers.fileio import atomic_write
from drivers.glove_convert import GloveCalibration
from drivers.glove_layout import GloveLayout, default_layout

from .devices import DEFAULT_BAUD, collect_frames, open_glove
from .drift import DriftConfig, enable_drift
from .force_fit import load_steps_file
from .jobs import check_positive, check_writable, resolve_base
from .tare import TareConfig, TareError, TareResult, compute_tare

FRAMES_SUFFIX = ".npz"


@dataclass
class TareJob:
    """What a tare reads, starts from and writes.

    glove: port path, pyserial URL or ``emulated`` (the calibration bench); the frames of the
      next ``seconds`` seconds. recording: instead, a frames file (.npz from ``--save-frames``
      or ``calibrate force --save-recording``: its load-0 steps) or a session (.h5: its glove
      frames from ``start_s`` to ``start_s + seconds``, seconds from its first glove frame).
      A job names exactly one of the two; with a device already open (the GUI's connected
      glove) ``glove`` is its spec, for the record.
    base: the calibration whose curves are kept and whose rest levels (each curve's b) judge
      dead taxels; a GloveCalibration, a file, or None for the built-in table.
    drift: store drift-tracker settings (``drift_config``, default ``DriftConfig()``) so that
      sessions recorded with the calibration track each region's baseline while unloaded.
    out: calibration file to write (None: write nothing, e.g. the GUI applies it in memory).
    save_frames: also keep the rest frames (.npz, readable back as ``recording``).
    """

    glove: str | None = None
    recording: str | None = None
    seconds: float = 3.0
    start_s: float = 0.0
    baud: int = DEFAULT_BAUD
    base: GloveCalibration | str | os.PathLike | None = None
    drift: bool = False
    drift_config: DriftConfig | None = None
    out: str | None = None
    save_frames: str | None = None
    config: TareConfig = field(default_factory=TareConfig)

    def __post_init__(self) -> None:
        if bool(self.glove) == bool(self.recording):
            raise TareError("tare: give a glove (--glove PORT|emulated) or a recording "
                            "(--from FILE), not both or neither")
        self.seconds = check_positive(self.seconds, "--seconds")
        self.start_s = check_positive(self.start_s, "--start", strict=False)
        if self.recording is not None:
            self.recording = os.fspath(self.recording)
            if not Path(self.recording).is_file():
                raise TareError(f"--from {self.recording}: no such file")
        for path in (self.out, self.save_frames):
            if path is not None:
                check_writable(path, inputs=(self.recording,))
        if self.out is not None and self.save_frames is not None and \
                os.path.abspath(self.out) == os.path.abspath(self.save_frames):
            raise TareError(f"--out and --save-frames are both {self.out}: name two files")
        self.base = resolve_base(self.base)

    @property
    def source(self) -> str:
        """The command that reproduces this tare (recorded in the calibration's ``source``)."""
        if self.recording:
            return f"capture calibrate tare --from {self.recording}"
        return f"capture calibrate tare --glove {self.glove}"

    @property
    def reads_frames_file(self) -> bool:
        return bool(self.recording) and Path(self.recording).suffix.lower() == FRAMES_SUFFIX


@dataclass
class TareOutcome:
    """The tare's result (baseline, noise, mask, reasons), the calibration built from it and
    the rest frames (N, 24, 48) raw counts it used."""

    result: TareResult
    calibration: GloveCalibration
    frames: np.ndarray

    def report(self) -> list[str]:
        """The lines a front end prints: the summary, then one per masked taxel."""
        lines = [self.result.summary()]
        lines += [f"  masked ({r:2d}, {c:2d}) {why}"
                  for (r, c), why in sorted(self.result.reasons.items())]
        return lines


def read_frames_file(path: str) -> np.ndarray:
    """Rest frames (N, 24, 48) of a frames file: every load-0 step of a load recording."""
    rest = [np.asarray(s.raw) for s in load_steps_file(path) if s.load == 0]
    if not rest:
        raise TareError(f"{path}: no rest frames (a step with load 0) to tare from")
    return np.concatenate(rest)


def run_tare(job: TareJob, glove=None, frames: np.ndarray | None = None,
             progress: Callable[[float], None] | None = None,
             cancelled: Callable[[], bool] | None = None,
             layout: GloveLayout | None = None) -> TareOutcome:
    """Run a tare job and write its files.

    Frames come from ``frames`` when given (a recording another layer read), else from the
    job's frames file, else from ``glove`` (a started device, left open) or a device opened for
    ``job.glove`` (closed afterwards). ``progress``/``cancelled`` follow the device recording
    (``calib.devices.collect_frames``)."""
    if frames is None:
        if job.recording:
            if not job.reads_frames_file:
                raise TareError(f"--from {job.recording}: neither a frames file ({FRAMES_SUFFIX}) "
                                f"nor a session (.h5)")
            frames = read_frames_file(job.recording)
        elif glove is not None:
            frames = collect_frames(glove, job.seconds, progress, cancelled)
        else:
            dev = open_glove(job.glove, job.baud)
            try:
                frames = collect_frames(dev, job.seconds, progress, cancelled)
            finally:
                dev.close()
    frames = np.asarray(frames)
    res = compute_tare(frames, layout or default_layout(), job.config, calib=job.base)
    calib = res.apply(job.base)
    calib.source = job.source
    if job.drift:
        enable_drift(calib, job.drift_config)
    if job.save_frames:
        atomic_write(job.save_frames, lambda f: np.savez_compressed(f, raw=frames, load=np.array(0.0)))
    if job.out:
        calib.save(job.out)
    return TareOutcome(res, calib, frames)
