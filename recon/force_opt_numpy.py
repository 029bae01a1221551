"""The force-aware optimisation's keypoint path in numpy float64 (``ForceOptConfig.backend``
"numpy", the default; docs/force-optimisation.md).

The same objective, variables, Adam and pair refreshes as recon.force_opt's torch path, with
every gradient written out: the DF-Field energies and the pose losses below, the region
keypoints' kinematics in ``recon.hand.keypoint_kinematics.BoneLinearPoints``. A streaming
frame (batch 1, 25 iterations) spent most of its time in autograd's per-op bookkeeping (~3.7 ms
per iteration, of which 1.4 ms backward, for a few hundred tiny tensor ops); the maths itself is
a small fraction of that. Tested against the torch path in float64 (the same iterates).

Lengths in metres in the object's frame, angles in radians, forces in the calibration's units,
as in recon.force_opt.
"""
from __future__ import annotations

import math
import time
from typing import Callable

import numpy as np
import torch

from .force_opt import (ForceOptConfig, ObjectBatch, RefineResult, as_batch, moving_entries,
                        pair_list, point_forces, prior_parameterisation)
from .hand.keypoint_kinematics import limit_loss_grad

_EPS_L = 1e-14
"""Added under the square root of a pair distance (as the torch path: d|x|/dx stays finite when
a point sits exactly on a vertex)."""


def supports(hand, cfg: ForceOptConfig) -> bool:
    """Whether ``cfg`` runs here: backend "numpy", keypoint pairs and a hand model with the
    numpy kinematics (``HotHandForward``); anything else runs on the torch path."""
    return (cfg.backend == "numpy" and cfg.pairs == "keypoints"
            and hasattr(hand, "numpy_points"))


