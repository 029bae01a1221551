"""Evaluation driver of the force-aware optimisation (``capture eval refine|ablation``).

On HOT-style sequences with ground truth (the simulator's output, docs/hot-format.md): start
from the GT hand pose perturbed by a seeded noise model, refine against the GT object of each
frame with the glove's forces, and report MPJPE, PD and CIoU (recon.metrics) before and after.
That is the *oracle* protocol; ``Evaluator(inputs=...)`` takes the realistic protocol's inputs
instead (recon.refine_protocol: a start that is not the prior, a degraded object, forces read
through the calibration), the metrics always against the true GT.

Frames: everything is computed in world metres, p_w = p_n * s + c (s, c from ``pc_ply``), the
frame the HOT MANO translation lives in. Hands are posed with the same model and convention
the data was generated with (``HotHandForward``): GT joints and vertices come from the GT pose,
so a zero-noise start has exactly zero MPJPE.

Noise model (documented in docs/force-optimisation.md): per frame, independently,
    translation   += alpha * N(0, (5 mm)^2 I3)
    global rot    += alpha * N(0, (0.05 rad)^2 I3)
    finger joint j += alpha * F_j^T (twist, flexion, abduction), components ~ N(0, sigma^2)
                      with sigma = (0.03, 0.15, 0.05) rad, F_j the joint's anatomical frame
with one alpha for the whole evaluation set, found by bisection so that the mean MPJPE of the
perturbed start over all frames equals ``noise_mm``. Seeded: the same data, seed and target give
the same start. ``noise_model="joints"`` is an alternative modelled on the paper's net (per-joint
voting noise, then an IK fit; ``NOISE_MODELS``), reported next to the default.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Literal, get_args

import numpy as np

from drivers.glove_spec import COLS, ROWS
from drivers.hot import HotFormatError, HotSequence, find_sequences

from . import metrics as M
from .force_hand import HotHandForward
from .force_opt import (NET_SIGMA_FINGER_RAD, NET_SIGMA_GLOBAL_RAD, NET_SIGMA_TRANS_M,
                        ForceOptConfig, ObjectBatch, StreamingRefiner, refine)

# the noise model is the error model of the visual net that L_o's default metric assumes
NOISE_TRANS_M = NET_SIGMA_TRANS_M
NOISE_GLOBAL_RAD = NET_SIGMA_GLOBAL_RAD
NOISE_FINGER_RAD = NET_SIGMA_FINGER_RAD
"""Finger-joint noise sigmas (twist, flexion, abduction), radians, in each joint's anatomical
frame (the hand model's limit frames): a network's finger errors are mostly flexion."""
PAPER_NET_ONLY_MPJPE_MM = 13.6
NoiseModel = Literal["pose", "joints"]
NOISE_MODELS: tuple[str, ...] = get_args(NoiseModel)
"""``pose``: the parameter-space model above (default). ``joints``: the paper's net pipeline
(PVN3D-style per-joint voting, then inverse kinematics): every GT joint (21) gets independent
N(0, (alpha mm)^2 I3) noise, and the start pose is the least-squares IK fit of the hand model
to the noisy joints (docs/force-optimisation.md)."""
IK_ITERATIONS = 150

PAPER_ABLATION = {  # HOT, paper tables 4 / S3 / S4: (MPJPE mm, PD mm, CIoU %)
    "net only": (13.6, 10.7, 29.8),
    "full": (11.3, 7.3, 40.3),
    "w/o B": (13.8, 14.5, 25.0),
    "w/o E": (17.2, 2.5, 12.0),
    "w/o L_r": (15.7, 8.4, 33.2),
    "w/o L_o": (20.2, 8.1, 35.1),
    "fixed-M": (12.9, 8.5, 36.8),
    "all vertices": (14.5, 6.9, 25.6),
}
ABLATION_VARIANTS = {
    "full": {},
    "w/o B": {"use_b": False},
    "w/o E": {"use_e": False},
    "w/o L_r": {"use_lr": False},
    "w/o L_o": {"use_lo": False},
    "fixed-M": {"mode": "fixed"},
    "all vertices": {"pairs": "vertices"},
}


@dataclass
class GTSequence:
    """One HOT sequence with ground truth, in world metres."""

    name: str
    path: Path
    scale: float
    """s: metres per normalised unit (docs/hot-format.md)."""
    centre: np.ndarray
    """c (3,): the normalisation centre, metres."""
    pose: np.ndarray
    """(T, 48) GT axis-angle, MANO order, flat-hand mean."""
    trans: np.ndarray
    """(T, 3) GT translation, metres."""
    forces: np.ndarray
    """(T, ROWS, COLS) the tactile arrays (HOT force units; zeros where a frame has none)."""
    obj_vertices: list[np.ndarray]
    """T x (V, 3) GT object vertices, metres."""
    faces: np.ndarray
    """(F, 3) the object mesh's triangles (one topology for the sequence)."""
    hand_vertices: np.ndarray | None = None
    """(T, Vh, 3) GT hand vertices, metres, from pc_hand (only to check the convention)."""
    force_raw: np.ndarray | None = None
    """(T, ROWS, COLS) raw ADC counts (simulator output; None for data without them)."""
    camera: np.ndarray | None = None
    """(3,) the camera centre in world metres (from ``camera_T_cw``; None: unknown)."""
    lift: np.ndarray | None = None
    """(T, 3) the object's rigid translation, metres (simulator output; None: unknown)."""
    category: str = ""
    """Object category (the object directory's name without its digits, e.g. ``bottle``)."""

    @property
    def frames(self) -> int:
        return len(self.pose)

    def metres(self, points_n) -> np.ndarray:
        """Points in HOT's normalised frame (e.g. a pointcloud.npz's ``points``) -> world
        metres: p * s + c, float64."""
        return np.asarray(points_n, np.float64) * self.scale + self.centre


def load_gt_sequence(path: str | Path, max_frames: int | None = None) -> GTSequence:
    """Read one DepthNNN directory; HotFormatError when it has no ground truth."""
    seq = HotSequence(path)
    frames = seq.frames[:max_frames] if max_frames else seq.frames
    pose, trans, forces, objs, hands, raws, lifts = [], [], [], [], [], [], []
    faces = camera = None
    s = c = None
    for fr in frames:
        pc = fr.pointcloud()
        pts = fr.points()
        missing = [k for k in ("mano", "points_obj", "faces") if k not in pts]
        if missing:
            raise HotFormatError(f"{fr.path} has no ground truth ({', '.join(missing)} missing "
                                 "from points.npz); evaluation needs simulator output")
        if s is None:
            if "pc_ply" not in pc:
                raise HotFormatError(f"{fr.path}/pointcloud.npz has no pc_ply (normalisation)")
            ply = np.asarray(pc["pc_ply"], dtype=np.float64)
            c = ply.mean(0)
            s = 2.0 * float(np.linalg.norm(ply - c, axis=1).max())
            faces = np.asarray(pts["faces"], dtype=np.int64)
        mano = np.asarray(pts["mano"], dtype=np.float64)
        if mano.shape != (17, 3):
            raise HotFormatError(f"{fr.path}: mano must be (17, 3), got {mano.shape}")
        trans.append(mano[0])
        pose.append(mano[1:].reshape(48))
        f = pc.get("force")
        forces.append(np.zeros((ROWS, COLS)) if f is None else np.asarray(f, dtype=np.float64))
        objs.append(np.asarray(pts["points_obj"], dtype=np.float64) * s + c)
        if "pc_hand" in pts:
            hands.append(np.asarray(pts["pc_hand"], dtype=np.float64) * s + c)
        if "force_raw" in pc:
            raws.append(np.asarray(pc["force_raw"]))
        if "obj_translation" in pts:
            lifts.append(np.asarray(pts["obj_translation"], dtype=np.float64).reshape(3))
        if camera is None and "camera_T_cw" in pc:   # world -> camera: centre = -R^T t
            T_cw = np.asarray(pc["camera_T_cw"], dtype=np.float64)
            camera = -T_cw[:3, :3].T @ T_cw[:3, 3]
    n = len(frames)
    hv = np.stack(hands) if len(hands) == n else None
    return GTSequence(seq.name, Path(path), s, c, np.stack(pose), np.stack(trans),
                      np.stack(forces), objs, faces, hv,
                      np.stack(raws) if len(raws) == n else None, camera,
                      np.stack(lifts) if len(lifts) == n else None,
                      Path(path).parent.parent.name.rstrip("0123456789") or "object")


def load_gt_dataset(root: str | Path, max_sequences: int | None = None,
                    max_frames: int | None = None) -> list[GTSequence]:
    """Every sequence with ground truth under ``root`` (a dataset root or one DepthNNN dir)."""
    root = Path(root)
    if not root.exists():
        raise HotFormatError(f"{root} does not exist")
    paths = find_sequences(root)
    if not paths:
        raise HotFormatError(f"{root} holds no HOT sequences (DepthNNN/FrameNNN/pointcloud.npz)")
    paths = paths[:max_sequences] if max_sequences else paths
    return [load_gt_sequence(p, max_frames) for p in paths]


# ---- noise model ------------------------------------------------------------------------------
def correlate(x: np.ndarray, rho: float) -> np.ndarray:
    """AR(1) over the frames (axis 0) of independent draws ``x``: y_0 = x_0,
    y_t = rho y_{t-1} + sqrt(1 - rho^2) x_t, so every frame keeps the draws' variance and
    consecutive frames correlate by rho (a tracking net's errors persist from frame to frame)."""
    if rho == 0:
        return x
    y = np.array(x, dtype=np.float64, copy=True)
    w = np.sqrt(1.0 - rho * rho)
    for t in range(1, len(y)):
        y[t] = rho * y[t - 1] + w * y[t]
    return y


def _unit_noise(frames: int, rng: np.random.Generator, limit_frames: np.ndarray | None,
                corr: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Unit-scale noise: (frames, 48) pose and (frames, 3) translation offsets, correlated over
    the frames by ``corr`` (``correlate``)."""
    comp = rng.normal(0, 1, (frames, 15, 3)) * np.asarray(NOISE_FINGER_RAD)
    if limit_frames is not None:   # (twist, flexion, abduction) -> axis-angle: F^T c
        fingers = np.einsum("jck,bjc->bjk", np.asarray(limit_frames)[1:], comp)
    else:
        fingers = comp
    dp = np.concatenate([rng.normal(0, NOISE_GLOBAL_RAD, (frames, 3)),
                         fingers.reshape(frames, 45)], 1)
    dt = rng.normal(0, NOISE_TRANS_M, (frames, 3))
    return correlate(dp, corr), correlate(dt, corr)


def ik_fit(hand, pose0: np.ndarray, trans0: np.ndarray, joints: np.ndarray,
           iterations: int = IK_ITERATIONS) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares IK: (B, 48) pose, (B, 3) trans fitted to target joints (B, 21, 3) metres.

    Adam from (pose0, trans0), loss = mean squared joint error + the hand model's anatomical
    limit violation (when it has one), so the fit stays a plausible hand."""
    import torch

    tgt = torch.as_tensor(np.asarray(joints, dtype=np.float64))
    p = torch.as_tensor(np.asarray(pose0, dtype=np.float64)).clone().requires_grad_(True)
    t = torch.as_tensor(np.asarray(trans0, dtype=np.float64)).clone().requires_grad_(True)
    opt = torch.optim.Adam([p, t], lr=1e-2)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, iterations)
    lim = getattr(hand, "limit_loss", None)
    for _ in range(iterations):
        opt.zero_grad(set_to_none=True)
        err = ((hand.joints_t(p, t) - tgt) ** 2).sum(-1).mean(-1) / 1e-4   # (cm)^2
        loss = err.sum() + (lim(p).sum() if lim is not None else 0.0)
        loss.backward()
        opt.step()
        sched.step()
    return p.detach().numpy(), t.detach().numpy()


def _perturb_joints(seqs, hand, noise_mm: float, seed: int, corr: float = 0.0):
    """The ``joints`` noise model: per-joint voting noise, then IK; alpha (mm) by secant steps
    so that the mean start MPJPE is noise_mm (within ~1 %)."""
    rng = np.random.default_rng(seed)
    gt_j = [hand.joints(s.pose, s.trans) for s in seqs]
    unit = [correlate(rng.normal(0, 1e-3, g.shape), corr) for g in gt_j]   # 1 mm per axis

    def start(alpha):
        out = [ik_fit(hand, s.pose, s.trans, g + alpha * u) for s, g, u in zip(seqs, gt_j, unit)]
        err = np.concatenate([M.mpjpe_mm(hand.joints(p, t), g) for (p, t), g in zip(out, gt_j)])
        return out, float(err.mean())

    a = noise_mm / 1.2                                          # IK removes part of the noise
    for _ in range(4):
        out, m = start(a)
        if abs(m - noise_mm) < 0.01 * noise_mm:
            break
        a *= noise_mm / max(m, 1e-9)
    return [p for p, _ in out], [t for _, t in out], a


def perturb(seqs: list[GTSequence], hand, noise_mm: float, seed: int,
            model: NoiseModel = "pose", corr: float = 0.0
            ) -> tuple[list[np.ndarray], list[np.ndarray], float]:
    """Noisy start poses and translations for every sequence; returns (poses, trans, alpha).

    ``alpha`` scales the unit noise so that the mean start MPJPE over all frames is noise_mm.
    ``model``: "pose" (parameter-space noise, default) or "joints" (per-joint voting noise of
    alpha mm per axis, then IK; see ``NOISE_MODELS``). ``corr``: frame-to-frame correlation of
    the noise (0 = independent frames, the default; ``correlate``).
    """
    if not 0.0 <= corr < 1.0:
        raise ValueError(f"noise correlation must be within [0, 1), got {corr}")
    if model not in NOISE_MODELS:
        raise ValueError(f"noise model must be one of {', '.join(NOISE_MODELS)}, got {model!r}")
    if model == "joints" and noise_mm > 0:
        return _perturb_joints(seqs, hand, noise_mm, seed, corr)
    rng = np.random.default_rng(seed)
    lf = getattr(hand, "limit_frames", None)
    unit = [_unit_noise(s.frames, rng, lf, corr) for s in seqs]
    gt_j = [hand.joints(s.pose, s.trans) for s in seqs]
    if noise_mm <= 0:
        return [s.pose.copy() for s in seqs], [s.trans.copy() for s in seqs], 0.0

    def mean_mpjpe(alpha: float) -> float:
        errs = []
        for s, (dp, dt), g in zip(seqs, unit, gt_j):
            errs.append(M.mpjpe_mm(hand.joints(s.pose + alpha * dp, s.trans + alpha * dt), g))
        return float(np.concatenate(errs).mean())

    lo, hi = 0.0, 1.0
    while mean_mpjpe(hi) < noise_mm and hi < 64:
        lo, hi = hi, hi * 2
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        if mean_mpjpe(mid) < noise_mm:
            lo = mid
        else:
            hi = mid
        if hi - lo < 1e-4 * hi:
            break
    a = 0.5 * (lo + hi)
    return ([s.pose + a * dp for s, (dp, _) in zip(seqs, unit)],
            [s.trans + a * dt for s, (_, dt) in zip(seqs, unit)], a)


# ---- evaluation -----------------------------------------------------------------------------
@dataclass
class EvalReport:
    """One evaluation run: pooled metrics before/after (``mpjpe_mm``, ``pd_mm``, ``ciou_pct``),
    timing, the noise draw and the config (``ForceOptConfig.to_dict()``), and the same per
    sequence."""

    before: dict
    after: dict
    ms_per_frame: float
    frames: int
    sequences: int
    mode: str
    pairs: str
    noise_mm: float
    noise_alpha: float
    seed: int
    config: dict
    per_sequence: list[dict] = field(default_factory=list)

    def to_dict(self) -> dict:
        """The ``capture eval refine --json`` object (JSON-ready)."""
        return {"before": self.before, "after": self.after, "ms_per_frame": self.ms_per_frame,
                "frames": self.frames, "mode": self.mode, "pairs": self.pairs}


def _pooled(per_seq: list[M.HandMetrics]) -> dict:
    mp = np.concatenate([m.per_frame_mpjpe_mm for m in per_seq])
    pd = np.concatenate([m.per_frame_pd_mm for m in per_seq])
    ci = np.concatenate([m.per_frame_ciou_pct for m in per_seq])
    ok = ~np.isnan(ci)
    return {"mpjpe_mm": float(mp.mean()), "pd_mm": float(pd.mean()),
            "ciou_pct": float(ci[ok].mean()) if ok.any() else float("nan")}


def detect_convention(seq: GTSequence, hand) -> str:
    """Which posing convention reproduces the sequence's GT hand vertices ('hot' or 'model').

    HOT data poses the model with R_fix (docs/hot-format.md), as the simulator does; data posed
    in the model's own frame (without R_fix) is recognised too. Decided on the first frame from
    the mean vertex error; 'hot' when the data has no hand vertices.
    """
    if seq.hand_vertices is None or not hasattr(hand, "with_convention"):
        return getattr(hand, "convention", "hot")
    best, err = None, np.inf
    for conv in ("model", "hot"):
        h = hand.with_convention(conv)
        _, v = h.posed(seq.pose[:1], seq.trans[:1])
        if v.shape[1] != seq.hand_vertices.shape[1]:
            from scipy.spatial import cKDTree
            e = float(cKDTree(v[0]).query(seq.hand_vertices[0])[0].mean())
        else:
            e = float(np.linalg.norm(v[0] - seq.hand_vertices[0], axis=1).mean())
        if e < err:
            best, err = conv, e
    if err > 0.01:
        raise HotFormatError(f"{seq.name}: the hand model does not reproduce the GT hand "
                             f"(mean error {err * 1000:.0f} mm); data from another hand model?")
    return best


class Evaluator:
    """Holds the data, the hand and the noisy start, so several configs share them."""

    def __init__(self, seqs: list[GTSequence], hand, noise_mm: float = PAPER_NET_ONLY_MPJPE_MM,
                 seed: int = 0, noise_model: NoiseModel = "pose", noise_corr: float = 0.0,
                 inputs=None) -> None:
        """``inputs``: what the refinement gets instead of the oracle protocol's (GT object,
        clean forces, ``perturb``'s start): a callable ``inputs(seqs, hand)`` returning an
        object with ``start_pose``, ``start_trans`` (per sequence), ``alpha``, ``objects``
        (per sequence T x (V, 3) metres, the GT faces) and ``forces`` (per sequence
        (T, ROWS, COLS)) - recon.refine_protocol. Metrics are always against the GT."""
        if not seqs:
            raise ValueError("no sequences to evaluate")
        if hasattr(hand, "with_convention"):
            hand = hand.with_convention(detect_convention(seqs[0], hand))
        self.seqs, self.hand, self.noise_mm, self.seed = seqs, hand, noise_mm, seed
        if inputs is None:
            self.start_pose, self.start_trans, self.alpha = perturb(seqs, hand, noise_mm, seed,
                                                                    noise_model, noise_corr)
            self.objects = [s.obj_vertices for s in seqs]
            self.forces = [s.forces for s in seqs]
            self.inputs = None
        else:
            self.inputs = inputs(seqs, hand)
            self.start_pose, self.start_trans = self.inputs.start_pose, self.inputs.start_trans
            self.alpha = self.inputs.alpha
            self.objects, self.forces = self.inputs.objects, self.inputs.forces
        self.gt = [hand.posed(s.pose, s.trans) for s in seqs]
        self._before = [self._metrics(i, self.start_pose[i], self.start_trans[i])
                        for i in range(len(seqs))]

    def _metrics(self, i: int, pose: np.ndarray, trans: np.ndarray, meshes=None
                 ) -> M.HandMetrics:
        j, v = self.hand.posed(pose, trans)
        gj, gv = self.gt[i]
        return M.hand_metrics(j, gj, v, gv, self.meshes(i) if meshes is None else meshes)

    def meshes(self, i: int) -> list[M.MeshQuery]:
        """Sequence i's per-frame object meshes, built on demand: each holds an Open3D
        raycasting scene, and a process cannot hold more than about a thousand of them (it
        crashes), so only one sequence's are alive at a time."""
        s = self.seqs[i]
        return [M.MeshQuery(v, s.faces) for v in s.obj_vertices]

    def run(self, config: ForceOptConfig, progress=None, streaming: bool = False) -> EvalReport:
        """Refine every sequence with ``config``; ``progress(frames)`` after each sequence.

        ``streaming``: frame by frame through ``StreamingRefiner`` (near-live use) instead of
        one batched optimisation per sequence."""
        return self.run_all([config], progress, streaming)[0]

    def run_all(self, configs: list[ForceOptConfig], progress=None, streaming: bool = False
                ) -> list[EvalReport]:
        """``run`` for several configs, sequence by sequence, so each sequence's meshes are
        built once for all of them (~13 ms a mesh: as long as refining the frame)."""
        after = [[] for _ in configs]
        per = [[] for _ in configs]
        secs = [0.0] * len(configs)
        for i, s in enumerate(self.seqs):
            meshes = self.meshes(i)
            for c, config in enumerate(configs):
                t = time.perf_counter()
                forces = self.forces[i] if config.mode == "tactile" else None
                if streaming:
                    res = _stream(self.hand, config, self.start_pose[i], self.start_trans[i],
                                  self.objects[i], s.faces, forces)
                else:
                    res = refine(self.hand, self.start_pose[i], self.start_trans[i],
                                 ObjectBatch(self.objects[i], s.faces), forces, config)
                secs[c] += time.perf_counter() - t
                m = self._metrics(i, res.pose, res.trans, meshes)
                after[c].append(m)
                per[c].append({"name": s.name, "frames": s.frames, "category": s.category,
                               "before": self._before[i].summary(), "after": m.summary(),
                               "metrics_before": self._before[i], "metrics_after": m})
                if progress:
                    progress(s.frames)
        frames = sum(s.frames for s in self.seqs)
        return [EvalReport(_pooled(self._before), _pooled(after[c]), 1000.0 * secs[c] / frames,
                           frames, len(self.seqs), config.mode, config.pairs, self.noise_mm,
                           self.alpha, self.seed, config.to_dict(), per[c])
                for c, config in enumerate(configs)]


def _stream(hand, config, pose, trans, objects, faces, forces):
    """One sequence through StreamingRefiner; the results stacked like a batched refine."""
    r = StreamingRefiner(hand, config)
    out = [r.step(pose[k], trans[k], objects[k], faces,
                  None if forces is None else forces[k]) for k in range(len(objects))]
    return replace(out[-1], pose=np.concatenate([o.pose for o in out]),
                   trans=np.concatenate([o.trans for o in out]), frames=len(objects),
                   diagnostics={k: np.concatenate([o.diagnostics[k] for o in out])
                                for k in out[-1].diagnostics},
                   seconds=sum(o.seconds for o in out))


def evaluate(data: str | Path, config: ForceOptConfig | None = None,
             noise_mm: float = PAPER_NET_ONLY_MPJPE_MM, seed: int = 0, hand=None,
             max_sequences: int | None = None, max_frames: int | None = None,
             noise_model: NoiseModel = "pose", progress=None, noise_corr: float = 0.0,
             streaming: bool = False) -> EvalReport:
    """Load, perturb, refine and report (the ``capture eval refine`` core).

    ``progress``: an object with ``total(frames)`` (called once the data is loaded, before the
    noisy start is drawn, which takes minutes for the ``joints`` model), ``note(text)`` and
    ``update(frames)`` (per sequence refined), e.g. a progress bar. ``noise_corr``: the start
    noise's frame-to-frame correlation; ``streaming``: refine frame by frame (StreamingRefiner)."""
    cfg = (config or ForceOptConfig()).validate()
    seqs = load_gt_dataset(data, max_sequences, max_frames)
    ev = _prepared(seqs, hand or default_hand(), noise_mm, seed, noise_model, noise_corr,
                   progress, 1)
    return ev.run(cfg, progress.update if progress else None, streaming)


def _prepared(seqs, hand, noise_mm, seed, noise_model, noise_corr, progress, runs: int
              ) -> "Evaluator":
    if progress:
        progress.total(runs * sum(s.frames for s in seqs))
        progress.note(f"drawing the noisy start ({noise_model} model)")
    ev = Evaluator(seqs, hand, noise_mm, seed, noise_model, noise_corr)
    if progress:
        progress.note("")
    return ev


def ablation(data: str | Path, config: ForceOptConfig | None = None,
             noise_mm: float = PAPER_NET_ONLY_MPJPE_MM, seed: int = 0, hand=None,
             max_sequences: int | None = None, max_frames: int | None = None,
             variants: dict | None = None, noise_model: NoiseModel = "pose", progress=None,
             noise_corr: float = 0.0) -> dict[str, EvalReport]:
    """The paper's ablation table on the same data and noisy start (``progress`` as in
    ``evaluate``, over all variants)."""
    base = (config or ForceOptConfig()).validate()
    seqs = load_gt_dataset(data, max_sequences, max_frames)
    variants = variants or ABLATION_VARIANTS
    ev = _prepared(seqs, hand or default_hand(), noise_mm, seed, noise_model, noise_corr,
                   progress, len(variants))
    reps = ev.run_all([replace(base, **kw).validate() for kw in variants.values()],
                      progress.update if progress else None)
    return dict(zip(variants, reps))


def default_hand():
    """The built-in hand model in the HOT posing convention (recon.force_hand)."""
    return HotHandForward.load()
