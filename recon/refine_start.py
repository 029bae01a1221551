"""The realistic protocol's start: a model of a tracking net's hand-pose errors that is NOT the
optimiser's prior (docs/force-optimisation.md, "Realistic protocol").

Where the oracle protocol (recon.eval_refine.perturb) draws independent Gaussian errors whose
covariance is exactly L_o's metric, this model draws errors the way a visual tracker makes them:

- temporally correlated: every component is an AR(1) process over the frames (``rho``);
- heavy-tailed: the innovations are Student-t (``dof``), and every (sequence, component) gets its
  own Student-t scale, so some sequences and fingers go badly wrong;
- a bias along the camera ray: depth is what a single view gets worst, so the translation error
  has a per-sequence offset along the unit ray camera -> wrist (``ray_bias_m`` mean, with
  ``ray_bias_sd_m`` spread) on top of isotropic noise;
- larger errors where the net sees less: a finger whose joints are hidden behind the object from
  the camera (``occluded_factor``) or that touches the object (``contact_factor``, the hand
  and object points mix there) gets its joint errors scaled up, per frame.

One scale ``alpha`` for the whole set, found by bisection, makes the start's mean MPJPE equal
``target_mpjpe_mm`` (the paper's net-only error on HOT, 13.6 mm), as in the oracle protocol.
Occlusion and contact are judged from the ground truth (the model describes the net's errors;
it is never an input of the method). Lengths in metres, angles in radians, world frame.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from . import metrics as M
from .hand.skeleton import FINGER_JOINTS, FINGER_TIP, FINGERS

CONTACT_TIP_M = 0.005
"""A finger counts as touching when its GT tip is within this distance of the GT object."""


@dataclass(frozen=True)
class StartModel:
    """Parameters of the realistic start (before the common scale ``alpha``)."""

    rho: float = 0.9
    """Frame-to-frame correlation of every error component (AR(1))."""
    dof: float = 4.0
    """Student-t degrees of freedom of the innovations and of the per-sequence scales (> 2)."""
    trans_m: float = 0.004
    """Isotropic translation error per axis (one sigma), metres."""
    ray_bias_m: float = 0.006
    """Mean per-sequence translation bias along the camera ray (positive: too far), metres."""
    ray_bias_sd_m: float = 0.004
    """Spread of that bias between sequences, metres."""
    global_rad: float = 0.04
    """Global rotation error per axis, radians."""
    finger_rad: tuple[float, float, float] = (0.05, 0.12, 0.07)
    """Finger joint (twist, flexion, abduction) error in the joint's anatomical frame, radians."""
    occluded_factor: float = 1.8
    """Joint errors of a finger hidden behind the object are this much larger."""
    contact_factor: float = 1.5
    """Joint errors of a finger touching the object are this much larger."""
    target_mpjpe_mm: float = 13.6
    """The start's mean MPJPE over all frames (alpha is bisected to it)."""

    def __post_init__(self) -> None:
        if not 0.0 <= self.rho < 1.0:
            raise ValueError(f"start rho must be within [0, 1), got {self.rho}")
        if self.dof <= 2.0:
            raise ValueError(f"start dof must be > 2 (finite variance), got {self.dof}")
        vals = (self.trans_m, self.ray_bias_sd_m, self.global_rad, *self.finger_rad)
        if len(self.finger_rad) != 3 or min(vals) < 0 or self.ray_bias_m < 0:
            raise ValueError("start sigmas must be >= 0 (finger_rad: 3 components)")
        if self.occluded_factor < 1 or self.contact_factor < 1 or self.target_mpjpe_mm < 0:
            raise ValueError("occluded/contact factors must be >= 1 and the target >= 0")

    def to_dict(self) -> dict:
        return asdict(self)


def ar1(innov: np.ndarray, rho: float) -> np.ndarray:
    """AR(1) over axis 0 with unit-variance innovations kept at unit marginal variance:
    y_0 = x_0, y_t = rho y_{t-1} + sqrt(1 - rho^2) x_t."""
    y = np.array(innov, dtype=np.float64, copy=True)
    w = np.sqrt(1.0 - rho * rho)
    for t in range(1, len(y)):
        y[t] = rho * y[t - 1] + w * y[t]
    return y


def student_t(rng: np.random.Generator, dof: float, shape) -> np.ndarray:
    """Student-t draws scaled to unit variance."""
    return rng.standard_t(dof, size=shape) * np.sqrt((dof - 2.0) / dof)


def heavy_scale(rng: np.random.Generator, dof: float, shape) -> np.ndarray:
    """Per-(sequence, component) scale with E[s^2] = 1 whose product with a Gaussian is
    Student-t: s = sqrt((dof - 2) / chi2_dof)."""
    return np.sqrt((dof - 2.0) / rng.chisquare(dof, size=shape))


