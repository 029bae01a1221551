"""The pipeline: network tracking over a session's frames in order, then DF-Field refinement of
each frame's hand against that frame's predicted object with the session's forces, written
frame by frame to ``S.recon.h5`` (sessions.reconstruction).

Offline (``reconstruct_session``): frames are tracked one by one (the tracker caches the
previous frame's features), and every ``chunk`` frames the chunk is refined in one batched
optimisation (``recon.force_opt.refine``; frames are independent, so a batch equals refining
them one by one) and appended. Near-live (``Reconstructor.frame``): one frame at a time with
``StreamingRefiner``. Both assemble a frame the same way (``_assemble``).

The network's hand is posed in the hand model's own frame (``convention="model"``: world =
model(pose) + trans), in the frame the points come in (world, or camera without extrinsics).
"""
from __future__ import annotations

import hashlib
import logging
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, Literal, get_args

import numpy as np

from drivers.errors import SessionFormatError, first_line
from sessions.reconstruction import (ENERGIES, FrameRecord, HandFrame, ReconstructionWriter,
                                     identity_mismatch, open_reconstruction, result_path,
                                     source_identity)

from .config import ReconstructConfig, refine_that_runs
from .frames import SessionFrames

log = logging.getLogger(__name__)

__all__ = ["Model", "load_model", "Reconstructor", "FrameResult", "ReconstructSummary",
           "reconstruct_session", "result_path"]


# ---- the model ---------------------------------------------------------------------------------
def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


@dataclass
class Model:
    """A loaded tracking net (``tracker``), the optimiser's view of its hand (``hand``) and the
    checkpoint's identity (``info``: path, sha256, net config, meta), stored with each result."""

    tracker: object
    hand: object
    info: dict

    @property
    def n_taxels(self) -> int:
        return int(self.tracker.hand.n_taxels)


def load_model(path: str | Path | None = None, config: ReconstructConfig | None = None) -> Model:
    """Load the checkpoint at ``path`` (None: the shipped one). FileNotFoundError (one line)
    when there is none; ValueError for a file that is not a vitam-net checkpoint."""
    from recon.force_hand import HotHandForward
    from recon.net.checkpoint import read_header
    from recon.net.tracker import SHIPPED, load

    cfg = config or ReconstructConfig()
    p = Path(path) if path is not None else SHIPPED
    if path is None and not p.is_file():
        raise FileNotFoundError(f"no trained tracking-net checkpoint is shipped yet ({p}); "
                                f"give one with --model PATH")
    head = read_header(p)           # missing, a directory, foreign or damaged: one line
    tracker = load(p, mesh_resolution=cfg.mesh_resolution, ik_iterations=cfg.ik_iterations,
                   turns=cfg.turns)
    hand = HotHandForward(tracker.hand, convention="model")
    info = {"path": str(p.resolve()), "sha256": _sha256(p), "config": head["config"].to_dict(),
            "meta": head["meta"], "version": head["version"]}
    return Model(tracker, hand, info)


# ---- one frame ---------------------------------------------------------------------------------
@dataclass
class FrameResult(FrameRecord):
    """One reconstructed frame: what the writer stores (a FrameRecord, placed in the session
    by ``record``) plus the raw network prediction (``prediction``,
    recon.net.tracker.FramePrediction)."""

    prediction: object = None

    def record(self, camera_index: int = -1, glove_index: int = -1, skew_ms: float = float("nan"),
               timestamp_s: float = float("nan")) -> FrameRecord:
        """The stored part, with the frame's source indices (cameras, glove), skew (ms) and
        session time (s)."""
        d = {k: getattr(self, k) for k in FrameRecord.__dataclass_fields__}
        d.update(camera_index=camera_index, glove_index=glove_index, skew_ms=skew_ms,
                 timestamp_s=timestamp_s)
        return FrameRecord(**d)


