"""Inverse kinematics: 21 hand keypoints -> pose and translation of a ``recon.hand`` model.

``solve(hand, joints)``:

1. analytic start. Global rotation: Kabsch (SVD) fit of the rest palm points (wrist, the five
   MCPs / thumb CMC; they move rigidly with the root) to the target ones, which also gives the
   translation. Then, down each finger chain, the swing rotation (the minimal rotation, no
   twist) turning the rest bone direction, seen in the parent's posed frame, into the target
   bone direction. For keypoints that come from the same model and shape this already
   reproduces every keypoint; for predicted keypoints (bone lengths off) every bone direction;
2. ``iterations`` of L-BFGS on 0.5 |J(theta, t) - J*|^2 + ``limit_weight`` * joint-limit loss,
   which makes the pose plausible (the twists the joints cannot see) and spreads bone-length
   errors.

Keypoints in MANO order (``recon.hand.KEYPOINT_NAMES``), metres, in the frame the hand is
posed in (the model frame + translation). Pose is MANO axis-angle (B, 48).
"""
from __future__ import annotations

import copy
import weakref
from dataclasses import dataclass

import numpy as np
import torch

from recon.hand.keypoint_kinematics import KeypointKinematics
from recon.hand.skeleton import FINGER_JOINTS, TIP_PARENTS
from recon.hand.skinning import axis_angle_to_matrix

from .lbfgs import minimize

PALM = (0, 1, 4, 7, 10, 13)
"""Keypoints rigid with the root: wrist, index/middle/little/ring MCP, thumb CMC."""


@dataclass
class IKResult:
    """pose (B, 48) axis-angle, trans (B, 3) m, joints (B, 21, 3) m of the solution, error
    (B,) mean keypoint error (m)."""

    pose: torch.Tensor
    trans: torch.Tensor
    joints: torch.Tensor
    error: torch.Tensor


