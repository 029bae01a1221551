"""recon.net.model: a forward pass of the wired net on the tiny config, losses, caching."""
from __future__ import annotations

import torch

from drivers.glove_spec import COLS, ROWS
from recon.net.config import NetConfig
from recon.net.model import TrackingNet, losses, region_means


def _clouds(cfg, B=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    p0 = (torch.rand(B, cfg.n_points, 3, generator=g) - 0.5) * 0.2 + torch.tensor([0.1, 0.2, 0.6])
    return p0, p0 + torch.tensor([0.004, 0.0, -0.002])


def test_forward_shapes_losses_and_gradients():
    cfg = NetConfig.tiny()
    torch.manual_seed(0)
    net = TrackingNet(cfg)
    p0, p1 = _clouds(cfg)
    q = p1[:, :30] + 0.01
    forces = torch.zeros(2, ROWS, COLS)
    out = net(p0, p1, forces, q)
    assert out.flow.flow.shape == p0.shape and out.votes.keypoints.shape == (2, 21, 3)
    assert out.sdf.shape == (2, 30) and out.contact_logits.shape == (2, 30)
    assert out.planes.shape == (2, 3, cfg.feat_dim, cfg.grid, cfg.grid)
    # keypoints come back in the input frame (near the cloud, not near the origin)
    assert (out.votes.keypoints.mean(1) - p1.mean(1)).norm(dim=-1).max() < 0.2
    lt = losses(cfg, out, p0, torch.zeros(2, 30), p1[:, :21], q[..., 0] > q[..., 0].median())
    assert set(lt.terms) == {"flow", "sdf", "hand", "contact", "classifier"}
    lt.total.backward()
    unused = [n for n, p in net.named_parameters() if p.grad is None]
    assert not unused, unused


def test_cached_features_give_the_same_output_and_translation_moves_keypoints():
    cfg = NetConfig.tiny()
    torch.manual_seed(0)
    net = TrackingNet(cfg).eval()
    p0, p1 = _clouds(cfg, B=1, seed=1)
    with torch.no_grad():
        a = net(p0, p1)
        b = net(net.encode(p0), p1)
        assert torch.allclose(a.votes.keypoints, b.votes.keypoints, atol=1e-6)
        shift = torch.tensor([0.5, -0.3, 0.2])
        c = net(p0 + shift, p1 + shift)
        assert torch.allclose(c.votes.keypoints, a.votes.keypoints + shift, atol=1e-5)


def test_region_means():
    f = torch.ones(1, ROWS, COLS)
    m = region_means(f)
    assert m.shape == (1, 22) and torch.allclose(m, torch.ones(1, 22))