def finger_visibility(hand, pose: np.ndarray, trans: np.ndarray, obj_vertices, faces,
                      camera: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Per frame and finger (T, 5) bool: occluded by the object from the camera, touching it.

    A finger is occluded when the segment from the camera centre (world metres; the origin
    when unknown) to its tip or its middle joint passes through the object; touching when its
    tip is within ``CONTACT_TIP_M`` of the object surface. Fingers in ``FINGERS`` order."""
    cam = np.zeros(3) if camera is None else np.asarray(camera, np.float64)
    joints = hand.joints(pose, trans)                                   # (T, 21, 3)
    T = len(joints)
    occl = np.zeros((T, len(FINGERS)), bool)
    touch = np.zeros((T, len(FINGERS)), bool)
    s = np.linspace(0.05, 0.97, 24)                                    # along each segment
    for t in range(T):
        mq = M.MeshQuery(obj_vertices[t], faces)
        tips = np.stack([joints[t, FINGER_TIP[f]] for f in FINGERS])
        mids = np.stack([joints[t, FINGER_JOINTS[f][1]] for f in FINGERS])
        ends = np.concatenate([tips, mids])                             # (10, 3)
        seg = cam + s[None, :, None] * (ends[:, None, :] - cam)         # (10, 24, 3)
        hit = mq.inside(seg.reshape(-1, 3)).reshape(len(ends), len(s)).any(1)
        occl[t] = hit[:5] | hit[5:]
        touch[t] = mq.signed_distance(tips) < CONTACT_TIP_M
    return occl, touch


def unit_errors(model: StartModel, frames: int, rng: np.random.Generator,
                limit_frames: np.ndarray | None, ray: np.ndarray, finger_gain: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
    """One sequence's errors at alpha = 1: (T, 48) pose and (T, 3) translation offsets.

    ``ray`` (T, 3) unit camera rays to the wrist; ``finger_gain`` (T, 5) the per-frame factor
    of each finger's joint errors (occlusion, contact)."""
    T, nu = frames, model.dof
    comp = ar1(student_t(rng, nu, (T, 15, 3)), model.rho)
    comp = comp * heavy_scale(rng, nu, (1, 15, 3)) * np.asarray(model.finger_rad)
    gain = np.ones((T, 15))
    for k, f in enumerate(FINGERS):
        for j in FINGER_JOINTS[f]:
            gain[:, j - 1] = finger_gain[:, k]
    comp = comp * gain[..., None]
    fingers = (np.einsum("jck,bjc->bjk", np.asarray(limit_frames)[1:], comp)
               if limit_frames is not None else comp)
    glob = ar1(student_t(rng, nu, (T, 3)), model.rho) * heavy_scale(rng, nu, (1, 3)) \
        * model.global_rad
    iso = ar1(student_t(rng, nu, (T, 3)), model.rho) * heavy_scale(rng, nu, (1, 3)) \
        * model.trans_m
    bias = model.ray_bias_m + model.ray_bias_sd_m * rng.normal()
    dt = iso + bias * ray
    return np.concatenate([glob, fingers.reshape(T, 45)], 1), dt


def realistic_start(seqs, hand, model: StartModel, seed: int, cameras=None
                    ) -> tuple[list[np.ndarray], list[np.ndarray], float, dict]:
    """Start poses and translations for every sequence; returns (poses, trans, alpha, info).

    ``cameras``: per sequence the camera centre in world metres (None: the origin). ``info``:
    per sequence the (T, 5) occluded and touching masks, for the tests and the report."""
    rng = np.random.default_rng(seed)
    cameras = cameras or [None] * len(seqs)
    lf = getattr(hand, "limit_frames", None)
    unit, info = [], {"occluded": [], "touching": []}
    for s, cam in zip(seqs, cameras):
        occl, touch = finger_visibility(hand, s.pose, s.trans, s.obj_vertices, s.faces, cam)
        gain = np.where(occl, model.occluded_factor, 1.0) * np.where(touch, model.contact_factor,
                                                                      1.0)
        c = np.zeros(3) if cam is None else np.asarray(cam, np.float64)
        ray = s.trans - c
        ray = ray / np.maximum(np.linalg.norm(ray, axis=1, keepdims=True), 1e-9)
        unit.append(unit_errors(model, s.frames, rng, lf, ray, gain))
        info["occluded"].append(occl)
        info["touching"].append(touch)
    gt_j = [hand.joints(s.pose, s.trans) for s in seqs]
    if model.target_mpjpe_mm <= 0:
        return [s.pose.copy() for s in seqs], [s.trans.copy() for s in seqs], 0.0, info

    def mean_mpjpe(a: float) -> float:
        return float(np.concatenate([
            M.mpjpe_mm(hand.joints(s.pose + a * dp, s.trans + a * dt), g)
            for s, (dp, dt), g in zip(seqs, unit, gt_j)]).mean())

    lo, hi = 0.0, 1.0
    while mean_mpjpe(hi) < model.target_mpjpe_mm and hi < 64:
        lo, hi = hi, hi * 2
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if mean_mpjpe(mid) < model.target_mpjpe_mm else (lo, mid)
        if hi - lo < 1e-4 * hi:
            break
    a = 0.5 * (lo + hi)
    return ([s.pose + a * dp for s, (dp, _) in zip(seqs, unit)],
            [s.trans + a * dt for s, (_, dt) in zip(seqs, unit)], a, info)
