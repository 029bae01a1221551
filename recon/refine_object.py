"""The realistic protocol's object: ground truth degraded to a reconstruction network's error.

The refinement never sees the true object. It gets the *rest* shape (for deformables the
undeformed object, moved with the object's rigid lift: the dents a net would have to infer from
the depth image are the GT fingers' imprints, so they are withheld), displaced by a smooth
random field whose size is set so that the mean volumetric IoU against the true GT mesh equals
``target_iou_pct`` (the ViTaM-D net: IoU 81 %, CD 10.9 mm on HOT). Metrics are always computed
against the true GT mesh (recon.eval_refine).

The field, per sequence, fixed in the object's frame (a net's shape error persists), plus a
small AR(1) per-frame jitter: along the rest normals, a sum of Gaussian bumps of two sizes
(``low_radius`` and ``high_radius`` x the object's radius; the small ones raise CD more than they
lower IoU, as a marching-cubes surface's ripples do), an anisotropic scale error and an offset.
The vertex count and faces stay those of the GT mesh (the optimiser needs only a closed mesh).
Lengths in metres, world frame.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from . import metrics as M
from .force_opt import normal_accumulator, vertex_normals

DEFORMABLE = ("sponge", "plasticine", "toy")
"""Categories whose GT mesh deforms (recon.sim.objects); their refinement object is the rest
shape."""


@dataclass(frozen=True)
class ObjectDegradation:
    """Parameters of the degraded object (lengths relative to the object's radius)."""

    target_iou_pct: float = 81.0
    """Mean IoU (%) against the true GT mesh the amplitude is bisected to."""
    low_bumps: int = 6
    low_radius: float = 0.6
    high_bumps: int = 40
    high_radius: float = 0.15
    high_weight: float = 1.0
    """RMS of the small bumps relative to the large ones."""
    scale_weight: float = 0.5
    """RMS of the anisotropic scale error relative to the bumps (per axis, x radius)."""
    offset_weight: float = 0.5
    """Size of the offset relative to the bumps."""
    jitter: float = 0.2
    """Per-frame AR(1) jitter of the offset, relative to the bumps."""
    rho: float = 0.9
    calibration_frames: int = 2
    """Frames per sequence (evenly spread) the amplitude is calibrated on."""

    def __post_init__(self) -> None:
        if not 0.0 < self.target_iou_pct <= 100.0:
            raise ValueError(f"target IoU must be within (0, 100], got {self.target_iou_pct}")
        if min(self.low_radius, self.high_radius) <= 0 or self.calibration_frames < 1:
            raise ValueError("bump radii must be > 0 and calibration_frames >= 1")
        if not 0.0 <= self.rho < 1.0:
            raise ValueError("object jitter rho must be within [0, 1)")

    def to_dict(self) -> dict:
        return asdict(self)


def rest_shapes(obj_vertices: list[np.ndarray], lift: np.ndarray | None, deformable: bool
                ) -> list[np.ndarray]:
    """The undeformed object in every frame: frame 0's shape (before any contact in the HOT
    protocol) moved by each frame's rigid lift (T, 3) metres. Rigid objects: the GT itself."""
    if not deformable:
        return [np.asarray(v, np.float64) for v in obj_vertices]
    v0 = np.asarray(obj_vertices[0], np.float64)
    if lift is None:
        return [v0.copy() for _ in obj_vertices]
    lift = np.asarray(lift, np.float64)
    return [v0 - lift[0] + lift[t] for t in range(len(obj_vertices))]


def _bumps(v: np.ndarray, rng, n: int, radius: float) -> np.ndarray:
    c = v[rng.integers(0, len(v), n)]
    a = rng.normal(size=n)
    d2 = ((v[:, None, :] - c[None]) ** 2).sum(-1)
    h = (np.exp(-d2 / (2 * radius * radius)) * a).sum(1)
    return h / max(float(np.sqrt(np.mean(h * h))), 1e-12)


class _Field:
    """One sequence's unit displacement field (amplitude 1 m), evaluated per frame."""

    def __init__(self, rest: list[np.ndarray], faces, cfg: ObjectDegradation, rng) -> None:
        v0 = rest[0]
        self.c0 = v0.mean(0)
        x = v0 - self.c0
        self.radius = float(np.sqrt((x * x).sum(1).mean()))
        r = self.radius
        self.h = (_bumps(x, rng, cfg.low_bumps, cfg.low_radius * r)
                  + cfg.high_weight * _bumps(x, rng, cfg.high_bumps, cfg.high_radius * r))
        self.h /= max(float(np.sqrt(np.mean(self.h ** 2))), 1e-12)
        self.scale = rng.normal(size=3) * cfg.scale_weight
        o = rng.normal(size=3)
        self.offset = o / np.linalg.norm(o) * cfg.offset_weight
        jit = rng.normal(size=(len(rest), 3))
        w = np.sqrt(1 - cfg.rho ** 2)
        for t in range(1, len(jit)):
            jit[t] = cfg.rho * jit[t - 1] + w * jit[t]
        self.jitter = jit * cfg.jitter / np.sqrt(3)
        self.rest, self.faces = rest, faces
        self.acc = normal_accumulator(v0, faces)

    def frame(self, t: int, amp_rel: float) -> np.ndarray:
        """Frame t's degraded vertices for an amplitude of ``amp_rel`` x the object radius."""
        v = self.rest[t]
        n = vertex_normals(v, self.faces, self.acc)
        c = v.mean(0)
        a = amp_rel * self.radius
        return (v + a * self.h[:, None] * n + a * self.scale * (v - c) / self.radius
                + a * (self.offset + self.jitter[t]))


def object_error(pred: np.ndarray, gt: np.ndarray, faces, seed: int = 0) -> tuple[float, float]:
    """(IoU %, CD mm) of a degraded frame against the true GT mesh (recon.metrics)."""
    p, g = M.MeshQuery(pred, faces), M.MeshQuery(gt, faces)
    return M.object_iou_pct(p, g, seed=seed), M.chamfer_mm(p, g, seed=seed)


def degrade(seqs, deformable: list[bool], lifts: list, cfg: ObjectDegradation, seed: int
            ) -> tuple[list[list[np.ndarray]], dict]:
    """Degraded objects for every sequence: (per sequence T x (V, 3) metres, info).

    One relative amplitude for the whole set, bisected so that the mean IoU over the
    calibration frames equals the target; ``info`` holds it and the mean IoU / CD measured on
    those frames against the true GT."""
    rng = np.random.default_rng(seed)
    fields, calib = [], []
    for s, d, lift in zip(seqs, deformable, lifts):
        rest = rest_shapes(s.obj_vertices, lift, d)
        fields.append(_Field(rest, s.faces, cfg, rng))
        k = np.unique(np.linspace(0, s.frames - 1, cfg.calibration_frames).round().astype(int))
        calib.extend((len(fields) - 1, int(t)) for t in k)
    gts = {(i, t): M.MeshQuery(seqs[i].obj_vertices[t], seqs[i].faces) for i, t in calib}

    def mean_iou(amp: float) -> float:
        out = []
        for i, t in calib:
            p = M.MeshQuery(fields[i].frame(t, amp), seqs[i].faces)
            out.append(M.object_iou_pct(p, gts[(i, t)], seed=t))
        return float(np.mean(out))

    lo, hi = 0.0, 0.4
    if mean_iou(0.0) <= cfg.target_iou_pct:   # the rest shapes alone are already that far off
        amp = 0.0
    else:
        for _ in range(8):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if mean_iou(mid) > cfg.target_iou_pct else (lo, mid)
        amp = 0.5 * (lo + hi)
    out = [[f.frame(t, amp) for t in range(s.frames)] for f, s in zip(fields, seqs)]
    ious, cds = [], []
    for i, t in calib:
        iou, cd = object_error(out[i][t], seqs[i].obj_vertices[t], seqs[i].faces, seed=t)
        ious.append(iou)
        cds.append(cd)
    return out, {"amplitude_rel": amp, "iou_pct": float(np.mean(ious)),
                 "cd_mm": float(np.mean(cds)), "calibration_frames": len(calib)}
