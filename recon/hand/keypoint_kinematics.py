"""The 21 keypoints of a hand model and the gradient of a keypoint loss, in numpy float64.

``HandModel.forward(..., with_mesh=False, with_taxels=False)`` through torch's autograd costs
~2.3 ms per forward + backward at batch 1 on the development machine (a few hundred tiny tensor
ops, each paying autograd's bookkeeping); an inverse-kinematics solve needs several. The same
numbers in numpy, with the gradient written out, cost a small fraction of that. Only the
keypoints: no skin, taxels or region keypoints (the keypoints do not depend on pose blend
shapes, so a MANO model with them gives the same joints).

The gradient uses the rotation's left perturbation: turning joint j's local rotation into
exp([e]) R_j (e in the parent's frame) turns every keypoint k that j moves about the posed joint
p_j by the world vector w = G_parent(j) e, so dL/dw = sum_k (p_k - p_j) x dL/dp_k, and the
axis-angle's gradient is J_l(theta_j)^T G_parent(j)^T dL/dw with J_l the left Jacobian of SO(3)
(exp(theta + d) = exp(J_l(theta) d) exp(theta) to first order).

Positions in metres in the model frame plus ``trans``; pose MANO axis-angle (B, 48).
"""
from __future__ import annotations

import numpy as np

from .skeleton import N_JOINTS, PARENTS, TIP_PARENTS
from .skinning import LEVEL_PARENTS, LEVELS

_SMALL = 1e-8
"""theta^2 below which the Rodrigues and Jacobian coefficients use their series (as
``skinning.axis_angle_to_matrix`` does)."""


def _moved_by() -> np.ndarray:
    """(16, 21) 1 where joint j's rotation moves keypoint k (k a strict descendant joint, or a
    tip whose joint is j or below j)."""
    A = np.zeros((N_JOINTS, N_JOINTS + len(TIP_PARENTS)))
    for k in range(N_JOINTS):
        j = PARENTS[k]
        while j >= 0:
            A[j, k] = 1.0
            j = PARENTS[j]
    for i, q in enumerate(TIP_PARENTS):
        j = q
        while j >= 0:
            A[j, N_JOINTS + i] = 1.0
            j = PARENTS[j]
    return A


MOVED_BY = _moved_by()
_PARENT_OF = np.array(PARENTS[1:])
_TIP_PARENTS = np.array(TIP_PARENTS)


def _as_index(ix: tuple[int, ...]):
    """A slice where the joints of a tree level are evenly spaced (MANO's order: every level
    is; one repeated parent broadcasts), else an index array: basic slicing costs a tenth of
    fancy indexing on these small arrays."""
    if len(set(ix)) == 1:
        return slice(ix[0], ix[0] + 1)
    if len(set(np.diff(ix))) == 1 and ix[1] > ix[0]:
        return slice(ix[0], ix[-1] + 1, ix[1] - ix[0])
    return np.array(ix)


_LEVEL_SLICES = [(_as_index(lvl), _as_index(par)) for lvl, par in zip(LEVELS[1:], LEVEL_PARENTS[1:])]


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product over the last axis (np.cross's axis handling costs more than the maths
    on these small arrays)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], -1)


_EYE = np.eye(3)


def _skew(v: np.ndarray) -> np.ndarray:
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    o = np.zeros_like(x)
    return np.stack([o, -z, y, z, o, -x, -y, x, o], -1).reshape(v.shape[:-1] + (3, 3))


def _rodrigues_coeffs(th2: np.ndarray):
    """sin(t)/t, (1 - cos t)/t^2, (t - sin t)/t^3 for t^2 = th2, with series near 0."""
    small = th2 < _SMALL
    s = np.where(small, 1.0, th2)
    t = np.sqrt(s)
    a = np.where(small, 1.0 - th2 / 6.0, np.sin(t) / t)
    b = np.where(small, 0.5 - th2 / 24.0, (1.0 - np.cos(t)) / s)
    c = np.where(small, 1.0 / 6.0 - th2 / 120.0, (t - np.sin(t)) / (s * t))
    return a, b, c


