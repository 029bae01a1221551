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

All lengths are metres in the object's frame (whatever frame the object vertices are given in;
the hand model must pose into the same frame).
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from typing import Callable, Protocol

import numpy as np
import torch

from . import energies as en

MODES = ("tactile", "fixed", "off")
PRIORS = ("net", "paper")
NET_SIGMA_TRANS_M = 0.005
NET_SIGMA_GLOBAL_RAD = 0.05
NET_SIGMA_FINGER_RAD = (0.03, 0.15, 0.05)
"""The error model of the visual net's hand pose (one standard deviation): translation per axis
(metres), global rotation per axis (radians), and each finger joint's (twist, flexion,
abduction) components (radians) in the joint's anatomical frame - a net's finger errors are
mostly flexion. L_o's default metric (``prior="net"``) and the evaluation's noise model
(recon.eval_refine) both use it; with a trained net, set them from its validation errors."""
PAIRS = ("keypoints", "vertices")
_SHIFT_M = 1000.0  # x offset between frames in the shared KD-tree (>> any object size)


@dataclass
class ForceOptConfig:
    """Every setting of the optimisation; stored (``asdict``) with every result."""

    mode: str = "tactile"           # tactile | fixed | off
    pairs: str = "keypoints"        # keypoints | vertices (paper's ablation)
    radius_m: float = 0.005         # ball-query radius R
    l_hat_m: float = en.L_HAT_M     # barrier threshold
    l_min_m: float = en.L_MIN_M     # clamp for kappa and the barrier's log
    max_neighbours: int = 4         # ball query keeps the nearest <= this many vertices within R
    inside_nearest: bool = True     # an inside hand point always pairs with its nearest vertex
    force_reach_m: float = 0.05     # > radius: a point with force and no vertex within R pairs
                                    # with its nearest vertex up to this distance (0: off)
    fixed_force: float = 0.5        # fixed-M mode: M_j for regions near the object
    fixed_contact_m: float = 0.003  # fixed-M mode: "near" = keypoint within 3 mm of the object
    force_scale: float = 1.0        # M_j = force_scale * mean region force (tactile mode)
    force_threshold: float = 0.0    # region forces <= this count as no force
    contact_keypoints: bool = True  # tactile mode: the keypoint of a region with force is the
                                    # force-weighted centroid of its taxels (where it touches),
                                    # not the mean of all its taxels (needs hand.region_basis)
    contact_power: float = 1.0      # taxel weight = force ** contact_power
    lr: float = 2e-3
    iterations: int = 100
    refresh_every: int = 5
    limits: str = "model"           # L_r: "paper" (twist + |angle| > pi/2) or "model" (twist +
                                    # the hand model's anatomical joint limits)
    use_e: bool = True              # ablation switches
    use_b: bool = True
    use_lr: bool = True
    use_lo: bool = True
    w_e: float = 20000.0            # per-term weights (the paper leaves them open; chosen on
    w_b: float = 300.0              # development data, docs/force-optimisation.md)
    w_r: float = 1.0
    w_o: float = 0.01
    optimise_fingers: bool = True   # which parameters move
    optimise_global_rot: bool = True
    optimise_trans: bool = True
    trans_unit_m: float = 0.1       # prior "paper": translation is optimised (and counted in
                                    # L_o) in these units (Adam step ~ lr)
    prior: str = "net"              # L_o's metric: "net" = Mahalanobis with the visual net's
                                    # error scales below, optimised in whitened units; "paper"
                                    # = ||theta* - theta||^2 in radians (+ trans_unit_m)
    prior_sigma_trans_m: float = NET_SIGMA_TRANS_M
    prior_sigma_global_rad: float = NET_SIGMA_GLOBAL_RAD
    prior_sigma_finger_rad: tuple[float, float, float] = NET_SIGMA_FINGER_RAD
    prior_step: float = 10.0        # prior "net": one optimisation unit = prior_step sigmas
                                    # (an Adam step moves ~ lr * prior_step sigmas)
    temporal_weight: float = 0.0    # optional smoothness between consecutive frames (off)
    detach_kappa: bool = False      # treat kappa as a constant per iteration
    stream_iterations: int = 25     # iterations per frame of the streaming entry point (it
                                    # starts from part of the previous frame's correction)
    stream_carry: float = 0.5       # fraction of the previous correction it starts from
                                    # (StreamingRefiner; 0 = cold start, 1 = all of it)
    threads: int | None = 1         # torch threads for the optimisation (small tensors: one
                                    # thread is as fast and immune to contention; None: torch's)
    dtype: str = "float32"

    def validate(self) -> "ForceOptConfig":
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {', '.join(MODES)}, got {self.mode!r}")
        if self.pairs not in PAIRS:
            raise ValueError(f"pairs must be one of {', '.join(PAIRS)}, got {self.pairs!r}")
        if self.iterations < 0 or self.refresh_every < 1 or self.max_neighbours < 1:
            raise ValueError("iterations >= 0, refresh_every >= 1, max_neighbours >= 1 required")
        if not 0.0 <= self.stream_carry <= 1.0:
            raise ValueError("stream_carry must be within [0, 1]")
        if self.prior not in PRIORS:
            raise ValueError(f"prior must be one of {', '.join(PRIORS)}, got {self.prior!r}")
        sig = (self.prior_sigma_trans_m, self.prior_sigma_global_rad, *self.prior_sigma_finger_rad)
        if len(self.prior_sigma_finger_rad) != 3 or min(sig) <= 0 or self.prior_step <= 0:
            raise ValueError("prior sigmas (3 finger components) and prior_step must be > 0")
        if self.limits not in ("paper", "model"):
            raise ValueError(f"limits must be 'paper' or 'model', got {self.limits!r}")
        if not 0 < self.l_min_m < self.l_hat_m or self.radius_m <= 0:
            raise ValueError("need 0 < l_min < l_hat and radius > 0")
        return self

    def to_dict(self) -> dict:
        return asdict(self)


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

    pose: np.ndarray                  # (B, 48) axis-angle
    trans: np.ndarray                 # (B, 3) metres
    diagnostics: dict[str, np.ndarray]  # per-frame arrays (B,): energies, pairs, iterations
    config: dict
    seconds: float
    frames: int
    history: list[float] = field(default_factory=list)  # total loss per iteration

    @property
    def ms_per_frame(self) -> float:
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
    """(B, 24, 48) calibrated tactile arrays -> (B, 22) mean force M_j of each region."""
    from drivers.glove_layout import default_layout

    lay = layout or default_layout()
    return lay.region_means(np.asarray(forces, dtype=np.float64).reshape(-1, 24, 48))


