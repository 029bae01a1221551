"""The app's reconstruction work, run in child processes (no Qt here: this module is what a
spawned child imports).

- ``batch_main``: ``recon.reconstruct.reconstruct_session`` on each session of a list, in turn,
  with progress and a clean cancel (after the current frame; the result file stays resumable).
- ``nearlive_main``: follows a session file while the recorder writes it (SWMR), reconstructs
  the newest camera frame it can reach with ``Reconstructor.frame`` (older ones are skipped
  when it falls behind), at lower OS priority, and sends each result back.

Both talk to the app through a multiprocessing queue of ``(kind, dict)`` messages and stop on a
multiprocessing event; ``capture.gui.recon_worker`` is the Qt side. A crash of a child (an
exception, a signal, running out of memory) ends that process only.
"""
from __future__ import annotations

import os
import time
import traceback
from pathlib import Path

import numpy as np

NEARLIVE_NICE = 10
"""Niceness of the near-live child above the app's: the recorder's threads (and the app) win
every contest for a CPU, so recording never drops a frame for it."""
BATCH_NICE = 10
"""Niceness of a batch child above the app's (a background run never slows the app or a
recording)."""


def lower_priority(app_nice: int | None, extra: int) -> int:
    """Make this process at least ``extra`` nicer than the app (whose niceness was
    ``app_nice``; None: than it is now). Returns the resulting niceness."""
    cur = os.nice(0)
    want = (cur if app_nice is None else int(app_nice)) + int(extra)
    if cur < want:
        cur = os.nice(want - cur)
    return cur
SHOWN_POINTS = 6000
"""Input points sent back with each near-live frame (for drawing only)."""


def _first_line(e: BaseException) -> str:
    from drivers.errors import first_line

    return first_line(e)


def _error_text(e: BaseException) -> str:
    msg = _first_line(e)
    if not isinstance(e, (OSError, ValueError, LookupError, RuntimeError)):
        msg = f"{type(e).__name__}: {msg}"
    return msg


def _limit_threads(threads: int | None) -> None:
    if threads:
        import torch

        torch.set_num_threads(int(threads))


def ready(queue=None, stop_event=None, app_nice: int | None = None) -> None:
    """A child that does nothing but say goodbye (``("finished", {pid})`` when given a queue).
    ``recon_worker.start_server`` forks it once: the fork server forks only after its preload,
    so once this child has started, real jobs start at once."""
    if queue is not None:
        queue.put(("finished", {"pid": os.getpid()}))


# ---- batch ------------------------------------------------------------------------------------
def batch_main(sessions: list[str], config: dict, queue, cancel_event, resume: bool = False,
               force: bool = False, out_dir: str | None = None, app_nice: int | None = None
               ) -> None:
    """Reconstruct ``sessions`` one after the other. Messages: ``("session", {index, session,
    out})`` before each, ``("progress", {index, done, total})``, ``("summary", {index, ...
    ReconstructSummary fields})`` after each, ``("error", {index, session, message})`` for a
    session that failed, and ``("finished", {cancelled})`` at the end."""
    lower_priority(app_nice, BATCH_NICE)
    from recon.reconstruct import ReconstructConfig, load_model, reconstruct_session, result_path

    try:
        cfg = ReconstructConfig.from_dict(config)
        _limit_threads(cfg.threads)
        model = load_model(cfg.model, cfg)      # once for the whole batch
    except Exception as e:
        queue.put(("error", {"index": -1, "session": "", "message": _error_text(e)}))
        queue.put(("finished", {"cancelled": False}))
        return
    cancelled = False
    for k, path in enumerate(sessions):
        if cancel_event.is_set():
            cancelled = True
            break
        out = result_path(path, out_dir)
        queue.put(("session", {"index": k, "session": str(path), "out": str(out)}))

        def progress(done: int, total: int, k=k) -> None:
            queue.put(("progress", {"index": k, "done": int(done), "total": int(total)}))

        try:
            s = reconstruct_session(path, out_dir, cfg, resume=resume, force=force,
                                    progress=progress, cancel=cancel_event.is_set, model=model)
        except Exception as e:     # reconstruct_session reports bad input itself; this is a bug
            queue.put(("error", {"index": k, "session": str(path), "message": _error_text(e)}))
            traceback.print_exc()
            continue
        d = s.to_dict()
        d["index"] = k
        queue.put(("summary", d))
        if d.get("status") == "cancelled":
            cancelled = True
            break
    queue.put(("finished", {"cancelled": cancelled}))


