"""Grasp trajectories of the hand model around a simulated object.

Frames: the object frame (metres, rest centroid at the origin, object axis +z). The hand model is
used through ``HandRig`` (numpy in/out around ``model.forward``), whose rest frame is the glove
layout's flat-hand frame (wrist at the origin, fingers -x, palm normal -y, thumb +z).

A sequence (``GraspPlan``, drawn from an rng) runs through phases over its frames:
approach (hand open, ~6-10 cm from the object, with a lateral and rotational perturbation that
decays) -> close (fingers close one after the other, each stopping at first contact) ->
squeeze (each finger presses to a target overlap from a target force via Hertz; the palm moves
in) -> hold (pose frozen; optional lift of hand and object together) -> release (fingers open,
hand retreats; protocol "full" only). Protocol "hot" (the default) follows the HOT dataset's
acquisition (paper sec. 5.1: the hand is placed near the object, open and slightly perturbed,
then moves in and grasps): a short approach and no release, so that, as in the real HOT sample,
the hand touches the object from the first few frames on. Finger flexion is one scalar s per finger mapped onto its three joints through
flexion axes found numerically from the rest skeleton, so the code does not depend on a joint
axis convention.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

FINGERS = ("index", "middle", "little", "ring", "thumb")
"""MANO finger order: finger i owns pose joints 1+3i .. 3+3i."""
TIP_INDEX = {"thumb": 16, "index": 17, "middle": 18, "ring": 19, "little": 20}
FLEX_MAX = {"finger": (1.45, 1.7, 1.1), "thumb": (0.7, 0.8, 1.1)}
"""Joint angles (rad) at full flexion s = 1 for (proximal, middle, distal) joints."""
PALM_NORMAL_REST = np.array([0.0, -1.0, 0.0])
FINGER_DIR_REST = np.array([-1.0, 0.0, 0.0])
THUMB_DIR_REST = np.array([0.0, 0.0, 1.0])


def _to_numpy(x) -> np.ndarray:
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=np.float64)


def axis_angle_to_matrix(aa: np.ndarray) -> np.ndarray:
    aa = np.asarray(aa, dtype=np.float64)
    th = np.linalg.norm(aa)
    if th < 1e-12:
        return np.eye(3)
    k = aa / th
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * Kx + (1 - np.cos(th)) * Kx @ Kx


def matrix_to_axis_angle(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R).as_rotvec()


class HandRig:
    """A hand model wrapped for the simulator: numpy forward, finger vertex sets, flexion axes,
    taxel anchors. ``model`` follows recon.hand's API: ``forward(pose (B,48), trans (B,3))`` ->
    ``.vertices (B,V,3)``, ``.joints (B,21,3)``, ``.taxels (B,456,3)``; ``model.faces``."""

    def __init__(self, model, anchors_k: int = 3, shape: np.ndarray | None = None) -> None:
        """``shape``: (10,) betas of this hand (built-in model: beta0 size, beta1 finger length;
        None = the mean hand)."""
        self.model = model
        self.shape = None if shape is None else np.asarray(shape, np.float64).reshape(-1)
        self.faces = _to_numpy(model.faces).astype(np.int64)
        rest = self.forward(np.zeros((1, 48)), np.zeros((1, 3)))
        self.rest_vertices = rest["vertices"][0]
        self.rest_joints = rest["joints"][0]
        self.rest_taxels = rest["taxels"][0]
        self.n_vertices = len(self.rest_vertices)
        self._find_fingers()
        self._find_axes()
        from scipy.spatial import cKDTree

        self.tree = cKDTree(self.rest_vertices)
        _, self.anchors = self.tree.query(self.rest_taxels, k=anchors_k)
        self.anchors = np.asarray(self.anchors).reshape(len(self.rest_taxels), -1)
        from drivers.glove_layout import default_layout

        lay = default_layout()
        palm = np.array([lay.region_names[r].startswith("palm") for r in lay.region])
        self.palm_centre_rest = self.rest_taxels[palm].mean(0)
        # the simulator places the palm as R @ palm_centre_rest + trans: check the model rotates
        # about the origin (the wrist joint), as the flat-hand frame promises
        aa = np.array([0.3, -0.2, 0.5])
        pose = np.zeros((1, 48)); pose[0, :3] = aa
        got = self.forward(pose, np.zeros((1, 3)))["taxels"][0][palm].mean(0)
        if np.abs(got - axis_angle_to_matrix(aa) @ self.palm_centre_rest).max() > 1e-4:
            raise ValueError("hand model does not rotate about its wrist at the origin")

    # ---- model access ----------------------------------------------------------------------
    def forward(self, pose: np.ndarray, trans: np.ndarray) -> dict[str, np.ndarray]:
        """pose (B, 48) axis-angle, trans (B, 3) m -> dict of numpy arrays (metres)."""
        try:
            import torch

            if torch.get_num_threads() > 1:
                torch.set_num_threads(1)      # small batches: threads only add overhead
            p = torch.as_tensor(np.asarray(pose), dtype=torch.float32)
            t = torch.as_tensor(np.asarray(trans), dtype=torch.float32)
            sh = None
            if self.shape is not None:
                sh = torch.as_tensor(self.shape, dtype=torch.float32)[None].expand(len(p), -1)
            with torch.no_grad():
                out = self.model.forward(p, t) if sh is None else self.model.forward(p, t, sh)
        except ImportError:  # pragma: no cover - torch is a dependency
            out = self.model.forward(np.asarray(pose), np.asarray(trans))
        return {"vertices": _to_numpy(out.vertices), "joints": _to_numpy(out.joints),
                "taxels": _to_numpy(out.taxels)}

    def _find_fingers(self) -> None:
        """Vertex -> part (0..4 fingers in FINGERS order, 5 = palm) by moving each finger."""
        B = len(FINGERS)
        pose = np.zeros((B, 48))
        for i in range(B):
            for j in range(3):
                pose[i, 3 * (1 + 3 * i + j):3 * (2 + 3 * i + j)] = [0.3, 0.3, 0.3]
        out = self.forward(pose, np.zeros((B, 3)))["vertices"]
        disp = np.linalg.norm(out - self.rest_vertices[None], axis=-1)    # (5, V)
        part = np.argmax(disp, 0)
        part[disp.max(0) < 1e-4] = len(FINGERS)
        self.part = part
        self.radii = np.where(part < len(FINGERS), 0.008, 0.02)

    def _find_axes(self) -> None:
        """Flexion axis (rest frame) of each of the 15 finger joints, signed so that positive
        flexion moves the child towards the palm side (thumb: across the palm)."""
        J = self.rest_joints
        axes = np.zeros((15, 3))
        middle_base = J[4]
        for i, f in enumerate(FINGERS):
            chain = [1 + 3 * i, 2 + 3 * i, 3 + 3 * i, TIP_INDEX[f]]
            for j in range(3):
                bone = J[chain[j + 1]] - J[chain[j]]
                bone /= np.linalg.norm(bone)
                if f == "thumb":
                    tgt = PALM_NORMAL_REST + 0.8 * _unit(middle_base - J[chain[0]])
                else:
                    tgt = PALM_NORMAL_REST
                ax = _unit(np.cross(bone, _unit(tgt)))
                axes[chain[j] - 1] = ax
        # numeric sign check: each axis must move its finger tip towards the palm normal side
        pose = np.zeros((15, 48))
        for k in range(15):
            pose[k, 3 * (k + 1):3 * (k + 2)] = 0.3 * axes[k]
        tips = self.forward(pose, np.zeros((15, 3)))["joints"]
        for k in range(15):
            f = FINGERS[k // 3]
            dtip = tips[k, TIP_INDEX[f]] - J[TIP_INDEX[f]]
            if dtip @ PALM_NORMAL_REST < 0:
                axes[k] = -axes[k]
        self.axes = axes

    # ---- poses -----------------------------------------------------------------------------
    def finger_pose(self, s: np.ndarray, base: np.ndarray | None = None,
                    joint_gain: np.ndarray | None = None) -> np.ndarray:
        """(45,) joint axis-angles for flexions s (5,) in FINGERS order (+ optional base; with
        ``joint_gain`` (5, 3), joint j of finger i flexes by gain[i, j] x its share)."""
        out = np.zeros((15, 3)) if base is None else base.reshape(15, 3).copy()
        for i, f in enumerate(FINGERS):
            mx = FLEX_MAX["thumb" if f == "thumb" else "finger"]
            for j in range(3):
                g = 1.0 if joint_gain is None else joint_gain[i, j]
                out[3 * i + j] += s[i] * mx[j] * g * self.axes[3 * i + j]
        return out.reshape(45)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / max(np.linalg.norm(v), 1e-12)


def _ease(x: float) -> float:
    x = float(np.clip(x, 0.0, 1.0))
    return x * x * (3 - 2 * x)


@dataclass
class GraspPlan:
    """Randomised description of one grasp sequence (object frame, metres, radians)."""

    n_frames: int
    approach_dir: np.ndarray       # d: unit, from object towards the palm
    finger_dir: np.ndarray         # unit, fingers point along it (perpendicular to d)
    height: float                  # palm-centre offset along the object axis
    far: float                     # approach start distance (m)
    gap: float                     # palm gap at grasp (m)
    palm_press: float              # palm target overlap during squeeze (m; < 0: no palm contact)
    perturb_pos: np.ndarray        # (3,) start offset (m), decays to 0
    perturb_rot: np.ndarray        # (3,) start rotation perturbation (axis-angle), decays
    s_open: np.ndarray             # (5,) open flexion
    close_order: np.ndarray        # (5,) finger order of closing
    force: np.ndarray              # (5,) target squeeze force per finger (N)
    base_pose: np.ndarray          # (45,) small per-sequence joint offsets (abduction, twist)
    lift: float                    # lift height during hold (m), 0 = no lift
    phases: tuple[int, int, int, int]   # frame indices: close start, squeeze start, hold start, release start
    # the rich grasp model (``enrich_plan``; None = the simple model: every finger flexes
    # until contact with fixed joint shares)
    joint_gain: np.ndarray | None = None   # (5, 3) per-joint flexion gain (synergy + noise)
    active: np.ndarray | None = None       # (5,) bool: the finger takes part in the grasp
    hover: np.ndarray | None = None        # (5,) a passive finger stops at this fraction of
                                           # its contact flexion (no contact)

    def phase(self, t: int) -> tuple[str, float]:
        """(phase name, progress 0..1 within it) of frame t (0-based)."""
        a, b, c, d = self.phases
        T = self.n_frames
        for name, lo, hi in (("approach", 0, a), ("close", a, b), ("squeeze", b, c),
                             ("hold", c, d), ("release", d, T)):
            if t < hi:
                return name, (t - lo) / max(hi - lo - 1, 1)
        return "release", 1.0


GRASPS = ("rich", "simple")
"""Grasp models: "rich" = per-joint synergies and noise (fingers touch with different parts:
tips, pads, proximal phalanges) and fingers that take no part; "simple" = every finger flexes
with fixed joint shares until contact (the original model)."""
PARTICIPATION = np.array([0.85, 0.8, 0.55, 0.65, 0.95])
"""Probability that a finger (FINGERS order) takes part in a grasp."""
SYNERGY_STD = 0.25
"""Std of the hand-wide synergy: distal vs proximal curl, shared by the four fingers."""
JOINT_NOISE_STD = 0.15
"""Std of each joint's own flexion-gain noise."""


