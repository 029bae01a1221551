"""recon.net.hand_decoder: the voting identity J = P^T T + O, masks, gradients, IK of the votes,
the per-point vote loss."""
from __future__ import annotations

import pytest
import torch

from recon.hand import load
from recon.net.hand_decoder import HandDecoder, HandVotes, hand_loss, vote_loss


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


def test_vote_loss_scores_each_near_point_on_its_own_offset():
    """Mean of ||P_i + o_ik - J_k|| over the (i, k) within the radius; far pairs, and the
    weights, do not count; exact offsets give 0; its gradient reaches only the near offsets."""
    pts = torch.tensor([[[0.0, 0, 0], [0.05, 0, 0], [0.5, 0, 0]]])              # (1, 3, 3)
    target = torch.tensor([[[0.0, 0.03, 0], [0.5, 0.04, 0]]])                  # (1, 2, 3)
    exact = target[:, None] - pts[:, :, None]                                  # (1, 3, 2, 3)
    w = torch.full((1, 3, 2), 1 / 3)
    off = exact.clone().requires_grad_(True)
    assert vote_loss(HandVotes(target, w, off), pts, target, 0.1).item() == 0.0
    wrong = exact + torch.tensor([0.0, 0.0, 0.01])                             # 1 cm off, everywhere
    wrong[0, 2, 0] += 5.0                            # a far pair (0.5 m from keypoint 0): ignored
    v = HandVotes(target, w, wrong.requires_grad_(True))
    loss = vote_loss(v, pts, target, 0.1)
    # near pairs: points 0 and 1 to keypoint 0, point 2 to keypoint 1
    assert loss.item() == pytest.approx(0.01, rel=1e-5)
    loss.backward()
    g = v.offsets.grad.norm(dim=-1)[0]
    assert (g[[0, 1, 2], [0, 0, 1]] > 0).all() and (g[[0, 1, 2], [1, 1, 0]] == 0).all()
    none_near = vote_loss(v, pts + 10.0, target, 0.1)
    assert none_near.item() == 0.0


def test_the_vote_loss_enters_the_total_only_with_its_weight():
    from dataclasses import replace

    from recon.net.config import NetConfig
    from recon.net.model import TrackingNet, losses
    torch.manual_seed(0)
    cfg = NetConfig.tiny()
    net = TrackingNet(cfg)
    g = torch.Generator().manual_seed(2)
    prev, cur = (torch.rand(2, cfg.n_points, 3, generator=g) * 0.2 for _ in range(2))
    q = torch.rand(2, 32, 3, generator=g) * 0.2
    joints = torch.rand(2, 21, 3, generator=g) * 0.2
    out = net(prev, cur, None, q)
    sdf = torch.zeros(2, 32)
    base = losses(cfg, out, prev, sdf, joints)
    assert "vote" not in base.terms
    on = replace(cfg, loss=replace(cfg.loss, vote=0.5))
    with_vote = losses(on, out, prev, sdf, joints)
    expect = vote_loss(out.votes, out.current.points, joints, cfg.vote_radius)
    assert with_vote.terms["vote"].item() == pytest.approx(expect.item())
    assert with_vote.total.item() == pytest.approx(base.total.item() + 0.5 * expect.item() / cfg.loss_unit)
