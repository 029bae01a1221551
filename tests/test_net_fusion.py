"""recon.net.fusion: permutation equivariance, batch independence, gradients."""
from __future__ import annotations

import torch

from recon.net.fusion import Fusion


def _data(B=3, N=40, M=30, d=16, seed=0):
    g = torch.Generator().manual_seed(seed)
    return (torch.randn(B, N, d, generator=g, dtype=torch.float64),
            torch.rand(B, N, 3, generator=g, dtype=torch.float64) * 0.1,
            torch.randn(B, M, d, generator=g, dtype=torch.float64),
            torch.rand(B, M, 3, generator=g, dtype=torch.float64) * 0.1)


def _fusion():
    torch.manual_seed(0)
    return Fusion(16, 4, layers=2).double().eval()


def test_shape_and_permutation_equivariance():
    fu = _fusion()
    fc, xc, ff, xf = _data()
    out = fu(fc, xc, ff, xf)
    assert out.shape == fc.shape
    p = torch.randperm(fc.shape[1], generator=torch.Generator().manual_seed(1))
    q = torch.randperm(ff.shape[1], generator=torch.Generator().manual_seed(2))
    out_p = fu(fc[:, p], xc[:, p], ff[:, q], xf[:, q])
    assert torch.allclose(out_p, out[:, p], atol=1e-10)


def test_batch_items_are_independent():
    fu = _fusion()
    fc, xc, ff, xf = _data()
    out = fu(fc, xc, ff, xf)
    alone = fu(fc[1:2], xc[1:2], ff[1:2], xf[1:2])
    assert torch.allclose(alone[0], out[1], atol=1e-10)
    fc2 = fc.clone()
    fc2[0] += torch.randn(fc.shape[1:], dtype=fc.dtype)   # changing item 0 leaves the others
    out2 = fu(fc2, xc, ff, xf)
    assert torch.allclose(out2[1:], out[1:], atol=1e-12)
    assert not torch.allclose(out2[0], out[0])


def test_both_inputs_matter_and_gradients_flow():
    fu = _fusion().train()
    fc, xc, ff, xf = _data(B=2)
    ff.requires_grad_(True)
    fc.requires_grad_(True)
    fu(fc, xc, ff, xf).square().sum().backward()
    assert ff.grad.abs().sum() > 0 and fc.grad.abs().sum() > 0
    assert all(p.grad is not None for p in fu.parameters())
