"""recon.net.ik: the analytic start and the solver recover known poses from their keypoints."""
from __future__ import annotations

import math

import pytest
import torch

from recon.hand import load
from recon.net.ik import analytic, kabsch, matrix_to_axis_angle, solve, swing
from recon.hand.skinning import axis_angle_to_matrix


@pytest.fixture(scope="module")
def hand():
    return load(dtype=torch.float64)


def random_poses(hand, B, seed, spread=0.8):
    """Plausible poses: every component angle uniform within ``spread`` of its limits, a random
    global rotation, a translation within 0.3 m."""
    g = torch.Generator().manual_seed(seed)
    lim = hand.joint_limits
    lo, hi = lim.lo.clone(), lim.hi.clone()
    lo[0], hi[0] = -math.pi, math.pi
    mid, half = (lo + hi) / 2, (hi - lo) / 2 * spread
    ang = mid + half * (2 * torch.rand(B, 16, 3, generator=g, dtype=torch.float64) - 1)
    pose = lim.from_angles(ang)
    aa = torch.randn(B, 3, generator=g, dtype=torch.float64)
    pose[:, 0] = aa / aa.norm(dim=-1, keepdim=True) * torch.rand(B, 1, generator=g, dtype=torch.float64) * 3.0
    trans = (torch.rand(B, 3, generator=g, dtype=torch.float64) - 0.5) * 0.6
    return pose.reshape(B, 48), trans


def test_rotation_helpers():
    g = torch.Generator().manual_seed(0)
    aa = torch.randn(50, 3, generator=g, dtype=torch.float64)
    aa = aa / aa.norm(dim=-1, keepdim=True) * torch.rand(50, 1, generator=g, dtype=torch.float64) * 3.1
    assert torch.allclose(matrix_to_axis_angle(axis_angle_to_matrix(aa)), aa, atol=1e-9)
    v, u = torch.randn(50, 3, generator=g, dtype=torch.float64), torch.randn(50, 3, generator=g, dtype=torch.float64)
    Rv = (axis_angle_to_matrix(swing(v, u)) @ v[..., None])[..., 0]
    assert torch.allclose(Rv / Rv.norm(dim=-1, keepdim=True), u / u.norm(dim=-1, keepdim=True), atol=1e-9)
    src = torch.randn(4, 6, 3, generator=g, dtype=torch.float64)
    R = axis_angle_to_matrix(aa[:4])
    t = torch.randn(4, 3, generator=g, dtype=torch.float64)
    Rk, tk = kabsch(src, src @ R.transpose(1, 2) + t[:, None])
    assert torch.allclose(Rk, R, atol=1e-9) and torch.allclose(tk, t, atol=1e-9)


def test_analytic_start_reproduces_the_keypoints_of_random_plausible_poses(hand):
    pose, trans = random_poses(hand, 16, seed=1)
    J = hand.forward(pose, trans, with_mesh=False, with_taxels=False).joints
    p0, t0 = analytic(hand, J)
    J0 = hand.forward(p0, t0, with_mesh=False, with_taxels=False).joints
    assert (J0 - J).norm(dim=-1).max() < 1e-6
    # the global rotation and translation are the true ones
    assert torch.allclose(axis_angle_to_matrix(p0[:, :3]), axis_angle_to_matrix(pose[:, :3]), atol=1e-8)
    assert torch.allclose(t0, trans, atol=1e-9)


def test_solve_recovers_known_poses_within_1mm_mpjpe(hand):
    pose, trans = random_poses(hand, 16, seed=2)
    J = hand.forward(pose, trans, with_mesh=False, with_taxels=False).joints
    res = solve(hand, J, iterations=30)
    mpjpe = (res.joints - J).norm(dim=-1).mean(-1)
    assert mpjpe.max() < 1e-3 and torch.allclose(mpjpe, res.error)
    assert res.pose.shape == (16, 48) and res.trans.shape == (16, 3)
    # the solution is plausible: the limit loss stays small
    assert float(hand.limit_loss(res.pose).max()) < 0.01


def test_solve_with_noisy_keypoints_stays_close_and_works_from_a_float32_hand(hand):
    pose, trans = random_poses(hand, 8, seed=3)
    J = hand.forward(pose, trans, with_mesh=False, with_taxels=False).joints
    noisy = J + 0.003 * torch.randn(J.shape, generator=torch.Generator().manual_seed(4), dtype=J.dtype)
    res = solve(load(), noisy.float(), iterations=20)
    assert res.pose.dtype == torch.float64
    # the kinematic fit removes part of the noise (bone lengths and hinges are known)
    assert float((res.joints - J).norm(dim=-1).mean()) < float((noisy - J).norm(dim=-1).mean())


def test_analytic_start_is_plausible(hand):
    pose, trans = random_poses(hand, 32, seed=5)
    J = hand.forward(pose, trans, with_mesh=False, with_taxels=False).joints
    p0, _ = analytic(hand, J)
    assert float(hand.limit_loss(p0).median()) < 0.02