def taxel_forces(forces: np.ndarray, layout=None) -> np.ndarray:
    """(B, 24, 48) -> (B, 456) per-taxel forces in layout order."""
    from drivers.glove_layout import default_layout

    lay = layout or default_layout()
    return lay.gather(np.asarray(forces, dtype=np.float64).reshape(-1, 24, 48))


def contact_weights(forces: np.ndarray, has_force: np.ndarray, layout=None,
                    power: float = 1.0) -> np.ndarray:
    """(B, 24, 48) forces, (B, 22) bool -> (B, 22, 456) taxel weights of the region keypoints.

    A region with force gets its taxels weighted by their force (the centroid of where it
    touches: at the true pose that point lies on the object surface, while the mean of all
    the region's taxels lies off it when only part of the patch touches); any other region
    keeps the plain mean of its taxels. Rows sum to 1.
    """
    from drivers.glove_layout import N_REGIONS, default_layout

    lay = layout or default_layout()
    reg = np.asarray(lay.region, dtype=np.int64)
    tf = np.clip(taxel_forces(forces, lay), 0.0, None) ** power         # (B, T)
    B, T = tf.shape
    member = np.zeros((N_REGIONS, T))
    member[reg, np.arange(T)] = 1.0
    w = tf[:, None, :] * member[None]                                   # (B, 22, T)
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
    # rows of F_j are the joint's (twist, flexion, abduction) axes: axis-angle = F_j^T components
    fingers = F.transpose(0, 2, 1) * sig[None, None, :]
    A = np.concatenate([np.eye(3)[None] * cfg.prior_sigma_global_rad * s, fingers])
    return torch.as_tensor(A, dtype=dtype), cfg.prior_sigma_trans_m * s, s