# ---- near-live --------------------------------------------------------------------------------
def _open_live(path: Path, stop_event, timeout_s: float):
    """The session being recorded, opened as an SWMR reader once it holds a camera frame."""
    from sessions.reader import Session

    t_end = time.monotonic() + timeout_s
    last_err = None
    while not stop_event.is_set() and time.monotonic() < t_end:
        try:
            s = Session(path)
        except Exception as e:   # not created yet, or its layout not flushed yet
            last_err = e
            time.sleep(0.05)
            continue
        s.refresh()
        if s.camera is not None and len(s.camera):
            return s
        s.close()
        time.sleep(0.05)
    if stop_event.is_set():
        return None
    raise TimeoutError(f"no camera frame in {path} within {timeout_s:g} s"
                       + (f" ({_first_line(last_err)})" if last_err else ""))


def nearest_glove(glove_t_ns: np.ndarray, t_ns: int, max_skew_ms: float) -> int:
    """Index of the glove frame nearest ``t_ns`` (both on the camera clock), -1 when none lies
    within ``max_skew_ms``."""
    if not len(glove_t_ns):
        return -1
    i = int(np.searchsorted(glove_t_ns, t_ns))
    best = min((j for j in (i - 1, i) if 0 <= j < len(glove_t_ns)),
               key=lambda j: abs(int(glove_t_ns[j]) - t_ns))
    return best if abs(int(glove_t_ns[best]) - t_ns) <= max_skew_ms * 1e6 else -1


def nearlive_main(session_path: str, config: dict, queue, stop_event, nice: int = NEARLIVE_NICE,
                  open_timeout_s: float = 30.0, app_nice: int | None = None) -> None:
    """Follow ``session_path`` (a live ``.h5.partial``) until ``stop_event``; see the module
    doc. Messages: ``("ready", {pid, nice, frame})`` once the model is loaded and the file is
    open, ``("frame", {...})`` per reconstructed frame (camera_index, t_frame_ns: the camera
    frame's host time, t_done_ns: when its result was ready, both ``time.monotonic_ns``;
    skipped: newer frames passed over since the last one; hand/object/taxels in the display
    frame), ``("error", {message})`` and ``("stopped", {frames, skipped})``."""
    lower_priority(app_nice, nice)
    frames = skipped = 0
    try:
        from recon.reconstruct import ReconstructConfig, Reconstructor
        from recon.reconstruct.frames import SessionFrames

        cfg = ReconstructConfig.from_dict(config)
        _limit_threads(cfg.threads)
        rec = Reconstructor(cfg)
        s = _open_live(Path(session_path), stop_event, open_timeout_s)
        if s is None:
            queue.put(("stopped", {"frames": 0, "skipped": 0}))
            return
        src = SessionFrames(s, cfg)
        rec.reset(up_known=src.plan.up_known)
        to_display = display_transform_for(s, src.frame)
        queue.put(("ready", {"pid": os.getpid(), "nice": os.nice(0), "frame": src.frame,
                             "hand_faces": np.asarray(rec_hand_faces(rec), np.int32)}))
        last = -1
        while not stop_event.is_set():
            s.refresh()
            n = len(s.camera)
            if n == 0 or n - 1 == last:
                time.sleep(0.004)
                continue
            ci = n - 1                          # the newest frame; older unseen ones are skipped
            if last >= 0:
                skipped += ci - last - 1
            last = ci
            t_frame = int(s.camera.t_host_ns[ci])
            gi = -1
            if s.glove is not None and len(s.glove):
                gi = nearest_glove(s.mapped_glove_times(), t_frame, cfg.max_skew_ms)
            pts = src.points(ci)
            if len(pts) < cfg.min_points:
                continue
            forces = src.forces(gi) if gi >= 0 else None
            res = rec.frame(pts, forces)
            t_done = time.monotonic_ns()
            frames += 1
            queue.put(("frame", frame_message(res, ci, gi, t_frame, t_done, skipped, pts,
                                              to_display, src.taxel_forces(forces))))
        s.close()
    except Exception as e:
        queue.put(("error", {"message": _error_text(e)}))
        if not isinstance(e, (OSError, ValueError, LookupError, RuntimeError)):
            traceback.print_exc()
    queue.put(("stopped", {"frames": frames, "skipped": skipped}))