def _posed(model: Model, pose: np.ndarray, trans: np.ndarray):
    """(joints (B, 21, 3), vertices (B, V, 3), taxels (B, T, 3)) metres."""
    import torch
    j, v = model.hand.posed(pose, trans)
    h = model.tracker.hand
    with torch.no_grad():
        tx = h.forward(torch.as_tensor(np.asarray(pose).reshape(-1, 48), dtype=h.dtype),
                       torch.as_tensor(np.asarray(trans).reshape(-1, 3), dtype=h.dtype),
                       with_mesh=False).taxels
    return j, v, tx.numpy().astype(np.float64)


def _assemble(model: Model, preds: list, pose_r: np.ndarray, trans_r: np.ndarray,
              diag: dict | None, refine_ms: np.ndarray, taxel_forces: list) -> list[FrameResult]:
    """FrameResults of B frames from the predictions and the refined pose/translation."""
    p0 = np.stack([np.asarray(p.pose, np.float64) for p in preds])
    t0 = np.stack([np.asarray(p.trans, np.float64) for p in preds])
    jn, vn, txn = _posed(model, p0, t0)
    jr, vr, txr = _posed(model, pose_r, trans_r)
    out = []
    zero = np.zeros(10)
    for b, p in enumerate(preds):
        en = {k: float(diag[k][b]) if diag is not None else float("nan") for k in ENERGIES}
        out.append(FrameResult(
            net=HandFrame(p0[b], t0[b], zero, jn[b], vn[b]),
            refined=HandFrame(pose_r[b], trans_r[b], zero, jr[b], vr[b]),
            object_vertices=np.asarray(p.mesh_vertices, np.float32),
            object_faces=np.asarray(p.mesh_faces, np.int32),
            contact=np.asarray(p.contact, bool).reshape(-1), taxels_net=txn[b], taxels_refined=txr[b],
            forces=taxel_forces[b], energies=en,
            pairs=int(diag["pairs"][b]) if diag is not None else 0,
            iterations=int(diag["iterations"][b]) if diag is not None else 0,
            net_ms=float(p.timings.get("total", float("nan"))), refine_ms=float(refine_ms[b]),
            prediction=p))
    return out


def fit_chunk(model: Model, preds: list, clouds: list | None, config: ReconstructConfig
              ) -> tuple[np.ndarray, np.ndarray, float]:
    """The refinement's first step: B network hands fitted to their frames' clouds
    (recon.cloud_fit; the network's hands as they are when it is off or there are no clouds).
    Returns pose (B, 48), trans (B, 3) m and the ms per frame it took."""
    pose = np.stack([np.asarray(p.pose, np.float64) for p in preds])
    trans = np.stack([np.asarray(p.trans, np.float64) for p in preds])
    if clouds is None or not config.fits_cloud():
        return pose, trans, 0.0
    from recon.cloud_fit import fit_to_cloud
    objs = [(p.mesh_vertices, p.mesh_faces) for p in preds]
    r = fit_to_cloud(model.hand, pose, trans, clouds, objs, config.cloud_fit_config())
    return r.pose, r.trans, r.ms_per_frame


def refine_chunk(model: Model, preds: list, forces: list, mode: str, config: ReconstructConfig,
                 layout=None, clouds: list | None = None) -> list[FrameResult]:
    """Refine B tracked frames in one batch: the cloud fit (``clouds``: each frame's input
    points, m), then the force-aware optimisation (frames whose predicted mesh is empty keep
    the fitted hand, with NaN energies). ``forces``: per frame (24, 48) or None."""
    from recon.force_opt import ObjectBatch, refine
    from drivers.glove_layout import default_layout

    lay = layout or default_layout()
    B = len(preds)
    pose, trans, fit_ms = fit_chunk(model, preds, clouds, config)
    ok = [b for b, p in enumerate(preds) if len(p.mesh_faces) and len(p.mesh_vertices)]
    diag = {k: np.full(B, np.nan) for k in ENERGIES}
    diag["pairs"] = np.zeros(B)
    diag["iterations"] = np.zeros(B)
    refine_ms = np.full(B, fit_ms)
    if ok:
        cfg = config.force_opt_config(mode)
        objs = ObjectBatch([preds[b].mesh_vertices for b in ok], [preds[b].mesh_faces for b in ok])
        f = None
        if mode == "tactile":
            f = np.stack([forces[b] for b in ok])
        res = refine(model.hand, pose[ok], trans[ok], objs, f, cfg, layout=lay)
        pose[ok], trans[ok] = res.pose, res.trans
        for k in diag:
            diag[k][ok] = res.diagnostics[k]
        refine_ms[ok] += res.ms_per_frame
    tf = [None if fo is None else lay.gather(np.asarray(fo, np.float64)[None])[0] for fo in forces]
    return _assemble(model, preds, pose, trans, diag, refine_ms, tf)


