"""recon.net.pointnet2: FPS / kNN (torch vs numpy), shapes, gradients, permutation invariance."""
from __future__ import annotations

import numpy as np
import torch

from recon.net.config import NetConfig
from recon.net.pointnet2 import (PointNet2, fps, fps_numpy, knn, knn_numpy, precompute_indices,
                                 stack_indices)


def _cloud(B=2, N=128, seed=0):
    g = torch.Generator().manual_seed(seed)
    return (torch.rand(B, N, 3, generator=g) - 0.5) * 0.2


def _net(cfg=None, in_dim=0):
    torch.manual_seed(0)
    return PointNet2.from_config(cfg or NetConfig.tiny(), in_dim=in_dim)


def test_fps_and_knn_agree_between_torch_and_numpy():
    x = _cloud(1, 200, seed=3).double()
    a = fps(x, 40)[0].numpy()
    b = fps_numpy(x[0].numpy(), 40)
    assert np.array_equal(a, b) and len(set(a.tolist())) == 40
    q = x[:, a]
    ka = knn(q, x, 5)[0].numpy()
    kb = knn_numpy(q[0].numpy(), x[0].numpy(), 5)
    assert np.array_equal(ka, kb)
    assert np.array_equal(ka[:, 0], a)      # each centre is its own nearest neighbour


def test_fps_spreads_points():
    x = _cloud(1, 300, seed=1)
    idx = fps(x, 30)
    s = x[0, idx[0]]
    d = torch.cdist(s, s) + torch.eye(30)
    rnd = x[0, :30]
    dr = torch.cdist(rnd, rnd) + torch.eye(30)
    assert d.min() > dr.min()


def test_shapes_and_gradients():
    cfg = NetConfig.tiny()
    net = _net(cfg, in_dim=4)
    x = _cloud(2, cfg.n_points).requires_grad_(True)
    f_in = torch.randn(2, cfg.n_points, 4)
    f, levels, idx = net(x, f_in)
    assert f.shape == (2, cfg.n_points, cfg.feat_dim)
    assert [lv[0].shape[1] for lv in levels] == list(cfg.sa_npoints)
    assert [lv[1].shape[-1] for lv in levels] == list(cfg.sa_dims)
    f.square().sum().backward()
    assert torch.isfinite(x.grad).all() and x.grad.abs().sum() > 0
    assert all(p.grad is not None for p in net.parameters())


def test_per_point_features_are_permutation_equivariant():
    cfg = NetConfig.tiny()
    net = _net(cfg).double()
    x = _cloud(2, cfg.n_points, seed=5).double()
    perm = torch.randperm(cfg.n_points, generator=torch.Generator().manual_seed(1))
    f, levels, _ = net(x)
    fp, levels_p, _ = net(x[:, perm])
    assert torch.allclose(fp, f[:, perm], atol=1e-9)
    # the global (max-pooled) feature is invariant
    assert torch.allclose(fp.max(1).values, f.max(1).values, atol=1e-9)


def test_precomputed_numpy_indices_give_the_same_output_and_batch_items_are_independent():
    cfg = NetConfig.tiny()
    net = _net(cfg).double()
    x = _cloud(2, cfg.n_points, seed=7).double()
    pre = stack_indices([precompute_indices(c.numpy(), cfg.sa_npoints, cfg.sa_k) for c in x])
    f_self, _, _ = net(x)
    f_pre, _, _ = net(x, indices=pre)
    assert torch.allclose(f_self, f_pre, atol=1e-12)
    f0, _, _ = net(x[:1])
    assert torch.allclose(f0[0], f_self[0], atol=1e-12)


def test_features_are_translation_invariant():
    cfg = NetConfig.tiny()
    net = _net(cfg).double()
    x = _cloud(2, cfg.n_points, seed=9).double()
    f, _, _ = net(x)
    g, _, _ = net(x + torch.tensor([0.3, -1.2, 0.7], dtype=torch.float64))
    assert torch.allclose(f, g, atol=1e-9)
