"""recon.net.hand_decoder: the voting identity J = P^T T + O, masks, gradients, IK of the votes."""
from __future__ import annotations

import torch

from recon.hand import load
from recon.net.hand_decoder import HandDecoder, hand_loss


def _setup(B=2, N=60, d=16):
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(1)
    return HandDecoder(d), torch.randn(B, N, d, generator=g), (torch.rand(B, N, 3, generator=g) - 0.5) * 0.2


def test_votes_are_weighted_point_plus_offset_sums():
    dec, fv, xyz = _setup()
    v = dec(fv, xyz)
    assert v.keypoints.shape == (2, 21, 3) and v.weights.shape == (2, 60, 21)
    assert torch.allclose(v.weights.sum(1), torch.ones(2, 21))
    O = (v.weights[..., None] * v.offsets).sum(1)
    assert torch.allclose(v.keypoints, v.weights.transpose(1, 2) @ xyz + O, atol=1e-6)


def test_mask_excludes_points_and_permutation_invariance():
    dec, fv, xyz = _setup()
    mask = torch.ones(2, 60, dtype=torch.bool)
    mask[:, 40:] = False
    v = dec(fv, xyz, mask)
    assert v.weights[:, 40:].abs().max().item() == 0.0
    assert torch.allclose(v.keypoints, dec(fv[:, :40], xyz[:, :40]).keypoints, atol=1e-6)
    p = torch.randperm(60)
    assert torch.allclose(dec(fv[:, p], xyz[:, p]).keypoints, dec(fv, xyz).keypoints, atol=1e-6)


def test_fitting_votes_reduces_the_hand_loss_and_ik_gives_a_pose():
    dec, fv, xyz = _setup(B=1)
    hand = load()
    target = hand.forward(torch.zeros(1, 48), torch.tensor([[0.05, 0.0, 0.0]]), with_mesh=False,
                          with_taxels=False).joints
    opt = torch.optim.Adam(dec.parameters(), lr=1e-2)
    first = None
    for _ in range(60):
        loss = hand_loss(dec(fv, xyz).keypoints, target)
        first = first if first is not None else loss.item()
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert loss.item() < 0.1 * first
    res, verts = HandDecoder.pose(hand, dec(fv, xyz).keypoints.detach(), iterations=10)
    assert res.pose.shape == (1, 48) and verts.shape == (1, hand.n_vertices, 3)