def rec_hand_faces(rec) -> np.ndarray:
    """The hand model's triangles from a Reconstructor."""
    for name in ("hand_faces",):
        if hasattr(rec, name):
            return np.asarray(getattr(rec, name))
    from recon.hand import builtin_faces

    return np.asarray(builtin_faces())


def display_transform_for(session, frame: str) -> np.ndarray:
    """4 x 4 transform from a result's frame to the frame the views draw in (the camera frame:
    x right, y down, z forward): the session's T_camera_world for world results, the simulator's
    ``camera_T_cw`` for HOT imports that carry it, else identity (draw as stored)."""
    if frame == "camera":
        return np.eye(4)
    ext = session.extrinsics
    if ext is not None:
        return np.asarray(ext.T_camera_world, np.float64)
    try:
        gt = session.ground_truth(0, keys=("camera_T_cw",)) if session.has_ground_truth else {}
    except Exception:
        gt = {}
    T = gt.get("camera_T_cw")
    if T is not None and np.shape(T) == (4, 4):
        return np.asarray(T, np.float64)
    return np.eye(4)


def apply(T: np.ndarray, p) -> np.ndarray:
    """Points (n, 3) through a 4 x 4 rigid transform (float32 out)."""
    p = np.asarray(p, np.float64).reshape(-1, 3)
    return (p @ T[:3, :3].T + T[:3, 3]).astype(np.float32)


def subsample(points: np.ndarray, n: int) -> np.ndarray:
    """At most ``n`` of ``points``, evenly spaced in storage order (deterministic, no flicker)."""
    if len(points) <= n:
        return points
    return points[np.linspace(0, len(points) - 1, n).astype(np.intp)]


def frame_message(res, ci: int, gi: int, t_frame: int, t_done: int, skipped: int, pts,
                  T: np.ndarray, forces_t) -> dict:
    """What the view needs of one near-live frame (display frame, float32)."""
    refined = getattr(res, "refined", None)
    net = getattr(res, "net", None)
    d = {"camera_index": int(ci), "glove_index": int(gi), "t_frame_ns": int(t_frame),
         "t_done_ns": int(t_done), "skipped": int(skipped),
         "points": apply(T, subsample(np.asarray(pts), SHOWN_POINTS)),
         "object_vertices": apply(T, res.object_vertices),
         "object_faces": np.asarray(res.object_faces, np.int32).reshape(-1, 3),
         "contact": np.asarray(res.contact, bool),
         "forces": None if forces_t is None else np.asarray(forces_t, np.float32),
         "net_ms": float(getattr(res, "net_ms", np.nan)),
         "refine_ms": float(getattr(res, "refine_ms", np.nan))}
    if refined is not None:
        d["hand_vertices"] = apply(T, refined.vertices)
        d["taxels"] = apply(T, getattr(res, "taxels_refined"))
    if net is not None:
        d["hand_before_vertices"] = apply(T, net.vertices)
    return d
