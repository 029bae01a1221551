"""recon.hand.keypoint_kinematics: the numpy keypoints and the written-out gradient equal the
torch model's forward pass and autograd, for both hands, with and without a shape."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from recon.hand import load
from recon.hand.keypoint_kinematics import MOVED_BY, KeypointKinematics


@pytest.fixture(scope="module", params=["right", "left"])
def hand(request):
    return load(side=request.param, dtype=torch.float64)


@pytest.mark.parametrize("with_shape", [False, True])
def test_keypoints_loss_and_gradient_equal_autograd(hand, with_shape):
    g = torch.Generator().manual_seed(3)
    B = 4
    pose = torch.randn(B, 48, generator=g, dtype=torch.float64) * 0.6
    pose[0, 3:9] = 0.0                          # zero rotations take the series branch
    pose[1, 6:9] = 1e-6
    trans = torch.randn(B, 3, generator=g, dtype=torch.float64) * 0.1
    target = torch.randn(B, 21, 3, generator=g, dtype=torch.float64) * 0.05
    shape = torch.randn(B, 10, generator=g, dtype=torch.float64) * 0.7 if with_shape else None
    w = 0.3                                     # large enough that the limits matter
    p, t = pose.clone().requires_grad_(True), trans.clone().requires_grad_(True)
    out = hand.forward(p, t, shape, with_mesh=False, with_taxels=False)
    loss = 0.5 * ((out.joints - target) ** 2).sum() + w * hand.limit_loss(p).sum()
    loss.backward()
    assert hand.limit_loss(pose).sum() > 0
    kin = KeypointKinematics(hand, shape)
    f, gp, gt, joints = kin.loss_grad(pose.numpy(), trans.numpy(), target.numpy(), w)
    assert f == pytest.approx(loss.item(), rel=1e-12)
    np.testing.assert_allclose(joints, out.joints.detach().numpy(), atol=1e-14)
    np.testing.assert_allclose(kin.joints(pose.numpy(), trans.numpy()), joints, atol=0)
    np.testing.assert_allclose(gp, p.grad.numpy(), atol=1e-12)
    np.testing.assert_allclose(gt, t.grad.numpy(), atol=1e-12)
    assert np.abs(p.grad.numpy()).max() > 0.1   # a real gradient, not a vanishing one


def test_gradient_matches_finite_differences(hand):
    """Independent of torch: central differences of the numpy loss itself."""
    rng = np.random.default_rng(0)
    pose, trans = rng.normal(0, 0.5, (1, 48)), rng.normal(0, 0.1, (1, 3))
    target = rng.normal(0, 0.05, (1, 21, 3))
    kin = KeypointKinematics(hand)
    _, gp, gt, _ = kin.loss_grad(pose, trans, target, 1e-2)
    x = np.concatenate([pose.ravel(), trans.ravel()])
    num = np.zeros_like(x)
    for i in range(len(x)):
        e = np.zeros_like(x)
        e[i] = 1e-6
        fp = kin.loss_grad((x + e)[:48][None], (x + e)[48:][None], target, 1e-2)[0]
        fm = kin.loss_grad((x - e)[:48][None], (x - e)[48:][None], target, 1e-2)[0]
        num[i] = (fp - fm) / 2e-6
    np.testing.assert_allclose(np.concatenate([gp.ravel(), gt.ravel()]), num, atol=1e-7)


def test_moved_by_is_the_kinematic_tree():
    """The wrist moves every keypoint but itself; a distal joint moves only its fingertip."""
    assert MOVED_BY[0, 0] == 0 and MOVED_BY[0, 1:].all()
    for j in (3, 6, 9, 12, 15):
        assert MOVED_BY[j].sum() == 1 and MOVED_BY[j, 16:].sum() == 1
    assert MOVED_BY[1].sum() == 3                 # index PIP, DIP, tip