def pair_energies_grad(l: np.ndarray, sign: np.ndarray, force: np.ndarray,
                       cfg: ForceOptConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per pair E, B and their derivatives dE/dl, dB/dl (recon.energies' definitions; kappa =
    M / max(l, l_min), the barrier on the signed distance d = sign * l with its tangent line
    below l_min; with ``contact_slack_m``, E on max(l - slack, 0)). ``l`` (n,) unsigned
    distances in metres."""
    l_min, l_hat = cfg.l_min_m, cfg.l_hat_m
    lk = np.maximum(l, l_min)
    k = force / lk
    dk = np.zeros_like(l) if cfg.detach_kappa else np.where(l >= l_min, -force / (lk * lk), 0.0)
    slack = cfg.contact_slack_m
    if slack > 0:
        le = np.maximum(l - slack, 0.0)
        lke = np.maximum(le, l_min)
        ke = force / lke
        dke = (np.zeros_like(l) if cfg.detach_kappa
               else np.where(le >= l_min, -force / (lke * lke), 0.0))
        e = ke * le * le
        de = np.where(l > slack, dke * le * le + 2.0 * ke * le, 0.0)
    else:
        e = k * l * l
        de = dk * l * l + 2.0 * k * l
    d = sign * l
    lc = np.clip(d, l_min, l_hat)
    log = np.log(lc / l_hat)
    core = -(lc - l_hat) ** 2 * log
    dcore = np.where((d >= l_min) & (d <= l_hat),
                     -2.0 * (lc - l_hat) * log - (lc - l_hat) ** 2 / lc, 0.0)
    b0 = -(l_min - l_hat) ** 2 * math.log(l_min / l_hat)
    b1 = -2.0 * (l_min - l_hat) * math.log(l_min / l_hat) - (l_min - l_hat) ** 2 / l_min
    below = d < l_min
    val = np.where(below, b0 + b1 * (d - l_min), core)
    dval = np.where(below, b1, dcore)
    w = np.exp(-k)
    act = d < l_hat
    b = np.where(act, w * val, 0.0)
    db = np.where(act, w * (dval * sign - val * dk), 0.0)
    return e, b, de, db


class _Problem:
    """What stays fixed during one refinement (the numpy twin of force_opt._Problem)."""

    def __init__(self, hand, cfg: ForceOptConfig, pose0, trans0, objects: ObjectBatch, forces,
                 layout) -> None:
        self.hand, self.cfg, self.objects = hand, cfg, objects
        self.p0 = as_batch(pose0, (48,), "pose")
        self.t0 = as_batch(trans0, (3,), "trans")
        B = len(self.p0)
        if len(self.t0) != B or objects.frames != B:
            raise ValueError(f"{B} poses, {len(self.t0)} translations, {objects.frames} object "
                             "frames")
        self.point_force, weights = point_forces(hand, cfg, forces, B, layout)
        self.kin = hand.numpy_points()
        self.basis = hand.numpy_region_basis(weights)
        A, self.t_unit, self.c_lo = prior_parameterisation(cfg, hand, torch.float64)
        self.A = A.numpy()
        self.twist = np.asarray(hand.twist_axes, dtype=np.float64)
        self.limits = hand.numpy_limits() if cfg.limits == "model" else None
        self.move = moving_entries(cfg)

    @property
    def frames(self) -> int:
        return len(self.p0)

    def current(self, x_pose: np.ndarray, x_tr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The pose (B, 48) and translation (B, 3) m the variables stand for."""
        B = self.frames
        x = (x_pose * self.move).reshape(B, 16, 1, 3)
        return (self.p0 + (self.A[None] * x).sum(-1).reshape(B, 48),
                self.t0 + x_tr * self.t_unit)

    def objective(self, x_pose, x_tr, pose, tr, pts, state, pairs, grad: bool):
        """The per-frame terms (E, B, L_r, L_o, total), the batch total (+ the temporal term),
        and with ``grad`` the gradients d total / d(x_pose, x_tr) (``pts`` and ``state`` from
        ``kin.points`` at ``pose``, ``tr``)."""
        cfg, B = self.cfg, self.frames
        P = pts.shape[1]
        diff = pts.reshape(-1, 3)[pairs["point"]] - pairs["v"]
        l = np.sqrt((diff * diff).sum(-1) + _EPS_L)
        e_p, b_p, de, db = pair_energies_grad(l, pairs["sign"], pairs["force"], cfg)
        zero = np.zeros(B)
        fr = pairs["frame"]
        e = np.bincount(fr, e_p, B) if cfg.use_e else zero
        b = np.bincount(fr, b_p, B) if cfg.use_b else zero
        g_pose = np.zeros((B, 48))
        fingers = pose[:, 3:].reshape(B, 15, 3)
        if cfg.use_lr:
            tw = (fingers * self.twist).sum(-1)
            lr = (tw * tw).sum(-1)
            g_pose[:, 3:] += (2.0 * cfg.w_r * tw[..., None] * self.twist).reshape(B, 45)
            if self.limits is not None:
                lim, glim = limit_loss_grad(pose, *self.limits)
                lr = lr + lim
                g_pose += cfg.w_r * glim
            else:
                over = np.maximum(np.abs(fingers) - math.pi / 2, 0.0)
                lr = lr + (over * over).sum((1, 2))
                g_pose[:, 3:] += (2.0 * cfg.w_r * over * np.sign(fingers)).reshape(B, 45)
        else:
            lr = zero
        xm = x_pose * self.move
        c2 = self.c_lo * self.c_lo
        lo = c2 * ((xm * xm).sum(-1) + (x_tr * x_tr).sum(-1)) if cfg.use_lo else zero
        per_frame = cfg.w_e * e + cfg.w_b * b + cfg.w_r * lr + cfg.w_o * lo
        total = float(per_frame.sum())
        temporal = cfg.temporal_weight > 0 and B > 1
        if temporal:
            th = np.concatenate([pose, (tr - self.t0) / cfg.trans_unit_m], 1)
            dth = th[1:] - th[:-1]
            total += cfg.temporal_weight * float((dth * dth).sum())
        terms = {"E": e, "B": b, "L_r": lr, "L_o": lo, "total": per_frame}
        if not grad:
            return terms, total, None
        g_l = (cfg.w_e * de if cfg.use_e else 0.0) + (cfg.w_b * db if cfg.use_b else 0.0)
        g_diff = (g_l / l)[:, None] * diff
        g_pts = np.stack([np.bincount(pairs["point"], g_diff[:, i], B * P) for i in range(3)],
                         -1).reshape(B, P, 3)
        g_kp, g_tr = self.kin.vjp(state, g_pts)
        g_pose += g_kp
        if temporal:
            g_th = np.zeros((B, 51))
            g_th[1:] += 2.0 * cfg.temporal_weight * dth
            g_th[:-1] -= 2.0 * cfg.temporal_weight * dth
            g_pose += g_th[:, :48]
            g_tr = g_tr + g_th[:, 48:] / cfg.trans_unit_m
        # pose_j = p0_j + A_j x_j: d/dx_j = A_j^T d/dpose_j
        g_x = np.einsum("bji,jik->bjk", g_pose.reshape(B, 16, 3), self.A).reshape(B, 48)
        g_xtr = g_tr * self.t_unit
        if cfg.use_lo:
            g_x = g_x + 2.0 * cfg.w_o * c2 * xm
            g_xtr = g_xtr + 2.0 * cfg.w_o * c2 * x_tr
        return terms, total, (g_x * self.move, g_xtr)

    def points(self, pose, tr):
        """The hand points (B, 22, 3) m at pose, tr and the state their gradient needs."""
        return self.kin.points(pose, tr, self.basis)


class _Adam:
    """torch.optim.Adam's update (defaults: betas 0.9 / 0.999, eps 1e-8, no weight decay), on
    one numpy array, elementwise in the same order of operations."""

    def __init__(self, x: np.ndarray, lr: float, betas=(0.9, 0.999), eps: float = 1e-8) -> None:
        self.lr, (self.b1, self.b2), self.eps = lr, betas, eps
        self.m = np.zeros_like(x)
        self.v = np.zeros_like(x)
        self.t = 0

    def step(self, x: np.ndarray, g: np.ndarray) -> np.ndarray:
        self.t += 1
        self.m += (1.0 - self.b1) * (g - self.m)          # torch: exp_avg.lerp_(grad, 1 - beta1)
        self.v *= self.b2
        self.v += (1.0 - self.b2) * g * g
        step_size = self.lr / (1.0 - self.b1 ** self.t)
        denom = np.sqrt(self.v) / math.sqrt(1.0 - self.b2 ** self.t) + self.eps
        return x - step_size * (self.m / denom)


def refine_numpy(hand, pose0, trans0, objects: ObjectBatch, forces, cfg: ForceOptConfig,
                 init_pose=None, init_trans=None, layout=None,
                 callback: Callable[[int, float], None] | None = None,
                 t_start: float | None = None) -> RefineResult:
    """``force_opt.refine`` for configurations ``supports`` accepts (same arguments, same
    result; the optimisation in float64 whatever ``cfg.dtype`` says)."""
    t_start = time.perf_counter() if t_start is None else t_start
    pb = _Problem(hand, cfg, pose0, trans0, objects, forces, layout)
    B = pb.frames
    x_pose = np.zeros((B, 48))
    if init_pose is not None:
        dp = (as_batch(init_pose, (48,), "init_pose") - pb.p0).reshape(B, 16, 3)
        x_pose = np.linalg.solve(pb.A[None], dp[..., None])[..., 0].reshape(B, 48)
    x_pose = x_pose * pb.move           # frozen entries stay at the prediction
    x_tr = ((as_batch(init_trans, (3,), "init_trans") - pb.t0) / pb.t_unit
            if init_trans is not None else np.zeros((B, 3)))
    move_pose = cfg.optimise_global_rot or cfg.optimise_fingers
    iters = cfg.iterations if (cfg.mode != "off" and (move_pose or cfg.optimise_trans)) else 0
    opt_p = _Adam(x_pose, cfg.lr) if move_pose else None
    opt_t = _Adam(x_tr, cfg.lr) if cfg.optimise_trans else None
    history: list[float] = []
    pairs = None
    for it in range(iters + 1):
        pose, tr = pb.current(x_pose, x_tr)
        pts, state = pb.points(pose, tr)
        if it % cfg.refresh_every == 0 or pairs is None:
            pairs = pair_list(objects, pts, cfg, pb.point_force)
        last = it == iters
        _, total, grads = pb.objective(x_pose, x_tr, pose, tr, pts, state, pairs, grad=not last)
        history.append(total)
        if callback:
            callback(it, total)
        if last:
            break
        if opt_p is not None:
            x_pose = opt_p.step(x_pose, grads[0])
        if opt_t is not None:
            x_tr = opt_t.step(x_tr, grads[1])
    # diagnostics with fresh pairs at the final pose
    pose, tr = pb.current(x_pose, x_tr)
    pts, state = pb.points(pose, tr)
    pairs = pair_list(objects, pts, cfg, pb.point_force)
    terms, _, _ = pb.objective(x_pose, x_tr, pose, tr, pts, state, pairs, grad=False)
    if iters == 0:  # nothing moved: hand back the prediction bit for bit
        pose, tr = pb.p0.copy(), pb.t0.copy()
    diag = {k: np.asarray(v, dtype=np.float64) for k, v in terms.items()}
    diag["pairs"] = pairs["n_pairs"]
    diag["inside_points"] = pairs["inside"].sum(1)
    diag["iterations"] = np.full(B, iters)
    return RefineResult(pose, tr, diag, cfg.to_dict(), time.perf_counter() - t_start, B, history)
