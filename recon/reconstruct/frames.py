"""The input stage: a session's synchronised pairs <P_t, M_t> as the pipeline consumes them.

For each camera frame: the nearest glove frame (the session's stored time offset and drift,
``Session.pair_indices``), its forces in HOT pressure units, the unit the network was trained
in and the refinement is tuned in (a recording's forces through the session's calibration
snapshot, drift correction as stored, divided by ``drivers.hot.FORCE_UNITS_PER_HOT``; HOT
imports: the imported force as it is), and the points in metres:

- world frame (``T_world_camera`` stored in the session) cropped to ``workspace_world``;
- camera frame when the session has no extrinsics (a warning), cropped to ``workspace_camera``;
- HOT imports: the normalised cloud converted to metres, p_m = p_n * s + c (the stored
  ``norm_centre_m`` / ``norm_scale_m``, else ``ReconstructConfig.hot_normalisation``), in
  HOT's world frame (no crop: it is the object's frame, not a table frame).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from drivers.errors import SessionFormatError
from drivers.glove_layout import default_layout
from drivers.hot import FORCE_UNITS_PER_HOT
from drivers.pointcloud import box_mask

from .config import ReconstructConfig


@dataclass
class FramePlan:
    """Which frames a run reconstructs: per result frame the camera index, the glove index
    (-1: none), the skew (ms, NaN without glove) and the camera time (s since the first)."""

    camera_index: np.ndarray
    glove_index: np.ndarray
    skew_ms: np.ndarray
    timestamp_s: np.ndarray
    frame: str
    """'world' or 'camera': the frame of every length."""
    has_glove: bool
    warnings: list[str] = field(default_factory=list)
    up_known: bool = False
    """+z of ``frame`` is known to be up (a world frame from the session's extrinsics: the table
    frame; a HOT import of simulator output, which keeps the simulator's extrinsics); not in
    the camera frame or real HOT data's world frame (``recon.net.orientation``)."""

    def __len__(self) -> int:
        return len(self.camera_index)


def in_box(p: np.ndarray, lo, hi) -> np.ndarray:
    """(N,) bool: finite points (N, 3) inside the box [lo, hi] (inclusive). Against finite
    bounds ``box_mask`` alone is that mask (an infinite coordinate fails a finite bound)."""
    m = box_mask(p, lo, hi)
    if not (np.isfinite(lo).all() and np.isfinite(hi).all()):
        m &= np.isfinite(p).all(1)
    return m


class SessionFrames:
    """Reads frame inputs from an open ``sessions.reader.Session`` (read-only)."""

    def __init__(self, session, config: ReconstructConfig) -> None:
        self.s = session
        self.cfg = config
        self.layout = default_layout()
        cam = session.camera
        if cam is None or not len(cam):
            raise SessionFormatError(f"{session.path}: no camera frames to reconstruct")
        self._norm = None
        warnings: list[str] = []
        up_known = False
        if cam.points_frame == "hot_normalised":
            self._norm = self._hot_norm()
            frame = "world"
            # a HOT import of simulator output keeps the simulator's extrinsics: its world
            # has +z up; real HOT data stores none (docs/hot-format.md)
            from recon.net.orientation import hot_up_known
            hot = session.f.get("hot")
            up_known = hot is not None and hot_up_known(hot.get("pointcloud", {}))
        elif session.extrinsics is not None:
            frame = "world"
            up_known = True
        else:
            frame = "camera"
            warnings.append("no camera extrinsics stored: reconstructing in the camera frame "
                            "(store them: 'capture calibrate extrinsics ... --write', or the app's "
                            "Calibration tab, camera -> table extrinsics)")
        self.frame = frame
        # a HOT import stores HOT-unit forces as imported; a recording's are calibrated newtons
        self._force_per_hot = (1.0 if session.glove is not None and session.glove.has_force
                               else FORCE_UNITS_PER_HOT)
        n = len(cam)
        sel = np.arange(n)
        if config.frames is not None:
            sel = sel[slice(*config.frames)]
        t = cam.t_host_ns.astype(np.int64)
        g = session.glove
        has_glove = g is not None and len(g) > 0
        if has_glove:
            ci, gi, skew = session.pair_indices(config.max_skew_ms)
            keep = np.isin(ci, sel)
            ci, gi, skew = ci[keep], gi[keep], skew[keep]
            if len(ci) < len(sel):
                warnings.append(f"{len(sel) - len(ci)} camera frame(s) have no glove frame within "
                                f"{config.max_skew_ms:g} ms and are not reconstructed")
            skew_ms = skew / 1e6
        else:
            warnings.append("no glove stream: the contact classifier replaces the glove and "
                            "refinement runs 'fixed'")
            ci, gi = sel, np.full(len(sel), -1, np.int64)
            skew_ms = np.full(len(sel), np.nan)
        self.plan = FramePlan(ci.astype(np.int64), gi.astype(np.int64), skew_ms.astype(np.float64),
                              (t[ci] - t[0]) / 1e9 if len(ci) else np.zeros(0), frame, has_glove,
                              warnings, up_known)

    def _hot_norm(self) -> tuple[np.ndarray, float]:
        f = self.s.f
        if "hot" in f and "norm_scale_m" in f["hot"].attrs:
            a = f["hot"].attrs
            return np.asarray(a["norm_centre_m"], np.float64).reshape(3), float(a["norm_scale_m"])
        if self.cfg.hot_normalisation is not None:
            c, s = self.cfg.hot_normalisation
            return np.asarray(c, np.float64), float(s)
        raise SessionFormatError(
            f"{self.s.path}: the point clouds are in HOT's normalised frame (a recording of a "
            f"HOT replay) and the session stores no normalisation: reconstruct the HOT sequence "
            f"itself ('capture import-hot DIR', then reconstruct that session)")

    def points(self, camera_index: int) -> np.ndarray:
        """(n, 3) float64 metres in ``self.frame``, cropped to the workspace."""
        cam = self.s.camera
        if self._norm is not None:
            c, s = self._norm
            return np.asarray(cam.points(camera_index), np.float64) * s + c
        if self.frame == "world":
            p = cam.points_world(camera_index)
            lo, hi = self.cfg.workspace_world
        else:
            p = np.asarray(cam.points_camera(camera_index), np.float64)
            lo, hi = self.cfg.workspace_camera
        return p[in_box(p, lo, hi)]

    def forces(self, glove_index: int) -> np.ndarray | None:
        """(24, 48) force of a glove frame in HOT pressure units, or None (-1: no glove).
        A recording's calibrated forces (N) are divided by ``FORCE_UNITS_PER_HOT``: fed as
        they are, a glove's newtons are a thousand times the network's inputs and the hand
        votes run away."""
        if glove_index < 0:
            return None
        return np.asarray(self.s.glove.force(int(glove_index)), np.float64) / self._force_per_hot

    def taxel_forces(self, forces: np.ndarray | None) -> np.ndarray | None:
        """(T,) per-taxel force in layout order."""
        if forces is None:
            return None
        return self.layout.gather(np.asarray(forces, np.float64)[None])[0]