class Reconstructor:
    """Per-frame reconstruction for near-live use: ``reset()``, then ``frame(points, forces)``
    for each new frame (network step + streaming refinement of that frame)."""

    def __init__(self, config: ReconstructConfig | None = None, tracker=None,
                 model: Model | None = None) -> None:
        from recon.force_opt import StreamingRefiner, warm_up
        self.config = config or ReconstructConfig()
        if model is None:
            if tracker is not None:
                from recon.force_hand import HotHandForward
                model = Model(tracker, HotHandForward(tracker.hand, convention="model"),
                              {"path": None, "sha256": None})
            else:
                model = load_model(self.config.model, self.config)
        self.model = model
        if self.config.refine != "off":
            warm_up(model.hand, self.config.force_opt_config())
        from drivers.glove_layout import default_layout
        self.layout = default_layout()
        self._refiners = {}
        self._stream = StreamingRefiner
        self.reset()

    def reset(self, up_known: bool = True) -> None:
        """Start a new sequence (no flow from the previous frame, no carried correction).
        ``up_known``: the frames' +z is up (a world frame from extrinsics; ``FramePlan
        .up_known``), which decides what ``ReconstructConfig.orientation='auto'`` does."""
        start_tracker(self.model.tracker, self.config, up_known)
        for r in self._refiners.values():
            r.reset()

    def _refiner(self, mode: str):
        if mode not in self._refiners:
            self._refiners[mode] = self._stream(self.model.hand, self.config.force_opt_config(mode),
                                                self.layout)
        return self._refiners[mode]

    def frame(self, points_world, forces=None) -> FrameResult:
        """One frame: ``points_world`` (n, 3) metres (world frame, or the camera frame without
        extrinsics), ``forces`` (24, 48) in HOT units (``SessionFrames.forces``) or None (no
        glove: the contact classifier and ``fixed`` refinement)."""
        pred = self.model.tracker.step(points_world, forces)
        mode = refine_that_runs(self.config.refine, forces is not None)
        pose, trans, fit_ms = fit_chunk(self.model, [pred], [points_world], self.config)
        diag, ms = None, np.array([fit_ms])
        if len(pred.mesh_faces):
            res = self._refiner(mode).step(pose[0], trans[0], pred.mesh_vertices,
                                           pred.mesh_faces, forces if mode == "tactile" else None)
            pose, trans, diag = res.pose, res.trans, res.diagnostics
            ms = ms + res.ms_per_frame
        tf = None if forces is None else self.layout.gather(np.asarray(forces, np.float64)[None])[0]
        return _assemble(self.model, [pred], pose, trans, diag, ms, [tf])[0]


def start_tracker(tracker, cfg: ReconstructConfig, up_known: bool) -> None:
    """Set the tracker up for a new sequence of a run of ``cfg``: its orientation
    (``ReconstructConfig.orientation``; ``up_known``: the frames' +z is up, ``FramePlan
    .up_known``), its test-time turns (a model shared between runs follows each config), and a
    reset."""
    from recon.net.orientation import resolve

    tracker.orientation = resolve(cfg.orientation, up_known)
    tracker.turns = cfg.turns
    tracker.reset()


# ---- a whole session -------------------------------------------------------------------------
Remedy = Literal["", "replace", "redo", "redo_or_elsewhere", "resume_or_restart", "restart",
                 "resume"]
"""What a user can do about a session's outcome: nothing (""); replace the existing result
(``replace``); reconstruct a complete result again (``redo``), or with other settings, or into
another folder (``redo_or_elsewhere``); continue a partial result or start it again
(``resume_or_restart``); start again (``restart``: it cannot be continued); continue it
(``resume``)."""
REMEDIES: tuple[str, ...] = get_args(Remedy)