def enrich_plan(plan: GraspPlan, rng: np.random.Generator) -> GraspPlan:
    """Add the rich grasp model's draws to ``plan`` (in place; returns it): joint gains from a
    hand-wide synergy (more distal curl = fingertip contact, less = pad and proximal contact)
    plus per-joint noise, and the fingers that take part (at least the thumb or one other and
    one more; the others hover short of contact)."""
    syn = rng.normal(0.0, SYNERGY_STD)
    shape = np.array([-0.6, 0.2, 1.0])           # proximal, middle, distal share of the synergy
    gain = 1.0 + syn * shape[None, :] + rng.normal(0.0, JOINT_NOISE_STD, (5, 3))
    gain[FINGERS.index("thumb")] = 1.0 + rng.normal(0.0, JOINT_NOISE_STD, 3)
    plan.joint_gain = np.clip(gain, 0.5, 1.6)
    active = rng.random(5) < PARTICIPATION
    if active.sum() < 2:                          # a grasp needs two opposing contacts
        active[FINGERS.index("thumb")] = True
        active[int(rng.integers(0, 4))] = True
    plan.active = active
    plan.hover = rng.uniform(0.4, 0.85, 5)
    return plan


SHAPE_STD = (1.5, 1.0)
"""Std of the built-in hand's beta0 (size, 4 % per unit: adult hand lengths vary by ~6 %) and
beta1 (finger length, 4 % per unit) under ``--hand-shape``."""