def refine(hand: PoseForward, pose0, trans0, objects: ObjectBatch, forces=None,
           config: ForceOptConfig | None = None, init_pose=None, init_trans=None,
           layout=None, callback: Callable[[int, float], None] | None = None) -> RefineResult:
    """Refine B frames at once.

    pose0 (B, 48) axis-angle and trans0 (B, 3) metres: the initial (network) prediction that
    L_o anchors to; init_pose / init_trans: optional warm start (defaults to pose0 / trans0);
    objects: ObjectBatch of the B frames; forces: (B, 24, 48) calibrated tactile arrays (needed
    in tactile mode), or None.
    """
    cfg = (config or ForceOptConfig()).validate()
    t_start = time.perf_counter()
    dtype = getattr(torch, cfg.dtype)
    old_threads = torch.get_num_threads()
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    try:
        return _refine(hand, cfg, dtype, pose0, trans0, objects, forces, init_pose, init_trans,
                       layout, callback, t_start)
    finally:
        if cfg.threads:
            torch.set_num_threads(old_threads)


def _as_tensor(x, dtype, shape_tail, name):
    t = torch.as_tensor(np.asarray(x, dtype=np.float64), dtype=dtype)
    if t.ndim == 1:
        t = t[None]
    if tuple(t.shape[1:]) != shape_tail:
        raise ValueError(f"{name} must be (B, {', '.join(map(str, shape_tail))}), got "
                         f"{tuple(t.shape)}")
    return t


def _refine(hand, cfg, dtype, pose0, trans0, objects, forces, init_pose, init_trans, layout,
            callback, t_start) -> RefineResult:
    p0 = _as_tensor(pose0, dtype, (48,), "pose")
    t0 = _as_tensor(trans0, dtype, (3,), "trans")
    B = p0.shape[0]
    if t0.shape[0] != B or objects.frames != B:
        raise ValueError(f"{B} poses, {t0.shape[0]} translations, {objects.frames} object frames")
    use_vertices = cfg.pairs == "vertices"

    # force per hand point (B, P): region means for keypoints, nearest taxel for vertices
    point_force = None
    basis = None
    if cfg.mode == "tactile":
        if forces is None:
            raise ValueError("tactile mode needs the tactile arrays (use mode 'fixed' without a glove)")
        f = np.asarray(forces, dtype=np.float64).reshape(-1, 24, 48)
        if len(f) != B:
            raise ValueError(f"{len(f)} tactile arrays for {B} frames")
        if use_vertices:
            if getattr(hand, "vertex_taxel", None) is None:
                raise ValueError("pairs='vertices' needs a hand model with vertex_taxel")
            per = taxel_forces(f, layout)[:, np.asarray(hand.vertex_taxel)]
        else:
            per = region_forces(f, layout)
        per = np.where(per > cfg.force_threshold, per * cfg.force_scale, 0.0)
        point_force = torch.as_tensor(per, dtype=dtype)
        if cfg.contact_keypoints and not use_vertices and hasattr(hand, "region_basis"):
            basis = hand.region_basis(contact_weights(f, per > 0, layout, cfg.contact_power))

    # optimisation variables: pose_j = p0_j + A_j x_p,j, trans = t0 + t_unit x_t,
    # L_o = ||c x_p||^2 + ||c x_t||^2 (prior_parameterisation)
    A_blk, t_unit, c_lo = prior_parameterisation(cfg, hand, dtype)
    x_pose = torch.zeros_like(p0)
    if init_pose is not None:
        dp = (_as_tensor(init_pose, dtype, (48,), "init_pose") - p0).reshape(B, 16, 3)
        x_pose = torch.linalg.solve(A_blk[None], dp[..., None])[..., 0].reshape(B, 48)
    x_tr = ((_as_tensor(init_trans, dtype, (3,), "init_trans") - t0) / t_unit
            if init_trans is not None else torch.zeros_like(t0))
    move = torch.zeros(48, dtype=dtype)
    if cfg.optimise_global_rot:
        move[:3] = 1
    if cfg.optimise_fingers:
        move[3:] = 1
    x_pose = (x_pose * move).requires_grad_(True)   # frozen entries stay at the prediction

    def moving():   # (the multiply is skipped when everything moves: fewer autograd nodes)
        return x_pose if cfg.optimise_global_rot and cfg.optimise_fingers else x_pose * move
    x_tr.requires_grad_(True)
    params = []
    if cfg.optimise_global_rot or cfg.optimise_fingers:
        params.append(x_pose)
    if cfg.optimise_trans:
        params.append(x_tr)
    twist = torch.as_tensor(hand.twist_axes, dtype=dtype)

    def current():
        # elementwise, not a batched matmul, whose summation order can depend on the batch
        # size: batch and frame-by-frame results must agree
        x = moving().reshape(B, 16, 1, 3)
        return p0 + (A_blk[None] * x).sum(-1).reshape(B, 48), t0 + x_tr * t_unit

    def points(pose, tr):
        kw = {} if basis is None else {"basis": basis}
        out = hand(pose, tr, use_vertices, **kw)
        return out.vertices if use_vertices else out.keypoints

    history: list[float] = []
    iters = cfg.iterations if (cfg.mode != "off" and params) else 0
    opt = torch.optim.Adam(params, lr=cfg.lr) if iters else None
    flat = torch.as_tensor(objects.flat, dtype=dtype)
    state = None
    for it in range(iters + 1):
        pose, tr = current()
        pts = points(pose, tr)
        if it % cfg.refresh_every == 0 or state is None:
            state = _pairs(objects, pts.detach().cpu().numpy(), cfg, flat, point_force, dtype)
        lo = _prior(moving(), x_tr, c_lo)
        terms = _loss_terms(pts, pose, lo, state, twist, cfg, hand)
        total = terms["total"].sum()
        if cfg.temporal_weight > 0 and B > 1:
            th = torch.cat([pose, (tr - t0) / cfg.trans_unit_m], 1)
            total = total + cfg.temporal_weight * ((th[1:] - th[:-1]) ** 2).sum()
        history.append(float(total.detach()))
        if callback:
            callback(it, history[-1])
        if it == iters:
            break
        opt.zero_grad(set_to_none=True)
        total.backward()
        opt.step()
    with torch.no_grad():
        pose, tr = current()
        pts = points(pose, tr).cpu().numpy()
        state = _pairs(objects, pts, cfg, flat, point_force, dtype)
        terms = _loss_terms(torch.as_tensor(pts, dtype=dtype), pose,
                            _prior(moving(), x_tr, c_lo), state, twist, cfg, hand)
    pose_out = pose.cpu().numpy().astype(np.float64)
    tr_out = tr.cpu().numpy().astype(np.float64)
    if iters == 0:  # nothing moved: hand back the prediction bit for bit
        pose_out = np.asarray(pose0, dtype=np.float64).reshape(B, 48).copy()
        tr_out = np.asarray(trans0, dtype=np.float64).reshape(B, 3).copy()
    diag = {k: v.detach().cpu().numpy().astype(np.float64) for k, v in terms.items()}
    diag["pairs"] = state["n_pairs"]
    diag["inside_points"] = state["inside"].sum(1).cpu().numpy()
    diag["iterations"] = np.full(B, iters)
    return RefineResult(pose_out, tr_out, diag, cfg.to_dict(), time.perf_counter() - t_start, B,
                        history)