def advice(reason: str, remedy: str, words: dict[str, str]) -> str:
    """A summary's reason and remedy as one line in a front end's ``words`` (a phrase for each
    non-empty ``REMEDIES`` key: the CLI names its flags, the GUI its buttons)."""
    if not remedy:
        return reason
    return f"{reason}; {words[remedy]}" if reason else words[remedy]


@dataclass
class ReconstructSummary:
    """What one session's run did. status: done | skipped | failed | cancelled | up-to-date."""

    session: str
    out: str
    frames: int
    status: str
    reason: str = ""
    """What went wrong or why the result was left as it was, without what to do about it."""
    remedy: Remedy = ""
    """What the user can do about it (``REMEDIES``); each front end says it in its own words
    (``advice``)."""
    net_ms: float = float("nan")
    refine_ms: float = float("nan")
    write_ms: float = float("nan")
    seconds: float = 0.0
    total: int = 0
    resumed_from: int = 0
    warnings: list = field(default_factory=list)
    up_axis: str = ""
    """The axis of the result's frame the network read as up ('+z' ... '-y'; ReconstructConfig
    .orientation)."""

    @property
    def ok(self) -> bool:
        return self.status in ("done", "up-to-date")

    def to_dict(self) -> dict:
        return asdict(self)

    def advice(self, words: dict[str, str]) -> str:
        """The reason with its remedy in a front end's ``words`` (``advice``)."""
        return advice(self.reason, self.remedy, words)

    @classmethod
    def from_dict(cls, d: dict) -> "ReconstructSummary":
        return cls(**d)


def reconstruct_session(session_path, out=None, config: ReconstructConfig | None = None, *,
                        resume: bool = False, force: bool = False,
                        progress: Callable[[int, int], None] | None = None,
                        cancel: Callable[[], bool] | None = None,
                        model: Model | None = None) -> ReconstructSummary:
    """Reconstruct one session into ``result_path(session_path, out)`` (``out``: a folder, or
    None: beside the session). The session is opened read-only. Never raises for a bad session
    or result file: the summary says skipped / failed with a one-line reason.

    ``resume``: continue a partial result from its last complete frame; ``force``: replace any
    existing result. A complete result is left alone (status ``up-to-date``). ``progress(done,
    total)`` after every frame; ``cancel()`` returning True stops after the current frame,
    leaving a resumable file (status ``cancelled``). ``model``: an already loaded ``Model``
    (a batch loads it once)."""
    from sessions.reader import Session

    cfg = config or ReconstructConfig()
    session_path = Path(session_path)
    out_path = result_path(session_path, out)
    summ = ReconstructSummary(str(session_path), str(out_path), 0, "failed")
    t_start = time.perf_counter()
    try:
        s = Session(session_path)
    except (SessionFormatError, OSError) as e:
        summ.status, summ.reason = "skipped", first_line(e)
        return summ
    with s:
        try:
            return _run(s, out_path, cfg, resume, force, progress, cancel, model, summ, t_start)
        except (SessionFormatError, FileNotFoundError, FileExistsError, ValueError, OSError) as e:
            summ.status, summ.reason = ("skipped" if isinstance(e, SessionFormatError) else "failed",
                                        first_line(e))
            return summ
        except Exception as e:      # a bug must not stop a batch: report it, keep the others
            log.debug("reconstructing %s failed", session_path, exc_info=True)
            summ.status, summ.reason = "failed", f"internal error ({type(e).__name__}): {first_line(e)}"
            return summ


