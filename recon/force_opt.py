"""Force-aware hand-pose optimisation with DF-Field (ViTaM-D paper sec. 4.3; docs/force-optimisation.md).

Refines hand poses (axis-angle, 48 values, MANO order, flat-hand mean) and translations
(metres) of all frames of a sequence in ONE batched Adam optimisation against per-frame object
surfaces, using the glove's forces:

    theta* = argmin  w_E E + w_B B + w_r L_r + w_o L_o  (+ w_t temporal, off by default)

with E, B the DF-Field energies between hand points (22 region keypoints, or every hand vertex
in the ``pairs="vertices"`` ablation) and object vertices within the ball-query radius R.

Frames are independent unless ``temporal_weight > 0``: the loss is a sum of per-frame terms and
Adam's update is elementwise, so a batch gives the same result as refining frames one by one.
Neighbours come from one KD-tree over all frames' object vertices (each frame shifted far apart
along x, so one query serves the whole batch), refreshed every ``refresh_every`` iterations;
in between, the iteration is pure tensor maths with no Python loop over frames or pairs.

L_o's metric (``prior``): by default the Mahalanobis distance of the visual net's error model
(``NET_SIGMA_*``), with the optimisation variables whitened by it so that Adam's steps scale with
each component's expected error; ``prior="paper"``: plain radians (``prior_parameterisation``).

Contact keypoints (``contact_keypoints``, tactile mode): the keypoint of a region with force is
the force-weighted centroid of its taxels on the posed skin (where the region touches), so E
pulls a point onto the object that lies on it at the true pose; other regions keep the mean of
their taxels. Needs a hand model with ``region_basis`` (recon.force_hand).

Penetration awareness: at every refresh each hand point gets a sign (inside / outside) from the
normal of its nearest object vertex; inside points see a negative signed distance in the barrier
(which is then strongly repulsive) and keep a pair with their nearest vertex even beyond R.

Two implementations of the same optimisation (``ForceOptConfig.backend``): ``numpy`` (the
default; recon.force_opt_numpy: the keypoint path in float64 with every gradient written out,
~5x faster for a streaming frame, where torch's per-op autograd overhead dominated) and
``torch`` (autograd in ``dtype``; the vertices ablation and hand models without the numpy
kinematics always use it). Tests hold the two to the same iterates.

All lengths are metres in the object's frame (whatever frame the object vertices are given in;
the hand model must pose into the same frame).
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Callable, Literal, Protocol, get_args

import numpy as np
import torch

from drivers.glove_layout import N_REGIONS, default_layout
from drivers.glove_spec import COLS, ROWS

from . import energies as en

Mode = Literal["tactile", "fixed", "off"]
"""Where the per-point forces M_j come from: the glove (``tactile``), a constant near the object
(``fixed``, the paper's fixed-M ablation) or no optimisation at all (``off``)."""
Pairs = Literal["keypoints", "vertices"]
"""Which hand points pair with the object: the 22 region keypoints or every hand vertex (the
paper's ablation)."""
Prior = Literal["net", "paper"]
"""L_o's metric (``prior_parameterisation``)."""
Backend = Literal["numpy", "torch"]
"""How the optimisation is computed (``ForceOptConfig.backend``)."""
Limits = Literal["paper", "model"]
"""L_r's joint limits: twist + |angle| > pi/2 (``paper``) or twist + the hand model's
anatomical limits (``model``)."""
MODES: tuple[str, ...] = get_args(Mode)
PAIRS: tuple[str, ...] = get_args(Pairs)
PRIORS: tuple[str, ...] = get_args(Prior)
LIMITS: tuple[str, ...] = get_args(Limits)
BACKENDS: tuple[str, ...] = get_args(Backend)
NET_SIGMA_TRANS_M = 0.005
NET_SIGMA_GLOBAL_RAD = 0.05
NET_SIGMA_FINGER_RAD = (0.03, 0.15, 0.05)
"""The error model of the visual net's hand pose (one standard deviation): translation per axis
(metres), global rotation per axis (radians), and each finger joint's (twist, flexion,
abduction) components (radians) in the joint's anatomical frame - a net's finger errors are
mostly flexion. L_o's default metric (``prior="net"``) and the evaluation's noise model
(recon.eval_refine) both use it; with a trained net, set them from its validation errors."""
_SHIFT_M = 1000.0  # x offset between frames in the shared KD-tree (>> any object size)


@dataclass
class ForceOptConfig:
    """Every setting of the optimisation; stored (``to_dict``) with every result.

    Validated on construction (``__post_init__``); ``validate()`` checks again after fields
    were changed in place. Lengths in metres, angles in radians, forces in the calibration's
    units.
    """

    mode: Mode = "tactile"
    """tactile (the glove's forces) | fixed (``fixed_force`` near the object) | off."""
    pairs: Pairs = "keypoints"
    """keypoints (22 region keypoints) | vertices (every hand vertex; the paper's ablation)."""
    radius_m: float = 0.005
    """Ball-query radius R: object vertices within it pair with a hand point."""
    l_hat_m: float = en.L_HAT_M
    """Barrier threshold l_hat."""
    l_min_m: float = en.L_MIN_M
    """Clamp for kappa and the barrier's log."""
    max_neighbours: int = 4
    """The ball query keeps the nearest <= this many vertices within R."""
    inside_nearest: bool = True
    """An inside hand point always pairs with its nearest vertex (even beyond R)."""
    force_reach_m: float = 0.05
    """> radius: a point with force and no vertex within R pairs with its nearest vertex up to
    this distance (0: off)."""
    fixed_force: float = 0.5
    """Fixed-M mode: M_j for regions near the object."""
    fixed_contact_m: float = 0.003
    """Fixed-M mode: "near" = keypoint within this distance of the object (or inside)."""
    fixed_reach: bool = False
    """Fixed-M mode with the tactile mode's pairing rule: a point within ``force_reach_m`` of
    the object counts as near (M = fixed_force) and pairs with its nearest vertex, as a point
    with force does in tactile mode (so tactile vs fixed-M compares where M comes from, not
    the pairing)."""
    force_scale: float = 3.0
    """Tactile mode: M_j = force_scale * mean region force. 3 ~ 1 / 0.32, the glove's gain
    against the contact pressure (the realistic sensor, fitted to the real HOT sample): the
    weights were chosen with forces of the ideal sensor's size (realistic protocol, development
    seed 1701: 1 -> 3 = -8.7 -> -10.7 % MPJPE; docs/force-optimisation.md)."""
    force_threshold: float = 0.0
    """Region forces <= this count as no force."""
    force_rel_threshold: float = 0.0
    """Robust forces: a region whose force is below this fraction of the frame's strongest
    region counts as no force (row/column crosstalk and noise peaks are ghosts of a few per
    cent of a pressed cell; 0: off)."""
    force_persist: int = 0
    """Contact persistence (batched refinement only; frames in sequence order): a region's
    force at frame t counts only when the region has force in a majority of the frames
    t - p .. t + p (p = this; isolated blips are false positives; 0: off)."""
    contact_keypoints: bool = True
    """Tactile mode: the keypoint of a region with force is the force-weighted centroid of its
    taxels (where it touches), not the mean of all its taxels (needs ``hand.region_basis``)."""
    contact_power: float = 1.0
    """Taxel weight = force ** contact_power (contact keypoints)."""
    lr: float = 2e-3
    """Adam's learning rate (in optimisation units, ``prior_parameterisation``)."""
    iterations: int = 100
    """Adam iterations of a batched refinement."""
    refresh_every: int = 5
    """Pairs (ball query, inside signs) are recomputed every this many iterations."""
    limits: Limits = "model"
    """L_r: "paper" (twist + |angle| > pi/2) or "model" (twist + the hand model's anatomical
    joint limits)."""
    use_e: bool = True
    """Ablation switch: the relative energy E."""
    use_b: bool = True
    """Ablation switch: the barrier B."""
    use_lr: bool = True
    """Ablation switch: the joint-limit loss L_r."""
    use_lo: bool = True
    """Ablation switch: the prior L_o."""
    w_e: float = 20000.0
    """Weight of E (the paper leaves the weights open; chosen on development data,
    docs/force-optimisation.md)."""
    w_b: float = 300.0
    """Weight of B."""
    w_r: float = 1.0
    """Weight of L_r."""
    w_o: float = 0.01
    """Weight of L_o."""
    optimise_fingers: bool = True
    """The 15 finger joints move."""
    optimise_global_rot: bool = True
    """The global rotation moves."""
    optimise_trans: bool = True
    """The translation moves."""
    trans_unit_m: float = 0.1
    """Prior "paper": translation is optimised (and counted in L_o) in these units (an Adam
    step moves ~lr of them); also the translation unit of the temporal term."""
    prior: Prior = "net"
    """L_o's metric: "net" = Mahalanobis with the visual net's error scales below, optimised in
    whitened units; "paper" = ||theta* - theta||^2 in radians (+ trans_unit_m)."""
    prior_sigma_trans_m: float = NET_SIGMA_TRANS_M
    """Prior "net": the net's translation error per axis (one sigma)."""
    prior_sigma_global_rad: float = NET_SIGMA_GLOBAL_RAD
    """Prior "net": the net's global-rotation error per axis (one sigma)."""
    prior_sigma_finger_rad: tuple[float, float, float] = NET_SIGMA_FINGER_RAD
    """Prior "net": the net's finger-joint error (twist, flexion, abduction), one sigma each."""
    prior_sigma_joint_rad: tuple | None = None
    """Prior "net": optional per-joint sigmas (15 x (twist, flexion, abduction)), MANO finger
    order, overriding ``prior_sigma_finger_rad`` (a fitted error model, recon.refine_prior)."""
    prior_step: float = 10.0
    """Prior "net": one optimisation unit = prior_step sigmas (an Adam step moves ~ lr *
    prior_step sigmas)."""
    temporal_weight: float = 0.0
    """Optional smoothness between consecutive frames (0: off, frames independent)."""
    detach_kappa: bool = False
    """Treat kappa as a constant per iteration."""
    contact_slack_m: float = 0.0
    """The glove's slack: a pressed taxel may lie up to this far from where the hand model puts
    it, so E acts on the pair distance beyond it, max(l - slack, 0) (0: the paper's E)."""
    stream_iterations: int = 25
    """Iterations per frame of the streaming entry point (it starts from part of the previous
    frame's correction)."""
    stream_carry: float = 0.5
    """Fraction of the previous correction the streaming entry point starts from
    (StreamingRefiner; 0 = cold start, 1 = all of it)."""
    threads: int | None = 1
    """Torch threads for the optimisation (small tensors: one thread is as fast and immune to
    contention; None: torch's default)."""
    dtype: str = "float32"
    """Torch dtype of the torch path, by name ("float32", "float64")."""
    backend: Backend = "numpy"
    """numpy: keypoint pairs in numpy float64 with the gradients written out
    (recon.force_opt_numpy; the same iterates as torch in float64, ~5x faster for a streaming
    frame); torch: autograd in ``dtype``. The vertices ablation, and hand models without
    ``numpy_points``, always take the torch path."""

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> "ForceOptConfig":
        """Check every field (ValueError with one line naming it); returns self."""
        _one_of("mode", self.mode, MODES)
        _one_of("pairs", self.pairs, PAIRS)
        if self.force_persist < 0 or not 0.0 <= self.force_rel_threshold < 1.0:
            raise ValueError("force_persist >= 0 and 0 <= force_rel_threshold < 1 required")
        if self.iterations < 0 or self.refresh_every < 1 or self.max_neighbours < 1:
            raise ValueError("iterations >= 0, refresh_every >= 1, max_neighbours >= 1 required")
        if not 0.0 <= self.stream_carry <= 1.0:
            raise ValueError("stream_carry must be within [0, 1]")
        _one_of("prior", self.prior, PRIORS)
        _one_of("backend", self.backend, BACKENDS)
        sig = (self.prior_sigma_trans_m, self.prior_sigma_global_rad, *self.prior_sigma_finger_rad)
        if len(self.prior_sigma_finger_rad) != 3 or min(sig) <= 0 or self.prior_step <= 0:
            raise ValueError("prior sigmas (3 finger components) and prior_step must be > 0")
        if self.prior_sigma_joint_rad is not None:
            js = np.asarray(self.prior_sigma_joint_rad, dtype=np.float64)
            if js.shape != (15, 3) or not np.all(js > 0):
                raise ValueError("prior_sigma_joint_rad must be 15 x 3 positive sigmas")
        if self.limits not in LIMITS:
            raise ValueError(f"limits must be 'paper' or 'model', got {self.limits!r}")
        if self.contact_slack_m < 0:
            raise ValueError("contact_slack_m must be >= 0")
        if not 0 < self.l_min_m < self.l_hat_m or self.radius_m <= 0:
            raise ValueError("need 0 < l_min < l_hat and radius > 0")
        dt = getattr(torch, str(self.dtype), None)
        if not isinstance(dt, torch.dtype) or not dt.is_floating_point:
            raise ValueError(f"dtype must name a torch floating dtype, got {self.dtype!r}")
        return self

    def to_dict(self) -> dict:
        """Every field as plain values (JSON-ready; the tuple stays a tuple)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "ForceOptConfig":
        """The config ``to_dict`` (or its JSON round trip) describes; unknown keys are an
        error (a typo must not silently fall back to a default)."""
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"unknown force-optimisation setting(s): {', '.join(unknown)}")
        kw = dict(d)
        if "prior_sigma_finger_rad" in kw:
            kw["prior_sigma_finger_rad"] = tuple(kw["prior_sigma_finger_rad"])
        if kw.get("prior_sigma_joint_rad") is not None:
            kw["prior_sigma_joint_rad"] = tuple(tuple(r) for r in kw["prior_sigma_joint_rad"])
        return cls(**kw)


def _one_of(name: str, value, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise ValueError(f"{name} must be one of {', '.join(allowed)}, got {value!r}")


@dataclass
class HandPoints:
    """Posed hand points in metres: region keypoints (B, 22, 3), optionally vertices (B, V, 3)."""

    keypoints: torch.Tensor
    vertices: torch.Tensor | None = None


class PoseForward(Protocol):
    """What the optimiser needs from a hand model (recon.hand adapts to it; tests use toys).

    ``twist_axes`` (15, 3): unit bone directions of the rest hand for the 15 finger joints.
    ``vertex_taxel`` (V,) long: nearest taxel of each vertex (only for ``pairs="vertices"``).
    """

    twist_axes: torch.Tensor
    vertex_taxel: torch.Tensor | None

    def __call__(self, pose: torch.Tensor, trans: torch.Tensor, vertices: bool) -> HandPoints: ...


@dataclass
class RefineResult:
    """Refined poses and per-frame diagnostics of one optimisation."""

    pose: np.ndarray
    """(B, 48) refined axis-angle pose (MANO order)."""
    trans: np.ndarray
    """(B, 3) refined translation, metres."""
    diagnostics: dict[str, np.ndarray]
    """Per-frame arrays (B,): the energies E, B, L_r, L_o, total; pairs, inside_points,
    iterations."""
    config: dict
    """``ForceOptConfig.to_dict()`` of the run."""
    seconds: float
    """Wall time of the whole refinement."""
    frames: int
    """B."""
    history: list[float] = field(default_factory=list)
    """Total loss per iteration (iterations + 1 values)."""

    @property
    def ms_per_frame(self) -> float:
        """Wall time per frame, milliseconds."""
        return 1000.0 * self.seconds / max(self.frames, 1)


# ---- object side ----------------------------------------------------------------------------
def normal_accumulator(vertices: np.ndarray, faces: np.ndarray):
    """Sparse (V, F) matrix summing face normals into vertex normals, with vertices at the same
    position (duplicated seams) sharing their sum."""
    from scipy.sparse import csr_matrix

    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    _, key = np.unique(np.round(v, 7), axis=0, return_inverse=True)
    key = key.reshape(-1)
    F = len(f)
    inc = csr_matrix((np.ones(3 * F), (key[f.reshape(-1)], np.repeat(np.arange(F), 3))),
                     shape=(key.max() + 1, F))
    return inc, key


def vertex_normals(vertices: np.ndarray, faces: np.ndarray, acc=None) -> np.ndarray:
    """Area-weighted unit vertex normals of a triangle mesh (outward for CCW faces).

    ``vertices`` (V, 3) or (B, V, 3) sharing ``faces``; ``acc`` from ``normal_accumulator``
    (computed when not given). Vertices at the same position share their normal.
    """
    v = np.asarray(vertices, dtype=np.float64)
    single = v.ndim == 2
    v = v[None] if single else v
    f = np.asarray(faces, dtype=np.int64)
    inc, key = acc if acc is not None else normal_accumulator(v[0], f)
    fn = np.cross(v[:, f[:, 1]] - v[:, f[:, 0]], v[:, f[:, 2]] - v[:, f[:, 0]])   # (B, F, 3)
    B, F = fn.shape[:2]
    summed = (inc @ fn.transpose(1, 0, 2).reshape(F, B * 3)).reshape(-1, B, 3)
    n = summed[key].transpose(1, 0, 2)
    n = n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
    return n[0] if single else n


class ObjectBatch:
    """Per-frame object surfaces of a batch: vertices (+ normals for inside tests) in one KD-tree.

    ``vertices``: list of B arrays (V_b, 3) metres (or a (B, V, 3) array); ``faces``: one (F, 3)
    array shared by all frames, a list of B, or None (no inside information: every hand point
    is treated as outside). ``accumulator``: ``normal_accumulator(vertices[0], faces)`` when
    the caller already has it (the same mesh topology frame after frame).
    """

    def __init__(self, vertices, faces=None, accumulator=None) -> None:
        from scipy.spatial import cKDTree

        verts = [np.asarray(v, dtype=np.float64).reshape(-1, 3) for v in vertices]
        if not verts or any(len(v) == 0 for v in verts):
            raise ValueError("every frame needs a non-empty object vertex array")
        self.frames = len(verts)
        if faces is None:
            normals = None
        else:
            shared = not isinstance(faces, (list, tuple))
            fl = [faces] * self.frames if shared else faces
            if len(fl) != self.frames:
                raise ValueError(f"{len(fl)} face arrays for {self.frames} frames")
            if shared and len(set(len(v) for v in verts)) == 1:
                # one topology: the seam merge and the accumulator are shared, one sparse product
                acc = accumulator or normal_accumulator(verts[0], faces)
                normals = list(vertex_normals(np.stack(verts), faces, acc))
            else:
                normals = [vertex_normals(v, f) for v, f in zip(verts, fl)]
        self.counts = np.array([len(v) for v in verts])
        self.lo = np.stack([v.min(0) for v in verts])   # per-frame bounding boxes
        self.hi = np.stack([v.max(0) for v in verts])
        self.offsets = np.concatenate([[0], np.cumsum(self.counts)])
        flat = np.concatenate(verts)
        self.frame_of = np.repeat(np.arange(self.frames), self.counts)
        shifted = flat.copy()
        shifted[:, 0] += self.frame_of * _SHIFT_M
        self.tree = cKDTree(shifted)
        # one padding row at the end (index = total) for missing neighbours
        self.flat = np.concatenate([flat, np.zeros((1, 3))])
        self.normals = None if normals is None else np.concatenate(
            normals + [np.zeros((1, 3))])

    def query(self, points: np.ndarray, k: int, radius: float, inside_nearest: bool,
              reach: np.ndarray | None = None):
        """Ball query for hand points (B, P, 3) metres.

        Returns idx (B, P, k) into ``flat`` (padding = last row), valid (B, P, k) bool,
        inside (B, P) bool, nearest distance (B, P) metres.
        """
        B, P, _ = points.shape
        q = points.reshape(B * P, 3).astype(np.float64).copy()
        q[:, 0] += np.repeat(np.arange(B), P) * _SHIFT_M
        pad = len(self.flat) - 1
        # two queries: the nearest vertex of every point (inside test, reach), then the ball
        # query proper with a tight bound, which lets the tree prune (much faster for vertices)
        dist, idx = self.tree.query(q, k=k, distance_upper_bound=radius)
        dist, idx = dist.reshape(B * P, k), idx.reshape(B * P, k)
        missing = idx >= pad
        none_near = missing[:, 0]
        d1, i1 = dist[:, 0].copy(), idx[:, 0].copy()
        # the unbounded nearest-vertex query only where it can matter: points with nothing
        # within R that lie in their frame's object bounding box (could be inside) or carry
        # force (reach)
        p_flat = points.reshape(B * P, 3)
        fr = np.repeat(np.arange(B), P)
        in_box = np.all((p_flat >= self.lo[fr]) & (p_flat <= self.hi[fr]), axis=1)
        need = none_near & (in_box if reach is None else (in_box | (reach.reshape(-1) > 0)))
        if need.any():
            dn, inn = self.tree.query(q[need], k=1, distance_upper_bound=_SHIFT_M / 4)
            d1[need], i1[need] = dn, inn
        # a point with nothing within R carries its nearest vertex in slot 0 (used only when it
        # is inside or within its force reach)
        idx[none_near, 0] = np.minimum(i1[none_near], pad)
        dist[none_near, 0] = d1[none_near]
        missing[:, 0] = i1 >= pad
        idx = np.where(missing, pad, idx)
        valid = (dist < radius) & ~missing
        if self.normals is not None:
            nn = np.minimum(i1, pad)
            off = points.reshape(B * P, 3) - self.flat[nn]
            inside = ((off * self.normals[nn]).sum(-1) < 0) & (i1 < pad)
        else:
            inside = np.zeros(B * P, dtype=bool)
        if inside_nearest:
            valid[:, 0] |= inside
        if reach is not None:
            valid[:, 0] |= (dist[:, 0] < reach.reshape(-1)) & ~missing[:, 0]
        return (idx.reshape(B, P, k), valid.reshape(B, P, k), inside.reshape(B, P),
                np.where(i1 < pad, d1, np.inf).reshape(B, P))


# ---- forces -----------------------------------------------------------------------------------
def region_forces(forces: np.ndarray, layout=None) -> np.ndarray:
    """(B, ROWS, COLS) calibrated tactile arrays -> (B, N_REGIONS) mean force M_j of each
    region (calibration units)."""
    lay = layout or default_layout()
    return lay.region_means(np.asarray(forces, dtype=np.float64).reshape(-1, ROWS, COLS))


def taxel_forces(forces: np.ndarray, layout=None) -> np.ndarray:
    """(B, ROWS, COLS) -> (B, T) per-taxel forces in layout order (T = the layout's taxel
    count, 456 for the ViTaM glove)."""
    lay = layout or default_layout()
    return lay.gather(np.asarray(forces, dtype=np.float64).reshape(-1, ROWS, COLS))


def contact_weights(forces: np.ndarray, has_force: np.ndarray, layout=None,
                    power: float = 1.0) -> np.ndarray:
    """(B, ROWS, COLS) forces, (B, N_REGIONS) bool -> (B, N_REGIONS, T) taxel weights of the
    region keypoints.

    A region with force gets its taxels weighted by their force (the centroid of where it
    touches: at the true pose that point lies on the object surface, while the mean of all
    the region's taxels lies off it when only part of the patch touches); any other region
    keeps the plain mean of its taxels. Rows sum to 1.
    """
    lay = layout or default_layout()
    reg = np.asarray(lay.region, dtype=np.int64)
    tf = np.clip(taxel_forces(forces, lay), 0.0, None) ** power         # (B, T)
    B, T = tf.shape
    member = np.zeros((N_REGIONS, T))
    member[reg, np.arange(T)] = 1.0
    w = tf[:, None, :] * member[None]                                   # (B, N_REGIONS, T)
    tot = w.sum(-1, keepdims=True)
    use = np.asarray(has_force, bool)[..., None] & (tot > 0)
    uni = member / np.maximum(member.sum(1, keepdims=True), 1)
    return np.where(use, w / np.maximum(tot, 1e-300), uni[None])


# ---- the optimiser ----------------------------------------------------------------------------
def prior_parameterisation(cfg: ForceOptConfig, hand, dtype=torch.float64
                           ) -> tuple[torch.Tensor, float, float]:
    """The optimisation variables (x_p (B, 16, 3), x_t (B, 3)) and L_o's metric.

    Per joint j (0 = global rotation, then the 15 finger joints, MANO order): pose_j = pose0_j
    + A_j x_p,j; trans = trans0 + t_unit x_t; L_o = ||c x_p||^2 + ||c x_t||^2.
    Returns (A (16, 3, 3), t_unit metres, c).

    ``prior="paper"``: A_j = I, t_unit = trans_unit_m, c = 1, so L_o = ||theta* - theta||^2 in
    radians with translation in trans_unit_m units, and an Adam step moves ~lr radians.
    ``prior="net"``: c x is the pose change in units of the net's error standard deviations
    (global rotation and translation per axis; each finger joint per (twist, flexion,
    abduction) component in its anatomical frame F_j, the hand's ``limit_frames``, identity
    for hands without), so L_o is the Mahalanobis distance of that error model, and an Adam
    step moves each component by ~lr * prior_step of its sigmas: a component the net gets right
    to 0.03 rad moves 5x slower than one it gets wrong by 0.15 rad. c = prior_step.
    """
    if cfg.prior == "paper":
        return torch.eye(3, dtype=dtype).expand(16, 3, 3).clone(), cfg.trans_unit_m, 1.0
    s = cfg.prior_step
    frames = getattr(hand, "limit_frames", None)
    F = (np.asarray(frames, dtype=np.float64)[1:] if frames is not None
         else np.broadcast_to(np.eye(3), (15, 3, 3)))
    sig = np.asarray(cfg.prior_sigma_finger_rad, dtype=np.float64) * s
    sig = (np.broadcast_to(sig, (15, 3)) if cfg.prior_sigma_joint_rad is None
           else np.asarray(cfg.prior_sigma_joint_rad, dtype=np.float64) * s)
    # rows of F_j are the joint's (twist, flexion, abduction) axes: axis-angle = F_j^T components
    fingers = F.transpose(0, 2, 1) * sig[:, None, :]
    A = np.concatenate([np.eye(3)[None] * cfg.prior_sigma_global_rad * s, fingers])
    return torch.as_tensor(A, dtype=dtype), cfg.prior_sigma_trans_m * s, s


def refine(hand: PoseForward, pose0, trans0, objects: ObjectBatch, forces=None,
           config: ForceOptConfig | None = None, init_pose=None, init_trans=None,
           layout=None, callback: Callable[[int, float], None] | None = None) -> RefineResult:
    """Refine B frames at once.

    pose0 (B, 48) axis-angle and trans0 (B, 3) metres: the initial (network) prediction that
    L_o anchors to; init_pose / init_trans: optional warm start (defaults to pose0 / trans0);
    objects: ObjectBatch of the B frames; forces: (B, ROWS, COLS) calibrated tactile arrays
    (needed in tactile mode), or None. ``callback(iteration, total_loss)`` after every loss.
    """
    cfg = (config or ForceOptConfig()).validate()
    from . import force_opt_numpy

    if force_opt_numpy.supports(hand, cfg):
        return force_opt_numpy.refine_numpy(hand, pose0, trans0, objects, forces, cfg, init_pose,
                                            init_trans, layout, callback)
    if cfg.mode != "off" and cfg.iterations:
        warm_up()
    t_start = time.perf_counter()
    old_threads = torch.get_num_threads()
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    try:
        problem = _problem(hand, cfg, pose0, trans0, objects, forces, layout)
        var = _variables(problem, init_pose, init_trans)
        iters = cfg.iterations if (cfg.mode != "off" and var.params) else 0
        history = _optimise(problem, var, iters, callback)
        return _result(problem, var, iters, history, pose0, trans0, t_start)
    finally:
        if cfg.threads:
            torch.set_num_threads(old_threads)


_WARM = False


def warm_up(hand=None, config: ForceOptConfig | None = None) -> None:
    """Pay the process's one-off cost of optimising on the torch path now: constructing the
    first torch optimiser imports ``torch._dynamo`` (~2.6 s on the 2-core development machine).
    ``refine`` calls it before starting its clock, so no frame's time includes it; a near-live
    worker calls it before it reports ready, so its first frame is not seconds late. Free after
    the first call; with ``hand`` and ``config``, free when that refinement takes the numpy
    path (which has no such cost)."""
    global _WARM
    if _WARM:
        return
    if hand is not None and config is not None:
        from . import force_opt_numpy

        if force_opt_numpy.supports(hand, config):
            return
    torch.optim.Adam([torch.zeros(1, requires_grad=True)])
    _WARM = True


def as_batch(x, shape_tail: tuple[int, ...], name: str) -> np.ndarray:
    """x as a float64 (B, *shape_tail) array (a single item gets B = 1); ValueError naming
    ``name`` otherwise."""
    a = np.asarray(x, dtype=np.float64)
    if a.ndim == 1:
        a = a[None]
    if tuple(a.shape[1:]) != shape_tail:
        raise ValueError(f"{name} must be (B, {', '.join(map(str, shape_tail))}), got "
                         f"{tuple(a.shape)}")
    return a


def _as_tensor(x, dtype, shape_tail, name):
    return torch.as_tensor(as_batch(x, shape_tail, name), dtype=dtype)


@dataclass
class _Problem:
    """What stays fixed during one refinement: the prediction, the objects, the forces and the
    optimisation variables' metric (``prior_parameterisation``)."""

    hand: PoseForward
    cfg: ForceOptConfig
    dtype: torch.dtype
    p0: torch.Tensor
    """(B, 48) predicted pose, axis-angle: L_o's anchor."""
    t0: torch.Tensor
    """(B, 3) predicted translation, metres."""
    objects: ObjectBatch
    point_force: torch.Tensor | None
    """(B, P) force of each hand point (tactile mode), else None."""
    basis: tuple | None
    """Contact-keypoint basis (``hand.region_basis``), else None (plain region keypoints)."""
    A: torch.Tensor
    """(16, 3, 3) pose_j = p0_j + A_j x_p,j."""
    t_unit: float
    """trans = t0 + t_unit x_t (metres per optimisation unit)."""
    c_lo: float
    """L_o = ||c x_p||^2 + ||c x_t||^2."""
    twist: torch.Tensor
    """(15, 3) the hand's rest bone directions (L_r's twist axes)."""

    @property
    def frames(self) -> int:
        return self.p0.shape[0]

    @property
    def use_vertices(self) -> bool:
        return self.cfg.pairs == "vertices"


@dataclass
class _Variables:
    """The optimisation variables (whitened pose and translation changes) and what moves."""

    x_pose: torch.Tensor
    """(B, 48) pose change in optimisation units (frozen entries stay 0)."""
    x_tr: torch.Tensor
    """(B, 3) translation change in optimisation units."""
    move: torch.Tensor
    """(48,) 1 for pose entries that move, 0 for frozen ones."""
    params: list[torch.Tensor]
    """What Adam updates (empty: nothing moves)."""
    all_move: bool
    """Every pose entry moves (``moving`` skips the multiply: fewer autograd nodes)."""

    def moving(self) -> torch.Tensor:
        return self.x_pose if self.all_move else self.x_pose * self.move


def _problem(hand, cfg: ForceOptConfig, pose0, trans0, objects: ObjectBatch, forces,
             layout) -> _Problem:
    """Check the inputs and build everything that stays fixed during the refinement."""
    dtype = getattr(torch, cfg.dtype)
    p0 = _as_tensor(pose0, dtype, (48,), "pose")
    t0 = _as_tensor(trans0, dtype, (3,), "trans")
    B = p0.shape[0]
    if t0.shape[0] != B or objects.frames != B:
        raise ValueError(f"{B} poses, {t0.shape[0]} translations, {objects.frames} object frames")
    point_force, basis = _point_forces(hand, cfg, forces, B, layout, dtype)
    A, t_unit, c_lo = prior_parameterisation(cfg, hand, dtype)
    return _Problem(hand, cfg, dtype, p0, t0, objects,
                    point_force, basis, A, t_unit, c_lo,
                    torch.as_tensor(hand.twist_axes, dtype=dtype))


def point_forces(hand, cfg: ForceOptConfig, forces, B: int, layout
                 ) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Force per hand point (B, P): region means for keypoints, nearest taxel for vertices
    (after the robust switches and ``force_scale``); and the contact keypoints' taxel weights
    (B, 22, T) (``contact_weights``) or None. (None, None) outside tactile mode."""
    if cfg.mode != "tactile":
        return None, None
    if forces is None:
        raise ValueError("tactile mode needs the tactile arrays (use mode 'fixed' without a glove)")
    use_vertices = cfg.pairs == "vertices"
    f = np.asarray(forces, dtype=np.float64).reshape(-1, ROWS, COLS)
    if len(f) != B:
        raise ValueError(f"{len(f)} tactile arrays for {B} frames")
    if use_vertices:
        if getattr(hand, "vertex_taxel", None) is None:
            raise ValueError("pairs='vertices' needs a hand model with vertex_taxel")
        per = taxel_forces(f, layout)[:, np.asarray(hand.vertex_taxel)]
    else:
        per = region_forces(f, layout)
    keep = per > cfg.force_threshold
    if cfg.force_rel_threshold > 0 or cfg.force_persist > 0:
        keep &= robust_has_force(region_forces(f, layout), cfg, hand, use_vertices)
    per = np.where(keep, per * cfg.force_scale, 0.0)
    weights = None
    if cfg.contact_keypoints and not use_vertices and hasattr(hand, "region_basis"):
        weights = contact_weights(f, per > 0, layout, cfg.contact_power)
    return per, weights


def _point_forces(hand, cfg: ForceOptConfig, forces, B: int, layout, dtype
                  ) -> tuple[torch.Tensor | None, tuple | None]:
    """``point_forces`` as a tensor, with the contact-keypoint basis (``hand.region_basis``)."""
    per, weights = point_forces(hand, cfg, forces, B, layout)
    if per is None:
        return None, None
    basis = None
    if weights is not None:
        basis = tuple(b.to(dtype) for b in hand.region_basis(weights))   # once, not per iteration
    return torch.as_tensor(per, dtype=dtype), basis


def persistent(has: np.ndarray, p: int) -> np.ndarray:
    """(B, R) bool -> bool: True where a majority of frames t - p .. t + p are True (frames
    beyond the ends count as False)."""
    if p <= 0:
        return has
    B = len(has)
    pad = np.concatenate([np.zeros((p,) + has.shape[1:]), has, np.zeros((p,) + has.shape[1:])])
    c = np.cumsum(np.concatenate([np.zeros((1,) + has.shape[1:]), pad]), 0)
    count = c[2 * p + 1:2 * p + 1 + B] - c[:B]
    return has & (count >= p + 1)


def robust_has_force(reg: np.ndarray, cfg: ForceOptConfig, hand=None,
                     use_vertices: bool = False) -> np.ndarray:
    """Which hand points keep their force (B, P) after the robust force switches: regions
    (B, 22) below ``force_rel_threshold`` x the frame's strongest one, or without force in
    most frames around (``force_persist``), drop out; vertices follow their taxel's region."""
    has = reg > cfg.force_threshold
    if cfg.force_rel_threshold > 0:
        top = reg.max(1, keepdims=True)
        has &= reg >= cfg.force_rel_threshold * top
    has = persistent(has, cfg.force_persist)
    if use_vertices:
        if getattr(hand, "taxel_region", None) is None:
            raise ValueError("robust forces with pairs='vertices' need hand.taxel_region")
        return has[:, np.asarray(hand.taxel_region)[np.asarray(hand.vertex_taxel)]]
    return has


def moving_entries(cfg: ForceOptConfig) -> np.ndarray:
    """(48,) 1 for the pose entries that move (global rotation, fingers), 0 for frozen ones."""
    move = np.zeros(48)
    if cfg.optimise_global_rot:
        move[:3] = 1
    if cfg.optimise_fingers:
        move[3:] = 1
    return move


def _variables(pb: _Problem, init_pose, init_trans) -> _Variables:
    """The optimisation variables at the warm start (zero: the prediction itself)."""
    cfg, B, dtype = pb.cfg, pb.frames, pb.dtype
    x_pose = torch.zeros_like(pb.p0)
    if init_pose is not None:
        dp = (_as_tensor(init_pose, dtype, (48,), "init_pose") - pb.p0).reshape(B, 16, 3)
        x_pose = torch.linalg.solve(pb.A[None], dp[..., None])[..., 0].reshape(B, 48)
    x_tr = ((_as_tensor(init_trans, dtype, (3,), "init_trans") - pb.t0) / pb.t_unit
            if init_trans is not None else torch.zeros_like(pb.t0))
    move = torch.as_tensor(moving_entries(cfg), dtype=dtype)
    x_pose = (x_pose * move).requires_grad_(True)   # frozen entries stay at the prediction
    x_tr.requires_grad_(True)
    params = []
    if cfg.optimise_global_rot or cfg.optimise_fingers:
        params.append(x_pose)
    if cfg.optimise_trans:
        params.append(x_tr)
    return _Variables(x_pose, x_tr, move, params,
                      cfg.optimise_global_rot and cfg.optimise_fingers)


def _current(pb: _Problem, var: _Variables) -> tuple[torch.Tensor, torch.Tensor]:
    """The pose (B, 48) and translation (B, 3) m the variables stand for."""
    # elementwise, not a batched matmul, whose summation order can depend on the batch
    # size: batch and frame-by-frame results must agree
    x = var.moving().reshape(pb.frames, 16, 1, 3)
    return (pb.p0 + (pb.A[None] * x).sum(-1).reshape(pb.frames, 48),
            pb.t0 + var.x_tr * pb.t_unit)


def _hand_points(pb: _Problem, pose: torch.Tensor, tr: torch.Tensor) -> torch.Tensor:
    """The posed hand points that pair with the object: (B, P, 3) metres."""
    kw = {} if pb.basis is None else {"basis": pb.basis}
    out = pb.hand(pose, tr, pb.use_vertices, **kw)
    return out.vertices if pb.use_vertices else out.keypoints


def _objective(pb: _Problem, var: _Variables, pose: torch.Tensor, tr: torch.Tensor,
               pts: torch.Tensor, pairs: dict) -> torch.Tensor:
    """The scalar loss of the whole batch: per-frame terms (+ the optional temporal term)."""
    lo = _prior(var.moving(), var.x_tr, pb.c_lo)
    total = _loss_terms(pts, pose, lo, pairs, pb.twist, pb.cfg, pb.hand)["total"].sum()
    if pb.cfg.temporal_weight > 0 and pb.frames > 1:
        th = torch.cat([pose, (tr - pb.t0) / pb.cfg.trans_unit_m], 1)
        total = total + pb.cfg.temporal_weight * ((th[1:] - th[:-1]) ** 2).sum()
    return total


def _adam_step(opt: torch.optim.Optimizer, total: torch.Tensor) -> None:
    opt.zero_grad(set_to_none=True)
    total.backward()
    opt.step()


def _optimise(pb: _Problem, var: _Variables, iters: int,
              callback: Callable[[int, float], None] | None) -> list[float]:
    """``iters`` Adam steps, the pairs refreshed every ``refresh_every``; returns the total loss
    before each step and after the last (iters + 1 values)."""
    history: list[float] = []
    opt = torch.optim.Adam(var.params, lr=pb.cfg.lr) if iters else None
    pairs = None
    for it in range(iters + 1):
        pose, tr = _current(pb, var)
        pts = _hand_points(pb, pose, tr)
        if it % pb.cfg.refresh_every == 0 or pairs is None:
            pairs = _pairs(pb.objects, pts.detach().cpu().numpy(), pb.cfg,
                           pb.point_force, pb.dtype)
        total = _objective(pb, var, pose, tr, pts, pairs)
        history.append(float(total.detach()))
        if callback:
            callback(it, history[-1])
        if it == iters:
            break
        _adam_step(opt, total)
    return history


def _result(pb: _Problem, var: _Variables, iters: int, history: list[float], pose0, trans0,
            t_start: float) -> RefineResult:
    """The refined pose and per-frame diagnostics, with fresh pairs at the final pose."""
    B, cfg = pb.frames, pb.cfg
    with torch.no_grad():
        pose, tr = _current(pb, var)
        pts = _hand_points(pb, pose, tr).cpu().numpy()
        pairs = _pairs(pb.objects, pts, cfg, pb.point_force, pb.dtype)
        terms = _loss_terms(torch.as_tensor(pts, dtype=pb.dtype), pose,
                            _prior(var.moving(), var.x_tr, pb.c_lo), pairs, pb.twist, cfg,
                            pb.hand)
    pose_out = pose.cpu().numpy().astype(np.float64)
    tr_out = tr.cpu().numpy().astype(np.float64)
    if iters == 0:  # nothing moved: hand back the prediction bit for bit
        pose_out = np.asarray(pose0, dtype=np.float64).reshape(B, 48).copy()
        tr_out = np.asarray(trans0, dtype=np.float64).reshape(B, 3).copy()
    diag = {k: v.detach().cpu().numpy().astype(np.float64) for k, v in terms.items()}
    diag["pairs"] = pairs["n_pairs"]
    diag["inside_points"] = pairs["inside"].sum(1).cpu().numpy()
    diag["iterations"] = np.full(B, iters)
    return RefineResult(pose_out, tr_out, diag, cfg.to_dict(), time.perf_counter() - t_start, B,
                        history)


def pair_list(objects: ObjectBatch, pts: np.ndarray, cfg: ForceOptConfig,
              point_force: np.ndarray | None) -> dict[str, np.ndarray]:
    """The valid (hand point, object vertex) pairs of hand points ``pts`` (B, P, 3) m, as a
    compact list (cost per iteration ~ pairs, not points x k): ``v`` (n, 3) the vertices,
    ``point`` (n,) flat point index b * P + p, ``frame`` (n,), ``force`` (n,) M_j, ``sign``
    (n,) -1 inside / +1 outside, ``n_pairs`` (B,), ``inside`` (B, P) bool."""
    reach = None
    fixed_reach = cfg.mode == "fixed" and cfg.fixed_reach and cfg.force_reach_m > cfg.radius_m
    if cfg.force_reach_m > cfg.radius_m and point_force is not None:
        reach = np.where(point_force > 0, cfg.force_reach_m, 0.0)
    elif fixed_reach:
        reach = np.full(pts.shape[:2], cfg.force_reach_m)
    idx, valid, inside, nearest = objects.query(pts, cfg.max_neighbours, cfg.radius_m,
                                                cfg.inside_nearest, reach)
    if cfg.mode == "fixed":
        near = (nearest < (cfg.force_reach_m if fixed_reach else cfg.fixed_contact_m)) | inside
        force = np.where(near, cfg.fixed_force, 0.0)
    elif point_force is not None:
        force = point_force
    else:
        force = np.zeros(pts.shape[:2])
    B, P = pts.shape[:2]
    b_i, p_i, k_i = np.nonzero(valid)
    pt = b_i * P + p_i
    return {"v": objects.flat[idx[b_i, p_i, k_i]], "point": pt, "frame": b_i,
            "force": np.asarray(force, dtype=np.float64).reshape(-1)[pt],
            "sign": np.where(inside[b_i, p_i], -1.0, 1.0),
            "n_pairs": np.bincount(b_i, minlength=B), "inside": inside}


def _pairs(objects: ObjectBatch, pts: np.ndarray, cfg, point_force, dtype) -> dict:
    """``pair_list`` as tensors."""
    p = pair_list(objects, pts, cfg, None if point_force is None else point_force.numpy())
    return {"v": torch.as_tensor(p["v"], dtype=dtype),
            "point": torch.as_tensor(p["point"], dtype=torch.long),
            "frame": torch.as_tensor(p["frame"], dtype=torch.long),
            "force": torch.as_tensor(p["force"], dtype=dtype),
            "sign": torch.as_tensor(p["sign"], dtype=dtype),
            "n_pairs": p["n_pairs"], "inside": torch.as_tensor(p["inside"])}


def _prior(x_pose, x_tr, c: float) -> torch.Tensor:
    """L_o per frame in the optimisation variables (B, 48), (B, 3)."""
    z = torch.zeros_like(x_pose[:, :1])
    return en.prior_loss(c * x_pose, z) + en.prior_loss(c * x_tr, z)


def _loss_terms(pts, pose, lo, state, twist, cfg, hand) -> dict[str, torch.Tensor]:
    B = pose.shape[0]
    diff = pts.reshape(-1, 3)[state["point"]] - state["v"]
    # a tiny epsilon keeps d|x|/dx finite when a point sits exactly on a vertex
    l = torch.sqrt((diff * diff).sum(-1) + 1e-14)
    d = l * state["sign"]
    k = en.kappa(state["force"], l, cfg.l_min_m)
    if cfg.detach_kappa:
        k = k.detach()
    le, ke = l, k
    if cfg.contact_slack_m > 0:   # E on the distance beyond the glove's slack
        le = (l - cfg.contact_slack_m).clamp_min(0.0)
        ke = en.kappa(state["force"], le, cfg.l_min_m)
        if cfg.detach_kappa:
            ke = ke.detach()
    zero = torch.zeros(B, dtype=pose.dtype)
    e = zero.index_add(0, state["frame"], en.relative_energy(le, ke)) if cfg.use_e else zero
    b = zero.index_add(0, state["frame"], en.barrier(d, k, cfg.l_hat_m, cfg.l_min_m)) \
        if cfg.use_b else zero
    if not cfg.use_lr:
        lr = zero
    elif cfg.limits == "model":
        if not hasattr(hand, "limit_loss"):
            raise ValueError("limits='model' needs a hand model with limit_loss; use 'paper'")
        tw = (pose[:, 3:].reshape(B, 15, 3) * twist).sum(-1)
        lr = (tw * tw).sum(-1) + hand.limit_loss(pose)
    else:
        lr = en.twist_limit_loss(pose[:, 3:].reshape(B, 15, 3), twist)
    lo = lo if cfg.use_lo else zero
    total = cfg.w_e * e + cfg.w_b * b + cfg.w_r * lr + cfg.w_o * lo
    return {"E": e, "B": b, "L_r": lr, "L_o": lo, "total": total}


# ---- streaming ------------------------------------------------------------------------------
class StreamingRefiner:
    """Near-live refinement: one new frame at a time, warm-started from the previous result.

    A fraction ``stream_carry`` of the previous frame's correction (refined minus predicted
    pose and translation) is applied to the new prediction as the starting point; L_o still
    anchors to the new prediction. The right fraction is the frame-to-frame correlation of the
    net's errors: 1 carries the whole correction (best when the errors persist), 0 starts every
    frame from its prediction (best when they are independent, where a full carry-over adds the
    previous frame's error to the new one: +34 % MPJPE instead of -16 % on development data).
    """

    def __init__(self, hand: PoseForward, config: ForceOptConfig | None = None, layout=None):
        self.hand = hand
        self.config = (config or ForceOptConfig()).validate()
        self.layout = layout
        self._corr: tuple[np.ndarray, np.ndarray] | None = None
        self._acc: tuple | None = None   # (topology key, normal accumulator)

    def reset(self) -> None:
        self._corr = None

    def step(self, pose0, trans0, object_vertices, object_faces=None, force=None) -> RefineResult:
        """Refine one frame: pose0 (48,), trans0 (3,) metres, object (V, 3) metres [+ faces]."""
        p0 = np.asarray(pose0, dtype=np.float64).reshape(1, 48)
        t0 = np.asarray(trans0, dtype=np.float64).reshape(1, 3)
        c = self.config.stream_carry
        init_p, init_t = (None, None) if self._corr is None or c == 0 else (
            p0 + c * self._corr[0], t0 + c * self._corr[1])
        cfg = replace(self.config, iterations=self.config.stream_iterations, temporal_weight=0.0)
        acc = None
        if object_faces is not None:   # the seam merge depends on the topology only: reuse it
            f = np.ascontiguousarray(object_faces)
            key = (len(object_vertices), f.shape, hash(f.tobytes()))
            if self._acc is None or self._acc[0] != key:
                self._acc = (key, normal_accumulator(np.asarray(object_vertices), f))
            acc = self._acc[1]
        res = refine(self.hand, p0, t0, ObjectBatch([object_vertices], object_faces, acc),
                     None if force is None else np.asarray(force).reshape(1, ROWS, COLS), cfg,
                     init_pose=init_p, init_trans=init_t, layout=self.layout)
        self._corr = (res.pose - p0, res.trans - t0)
        return res