def draw_shape(rng: np.random.Generator, scale: float = 1.0) -> np.ndarray:
    """(10,) betas of one sequence's hand: beta0, beta1 ~ N(0, SHAPE_STD x scale), others 0."""
    b = np.zeros(10)
    b[:2] = rng.normal(0.0, 1.0, 2) * np.asarray(SHAPE_STD) * scale
    return b


PROTOCOLS = ("hot", "full")
"""Phase layouts: "hot" = approach (6 %), close, squeeze, hold to the end (no release), as the
HOT dataset records; "full" = approach (22 %), close, squeeze, hold, release (20 %)."""


def make_plan(obj, rng: np.random.Generator, n_frames: int, protocol: str = "hot") -> GraspPlan:
    """Draw a grasp plan for ``obj`` (a SimObject); ``protocol`` picks the phase layout."""
    if protocol not in PROTOCOLS:
        raise ValueError(f"protocol must be one of {', '.join(PROTOCOLS)}, got {protocol!r}")
    ext = obj.extent
    tall = ext[2] > 1.3 * max(ext[0], ext[1])
    if obj.category in ("box", "sponge"):
        # approach through one of the two larger side faces (the box's thin axis)
        thin = int(np.argmin(ext[:2]))
        d = np.zeros(3); d[thin] = rng.choice([-1.0, 1.0])
        d += rng.normal(0, 0.08, 3) * np.array([1, 1, 0.3])
    elif tall:
        az = rng.uniform(0, 2 * np.pi)
        d = np.array([np.cos(az), np.sin(az), rng.normal(0, 0.1)])
    else:
        az = rng.uniform(0, 2 * np.pi)
        d = np.array([np.cos(az), np.sin(az), rng.uniform(-0.2, 0.5)])
    d = _unit(d)
    up = np.array([0.0, 0.0, 1.0])
    side = _unit(np.cross(up, d))
    if tall or obj.category in ("box", "sponge"):
        # wrap grasp: fingers wrap around the long axis, slightly tilted
        fdir = _unit(side * rng.choice([-1.0, 1.0]) + up * rng.normal(0, 0.15))
    else:
        ang = rng.uniform(0, 2 * np.pi)
        fdir = _unit(np.cos(ang) * side + np.sin(ang) * _unit(np.cross(d, side)))
    fdir = _unit(fdir - (fdir @ d) * d)
    T = int(n_frames)
    if protocol == "hot":
        a = max(2, int(round(0.06 * T)))
        b = a + max(3, int(round(0.22 * T)))
        c = b + max(2, int(round(0.24 * T)))
        dd = T                  # hold to the end: no release
    else:
        a = max(2, int(round(0.22 * T)))
        b = a + max(3, int(round(0.22 * T)))
        c = b + max(2, int(round(0.2 * T)))
        dd = c + max(1, int(round(0.16 * T)))
        dd = min(dd, T - 1)
    soft = not obj.material.rigid
    return GraspPlan(
        n_frames=T, approach_dir=d, finger_dir=fdir,
        height=float(rng.uniform(-0.15, 0.15) * ext[2]) if tall else 0.0,
        far=float(rng.uniform(0.06, 0.10)), gap=float(rng.uniform(0.002, 0.012)),
        palm_press=float(rng.uniform(-0.002, 0.0025)),
        perturb_pos=rng.normal(0, 0.02, 3), perturb_rot=rng.normal(0, 0.15, 3),
        s_open=rng.uniform(0.0, 0.12, 5), close_order=rng.permutation(5),
        force=rng.uniform(2.0, 12.0 if soft else 4.0, 5) * np.array([1, 1, 0.6, 0.8, 1.2]),
        base_pose=rng.normal(0, 0.04, 45), lift=float(rng.choice([0.0, rng.uniform(0.02, 0.06)])),
        phases=(a, b, c, dd))


def grasp_rotation(plan: GraspPlan) -> np.ndarray:
    """Wrist rotation (3, 3) taking the rest hand frame onto the grasp frame: palm normal -> -d,
    finger direction -> plan.finger_dir."""
    n_w = -plan.approach_dir
    f_w = plan.finger_dir
    B_rest = np.stack([PALM_NORMAL_REST, FINGER_DIR_REST, np.cross(PALM_NORMAL_REST, FINGER_DIR_REST)], 1)
    B_w = np.stack([n_w, f_w, np.cross(n_w, f_w)], 1)
    return B_w @ B_rest.T
