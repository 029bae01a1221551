"""The 21 keypoints of a hand model (and skin-bound points) with the gradient of a loss on
them, in numpy float64.

``HandModel.forward(..., with_mesh=False, with_taxels=False)`` through torch's autograd costs
~2.3 ms per forward + backward at batch 1 on the development machine (a few hundred tiny tensor
ops, each paying autograd's bookkeeping); an inverse-kinematics solve needs several. The same
numbers in numpy, with the gradient written out, cost a small fraction of that.
``KeypointKinematics``: only the 21 keypoints, no skin or taxels (the keypoints do not depend
on pose blend shapes, so a MANO model with them gives the same joints).

The gradient uses the rotation's left perturbation: turning joint j's local rotation into
exp([e]) R_j (e in the parent's frame) turns every keypoint k that j moves about the posed joint
p_j by the world vector w = G_parent(j) e, so dL/dw = sum_k (p_k - p_j) x dL/dp_k, and the
axis-angle's gradient is J_l(theta_j)^T G_parent(j)^T dL/dw with J_l the left Jacobian of SO(3)
(exp(theta + d) = exp(J_l(theta) d) exp(theta) to first order).

``BoneLinearPoints`` does the same for points bound to the skin (the force-aware optimiser's
region keypoints, recon.force_opt_numpy): linear in the bone transforms, so exact without
skinning the mesh.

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


def joint_offsets(rest_joints: np.ndarray) -> list[np.ndarray]:
    """Per tree level below the root, the rest offsets of its joints from their parents:
    (1 or B, 5, 3) each, for ``joint_chain``."""
    J = rest_joints
    return [J[:, list(lvl)] - J[:, list(par)] for lvl, par in zip(LEVELS[1:], LEVEL_PARENTS[1:])]


def joint_chain(pose: np.ndarray, rest_joints: np.ndarray, offsets: list[np.ndarray]):
    """Forward kinematics of the 16-joint MANO tree, level by level.

    pose (B, 48) axis-angle; rest_joints (1 or B, 16, 3) m; offsets from ``joint_offsets``.
    Returns the local rotations (B, 16, 3, 3), world rotations Rw (B, 16, 3, 3), posed joints
    (B, 16, 3) (the root joint stays at its rest position) and the Rodrigues terms that
    ``pose_gradient`` reuses."""
    B = pose.shape[0]
    aa = pose.reshape(B, N_JOINTS, 3)
    th2 = (aa * aa).sum(-1)
    a, b, c = _rodrigues_coeffs(th2)
    K = _skew(aa)
    KK = K @ K
    rot = _EYE + a[..., None, None] * K + b[..., None, None] * KK
    Rw = np.empty_like(rot)
    P = np.empty((B, N_JOINTS, 3))
    Rw[:, 0] = rot[:, 0]
    P[:] = np.broadcast_to(rest_joints, (B, N_JOINTS, 3))
    for (li, pi), off in zip(_LEVEL_SLICES, offsets):
        Rp = Rw[:, pi]
        Rw[:, li] = Rp @ rot[:, li]
        P[:, li] = P[:, pi] + (Rp @ off[..., None])[..., 0]
    return rot, Rw, P, (b, c, K, KK)


def pose_gradient(gw: np.ndarray, Rw: np.ndarray, terms) -> np.ndarray:
    """d loss / d axis-angle (B, 16, 3) from dL/dw (B, 16, 3): the gradient with respect to a
    small world rotation of each joint about its posed position (model frame), ``Rw`` and
    ``terms`` from ``joint_chain``."""
    b, c, K, KK = terms
    # into each joint's parent frame (the root's parent frame is the model frame)
    ge = np.empty_like(gw)
    ge[:, 0] = gw[:, 0]
    ge[:, 1:] = (gw[:, 1:, None, :] @ Rw[:, _PARENT_OF])[..., 0, :]     # G_parent^T gw
    Jl = _EYE + b[..., None, None] * K + c[..., None, None] * KK
    return (ge[..., None, :] @ Jl)[..., 0, :]                            # Jl^T ge


def limit_loss_grad(pose: np.ndarray, frames: np.ndarray, lo: np.ndarray, hi: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
    """``JointLimits.loss`` per frame (B,) (radians^2) of pose (B, 48) and its gradient
    (B, 48): frames (16, 3, 3), lo / hi (16, 3) radians (finite: +-1e6 for no limit)."""
    aa = pose.reshape(len(pose), N_JOINTS, 3)
    ang = np.einsum("jck,bjk->bjc", frames, aa)
    under = np.maximum(lo - ang, 0.0)
    over = np.maximum(ang - hi, 0.0)
    loss = (under * under + over * over).sum((1, 2))
    grad = np.einsum("jck,bjc->bjk", frames, 2.0 * (over - under))
    return loss, grad.reshape(len(pose), 48)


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
        self._off = joint_offsets(J)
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
        rot, Rw, Pj, terms = joint_chain(pose, self.rest[:, :N_JOINTS], self._off)
        B = pose.shape[0]
        P = np.empty((B, N_JOINTS + len(TIP_PARENTS), 3))
        P[:, :N_JOINTS] = Pj
        tp = _TIP_PARENTS
        P[:, N_JOINTS:] = P[:, tp] + (Rw[:, tp] @ self._tip_off[..., None])[..., 0]
        return Rw, P, terms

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
        Rw, P, terms = self._fk(pose)
        joints = P + np.asarray(trans, np.float64).reshape(B, 1, 3)
        r = joints - target
        loss = 0.5 * float((r * r).sum())
        # dL/dw_j = sum_k A_jk p_k x r_k - p_j x sum_k A_jk r_k   (p: any common origin)
        gw = MOVED_BY @ _cross(P, r) - _cross(P[:, :N_JOINTS], MOVED_BY @ r)     # (B, 16, 3)
        gpose = pose_gradient(gw, Rw, terms)
        if limit_weight:
            lim, glim = limit_loss_grad(pose, self.frames, self.lo, self.hi)
            loss += limit_weight * float(lim.sum())
            gpose = gpose + limit_weight * glim.reshape(B, N_JOINTS, 3)
        return loss, gpose.reshape(B, 48), r.sum(1), joints


DESCENDANTS = MOVED_BY[:, :N_JOINTS] + np.eye(N_JOINTS)
"""(16, 16) 1 where joint j's rotation moves bone n (n = j or below it)."""


