"""recon.net.flow: exact recovery of a rigid motion with identity features, gradients, the loss."""
from __future__ import annotations

import math

import torch

from recon.net.flow import FlowModule, chamfer, flow_loss


def _rot_z(deg):
    a = math.radians(deg)
    return torch.tensor([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0],
                         [0.0, 0.0, 1.0]], dtype=torch.float64)


def _toy(m=48, N=160, C=16, seed=0):
    g = torch.Generator().manual_seed(seed)
    coarse = (torch.rand(1, m, 3, generator=g, dtype=torch.float64) - 0.5) * 0.2
    dense = (torch.rand(1, N, 3, generator=g, dtype=torch.float64) - 0.5) * 0.2
    feats = torch.nn.functional.normalize(torch.randn(1, m, C, generator=g, dtype=torch.float64), dim=-1)
    return coarse, dense, feats


def _matching_only(C=16, k=8):
    torch.manual_seed(0)
    fm = FlowModule(C, 8, k, 0.05).double()
    with torch.no_grad():
        fm.logit.weight.zero_()
        fm.logit.bias.zero_()
        fm.log_alpha.fill_(math.log(200.0))
    return fm


def test_identity_features_recover_a_rigid_motion_exactly():
    coarse, dense, feats = _toy()
    R, t = _rot_z(4.0), torch.tensor([0.006, -0.004, 0.003], dtype=torch.float64)
    perm = torch.randperm(coarse.shape[1], generator=torch.Generator().manual_seed(2))
    moved = (coarse @ R.T + t)[:, perm]                # the same points, moved and reordered
    fm = _matching_only()
    out = fm(coarse, feats, moved, feats[:, perm], dense)
    true = coarse @ R.T + t - coarse
    assert torch.allclose(out.coarse_flow, true, atol=1e-6)
    assert out.prob.shape == (1, coarse.shape[1], 8)
    assert torch.allclose(out.prob.sum(-1), torch.ones(1, coarse.shape[1], dtype=torch.float64))
    # a pure translation is carried exactly to the dense points of P_{t-1}
    out = fm(coarse, feats, (coarse + t)[:, perm], feats[:, perm], dense)
    assert torch.allclose(out.flow, t.expand_as(dense), atol=1e-6)
    assert out.flow.shape == dense.shape and out.disparity.shape == (1, coarse.shape[1], 8)


def test_gradients_reach_every_parameter_and_the_loss_decreases():
    coarse, dense, feats = _toy(seed=1)
    t = torch.tensor([0.01, 0.0, 0.0], dtype=torch.float64)
    torch.manual_seed(0)
    fm = FlowModule(16, 8, 8, 0.05).double()
    cur_dense = dense + t
    opt = torch.optim.Adam(fm.parameters(), lr=1e-3)
    losses = []
    for _ in range(40):
        out = fm(coarse, feats, coarse + t, feats, dense)
        loss = flow_loss(dense, out.flow, cur_dense)
        opt.zero_grad()
        loss.backward()
        if not losses:
            assert all(p.grad is not None for p in fm.parameters())
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.5 * losses[0]


def test_chamfer_and_flow_loss():
    coarse, dense, _ = _toy()
    assert float(chamfer(dense, dense)) == 0.0
    t = torch.tensor([0.01, 0.0, 0.0], dtype=torch.float64)
    assert float(flow_loss(dense, t.expand_as(dense), dense + t)) < 1e-12
    assert float(flow_loss(dense, torch.zeros_like(dense), dense + t)) > 1e-3