def _existing(out_path: Path, ident: dict, cfg: ReconstructConfig, resume: bool, force: bool,
              summ: ReconstructSummary) -> str:
    """What to do with an existing result: 'new', 'resume', or 'stop' (summ filled)."""
    if not out_path.exists():
        return "new"
    if force:
        return "new"
    try:
        r = open_reconstruction(out_path)
    except SessionFormatError as e:
        summ.status, summ.reason, summ.remedy = "failed", first_line(e), "replace"
        return "stop"
    with r:
        why = identity_mismatch(r.source, ident)
        if why:
            summ.status = "skipped"
            summ.reason, summ.remedy = f"{out_path.name} exists and {why}", "replace"
            return "stop"
        stale = identity_mismatch(r.source, ident, strict=True)
        frames, status = r.frames, r.status
        try:
            same = cfg.same_run(ReconstructConfig.from_dict(r.config))
        except (ValueError, TypeError):
            same = False
    if status == "complete" and not same:     # not what was asked for: say so, do not pass it off
        summ.status, summ.frames, summ.total = "skipped", frames, frames
        summ.reason = f"{out_path.name} is a complete result made with other settings"
        summ.remedy = "redo_or_elsewhere"
        return "stop"
    if status == "complete":
        summ.status, summ.frames, summ.total = "up-to-date", frames, frames
        summ.reason = "already reconstructed" + (f" ({stale})" if stale else "")
        summ.remedy = "redo"
        return "stop"
    if not resume:
        summ.status = "skipped"
        summ.reason = f"a partial result exists ({frames} frames)"
        summ.remedy = "resume_or_restart"
        return "stop"
    if stale or not same:
        summ.status = "skipped"
        summ.reason = f"cannot resume: {stale or 'the partial result was made with other settings'}"
        summ.remedy = "restart"
        return "stop"
    return "resume"


def _run(s, out_path: Path, cfg: ReconstructConfig, resume: bool, force: bool, progress, cancel,
         model: Model | None, summ: ReconstructSummary, t_start: float) -> ReconstructSummary:
    if s.state == "recording":
        raise SessionFormatError(f"{s.path} is not finalised (live or interrupted); run "
                                 f"'capture validate --repair' first")
    frames = SessionFrames(s, cfg)
    plan = frames.plan
    summ.warnings = list(plan.warnings)
    summ.total = len(plan)
    if not len(plan):
        asked = ""
        if cfg.frames is not None:
            a, b = cfg.frames
            asked = f" in --frames {a}:{'' if b is None else b}"
        raise SessionFormatError(f"{s.path}: no frames to reconstruct{asked} (the session has "
                                 f"{len(s.camera)} camera frames)")
    ident = source_identity(s)
    what = _existing(out_path, ident, cfg, resume, force, summ)
    if what == "stop":
        return summ
    model = model or load_model(cfg.model, cfg)
    if cfg.threads:
        import torch
        torch.set_num_threads(int(cfg.threads))
    mode = refine_that_runs(cfg.refine, plan.has_glove)
    if what == "resume":
        w = ReconstructionWriter.resume(out_path)
        summ.resumed_from = w.frames
    else:
        w = ReconstructionWriter.create(
            out_path, config=cfg.to_dict(), model=model.info, source=ident, frame=plan.frame,
            hand_faces=model.hand.faces, n_hand_vertices=model.hand.n_vertices,
            n_taxels=model.n_taxels, has_forces=plan.has_glove, planned_frames=len(plan),
            hand_model=getattr(model.tracker.hand, "name", "vitam-hand"), overwrite=True)
    try:
        return _track(frames, plan, w, model, cfg, mode, progress, cancel, summ, t_start)
    finally:
        w.close()


DISK_RESERVE_BYTES = 16 << 20
"""A chunk is written only while this much stays free beyond twice the last chunk's size."""
DISK_FIRST_CHUNK_BYTES = 8 << 20
"""The first chunk's size, assumed before one has been written (64 frames: ~2 - 6 MB)."""