def _pairs(objects: ObjectBatch, pts: np.ndarray, cfg, flat, point_force, dtype) -> dict:
    reach = None
    if cfg.force_reach_m > cfg.radius_m and point_force is not None:
        reach = np.where(point_force.numpy() > 0, cfg.force_reach_m, 0.0)
    idx, valid, inside, nearest = objects.query(pts, cfg.max_neighbours, cfg.radius_m,
                                                cfg.inside_nearest, reach)
    if cfg.mode == "fixed":
        near = (nearest < cfg.fixed_contact_m) | inside
        force = torch.as_tensor(np.where(near, cfg.fixed_force, 0.0), dtype=dtype)
    elif point_force is not None:
        force = point_force
    else:
        force = torch.zeros(pts.shape[:2], dtype=dtype)
    # compact list of the valid pairs only: cost per iteration ~ pairs, not points x k
    B, P = pts.shape[:2]
    b_i, p_i, k_i = np.nonzero(valid)
    pt = torch.as_tensor(b_i * P + p_i, dtype=torch.long)
    sign = np.where(inside[b_i, p_i], -1.0, 1.0)
    return {"v": flat[torch.as_tensor(idx[b_i, p_i, k_i], dtype=torch.long)],
            "point": pt, "frame": torch.as_tensor(b_i, dtype=torch.long),
            "force": force.reshape(-1)[pt], "sign": torch.as_tensor(sign, dtype=dtype),
            "n_pairs": np.bincount(b_i, minlength=B), "inside": torch.as_tensor(inside)}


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
    zero = torch.zeros(B, dtype=pose.dtype)
    e = zero.index_add(0, state["frame"], en.relative_energy(l, k)) if cfg.use_e else zero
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
        from dataclasses import replace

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
                     None if force is None else np.asarray(force).reshape(1, 24, 48), cfg,
                     init_pose=init_p, init_trans=init_t, layout=self.layout)
        self._corr = (res.pose - p0, res.trans - t0)
        return res
