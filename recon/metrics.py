"""Evaluation metrics of the ViTaM-D reconstruction (the one module every evaluation uses).

Definitions are fixed in ``../shared/reference/method.md`` and repeated in
``docs/force-optimisation.md``. All inputs are in **metres** (any common frame: camera, world or
object frame, as long as prediction and ground truth share it); all outputs are **mm** or **%**.

- MPJPE: mean Euclidean error over the 21 hand keypoints, no alignment.
- PD: per frame, the maximum depth of hand vertices inside the object (distance from an inside
  hand vertex to the object surface); 0 for a frame without penetration.
- CIoU: per frame, IoU of the contact masks over hand vertices; a vertex is in contact when its
  distance to the object surface is < 3 mm or it is inside. The sequence figure averages over
  frames whose ground truth has contact.
- IoU: volumetric IoU of two objects from inside tests on >= 100k uniform samples in the padded
  union bounding box.
- CD: Chamfer distance between object surfaces (>= 10k area-uniform samples each): the sum of
  the two mean nearest-neighbour distances.
- Object at contact (a diagnostic, not one of the paper's metrics): per frame, the median signed
  distance of the predicted object surface at the ground-truth hand's contact vertices (mm;
  negative: where the hand truly touches, the predicted object reaches past it). The
  refinement can only bring the hand onto the true surface where this is near 0.

Inside tests and distances to a triangle mesh use Open3D's RaycastingScene (exact closest-point
distance; the sign by ray parity, so meshes must be closed, as the HOT object meshes are).
Open3D is imported lazily: importing this module is cheap.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

CONTACT_THRESH_M = 0.003
"""A hand vertex closer than this (3 mm) to the object surface, or inside, is in contact."""


# ---- mesh queries ---------------------------------------------------------------------------
class MeshQuery:
    """Signed distance to one closed triangle mesh (metres; negative inside).

    Build once per mesh, query many times. ``vertices`` (V, 3) float, ``faces`` (F, 3) int.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray) -> None:
        import open3d as o3d

        self.vertices = np.ascontiguousarray(vertices, dtype=np.float32)
        self.faces = np.ascontiguousarray(faces, dtype=np.uint32)
        if self.vertices.ndim != 2 or self.vertices.shape[1] != 3 or len(self.vertices) == 0:
            raise ValueError(f"mesh vertices must be (V, 3), got {self.vertices.shape}")
        if self.faces.ndim != 2 or self.faces.shape[1] != 3 or len(self.faces) == 0:
            raise ValueError(f"mesh faces must be (F, 3), got {self.faces.shape}")
        self._o3c = o3d.core
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(o3d.core.Tensor(self.vertices), o3d.core.Tensor(self.faces))

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) metres -> (N,) signed distance to the surface, metres, negative inside."""
        q = self._o3c.Tensor(np.ascontiguousarray(points, dtype=np.float32).reshape(-1, 3))
        return self._scene.compute_signed_distance(q).numpy().astype(np.float64)

    def inside(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) -> (N,) bool, True inside the closed mesh (ray parity)."""
        q = self._o3c.Tensor(np.ascontiguousarray(points, dtype=np.float32).reshape(-1, 3))
        return self._scene.compute_occupancy(q).numpy().astype(bool)

    def sample_surface(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """(n, 3) points uniform by area on the surface."""
        return sample_surface(self.vertices, self.faces, n, rng)


def sample_surface(vertices: np.ndarray, faces: np.ndarray, n: int,
                   rng: np.random.Generator) -> np.ndarray:
    """(n, 3) points uniformly distributed by area over a triangle mesh."""
    v = np.asarray(vertices, dtype=np.float64)
    tri = v[np.asarray(faces, dtype=np.int64)]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    if not area.sum() > 0:
        raise ValueError("mesh has zero surface area")
    idx = rng.choice(len(tri), size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    a, b, c = 1 - s, s * (1 - r2), s * r2
    t = tri[idx]
    return a[:, None] * t[:, 0] + b[:, None] * t[:, 1] + c[:, None] * t[:, 2]


# ---- hand metrics ---------------------------------------------------------------------------
def mpjpe_mm(pred_joints: np.ndarray, gt_joints: np.ndarray) -> np.ndarray:
    """Per-frame MPJPE in mm. (..., 21, 3) metres each -> (...,). No alignment."""
    p = np.asarray(pred_joints, dtype=np.float64)
    g = np.asarray(gt_joints, dtype=np.float64)
    if p.shape != g.shape or p.shape[-1] != 3:
        raise ValueError(f"joint arrays must match and end in 3: {p.shape} vs {g.shape}")
    return np.linalg.norm(p - g, axis=-1).mean(axis=-1) * 1000.0


def hand_signed_distance(hand_vertices: np.ndarray, meshes) -> np.ndarray:
    """(B, V, 3) hand vertices and B MeshQuery objects (or one for all) -> (B, V) metres."""
    hv = np.asarray(hand_vertices, dtype=np.float64)
    if hv.ndim == 2:
        hv = hv[None]
    if isinstance(meshes, MeshQuery):
        meshes = [meshes] * len(hv)
    if len(meshes) != len(hv):
        raise ValueError(f"{len(hv)} hand frames but {len(meshes)} object meshes")
    return np.stack([m.signed_distance(h) for m, h in zip(meshes, hv)])


def penetration_depth_mm(sdf: np.ndarray) -> np.ndarray:
    """Per-frame PD in mm from hand-vertex signed distances (B, V) metres (negative inside).

    The maximum depth of an inside vertex below the surface; 0 when no vertex is inside.
    """
    d = np.asarray(sdf, dtype=np.float64)
    return np.maximum(-d, 0.0).max(axis=-1) * 1000.0


def contact_mask(sdf: np.ndarray, thresh_m: float = CONTACT_THRESH_M) -> np.ndarray:
    """Contact mask over hand vertices: distance to the surface < 3 mm, or inside. (B, V) bool."""
    return np.asarray(sdf) < thresh_m


def contact_iou_pct(pred_mask: np.ndarray, gt_mask: np.ndarray) -> np.ndarray:
    """Per-frame IoU (%) of two (B, V) bool contact masks.

    Frames where both masks are empty get NaN (undefined); ``mean_ciou_pct`` skips frames
    whose ground truth has no contact, as method.md prescribes.
    """
    p = np.asarray(pred_mask, dtype=bool)
    g = np.asarray(gt_mask, dtype=bool)
    if p.shape != g.shape:
        raise ValueError(f"contact masks differ in shape: {p.shape} vs {g.shape}")
    inter = (p & g).sum(axis=-1).astype(np.float64)
    union = (p | g).sum(axis=-1).astype(np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(union > 0, 100.0 * inter / np.maximum(union, 1), np.nan)


def mean_ciou_pct(pred_mask: np.ndarray, gt_mask: np.ndarray) -> float:
    """CIoU (%) averaged over the frames whose ground-truth mask has contact (NaN if none)."""
    g = np.asarray(gt_mask, dtype=bool)
    per = contact_iou_pct(pred_mask, g)
    has = g.any(axis=-1)
    return float(per[has].mean()) if has.any() else float("nan")


@dataclass
class HandMetrics:
    """Sequence figures (means over frames) and the per-frame values they come from."""

    mpjpe_mm: float
    pd_mm: float
    ciou_pct: float
    per_frame_mpjpe_mm: np.ndarray
    per_frame_pd_mm: np.ndarray
    per_frame_ciou_pct: np.ndarray

    def summary(self) -> dict:
        return {"mpjpe_mm": self.mpjpe_mm, "pd_mm": self.pd_mm, "ciou_pct": self.ciou_pct}


def hand_metrics(pred_joints: np.ndarray, gt_joints: np.ndarray, pred_vertices: np.ndarray,
                 gt_vertices: np.ndarray, meshes) -> HandMetrics:
    """MPJPE, PD and CIoU of a sequence (B frames) against per-frame object meshes.

    joints (B, 21, 3), vertices (B, V, 3), metres; ``meshes``: B MeshQuery (the GT object of
    each frame) or one shared MeshQuery.
    """
    mp = mpjpe_mm(pred_joints, gt_joints)
    sd_p = hand_signed_distance(pred_vertices, meshes)
    sd_g = hand_signed_distance(gt_vertices, meshes)
    pd = penetration_depth_mm(sd_p)
    cm_p, cm_g = contact_mask(sd_p), contact_mask(sd_g)
    ci = contact_iou_pct(cm_p, cm_g)
    ci = np.where(cm_g.any(axis=-1), ci, np.nan)
    return HandMetrics(float(mp.mean()), float(pd.mean()), _nanmean(ci), mp, pd, ci)


def _nanmean(a: np.ndarray) -> float:
    a = np.asarray(a, dtype=np.float64)
    ok = ~np.isnan(a)
    return float(a[ok].mean()) if ok.any() else float("nan")


# ---- object metrics -------------------------------------------------------------------------
def object_iou_pct(pred: MeshQuery, gt: MeshQuery, n_samples: int = 100_000, pad: float = 0.05,
                   seed: int = 0) -> float:
    """Volumetric IoU (%) of two closed meshes from inside tests on uniform samples.

    Samples are uniform in the union bounding box, padded by ``pad`` x its extent per side.
    """
    if n_samples < 100_000:
        raise ValueError("object IoU needs >= 100k samples (method.md)")
    lo = np.minimum(pred.vertices.min(0), gt.vertices.min(0)).astype(np.float64)
    hi = np.maximum(pred.vertices.max(0), gt.vertices.max(0)).astype(np.float64)
    ext = hi - lo
    lo, hi = lo - pad * ext, hi + pad * ext
    x = np.random.default_rng(seed).uniform(lo, hi, size=(n_samples, 3))
    a, b = pred.inside(x), gt.inside(x)
    union = np.count_nonzero(a | b)
    return 100.0 * np.count_nonzero(a & b) / union if union else float("nan")


def object_sdf_at_contact_mm(pred: MeshQuery, gt: MeshQuery, gt_hand_vertices: np.ndarray,
                             thresh_m: float = CONTACT_THRESH_M) -> float:
    """The predicted object's signed distance (mm, median) at the ground-truth hand's contact
    vertices (those of ``gt_hand_vertices`` (V, 3) m in contact with ``gt`` by
    ``contact_mask``); NaN when the true hand touches nothing. Negative: the predicted object
    swallows the true contact (the refinement's barrier pushes a hand there off the true
    surface); positive: it falls short of it (E pulls the hand into the true object)."""
    hv = np.asarray(gt_hand_vertices, dtype=np.float64).reshape(-1, 3)
    touch = hv[contact_mask(gt.signed_distance(hv))]
    if not len(touch):
        return float("nan")
    return float(np.median(pred.signed_distance(touch)) * 1000.0)


def chamfer_mm(pred: MeshQuery, gt: MeshQuery, n_samples: int = 10_000, seed: int = 0) -> float:
    """Chamfer distance (mm) between two surfaces: mean NN distance both ways, summed."""
    from scipy.spatial import cKDTree

    if n_samples < 10_000:
        raise ValueError("Chamfer distance needs >= 10k samples per surface (method.md)")
    rng = np.random.default_rng(seed)
    pa, pb = pred.sample_surface(n_samples, rng), gt.sample_surface(n_samples, rng)
    d_ab = cKDTree(pb).query(pa)[0]
    d_ba = cKDTree(pa).query(pb)[0]
    return float((d_ab.mean() + d_ba.mean()) * 1000.0)
