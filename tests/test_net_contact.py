"""recon.net.contact: taxel forces, contact labels within l_c, the loss, the classifier."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from drivers.glove_layout import default_layout
from drivers.glove_spec import COLS, ROWS
from recon.hand import load
from recon.net.contact import (LC_M, ContactClassifier, active_taxels, classifier_loss,
                               contact_labels, contact_loss, samples_near_taxels, taxel_forces)


def test_taxel_forces_gather_the_layout_cells():
    lay = default_layout()
    grid = torch.zeros(1, ROWS, COLS)
    r, c = lay.cells[5]
    grid[0, r, c] = 2.0
    tf = taxel_forces(grid)
    assert tf.shape == (1, lay.n_taxels) and tf[0, 5] == 2.0 and tf.sum() == 2.0
    assert active_taxels(grid, 0.5)[0].nonzero().flatten().tolist() == [5]
    with pytest.raises(ValueError):
        taxel_forces(torch.zeros(1, 7))


def test_labels_follow_the_3mm_radius_and_only_active_taxels():
    assert LC_M == 0.003
    taxels = torch.tensor([[[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]]], dtype=torch.float64)
    active = torch.tensor([[True, False]])
    s = torch.tensor([[[0.0029, 0, 0], [0.0031, 0, 0], [0.1, 0.001, 0]]], dtype=torch.float64)
    assert contact_labels(s, taxels, active).tolist() == [[True, False, False]]


def test_contact_loss_is_zero_on_the_surface_and_pulls_sdf_to_zero():
    sdf = torch.tensor([[0.002, -0.001, 0.05]], requires_grad=True)
    lab = torch.tensor([[True, True, False]])
    loss = contact_loss(sdf, lab)
    assert loss.item() == pytest.approx(0.0015)
    loss.backward()
    assert sdf.grad[0, 0] > 0 and sdf.grad[0, 1] < 0 and sdf.grad[0, 2] == 0
    assert contact_loss(sdf, torch.zeros_like(lab)).item() == 0.0


def test_samples_near_taxels_of_the_posed_hand_are_labelled():
    hand = load()
    tax = hand.forward(torch.zeros(1, 48), with_mesh=False).taxels.double()
    active = torch.zeros(1, tax.shape[1], dtype=torch.bool)
    active[0, :10] = True
    pts, mask = samples_near_taxels(tax, active, 4, generator=torch.Generator().manual_seed(0))
    assert pts.shape == (1, tax.shape[1] * 4, 3)
    lab = contact_labels(pts, tax, active)
    assert bool(lab[mask].all())
    assert np.isclose(mask.float().mean().item(), 10 / tax.shape[1])


def test_classifier_shapes_equivariance_and_fit():
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(1)
    clf = ContactClassifier(8, 16)
    xyz = (torch.rand(2, 40, 3, generator=g) - 0.5) * 0.2
    fv = torch.randn(2, 40, 8, generator=g)
    q = (torch.rand(2, 50, 3, generator=g) - 0.5) * 0.2
    out = clf(q, fv, xyz)
    assert out.shape == (2, 50)
    p = torch.randperm(50, generator=g)
    assert torch.allclose(clf(q[:, p], fv, xyz), out[:, p], atol=1e-6)
    labels = q[..., 0] > 0.03
    opt = torch.optim.Adam(clf.parameters(), lr=1e-2)
    for _ in range(80):
        loss = classifier_loss(clf(q, fv, xyz), labels)
        opt.zero_grad()
        loss.backward()
        opt.step()
    acc = ((clf(q, fv, xyz) > 0) == labels).float().mean().item()
    assert acc > 0.9
