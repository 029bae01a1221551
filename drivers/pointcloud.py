"""Depth image -> fixed-size point cloud P_t (N x 3), the input of ViTaM-D reconstruction.

One function, :func:`prepare_points`, serves the live 3-D preview, the recorder's optional
point output and the reconstruction input, so all three see the same points.

Pipeline (each step optional, all vectorised numpy; Open3D for the two neighbourhood steps):

1. **workspace mask on the depth image** (uint16 mm): a distance band ``min_depth_m ..
   max_depth_m`` on z (the depth value, not the Euclidean range) - cheap, done before anything
   is back-projected;
2. **pixel budget**: when more than ``max_pixels`` pixels survive, only those on a regular
   s x s pixel grid are kept, an image-space subsampling that bounds the cost of all later steps;
3. **back-projection** with the pinhole intrinsics -> metres, camera frame (x right, y down,
   z forward). Pixel (u, v) is the pixel *centre* at column u, row v (the OpenCV / depthai
   convention: ``cx, cy`` are in the same integer-centred pixel coordinates);
4. **crop box** (axis-aligned, camera frame, metres);
5. **voxel downsampling**: one point per occupied voxel - the measured point nearest the
   voxel centroid, so points stay on the surface. The edge is at least ``voxel_size_m`` and is
   chosen from the seen surface area (sum of pixel footprints z^2 / (fx fy)) so that about
   ``voxel_target_factor * n_points`` points remain (never fewer than N when the cloud had
   more): the steps below then cost the same whatever the scene and resolution;
6. **statistical outlier removal** (Open3D ``remove_statistical_outlier``: mean distance to the
   ``outlier_neighbors`` nearest neighbours more than ``outlier_std_ratio`` standard deviations
   above the average is dropped) - *before* sampling, because farthest-point sampling would
   otherwise pick exactly the stray points;
7. **farthest point sampling** to exactly ``n_points`` (Open3D ``farthest_point_down_sample``,
   first point = the point nearest the centroid, so the result is deterministic).

Fewer than N points left (hand out of view, tight crop): all M valid points are returned once
followed by repeats of the same points in the same order (tiled) until N rows are filled; M == 0
gives N rows of zeros. :func:`prepare_points_info` reports ``n_valid`` and ``padded`` so callers
can tell (the reconstruction should skip frames with ``n_valid == 0``).
"""
from __future__ import annotations

import functools
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from .camera import Intrinsics

DEPTH_SCALE_M = 1e-3   # uint16 depth images are millimetres


@dataclass
class PointCloudConfig:
    """Settings of :func:`prepare_points` (stored with the session when points are recorded).

    Distances in metres, camera frame. Defaults suit close-range hand work (0.2-1.2 m).
    """

    n_points: int = 1024
    min_depth_m: float = 0.15
    max_depth_m: float = 1.3
    crop_box: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
    max_pixels: int = 8000           # image-space budget before back-projection (0: no limit)
    voxel_size_m: float = 0.004      # 0: no voxel downsampling
    voxel_target_factor: float = 1.3  # voxel edge adapted to leave ~ factor * n_points
    remove_outliers: bool = True
    outlier_neighbors: int = 12
    outlier_std_ratio: float = 2.0
    sampling: str = "fps"            # "fps" | "random" | "none" (no resampling: M rows)
    seed: int = 0                    # for sampling == "random"

    def __post_init__(self) -> None:
        if self.n_points <= 0:
            raise ValueError(f"n_points must be > 0, got {self.n_points}")
        if not (0 <= self.min_depth_m < self.max_depth_m):
            raise ValueError(f"need 0 <= min_depth_m < max_depth_m, got {self.min_depth_m}, "
                             f"{self.max_depth_m}")
        if self.sampling not in ("fps", "random", "none"):
            raise ValueError(f"sampling must be 'fps', 'random' or 'none', got {self.sampling!r}")
        if self.voxel_size_m < 0:
            raise ValueError("voxel_size_m must be >= 0")
        if self.crop_box is not None:
            lo, hi = (tuple(float(x) for x in c) for c in self.crop_box)
            if len(lo) != 3 or len(hi) != 3 or any(a >= b for a, b in zip(lo, hi)):
                raise ValueError(f"crop_box must be ((xmin,ymin,zmin),(xmax,ymax,zmax)) with "
                                 f"min < max, got {self.crop_box}")
            self.crop_box = (lo, hi)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "PointCloudConfig":
        known = {f for f in cls.__dataclass_fields__}
        return cls(**{k: v for k, v in d.items() if k in known})


