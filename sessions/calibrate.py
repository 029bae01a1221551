"""The calibration procedures that read or write a session file; the maths is calib's.

    run_tare(TareJob)              calib.tare_job.run_tare, plus rest frames from a session (.h5)
    run_time_sync(SyncJob)         glove <-> camera offset/drift of a session (calib.time_sync),
                                   optionally stored in it and/or written as a time-offset file
    run_extrinsics(ExtrinsicsJob)  calib.extrinsics_job.run_extrinsics, plus storing the result
                                   (or an existing file) in a finished session

``capture calibrate`` and the GUI's calibration tab call these with the same config objects,
so the CLI and the GUI produce the same files from the same input.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from calib.extrinsics_job import ExtrinsicsJob
from calib.extrinsics_job import run_extrinsics as _estimate_extrinsics
from calib.files import Extrinsics, TimeOffset
from calib.jobs import check_positive, check_writable
from calib.tare import TareError
from calib.tare_job import TareJob, TareOutcome
from calib.tare_job import run_tare as _tare_frames
from calib.time_sync import SyncError, SyncResult, sync_streams
from drivers.errors import CalibrationError, SessionFormatError
from drivers.pointcloud import depth_to_points

from .edit import set_extrinsics
from .format import PARTIAL_SUFFIX
from .reader import Session, open_session, set_time_offset
from .sources import open_camera

__all__ = ["SyncJob", "SyncOutcome", "run_tare", "run_time_sync", "run_extrinsics",
           "session_rest_frames", "session_sync_streams", "check_session_writable"]

SESSION_SUFFIX = ".h5"


# ---- tare ------------------------------------------------------------------------------------------
def session_rest_frames(path: str | os.PathLike, start_s: float, seconds: float) -> np.ndarray:
    """Raw glove frames (N, 24, 48) of a session between ``start_s`` and ``start_s + seconds``
    (seconds from its first glove frame, host clock)."""
    with open_session(path) as s:
        g = s.glove
        if g is None or not len(g):
            raise TareError(f"{path}: the session has no glove frames")
        t = (np.asarray(g.t_host_ns, dtype=np.int64) - int(g.t_host_ns[0])) / 1e9
        period = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
        length = float(t[-1]) + period
        if start_s + seconds > length + 1e-6:     # else the rest window runs into the grasp
            raise TareError(f"{path}: its glove stream is {length:.2f} s long; --start {start_s:g} "
                            f"+ --seconds {seconds:g} ask for frames up to {start_s + seconds:g} s")
        sel = np.flatnonzero((t >= start_s) & (t < start_s + seconds))
        if not len(sel):
            raise TareError(f"{path}: no glove frames between {start_s:g} s and "
                            f"{start_s + seconds:g} s")
        return np.asarray(g.raw(slice(int(sel[0]), int(sel[-1]) + 1)))


def run_tare(job: TareJob, glove=None, progress: Callable[[float], None] | None = None,
             cancelled: Callable[[], bool] | None = None) -> TareOutcome:
    """The tare procedure for every front end: a session recording is read here, a glove or a
    frames file by ``calib.tare_job.run_tare``."""
    frames = None
    from drivers.fileio import HDF5_FILE, file_format

    # a session by its name or its content (an interrupted recording's .h5.partial)
    if job.recording and (Path(job.recording).suffix.lower() == SESSION_SUFFIX or
                          file_format(job.recording) == HDF5_FILE):
        frames = session_rest_frames(job.recording, job.start_s, job.seconds)
    return _tare_frames(job, glove=glove, frames=frames, progress=progress, cancelled=cancelled)


# ---- time sync ---------------------------------------------------------------------------------
@dataclass
class SyncJob:
    """Estimate a session's glove -> camera time offset (and drift) from its tap/press events.

    extrinsics: camera -> world for the camera's points (an Extrinsics or a file; None: the
    session's stored extrinsics, else a table-plane fit of its first camera frame).
    max_lag_s: largest offset searched; contact_m: hand-to-table distance that counts as contact.
    write: store the estimate in the session; out: also write a time-offset file."""

    session: str | os.PathLike
    write: bool = False
    out: str | None = None
    extrinsics: Extrinsics | str | os.PathLike | None = None
    max_lag_s: float = 1.0
    contact_m: float = 0.005
    source: str = "calibrate sync"

    def __post_init__(self) -> None:
        self.session = os.fspath(self.session)
        if not Path(self.session).is_file():
            raise SyncError(f"{self.session}: no such session file")
        if self.out is not None:
            check_writable(self.out, inputs=(self.session, self.extrinsics))
        try:
            check_positive(self.max_lag_s, "--max-lag")
            check_positive(self.contact_m, "--contact-mm")
        except CalibrationError:
            raise SyncError("--max-lag and --contact-mm must be > 0") from None
        if self.extrinsics is not None and not isinstance(self.extrinsics, Extrinsics):
            self.extrinsics = Extrinsics.load(self.extrinsics)


@dataclass
class SyncOutcome:
    """The estimate (times in seconds from the session's first glove frame, its t_ref) and the
    time-offset document built from it (written when the job has ``out``)."""

    result: SyncResult
    time_offset: TimeOffset

    def report(self) -> str:
        r = self.result
        return (f"offset {1000 * r.offset_s:+.1f} ms (added to glove times), drift "
                f"{r.drift_ppm:+.1f} ppm, correlation {r.peak:.2f}, {r.n_events} glove events")


def session_sync_streams(session: Session, stride: int = 2, max_points: int = 20000):
    """(t_glove_s, total force per glove frame, t_camera_s, camera clouds (camera frame, m),
    t0_ns) of an open session; times in seconds from its first glove frame. Depth frames are
    subsampled by ``stride``; clouds above ``max_points`` are subsampled (fixed seed).

    The clouds are a generator that reads one camera frame from the file at a time, while the
    session is open: ``calib.time_sync.sync_streams`` reduces each to one height as it comes,
    so a 30-minute session syncs in bounded memory (``list(clouds)`` gives them all at once)."""
    g, c = session.glove, session.camera
    if g is None or not len(g):
        raise SyncError("the session has no glove frames")
    if c is None or not len(c):
        raise SyncError("the session has no camera frames")
    tg_ns = np.asarray(g.t_host_ns, dtype=np.int64)
    tc_ns = np.asarray(c.t_host_ns, dtype=np.int64)
    t0 = int(tg_ns[0])
    total = np.zeros(len(g))
    for start in range(0, len(g), 1024):     # chunks: a long session's forces do not fit in memory
        stop = min(len(g), start + 1024)
        total[start:stop] = g.force(slice(start, stop)).reshape(stop - start, -1).sum(axis=1)
    rng = np.random.default_rng(0)

    def cloud(i: int) -> np.ndarray:
        if c.kind == "depth":
            d = np.asarray(c.depth(i))[::stride, ::stride]
            pts = depth_to_points(d, c.intrinsics.scaled(d.shape[1], d.shape[0]))
        else:
            pts = np.asarray(c.points(i), dtype=np.float64)
        if len(pts) > max_points:
            pts = pts[rng.choice(len(pts), max_points, replace=False)]
        return np.asarray(pts, dtype=np.float64)

    clouds = (cloud(i) for i in range(len(c)))
    return (tg_ns - t0) / 1e9, total, (tc_ns - t0) / 1e9, clouds, t0


def run_time_sync(job: SyncJob) -> SyncOutcome:
    """Estimate, then store it in the session (``job.write``) and/or write ``job.out``."""
    with open_session(job.session) as s:
        extrinsics = job.extrinsics if job.extrinsics is not None else s.extrinsics
        tg, total, tc, clouds, t0 = session_sync_streams(s)
        # streamed: the clouds are read from the open file one frame at a time
        res = sync_streams(tg, total, tc, clouds, extrinsics, job.contact_m, job.max_lag_s)
    res.t_ref_ns = int(t0) + int(round(res.t_ref_s * 1e9))
    doc = TimeOffset(res.offset_ns, res.drift_ppm, res.t_ref_ns, "xcorr",
                     {"correlation": res.peak, "events": res.n_events},
                     [list(e) for e in res.events], source=str(job.session),
                     meta={"t_ref": "first glove frame of the session"})
    if job.write:
        set_time_offset(job.session, res.offset_ns, res.drift_ppm, source=job.source)
    if job.out:
        doc.save(job.out)
    return SyncOutcome(res, doc)


# ---- extrinsics ---------------------------------------------------------------------------------
def check_session_writable(path: str | os.PathLike) -> None:
    """Refuse (one line) a session that extrinsics cannot be stored into, before a camera is
    opened or a file written; ``sessions.set_extrinsics`` checks again when it writes."""
    p = Path(path)
    if p.name.endswith(PARTIAL_SUFFIX):
        raise SessionFormatError(f"--write {p}: a recording in progress or interrupted (.partial); "
                                 f"wait for it to finish or repair it ('capture validate --repair')")
    if not p.is_file():
        raise SessionFormatError(f"--write {p}: no such session file")
    try:
        with Session(p) as s:
            state, cam = s.state, s.camera is not None
    except SessionFormatError as e:
        raise SessionFormatError(f"--write: {e}") from None
    if state == "recording":
        raise SessionFormatError(f"--write {p}: still being recorded or interrupted; repair it "
                                 f"first ('capture validate --repair')")
    if not cam:
        raise SessionFormatError(f"--write {p}: the session has no camera stream")


def run_extrinsics(job: ExtrinsicsJob) -> Extrinsics:
    """Estimate (``calib.extrinsics_job``) or load (``from_file``) the extrinsics, then store
    them in ``job.write`` when given (replacing any stored before)."""
    if job.write:
        check_session_writable(job.write)
    if job.from_file:
        try:
            ext = Extrinsics.load(job.from_file)
        except CalibrationError as e:
            raise CalibrationError(f"--from-file {job.from_file}: {e}") from None
        source = f"capture calibrate extrinsics --from-file {os.path.abspath(job.from_file)}"
    else:
        ext = _estimate_extrinsics(job, camera_opener=open_camera)
        source = f"capture calibrate extrinsics (--out {os.path.abspath(job.out)})" if job.out \
            else f"capture calibrate extrinsics {job.source}"
    if job.write:
        set_extrinsics(job.write, ext, source=source)
    return ext