def matrix_to_axis_angle(R: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotation -> (..., 3) axis-angle (angle in [0, pi]), through a quaternion."""
    m = R
    tr = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    cands = torch.stack([
        torch.stack([1 + tr, m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], -1),
        torch.stack([m[..., 2, 1] - m[..., 1, 2], 1 + m[..., 0, 0] - m[..., 1, 1] - m[..., 2, 2], m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0]], -1),
        torch.stack([m[..., 0, 2] - m[..., 2, 0], m[..., 0, 1] + m[..., 1, 0], 1 - m[..., 0, 0] + m[..., 1, 1] - m[..., 2, 2], m[..., 1, 2] + m[..., 2, 1]], -1),
        torch.stack([m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1], 1 - m[..., 0, 0] - m[..., 1, 1] + m[..., 2, 2]], -1),
    ], -2)                                                       # (..., 4, 4) rows = 4 q * q_k
    diag = torch.stack([1 + tr, 1 + m[..., 0, 0] - m[..., 1, 1] - m[..., 2, 2],
                        1 - m[..., 0, 0] + m[..., 1, 1] - m[..., 2, 2],
                        1 - m[..., 0, 0] - m[..., 1, 1] + m[..., 2, 2]], -1)
    best = diag.argmax(-1)
    q = torch.gather(cands, -2, best[..., None, None].expand(*best.shape, 1, 4))[..., 0, :]
    q = q / q.norm(dim=-1, keepdim=True)
    q = torch.where(q[..., :1] < 0, -q, q)
    v = q[..., 1:]
    s = v.norm(dim=-1, keepdim=True)
    ang = 2 * torch.atan2(s, q[..., :1])
    scale = torch.where(s > 1e-12, ang / s.clamp_min(1e-12), torch.full_like(s, 2.0))
    return v * scale


def swing(v: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """Axis-angle (..., 3) of the minimal rotation turning direction v into direction u."""
    v = v / v.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    u = u / u.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    c = torch.cross(v, u, dim=-1)
    s = c.norm(dim=-1, keepdim=True)
    ang = torch.atan2(s, (v * u).sum(-1, keepdim=True))
    return torch.where(s > 1e-12, c / s.clamp_min(1e-12) * ang, torch.zeros_like(c))


def kabsch(src: torch.Tensor, dst: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Rotation R (B, 3, 3) and translation t (B, 3) minimising |R src + t - dst|^2,
    src / dst (B, K, 3)."""
    cs, cd = src.mean(1, keepdim=True), dst.mean(1, keepdim=True)
    H = (src - cs).transpose(1, 2) @ (dst - cd)
    U, _, Vt = torch.linalg.svd(H)
    d = torch.sign(torch.linalg.det(Vt.transpose(1, 2) @ U.transpose(1, 2)))
    D = torch.diag_embed(torch.stack([torch.ones_like(d), torch.ones_like(d), d], -1))
    R = Vt.transpose(1, 2) @ D @ U.transpose(1, 2)
    return R, (cd - cs @ R.transpose(1, 2))[:, 0]


def rest_keypoints(hand, shape=None, B: int = 1, dtype=torch.float64) -> torch.Tensor:
    """(B, 21, 3) keypoints of the unposed hand (theta = 0, no translation)."""
    z = torch.zeros(B, 48, dtype=hand.dtype, device=hand.device)
    return hand.forward(z, None, shape, with_mesh=False, with_taxels=False).joints.to(dtype)


def analytic(hand, joints: torch.Tensor, shape=None) -> tuple[torch.Tensor, torch.Tensor]:
    """The analytic start: (pose (B, 48), trans (B, 3)) float64 from keypoints (B, 21, 3)."""
    J = joints.to(torch.float64)
    B = J.shape[0]
    rest = rest_keypoints(hand, shape, B)
    R0, t0 = kabsch(rest[:, list(PALM)], J[:, list(PALM)])
    # the hand rotates about its root joint rest[:, 0]: world = R0 (x - r0) + r0 + trans
    trans = t0 + (R0 @ rest[:, 0, :, None])[..., 0] - rest[:, 0]
    pose = torch.zeros(B, 16, 3, dtype=torch.float64, device=J.device)
    pose[:, 0] = matrix_to_axis_angle(R0)
    lim = hand.joint_limits
    frames = lim.frames.to(torch.float64)
    lo, hi = lim.lo.to(torch.float64), lim.hi.to(torch.float64)

    def violation(j, aa):
        ang = aa @ frames[j].T
        return (torch.relu(lo[j] - ang) ** 2 + torch.relu(ang - hi[j]) ** 2).sum(-1)

    for finger, chain in FINGER_JOINTS.items():
        tip = 16 + TIP_PARENTS.index(chain[2])
        nodes = list(chain) + [tip]
        G = R0
        for i, (a, b) in enumerate(zip(nodes[:-1], nodes[1:])):
            v = rest[:, b] - rest[:, a]
            u = (G.transpose(1, 2) @ (J[:, b] - J[:, a])[..., None])[..., 0]
            Rs = axis_angle_to_matrix(swing(v, u))
            R, aa = Rs, matrix_to_axis_angle(Rs)
            if i + 2 < len(nodes):
                # the twist about the bone is not seen by this bone: choose it so that the
                # child joint becomes a hinge about its own flexion axis, i.e. the child bone's
                # target keeps the rest component along that axis (two solutions, plus no
                # twist); keep the one whose two joints violate their limits least
                c = nodes[i + 2]
                t = (G.transpose(1, 2) @ (J[:, c] - J[:, b])[..., None])[..., 0]
                vbc = rest[:, c] - rest[:, b]
                best, best_cost = (R, aa), None
                for phi in _hinge_twists(u, Rs @ frames[b, 1], t, vbc, frames[b]):
                    Rc = axis_angle_to_matrix(_unit(u) * phi[..., None]) @ Rs
                    aac = matrix_to_axis_angle(Rc)
                    child = swing(vbc, (Rc.transpose(1, 2) @ t[..., None])[..., 0])
                    cost = violation(a, aac) + violation(b, child) + 1e-3 * phi ** 2
                    if best_cost is None:
                        best, best_cost = (Rc, aac), cost
                    else:
                        take = (cost < best_cost)[:, None]
                        best = (torch.where(take[..., None], Rc, best[0]), torch.where(take, aac, best[1]))
                        best_cost = torch.minimum(cost, best_cost)
                R, aa = best
            pose[:, a] = aa
            G = G @ R
    return pose.reshape(B, 48), trans


def _unit(x: torch.Tensor) -> torch.Tensor:
    return x / x.norm(dim=-1, keepdim=True).clamp_min(1e-12)


def _hinge_twists(u, w, t, vbc, child_frame):
    """Candidate twists phi (B,) about direction u: 0 and the solutions of
    t . Rot(u, phi) w = vbc . n (n = the child's flexion axis, w = the swung n)."""
    u, t = _unit(u), _unit(t)
    k = (_unit(vbc) * child_frame[1]).sum(-1)
    uw = (u * w).sum(-1)
    tu = (t * u).sum(-1)
    a = (t * w).sum(-1) - uw * tu
    b = (t * torch.cross(u, w, dim=-1)).sum(-1)
    c0 = uw * tu
    r = torch.sqrt(a * a + b * b)
    ok = r > 1e-6
    base = torch.atan2(b, a)
    delta = torch.acos(((k - c0) / r.clamp_min(1e-12)).clamp(-1.0, 1.0))
    zero = torch.zeros_like(base)
    out = [zero]
    for sgn in (1.0, -1.0):
        phi = torch.remainder(base + sgn * delta + torch.pi, 2 * torch.pi) - torch.pi
        out.append(torch.where(ok, phi, zero))
    return out


def solve(hand, joints: torch.Tensor, shape=None, iterations: int = 30,
          limit_weight: float = 1e-3, init: tuple | None = None) -> IKResult:
    """Pose and translation of ``hand`` whose keypoints best match ``joints`` (B, 21, 3) m;
    see the module docstring. Runs in float64 on a float64 copy of the hand's parameters
    (no gradient to ``joints``). ``init`` = (pose (B, 48), trans (B, 3)): start the iterations
    there (e.g. the previous frame's solution when tracking) instead of the analytic start."""
    target = joints.detach().to(torch.float64)
    h64 = hand if hand.dtype == torch.float64 else _as64(hand)
    if init is None:
        pose, trans = analytic(h64, target, shape)
    else:
        pose = torch.as_tensor(init[0], dtype=torch.float64).reshape(-1, 48).clone()
        trans = torch.as_tensor(init[1], dtype=torch.float64).reshape(-1, 3).clone()
    kin = KeypointKinematics(h64, shape)
    goal = target.numpy()
    B = goal.shape[0]
    if iterations > 0:
        def fg(x):
            # loss and gradient written out in numpy (keypoint_kinematics), minimised by a numpy
            # port of torch's L-BFGS (lbfgs): the iterates torch.optim.LBFGS gives through
            # autograd of HandModel.forward, at a fifth of the cost per solve
            loss, gp, gt, _ = kin.loss_grad(x[:48 * B].reshape(B, 48), x[48 * B:].reshape(B, 3),
                                            goal, limit_weight)
            return loss, np.concatenate([gp.ravel(), gt.ravel()])
        x = minimize(fg, np.concatenate([pose.numpy().ravel(), trans.numpy().ravel()]),
                     max_iter=iterations, tolerance_grad=1e-12, tolerance_change=1e-15)
        pose = torch.from_numpy(x[:48 * B].reshape(B, 48).copy())
        trans = torch.from_numpy(x[48 * B:].reshape(B, 3).copy())
    joints = torch.from_numpy(kin.joints(pose.numpy(), trans.numpy()))
    err = (joints - target).norm(dim=-1).mean(-1)
    return IKResult(pose, trans, joints, err)


_CACHE: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def _as64(hand):
    """A float64 copy of ``hand`` (cached per model object)."""
    h = _CACHE.get(hand)
    if h is None:
        h = copy.copy(hand)
        h.to(dtype=torch.float64)
        _CACHE[hand] = h
    return h
