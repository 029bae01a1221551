"""Fitting the hand to the depth cloud: the first step of our refinement, before the force-aware
optimisation (not in the paper, whose optimisation sees only the object and the forces).

The network's hand is tens of millimetres off (docs/network.md), while the camera usually sees
most of the hand. A frame's pool is its cloud points off the predicted object (more than
``object_margin_m`` outside its surface) and within ``gate_m`` of the starting hand; a frame
whose pool has fewer than ``min_points`` keeps the starting hand (the object hides the hand, and
what lies near it is mostly object the predicted mesh missed). The pool's points within
``gate_m`` of the current hand (halved for the second half of the iterations) pull their
nearest hand vertex:

    E = mean_i rho(|p_i - v_nn(i)|^2) + prior_weight |theta_f - theta_f0|^2 + limit_weight L_r

with the Geman-McClure rho(r^2) = r^2 / (r^2 + scale_m^2) (a point on another object or a
flying pixel costs at most 1), theta_f the 45 finger angles (the global rotation and the
translation are free), L_r the joint-limit loss; Adam on pose and translation, the nearest
vertices refreshed every ``refresh`` iterations. The vertices' kinematics are
``BoneLinearPoints`` (linear-blend skinning written out in numpy, with its gradient).

Inputs are what the method gets in use: the cropped input cloud, the network's hand and its
object mesh; lengths in metres, every array in the frame the cloud comes in.
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import numpy as np


@dataclass
class CloudFitConfig:
    """Settings of ``fit_to_cloud`` (lengths in metres). Validated on construction."""

    enabled: bool = True
    iterations: int = 60
    lr: float = 0.01
    """Adam step (radians for the pose, metres for the translation)."""
    gate_m: float = 0.03
    """Cloud points farther than this from every hand vertex are not the hand's (halved for
    the second half of the iterations)."""
    scale_m: float = 0.01
    """Geman-McClure scale: residuals beyond it count less and less."""
    object_margin_m: float = 0.008
    """Points inside the predicted object or within this of its surface are the object's."""
    prior_weight: float = 1e-3
    """Per rad^2 of finger-angle change from the start."""
    limit_weight: float = 1e-2
    """Per rad^2 of joint-limit violation."""
    refresh: int = 10
    """Iterations between nearest-vertex refreshes."""
    max_points: int = 2048
    """Cloud points used per frame (a fixed-seed random subset of larger clouds)."""
    vertex_stride: int = 4
    """Every this many hand vertices stand for the surface (cost ~ vertices / stride)."""
    min_points: int = 200
    """A frame with fewer hand points than this (of the ``max_points`` subset) within
    ``gate_m`` of the starting hand keeps the starting hand: the camera barely sees the hand
    there, and what lies near it is mostly object the predicted mesh missed."""

    def __post_init__(self) -> None:
        for name in ("iterations", "refresh", "max_points", "vertex_stride", "min_points"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < (0 if name in ("iterations", "min_points") else 1):
                raise ValueError(f"cloud fit {name} must be a positive integer, got {v!r}")
        for name in ("lr", "gate_m", "scale_m"):
            if not 0 < getattr(self, name) < float("inf"):
                raise ValueError(f"cloud fit {name} must be a finite number > 0")
        for name in ("object_margin_m", "prior_weight", "limit_weight"):
            if not 0 <= getattr(self, name) < float("inf"):
                raise ValueError(f"cloud fit {name} must be a finite number >= 0")

    def to_dict(self) -> dict:
        return asdict(self)


def subsample(points: np.ndarray, n: int) -> np.ndarray:
    """At most ``n`` finite points (m) of a cloud, a fixed-seed random subset (deterministic)."""
    p = np.asarray(points, np.float64).reshape(-1, 3)
    p = p[np.isfinite(p).all(1)]
    if len(p) > n:
        p = p[np.sort(np.random.default_rng(0).choice(len(p), n, replace=False))]
    return p


def hand_points(points: np.ndarray, object_vertices, object_faces, margin_m: float) -> np.ndarray:
    """The points that are not the object's: outside the predicted mesh by more than
    ``margin_m`` (all points when there is no mesh)."""
    if object_faces is None or len(object_faces) == 0 or len(points) == 0:
        return points
    from .metrics import MeshQuery
    sd = MeshQuery(np.asarray(object_vertices, np.float64), np.asarray(object_faces)).signed_distance(points)
    return points[sd > margin_m]


def energy_grad(v: np.ndarray, pts: np.ndarray, nn: np.ndarray, scale_m: float
                ) -> tuple[float, np.ndarray]:
    """The data term of one frame and its gradient on the vertices: v (V, 3), pts (n, 3) with
    their nearest-vertex indices nn (n,). Returns (E, dE/dv (V, 3))."""
    g = np.zeros_like(v)
    if len(pts) == 0:
        return 0.0, g
    d = v[nn] - pts
    r2 = (d * d).sum(1)
    s2 = scale_m * scale_m
    e = float(np.mean(r2 / (r2 + s2)))
    w = (2.0 * s2 / len(pts)) / (r2 + s2) ** 2
    for c in range(3):
        g[:, c] = np.bincount(nn, weights=w * d[:, c], minlength=len(v))
    return e, g


@dataclass
class CloudFitResult:
    """pose (B, 48), trans (B, 3) m; points (B,) cloud points that counted at the end;
    energy (B,) the data term at the end; ms_per_frame."""

    pose: np.ndarray
    trans: np.ndarray
    points: np.ndarray
    energy: np.ndarray
    ms_per_frame: float


def _gate(cfg: CloudFitConfig, it: int) -> float:
    """The nearest-vertex gate at iteration ``it``: ``gate_m``, halved for the second half."""
    return cfg.gate_m if it < cfg.iterations // 2 else cfg.gate_m / 2


def fit_to_cloud(hand, pose0, trans0, clouds, objects=None,
                 config: CloudFitConfig | None = None) -> CloudFitResult:
    """Fit B hands to their frames' clouds. ``hand``: a ``recon.force_hand.HotHandForward``;
    pose0 (B, 48) axis-angle, trans0 (B, 3) m: the start (the network's hand); clouds: B
    arrays (n_b, 3) m; objects: B (vertices, faces) of the predicted object or None."""
    from scipy.spatial import cKDTree

    from .force_opt_numpy import _Adam          # the numpy refinement's Adam (torch's update)
    from .hand.keypoint_kinematics import limit_loss_grad
    cfg = config or CloudFitConfig()
    t0 = time.perf_counter()
    pose0 = np.array(pose0, np.float64).reshape(-1, 48)
    trans0 = np.array(trans0, np.float64).reshape(-1, 3)
    B = len(pose0)
    pose, trans = pose0.copy(), trans0.copy()
    counted = np.zeros(B, int)
    energy = np.zeros(B)
    if not cfg.enabled or cfg.iterations == 0 or B == 0:
        return CloudFitResult(pose, trans, counted, energy, 0.0)
    kin = hand.numpy_points()
    basis = hand.numpy_vertex_basis(cfg.vertex_stride)
    v, state = kin.points(pose, trans, basis)
    gate0 = _gate(cfg, 0)
    pts, sel, keep = [], [], np.zeros(B, bool)
    for b in range(B):
        p = subsample(clouds[b], cfg.max_points)
        if objects is not None and objects[b] is not None:
            p = hand_points(p, objects[b][0], objects[b][1], cfg.object_margin_m)
        # the pool: points near the starting hand only, so that the hand cannot walk onto
        # surfaces (object the predicted mesh missed) it did not start near; its nearest
        # vertices are the first iteration's
        d, nn = (cKDTree(v[b]).query(p, distance_upper_bound=cfg.gate_m) if len(p)
                 else (np.zeros(0), np.zeros(0, int)))
        near = np.isfinite(d)
        p, d, nn = p[near], d[near], nn[near]
        keep[b] = len(p) < cfg.min_points
        if keep[b]:                # not fitted: no point counts, the start is returned
            p, d, nn = p[:0], d[:0], nn[:0]
        first = d < gate0 if gate0 < cfg.gate_m else np.ones(len(p), bool)
        pts.append(p)
        sel.append((p[first], nn[first]))
    frames, lo, hi = hand.numpy_limits()
    opt_p, opt_t = _Adam(pose, cfg.lr), _Adam(trans, cfg.lr)
    for it in range(cfg.iterations):
        if it:
            v, state = kin.points(pose, trans, basis)
        if it and it % cfg.refresh == 0:
            gate = _gate(cfg, it)
            for b in range(B):
                if len(pts[b]) == 0:
                    sel[b] = (pts[b], np.zeros(0, int))
                    continue
                d, nn = cKDTree(v[b]).query(pts[b], distance_upper_bound=gate)
                ok = np.isfinite(d)
                sel[b] = (pts[b][ok], nn[ok])
        gv = np.zeros_like(v)
        for b in range(B):
            energy[b], gv[b] = energy_grad(v[b], sel[b][0], sel[b][1], cfg.scale_m)
            counted[b] = len(sel[b][0])
        gp, gt = kin.vjp(state, gv)
        _, gl = limit_loss_grad(pose, frames, lo, hi)
        gp = gp + cfg.limit_weight * gl
        gp[:, 3:] += 2.0 * cfg.prior_weight * (pose[:, 3:] - pose0[:, 3:])
        pose = opt_p.step(pose, gp)
        trans = opt_t.step(trans, gt)
    pose[keep], trans[keep] = pose0[keep], trans0[keep]
    ms = 1e3 * (time.perf_counter() - t0) / B
    return CloudFitResult(pose, trans, counted, energy, ms)