class KeypointKinematics:
    """Keypoints of ``hand`` (a ``HandModel``) with a fixed shape: ``joints(pose, trans)`` and
    ``loss_grad(pose, trans, target, limit_weight)``, numpy float64, batched over B.

    ``shape``: (10,) or (B, 10) betas or None; a batched shape fixes B."""

    def __init__(self, hand, shape=None):
        kp = np.concatenate([hand._np["joints"], hand._np["tips"]], 0).astype(np.float64)
        kp = kp[None]
        if shape is not None:
            beta = np.asarray(shape.detach().cpu() if hasattr(shape, "detach") else shape,
                              np.float64)
            beta = np.atleast_2d(beta)
            if beta.shape[1] < 10:
                beta = np.pad(beta, ((0, 0), (0, 10 - beta.shape[1])))
            kd = np.asarray(hand._np["kdirs"], np.float64)          # mirrored for a left hand
            kp = kp + np.einsum("kcs,bs->bkc", kd, beta[:, :10])
        self.rest = kp                                              # (1 or B, 21, 3)
        J = kp[:, :N_JOINTS]
        self._off = [J[:, list(lvl)] - J[:, list(par)]
                     for lvl, par in zip(LEVELS[1:], LEVEL_PARENTS[1:])]
        tp = list(TIP_PARENTS)
        self._tip_off = kp[:, N_JOINTS:] - J[:, tp]
        fr, lim = hand._limits_np
        self.frames = np.asarray(fr, np.float64)                   # (16, 3, 3)
        lo, hi = np.asarray(lim[:, :, 0], np.float64), np.asarray(lim[:, :, 1], np.float64)
        self.lo = np.where(np.isfinite(lo), lo, -1e6)
        self.hi = np.where(np.isfinite(hi), hi, 1e6)

    def _fk(self, pose: np.ndarray):
        """World rotations (B, 16, 3, 3), keypoints (B, 21, 3) without trans, and the
        Rodrigues terms the gradient reuses."""
        B = pose.shape[0]
        aa = pose.reshape(B, N_JOINTS, 3)
        th2 = (aa * aa).sum(-1)
        a, b, c = _rodrigues_coeffs(th2)
        K = _skew(aa)
        KK = K @ K
        rot = _EYE + a[..., None, None] * K + b[..., None, None] * KK
        Rw = np.empty_like(rot)
        P = np.empty((B, N_JOINTS + len(TIP_PARENTS), 3))
        Rw[:, 0] = rot[:, 0]
        P[:, :N_JOINTS] = np.broadcast_to(self.rest[:, :N_JOINTS], (B, N_JOINTS, 3))
        for (li, pi), off in zip(_LEVEL_SLICES, self._off):
            Rp = Rw[:, pi]
            Rw[:, li] = Rp @ rot[:, li]
            P[:, li] = P[:, pi] + (Rp @ off[..., None])[..., 0]
        tp = _TIP_PARENTS
        P[:, N_JOINTS:] = P[:, tp] + (Rw[:, tp] @ self._tip_off[..., None])[..., 0]
        return Rw, P, (b, c, K, KK)

    def joints(self, pose, trans=None) -> np.ndarray:
        """(B, 21, 3) keypoints (MANO order) of pose (B, 48), trans (B, 3) m or None."""
        pose = np.asarray(pose, np.float64).reshape(-1, 48)
        P = self._fk(pose)[1]
        return P if trans is None else P + np.asarray(trans, np.float64).reshape(-1, 1, 3)

    def loss_grad(self, pose, trans, target, limit_weight: float = 0.0):
        """0.5 sum |J(pose, trans) - target|^2 + limit_weight * limit loss (summed over the
        batch) and its gradients: (loss, d/dpose (B, 48), d/dtrans (B, 3), joints (B, 21, 3)).
        The limit loss is ``JointLimits.loss``'s."""
        pose = np.asarray(pose, np.float64).reshape(-1, 48)
        B = pose.shape[0]
        Rw, P, (b, c, K, KK) = self._fk(pose)
        joints = P + np.asarray(trans, np.float64).reshape(B, 1, 3)
        r = joints - target
        loss = 0.5 * float((r * r).sum())
        # dL/dw_j = sum_k A_jk p_k x r_k - p_j x sum_k A_jk r_k   (p: any common origin)
        gw = MOVED_BY @ _cross(P, r) - _cross(P[:, :N_JOINTS], MOVED_BY @ r)     # (B, 16, 3)
        # into each joint's parent frame (the root's parent frame is the model frame)
        ge = np.empty_like(gw)
        ge[:, 0] = gw[:, 0]
        ge[:, 1:] = (gw[:, 1:, None, :] @ Rw[:, _PARENT_OF])[..., 0, :]     # G_parent^T gw
        Jl = _EYE + b[..., None, None] * K + c[..., None, None] * KK
        gpose = (ge[..., None, :] @ Jl)[..., 0, :]                            # Jl^T ge
        aa = pose.reshape(B, N_JOINTS, 3)
        if limit_weight:
            ang = np.einsum("jck,bjk->bjc", self.frames, aa)
            under = np.maximum(self.lo - ang, 0.0)
            over = np.maximum(ang - self.hi, 0.0)
            loss += limit_weight * float((under * under + over * over).sum())
            dang = 2.0 * (over - under)
            gpose = gpose + limit_weight * np.einsum("jck,bjc->bjk", self.frames, dang)
        return loss, gpose.reshape(B, 48), r.sum(1), joints