class BoneLinearPoints:
    """Points linear in the 16 bone transforms of linear-blend skinning, with their gradient:
    x_j = sum_n R_n P_jn + w_jn T_n (T_n = p_n - R_n J_n the bone's LBS translation), which is
    how skin-bound points (taxels, region centres: fixed barycentric mixtures of skinned
    vertices) move, exactly. numpy float64, batched over B.

    With Q_jn = P_jn - w_jn J_n: x_j = sum_n R_n Q_jn + w_jn p_n. A small world rotation w of
    joint i about p_i moves every bone n below it, so dx_j = w x (R_n Q_jn + w_jn (p_n - p_i))
    summed over those bones, and dL/dw_i = sum_{n below i} c_n - p_i x e_n with
    c_n = sum_j (R_n Q_jn + w_jn p_n) x g_j and e_n = sum_j w_jn g_j (g = dL/dx). The rotation
    part of c_n is vee(M_n - M_n^T), M_n = (sum_j g_j Q_jn^T) R_n^T, so every sum over the
    points is one matrix product.

    ``rest_joints`` (16, 3) m; world points = x @ frame^T + trans (``frame`` (3, 3), e.g. the
    HOT convention's fixed rotation).
    """

    def __init__(self, rest_joints: np.ndarray, frame: np.ndarray | None = None) -> None:
        self.rest = np.asarray(rest_joints, np.float64).reshape(1, N_JOINTS, 3)
        self._off = joint_offsets(self.rest)
        self.frame = np.eye(3) if frame is None else np.asarray(frame, np.float64)

    def basis(self, P: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(P (..., N, 16, 3), w (..., N, 16)) in the skinning's form -> the basis of
        ``points``: (Q flattened to (..., N, 48), w)."""
        P = np.asarray(P, np.float64)
        w = np.asarray(w, np.float64)
        Q = P - w[..., None] * self.rest[0]
        return np.ascontiguousarray(Q.reshape(Q.shape[:-2] + (3 * N_JOINTS,))), w

    def points(self, pose: np.ndarray, trans: np.ndarray, basis: tuple[np.ndarray, np.ndarray]):
        """World points (B, N, 3) m of pose (B, 48), trans (B, 3) for ``basis`` (shared by
        the batch or per frame), and the state ``vjp`` needs."""
        Q, w = basis
        _, Rw, Pj, terms = joint_chain(pose, self.rest, self._off)
        B = len(Rw)
        Rt = Rw.transpose(0, 1, 3, 2).reshape(B, 3 * N_JOINTS, 3)   # [(n, k), i] = R_n[i, k]
        x = Q @ Rt + w @ Pj
        pts = x @ self.frame.T + np.asarray(trans, np.float64).reshape(-1, 1, 3)
        return pts, (Rw, Pj, terms, Q, w)

    def vjp(self, state, g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """dL/dpose (B, 48) and dL/dtrans (B, 3) from dL/dpoints g (B, N, 3) (world)."""
        Rw, Pj, terms, Q, w = state
        B = len(Rw)
        gm = g @ self.frame                                           # model frame
        e = np.swapaxes(w, -1, -2) @ gm                               # (B, 16, 3)
        G = (np.swapaxes(gm, -1, -2) @ Q).reshape(B, 3, N_JOINTS, 3).transpose(0, 2, 1, 3)
        M = G @ Rw.transpose(0, 1, 3, 2)
        rot = np.stack([M[..., 2, 1] - M[..., 1, 2], M[..., 0, 2] - M[..., 2, 0],
                        M[..., 1, 0] - M[..., 0, 1]], -1)
        c = rot + _cross(Pj, e)
        gw = DESCENDANTS @ c - _cross(Pj, DESCENDANTS @ e)
        return pose_gradient(gw, Rw, terms).reshape(B, 48), g.sum(1)