@dataclass
class PreparedPoints:
    """Result of :func:`prepare_points_info`. points: (N, 3) float32 metres, camera frame."""

    points: np.ndarray
    n_valid: int            # distinct points before padding (== N unless padded)
    padded: bool            # True when fewer than N points were available
    counts: dict[str, int] = field(default_factory=dict)   # points after each stage


# ---- pure steps -------------------------------------------------------------------------------
@functools.lru_cache(maxsize=8)
def _rays(intr: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel ray factors (x/z, y/z), flattened row-major, float32."""
    u = (np.arange(intr.width, dtype=np.float64) - intr.cx) / intr.fx
    v = (np.arange(intr.height, dtype=np.float64) - intr.cy) / intr.fy
    rx = np.broadcast_to(u[None, :], (intr.height, intr.width)).reshape(-1).astype(np.float32)
    ry = np.broadcast_to(v[:, None], (intr.height, intr.width)).reshape(-1).astype(np.float32)
    rx.setflags(write=False)
    ry.setflags(write=False)
    return rx, ry


def _check_depth(depth: np.ndarray, intr: Intrinsics) -> np.ndarray:
    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise ValueError(f"depth must be a 2-D image, got shape {depth.shape}")
    if depth.shape != (intr.height, intr.width):
        raise ValueError(f"depth image is {depth.shape[1]}x{depth.shape[0]} but the intrinsics "
                         f"are for {intr.width}x{intr.height}")
    return depth


def valid_pixel_indices(depth: np.ndarray, min_depth_m: float = 0.0,
                        max_depth_m: float = float("inf"), max_pixels: int = 0,
                        depth_scale_m: float = DEPTH_SCALE_M) -> np.ndarray:
    """Flat (row-major) indices of pixels with min <= z <= max (z = depth * scale, metres; 0 =
    no measurement), thinned to about ``max_pixels`` on a regular pixel grid (0: no limit)."""
    return _band_indices(depth, min_depth_m, max_depth_m, max_pixels, depth_scale_m)[0]


def _band_indices(depth, min_depth_m, max_depth_m, max_pixels, depth_scale_m):
    flat = depth.reshape(-1)
    lo = max(min_depth_m / depth_scale_m, np.nextafter(0.0, 1.0))   # 0 is always invalid
    hi = max_depth_m / depth_scale_m
    if np.issubdtype(flat.dtype, np.integer):
        lo_i = int(np.ceil(lo))
        hi_i = int(min(np.floor(hi), np.iinfo(flat.dtype).max))
        mask = (flat >= lo_i) & (flat <= hi_i)
    else:
        mask = (flat >= lo) & (flat <= hi)   # NaN compares False
    count = int(np.count_nonzero(mask))
    if not max_pixels or count <= max_pixels:
        return np.flatnonzero(mask), 1
    # a regular s x s pixel grid (a 1-D stride through row-major order would alias with the
    # row length and keep whole columns); s^2 is the area each kept pixel stands for
    h, w = depth.shape
    s = int(np.ceil(np.sqrt(count / max_pixels)))
    sub = mask.reshape(h, w)[::s, ::s]
    r, c = np.nonzero(sub)
    return (r * (s * w) + c * s).astype(np.int64), s * s


def depth_to_points(depth: np.ndarray, intrinsics: Intrinsics, *, min_depth_m: float = 0.0,
                    max_depth_m: float = float("inf"), max_pixels: int = 0,
                    depth_scale_m: float = DEPTH_SCALE_M) -> np.ndarray:
    """Back-project a depth image -> (M, 3) float32 points, metres, camera frame.

    depth: (H, W) uint16 millimetres (or float, scaled by ``depth_scale_m``); 0 = invalid.
    Only pixels inside the z band are returned, in row-major order.
    """
    depth = _check_depth(depth, intrinsics)
    idx = valid_pixel_indices(depth, min_depth_m, max_depth_m, max_pixels, depth_scale_m)
    return _backproject(depth, intrinsics, idx, depth_scale_m)


def _backproject(depth: np.ndarray, intr: Intrinsics, idx: np.ndarray,
                 depth_scale_m: float) -> np.ndarray:
    rx, ry = _rays(intr)
    out = np.empty((idx.size, 3), dtype=np.float32)
    z = out[:, 2]
    np.multiply(depth.reshape(-1)[idx], depth_scale_m, out=z, casting="unsafe")
    np.multiply(rx[idx], z, out=out[:, 0])
    np.multiply(ry[idx], z, out=out[:, 1])
    return out


def box_mask(points: np.ndarray, lo, hi) -> np.ndarray:
    """(N,) bool: points (N, 3) inside the box [lo, hi], inclusive; the mask of
    ``np.all((points >= lo) & (points <= hi), axis=1)`` built column by column, ~8x faster on
    a 640 x 400 frame's 230k points (13 -> 1.5 ms: no (N, 3) temporaries, no axis reduction).
    NaN fails every comparison."""
    m = points[:, 0] >= lo[0]
    m &= points[:, 0] <= hi[0]
    for i in (1, 2):
        m &= points[:, i] >= lo[i]
        m &= points[:, i] <= hi[i]
    return m


def crop_box(points: np.ndarray, box) -> np.ndarray:
    """Points inside the axis-aligned box ((xmin, ymin, zmin), (xmax, ymax, zmax)), inclusive."""
    lo = np.asarray(box[0], dtype=np.float32)
    hi = np.asarray(box[1], dtype=np.float32)
    return points[box_mask(points, lo, hi)]


def voxel_downsample(points: np.ndarray, voxel_size: float, mode: str = "nearest") -> np.ndarray:
    """One point per occupied cubic voxel (edge ``voxel_size`` metres), ordered by voxel key.

    mode "nearest": the input point nearest the voxel's centroid, so every output point is a
    real measurement (on a curved surface a centroid lies inside it by ~ edge^2 / (8 radius));
    mode "centroid": the centroid itself. float32 in, float32 out.
    """
    if voxel_size <= 0 or len(points) == 0:
        return points
    if mode not in ("nearest", "centroid"):
        raise ValueError(f"voxel mode must be 'nearest' or 'centroid', got {mode!r}")
    p = np.asarray(points, dtype=np.float32)
    # (3, M) rows: numpy reduces and broadcasts contiguous rows far faster than (M, 3) columns
    pt = np.ascontiguousarray(p.T)
    k = np.floor(pt * np.float32(1.0 / voxel_size)).astype(np.int64)
    k -= k.min(axis=1, keepdims=True)
    span = k.max(axis=1) + 1
    key = (k[0] * span[1] + k[1]) * span[2] + k[2]
    order = np.argsort(key)   # introsort: ~5x faster than stable here; ties are harmless
    ks = key[order]
    pts = pt[:, order]
    starts = np.flatnonzero(np.r_[True, ks[1:] != ks[:-1]])
    counts = np.diff(np.r_[starts, len(ks)])
    cent = np.add.reduceat(pts.astype(np.float64), starts, axis=1) / counts
    if mode == "centroid":
        return np.ascontiguousarray(cent.T, dtype=np.float32)
    group = np.repeat(np.arange(len(starts)), counts)
    diff = pts - cent.astype(np.float32)[:, group]
    d = diff[0] * diff[0] + diff[1] * diff[1] + diff[2] * diff[2]
    best = d == np.minimum.reduceat(d, starts)[group]
    hit = np.flatnonzero(best)
    first = hit[np.r_[True, group[hit][1:] != group[hit][:-1]]]
    return np.ascontiguousarray(pts[:, first].T)


def _o3d_cloud(points: np.ndarray):
    import open3d as o3d

    return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points.astype(np.float64)))


def statistical_outlier_mask(points: np.ndarray, neighbors: int = 12,
                             std_ratio: float = 2.0) -> np.ndarray:
    """Boolean mask of inliers: mean distance to the ``neighbors`` nearest points is at most
    mean + ``std_ratio`` * std over the cloud (Open3D's statistical outlier removal)."""
    n = len(points)
    if n <= neighbors or neighbors <= 0:
        return np.ones(n, dtype=bool)
    _, kept = _o3d_cloud(points).remove_statistical_outlier(int(neighbors), float(std_ratio))
    mask = np.zeros(n, dtype=bool)
    mask[np.asarray(kept, dtype=np.int64)] = True
    return mask


def farthest_point_sample(points: np.ndarray, n: int) -> np.ndarray:
    """``n`` of the points chosen by farthest point sampling (all of them if n >= len).

    Starts from the point nearest the centroid (deterministic), then repeatedly takes the point
    farthest from those already chosen (Open3D's C++ implementation). Returns float32 copies of
    input rows, in selection order."""
    m = len(points)
    if n >= m:
        return np.ascontiguousarray(points, dtype=np.float32)
    c = np.asarray(points, dtype=np.float64) - np.mean(points, axis=0, dtype=np.float64)
    start = int(np.argmin(np.einsum("ij,ij->i", c, c)))
    down = _o3d_cloud(points).farthest_point_down_sample(int(n), start)
    return np.asarray(down.points, dtype=np.float32)


def fit_to_n(points: np.ndarray, n: int, method: str = "fps", seed: int = 0) -> np.ndarray:
    """Exactly n rows: FPS / random subset when there are more, tiling when there are fewer
    (all points once, then repeats in the same order), zeros when there are none."""
    m = len(points)
    if m == 0:
        return np.zeros((n, 3), dtype=np.float32)
    if m > n:
        if method == "fps":
            return farthest_point_sample(points, n)
        sel = np.sort(np.random.default_rng(seed).choice(m, n, replace=False))
        return np.ascontiguousarray(points[sel], dtype=np.float32)
    if m == n:
        return np.ascontiguousarray(points, dtype=np.float32)
    return np.ascontiguousarray(np.resize(points, (n, 3)), dtype=np.float32)


# ---- the one entry point ----------------------------------------------------------------------
def prepare_points_info(depth: np.ndarray, intrinsics: Intrinsics,
                        config: PointCloudConfig | None = None,
                        depth_scale_m: float = DEPTH_SCALE_M) -> PreparedPoints:
    """:func:`prepare_points` with diagnostics (valid count, padding flag, per-stage counts)."""
    cfg = config or PointCloudConfig()
    depth = _check_depth(depth, intrinsics)
    counts: dict[str, Any] = {}
    idx, px_per_pt = _band_indices(depth, cfg.min_depth_m, cfg.max_depth_m, cfg.max_pixels,
                                   depth_scale_m)
    pts = _backproject(depth, intrinsics, idx, depth_scale_m)
    counts["band"] = len(pts)
    if cfg.crop_box is not None:
        pts = crop_box(pts, cfg.crop_box)
        counts["crop"] = len(pts)
    if cfg.voxel_size_m > 0 and len(pts):
        v = cfg.voxel_size_m
        target = cfg.voxel_target_factor * cfg.n_points
        if cfg.sampling != "none" and target > 0 and len(pts) > target:
            # Seen surface ~ sum of pixel footprints (z^2 / (fx fy) per pixel, times the
            # thinning step); a voxel of edge sqrt(area / target) leaves about `target` points,
            # so the neighbourhood steps below run on ~target points whatever the scene.
            z2 = float(np.dot(pts[:, 2], pts[:, 2]))
            area = z2 * px_per_pt / (intrinsics.fx * intrinsics.fy)
            v = max(v, float(np.sqrt(area / target)))
        dense = pts
        pts = voxel_downsample(dense, v)
        n_min = min(cfg.n_points, len(dense))
        n_want = min(int(1.1 * cfg.n_points), len(dense))   # margin for outlier removal
        # Accept n_want <= count <= 1.3 target; a correction aims at the middle of that window
        # (aiming at its edge overshoots: counts fall faster than v^-2 at these sizes).
        goal = 0.5 * (n_want + 1.3 * target)
        for _ in range(4):
            # finer if below the window (never below the configured voxel), coarser if above
            n = len(pts)
            if cfg.sampling == "none" or target <= 0:
                break
            if n < n_want and v > cfg.voxel_size_m:
                v_new = max(cfg.voxel_size_m, v * min(0.95, float(np.sqrt(n / goal))))
            elif n > 1.3 * target:
                v_new = v * max(1.05, float(np.sqrt(n / goal)))
            else:
                break
            # finer needs the dense cloud; coarser can re-voxelise the (small) voxel cloud
            cand = voxel_downsample(dense if v_new < v else pts, v_new)
            if len(cand) < n_min <= n:
                break                    # coarser would drop below N: keep this one
            pts, v = cand, v_new
        counts["voxel"] = len(pts)
    if cfg.remove_outliers and len(pts):
        pts = pts[statistical_outlier_mask(pts, cfg.outlier_neighbors, cfg.outlier_std_ratio)]
        counts["outliers"] = len(pts)
    m = len(pts)
    if cfg.sampling == "none":
        return PreparedPoints(np.ascontiguousarray(pts, dtype=np.float32), m, False, counts)
    out = fit_to_n(pts, cfg.n_points, cfg.sampling, cfg.seed)
    return PreparedPoints(out, min(m, cfg.n_points), m < cfg.n_points, counts)


def prepare_points(depth: np.ndarray, intrinsics: Intrinsics,
                   config: PointCloudConfig | None = None) -> np.ndarray:
    """Depth image (uint16 mm) -> (N, 3) float32 points, metres, camera frame (N =
    ``config.n_points``, 1024 by default). See the module docstring for the steps and for what
    happens when fewer than N points are valid."""
    return prepare_points_info(depth, intrinsics, config).points
