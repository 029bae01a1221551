"""recon.net.lbfgs: the numpy port takes torch.optim.LBFGS's iterates (strong Wolfe), on a
classic test function and on the IK problem it serves."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from recon.hand import load
from recon.net.ik import _as64, solve
from recon.net.lbfgs import minimize


def _torch_lbfgs(f, x0, **kw):
    x = torch.tensor(x0, dtype=torch.float64, requires_grad=True)
    opt = torch.optim.LBFGS([x], line_search_fn="strong_wolfe", **kw)

    def closure():
        opt.zero_grad()
        v = f(x)
        v.backward()
        return v
    opt.step(closure)
    return x.detach().numpy()


def _rosenbrock(x):
    return (100 * (x[1:] - x[:-1] ** 2) ** 2 + (1 - x[:-1]) ** 2).sum()


def _rosenbrock_fg(x):
    t = torch.tensor(x, requires_grad=True)
    v = _rosenbrock(t)
    v.backward()
    return v.item(), t.grad.numpy()


@pytest.mark.parametrize("max_iter", [1, 3, 10, 60])
def test_same_iterates_as_torch_on_rosenbrock(max_iter):
    x0 = np.array([-1.2, 1.0, -0.5, 0.8, 1.3])
    ref = _torch_lbfgs(_rosenbrock, x0, max_iter=max_iter)
    got = minimize(_rosenbrock_fg, x0, max_iter=max_iter)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9)
    assert not np.allclose(got, x0)
    if max_iter == 60:
        assert np.abs(got - 1).max() < 1e-3          # and it does minimise


def test_ik_solve_takes_torchs_iterates():
    """``ik.solve`` (numpy gradient + this port) against torch's LBFGS over autograd of the
    hand model: the same pose after 5 (the tracker's) and 30 iterations."""
    hand = load(dtype=torch.float64)
    h64 = _as64(hand)
    g = torch.Generator().manual_seed(1)
    for B in (1, 2):
        pose0 = torch.randn(B, 48, generator=g, dtype=torch.float64) * 0.3
        tr0 = torch.randn(B, 3, generator=g, dtype=torch.float64) * 0.05
        target = h64.forward(pose0, tr0, with_mesh=False, with_taxels=False).joints \
            + 0.01 * torch.randn(B, 21, 3, generator=g, dtype=torch.float64)
        init = (pose0 + 0.2 * torch.randn(B, 48, generator=g, dtype=torch.float64), tr0)
        for it in (5, 30):
            p = init[0].clone().requires_grad_(True)
            t = init[1].clone().requires_grad_(True)
            opt = torch.optim.LBFGS([p, t], lr=1.0, max_iter=it, tolerance_grad=1e-12,
                                    tolerance_change=1e-15, line_search_fn="strong_wolfe")

            def closure():
                opt.zero_grad()
                out = h64.forward(p, t, with_mesh=False, with_taxels=False)
                v = 0.5 * ((out.joints - target) ** 2).sum() + 1e-3 * h64.limit_loss(p).sum()
                v.backward()
                return v
            opt.step(closure)
            res = solve(hand, target, iterations=it, init=init)
            np.testing.assert_allclose(res.pose.numpy(), p.detach().numpy(), atol=1e-7)
            np.testing.assert_allclose(res.trans.numpy(), t.detach().numpy(), atol=1e-9)
            assert (res.pose - init[0]).abs().max() > 0.01
