"""A session and its reconstruction result opened together, for the Reconstruction view (no Qt).

``ResultData.open(path)`` takes a session (``S.h5``: its ``S.recon.h5`` beside it) or a result
file (``S.recon.h5``: the session named in it). ``scene(i, mode)`` is what frame i draws: the
frame's input cloud (the pipeline's own input stage, ``recon.reconstruct.frames``), the object
mesh, the hand before and/or after refinement, the taxels on that hand with their forces and
contacts, all mapped into the camera frame for drawing (``recon_jobs.display_transform_for``).
``refresh()`` picks up frames a running reconstruction appended (and reopens the file when a
resumed run replaced it).
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .recon_jobs import apply, display_transform_for
from .recon_scene import Scene

HAND_MODES = ("refined", "before", "both", "side by side")
"""How the hand is drawn: after refinement, before it (the network's), both overlaid (before
translucent), or the two side by side."""


def _inode(path: Path) -> tuple | None:
    try:
        st = os.stat(path)
    except OSError:
        return None
    return (st.st_dev, st.st_ino)


class ResultData:
    """An open session + reconstruction. ``frames`` grows while a run appends."""

    def __init__(self, session_path: Path, result_path: Path) -> None:
        from recon.reconstruct import ReconstructConfig
        from recon.reconstruct.frames import SessionFrames
        from sessions.reader import Session
        from sessions.reconstruction import open_reconstruction

        self.session_path = Path(session_path)
        self.result_path = Path(result_path)
        self.recon = open_reconstruction(self.result_path)
        self._inode = _inode(self.result_path)
        try:
            self.session = Session(self.session_path)
        except BaseException:
            self.recon.close()
            raise
        try:
            self.recon.check_source(self.session_path)     # never another recording's result
            self.config = ReconstructConfig.from_dict(self.recon.config)
            self.inputs = SessionFrames(self.session, self.config)
            self.T = display_transform_for(self.session, self.recon.frame)
        except BaseException:
            self.close()
            raise
        self.hand_faces = np.asarray(self.recon.hand_faces, np.int32)
        self._points_cache: dict[int, np.ndarray] = {}
        self.force_max = self._force_max()
        self._gt_cache: dict[int, dict] = {}

    # ---- opening ---------------------------------------------------------------------------
    @classmethod
    def open(cls, path: str | Path, out_dir: str | Path | None = None) -> "ResultData":
        """A session file or a result file (see the module doc); a session's result is looked
        for in ``out_dir`` first (``sessions.reconstruction.find_result``). FileNotFoundError
        (one line) when the session has not been reconstructed yet."""
        from sessions.reconstruction import SUFFIX, find_result, open_reconstruction

        p = Path(path)
        if not p.exists():
            raise FileNotFoundError(f"{p} does not exist")
        if p.name.endswith(SUFFIX):
            with open_reconstruction(p) as r:
                src = Path(str(r.source.get("path", "")))
            if not src.exists():
                # moved together with its result: look beside it
                cand = p.with_name(p.name[: -len(SUFFIX)] + ".h5")
                src = cand if cand.exists() else src
            if not src.exists():
                raise FileNotFoundError(f"{p.name}: its session {src} is not there any more")
            return cls(src, p)
        rp = find_result(p, out_dir)
        if not rp.exists():
            raise FileNotFoundError(f"{p.name} has no reconstruction yet ({rp.name}): use "
                                    f"Reconstruct in the Sessions tab or `capture reconstruct`")
        return cls(p, rp)

    def close(self) -> None:
        for x in (getattr(self, "recon", None), getattr(self, "session", None)):
            if x is not None:
                x.close()

    def refresh(self) -> int:
        """See frames appended since the last call; returns the frame count."""
        from sessions.reconstruction import open_reconstruction

        ino = _inode(self.result_path)
        if ino is not None and ino != self._inode:      # a resumed run replaced the file
            new = open_reconstruction(self.result_path)
            self.recon.close()
            self.recon, self._inode = new, ino
        else:
            self.recon.refresh()
        self.force_max = self._force_max()
        return self.frames

    def _force_max(self) -> float:
        """The largest taxel force of the frames written so far (the colour scale's top; the
        forces' unit, HOT pressure: ``recon.reconstruct.frames``); 1 without forces."""
        r = self.recon
        if not r.has_forces or not r.frames:
            return 1.0
        m = float(np.nanmax(r.f["forces"][: r.frames])) if r.frames else 0.0
        return m if np.isfinite(m) and m > 0 else 1.0

    # ---- per-frame data ---------------------------------------------------------------------
    @property
    def frames(self) -> int:
        return int(self.recon.frames)

    @property
    def status(self) -> str:
        return self.recon.status

    def camera_index(self, i: int) -> int:
        return int(self.recon.camera_index[i])

    def points(self, i: int) -> np.ndarray:
        """Frame i's input cloud in the display (camera) frame, float32."""
        ci = self.camera_index(i)
        if ci not in self._points_cache:
            if len(self._points_cache) > 64:
                self._points_cache.clear()
            self._points_cache[ci] = apply(self.T, self.inputs.points(ci))
        return self._points_cache[ci]

    def scene(self, i: int, mode: str = "refined") -> list[Scene]:
        """The scene(s) of frame i: one, or [before, after] for "side by side"."""
        if mode not in HAND_MODES:
            raise ValueError(f"hand mode must be one of {', '.join(HAND_MODES)}")
        r = self.recon
        ov, of = r.object_mesh(i)
        obj = (apply(self.T, ov), np.asarray(of, np.int32))
        pts = self.points(i)
        forces, contact = r.forces(i), r.contact(i)
        after = apply(self.T, r.hand(i, refined=True).vertices)
        before = apply(self.T, r.hand(i, refined=False).vertices)
        f = self.hand_faces

        def make(meshes: dict, refined: bool) -> Scene:
            if len(obj[0]) and len(obj[1]):
                meshes = {"object": obj, **meshes}
            return Scene(points=pts, meshes=meshes,
                         taxels=apply(self.T, r.taxel_positions(i, refined=refined)),
                         forces=forces, contact=contact, key=(str(self.result_path), i, mode),
                         force_max=self.force_max)

        if mode == "refined":
            return [make({"hand": (after, f)}, True)]
        if mode == "before":
            return [make({"hand_net": (before, f)}, False)]
        if mode == "both":
            return [make({"hand": (after, f), "hand_before": (before, f)}, True)]
        return [make({"hand_net": (before, f)}, False), make({"hand": (after, f)}, True)]

    def table(self) -> dict[str, np.ndarray]:
        """Per-frame plot data: the diagnostics (energies, pairs, ...) and ``hand_change_mm``,
        the mean shift of the 21 joints from the network's hand to the refined one."""
        t = dict(self.recon.diagnostics_table())
        a = self.recon.hand_params(refined=True)["joints"]
        b = self.recon.hand_params(refined=False)["joints"]
        n = min(len(a), len(b), self.frames)
        t["hand_change_mm"] = np.linalg.norm(a[:n] - b[:n], axis=-1).mean(-1) * 1e3
        return t

    # ---- ground truth ------------------------------------------------------------------------
    @property
    def has_ground_truth(self) -> bool:
        return bool(self.session.has_ground_truth)

    def _gt_joints_m(self, ci: int) -> np.ndarray | None:
        """Ground-truth joints (21, 3) of camera frame ci in the result's frame (metres), or
        None when the session holds none (simulations store them; real HOT data stores MANO
        rows only)."""
        if ci in self._gt_cache:
            return self._gt_cache[ci].get("joints")
        gt = self.session.ground_truth(ci, keys=("joints",))
        j = gt.get("joints")
        out = {}
        if j is not None and np.shape(j) == (21, 3):
            norm = getattr(self.inputs, "hot_norm", getattr(self.inputs, "_norm", None))
            j = np.asarray(j, np.float64)
            out["joints"] = j * norm[1] + norm[0] if norm is not None else j
        self._gt_cache[ci] = out
        return out.get("joints")

    def metrics(self, i: int) -> dict | None:
        """Frame i against the session's ground truth: MPJPE (mm) of the hand before and after
        refinement; None without ground-truth joints."""
        from recon.metrics import mpjpe_mm

        if not self.has_ground_truth:
            return None
        gt = self._gt_joints_m(self.camera_index(i))
        if gt is None:
            return None
        out = {}
        for name, refined in (("before", False), ("after", True)):
            j = self.recon.hand(i, refined=refined).joints
            out[f"mpjpe_{name}_mm"] = float(np.mean(mpjpe_mm(j[None], gt[None])))
        return out