def _track(frames: SessionFrames, plan, w: ReconstructionWriter, model: Model,
           cfg: ReconstructConfig, mode: str, progress, cancel, summ, t_start) -> ReconstructSummary:
    tracker = model.tracker
    start_tracker(tracker, cfg, plan.up_known)
    start = w.frames
    if start and tracker.orientation == "search":
        # the up axis is chosen on the first frame, as the interrupted run chose it
        c0 = int(plan.camera_index[0])
        tracker.orient(_input(frames, c0, cfg), frames.forces(int(plan.glove_index[0])))
    if start:
        # the tracker carries the previous frame's features: rebuild them from that frame
        c0 = int(plan.camera_index[start - 1])
        tracker.step(_input(frames, c0, cfg), frames.forces(int(plan.glove_index[start - 1])))
        # ... and the IK warm-starts from the previous frame's solution: the stored one (the
        # warm-up step above started from scratch)
        if hasattr(tracker, "set_warm_start"):
            tracker.set_warm_start(*w.stored_net_pose(start - 1))
    n = len(plan)
    from recon.cloud_fit import subsample
    from sessions.record_writer import file_size
    from sessions.writer import free_bytes
    # a chunk keeps only the points the fit uses (none when it does not run)
    fit_points = cfg.cloud_fit_config().max_points if cfg.fits_cloud() else 0
    net_ms, ref_ms, wr_ms = [], [], []
    done = start
    cancelled = False
    chunk_bytes = DISK_FIRST_CHUNK_BYTES       # the last chunk's growth of the file
    short = None                               # free bytes when the disk ran short
    if progress:
        progress(done, n)
    i = start
    while i < n and not cancelled:
        # before the chunk's work, not after it: nothing computed is thrown away
        room = free_bytes(w.path)
        if room < DISK_RESERVE_BYTES + 2 * chunk_bytes:
            # stop while the file can still be closed cleanly: HDF5 running out of space in
            # a write leaves a damaged file (and can take the process with it)
            short = room
            break
        preds, forces, idx, clouds = [], [], [], []
        while i < n and len(preds) < cfg.chunk:
            ci, gi = int(plan.camera_index[i]), int(plan.glove_index[i])
            fo = frames.forces(gi)
            pts = _input(frames, ci, cfg)
            preds.append(tracker.step(pts, fo))
            if fit_points:
                clouds.append(subsample(pts, fit_points))
            forces.append(fo)
            idx.append(i)
            i += 1
            if cancel is not None and cancel():
                cancelled = True
                break
        results = refine_chunk(model, preds, forces, mode, cfg, frames.layout, clouds or None)
        recs = [r.record(int(plan.camera_index[k]), int(plan.glove_index[k]),
                         float(plan.skew_ms[k]), float(plan.timestamp_s[k]))
                for r, k in zip(results, idx)]
        size0 = file_size(w.path)
        wr_ms += w.append(recs)
        chunk_bytes = max(file_size(w.path) - size0, 1 << 16)
        net_ms += [r.net_ms for r in results]
        ref_ms += [r.refine_ms for r in results]
        for _ in recs:
            done += 1
            if progress:
                progress(done, n)
    summ.frames = w.frames
    summ.up_axis = tracker.up_axis or ""
    m = lambda v: float(np.mean(v)) if v else float("nan")   # noqa: E731
    summ.net_ms, summ.refine_ms, summ.write_ms = m(net_ms), m(ref_ms), m(wr_ms)
    summ.seconds = time.perf_counter() - t_start
    complete = w.frames >= n
    w.finish({"frames": w.frames, "planned_frames": n, "refine_mode": mode,
              "net_ms": summ.net_ms, "refine_ms": summ.refine_ms, "write_ms": summ.write_ms,
              "warnings": summ.warnings, "resumed_from": summ.resumed_from,
              "up_axis": summ.up_axis}, complete=complete)
    summ.status = "done" if complete else "cancelled"
    if short is not None:
        summ.status = "failed"
        summ.reason = (f"disk nearly full ({short / 1e6:.0f} MB free in {w.path.parent}): "
                       f"{w.frames} of {n} frames kept; free some space")
        summ.remedy = "resume"
    elif not complete:
        summ.reason, summ.remedy = f"cancelled after {w.frames} of {n} frames", "resume"
    return summ


def _input(frames: SessionFrames, camera_index: int, cfg: ReconstructConfig) -> np.ndarray:
    p = frames.points(camera_index)
    if len(p) < cfg.min_points:
        raise SessionFormatError(f"camera frame {camera_index} has only {len(p)} points in the "
                                 f"workspace (min_points {cfg.min_points})")
    return p
