"""Hand decoder: per-point voting for the 21 hand keypoints (PVN3D-style), then IK.

Each point i (features F_v,i at P_i) predicts, per keypoint k, an offset o_ik (m) and a logit;
the weights T = softmax over the points (per keypoint) and

    J_k = sum_i T_ik (P_i + o_ik) = (P^T T)_k + O_k,   O_k = sum_i T_ik o_ik,

which is the paper's J_h = O_t + P x T. Substitution (docs/network.md): the paper votes with
P_{t-1}; here the points are those the fused features F_v live on, P_t (F_v already carries
the flow from t-1). ``HandDecoder.pose`` runs ``recon.net.ik.solve`` on the votes to give the
hand model's pose, translation and vertices. Keypoints in MANO order, metres, input frame.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from .pointnet2 import mlp


@dataclass
class HandVotes:
    """keypoints (B, K, 3) m; weights T (B, N, K) (each column sums to 1); offsets (B, N, K, 3) m."""

    keypoints: torch.Tensor
    weights: torch.Tensor
    offsets: torch.Tensor


class HandDecoder(nn.Module):
    """F_v (B, N, d), points (B, N, 3) -> ``HandVotes``. ``offset_scale`` (m): the size of a
    unit raw offset."""

    def __init__(self, feat_dim: int, n_keypoints: int = 21, hidden: int | None = None,
                 offset_scale: float = 0.1):
        super().__init__()
        h = hidden or feat_dim
        self.k, self.offset_scale = n_keypoints, float(offset_scale)
        self.head = mlp([feat_dim, h, h, n_keypoints * 4], last_act=False)

    @classmethod
    def from_config(cls, cfg) -> "HandDecoder":
        return cls(cfg.feat_dim, cfg.n_keypoints, offset_scale=cfg.half_extent / 2)

    def forward(self, fv: torch.Tensor, xyz: torch.Tensor, mask: torch.Tensor | None = None
                ) -> HandVotes:
        """``mask`` (B, N) bool: points allowed to vote (e.g. padding excluded)."""
        B, N, _ = fv.shape
        out = self.head(fv).reshape(B, N, self.k, 4)
        offsets = out[..., :3] * self.offset_scale
        logits = out[..., 3]
        if mask is not None:
            logits = logits.masked_fill(~mask[..., None], float("-inf"))
        T = torch.softmax(logits, dim=1)
        kp = torch.einsum("bnk,bnc->bkc", T, xyz) + (T[..., None] * offsets).sum(1)
        return HandVotes(kp, T, offsets)

    @staticmethod
    def pose(hand, keypoints: torch.Tensor, iterations: int = 30, with_mesh: bool = True,
             init: tuple | None = None):
        """IK of the votes: (IKResult, vertices (B, V, 3) m or None) of ``hand``; ``init``
        (pose, trans): warm start (``recon.net.ik.solve``)."""
        from .ik import solve
        res = solve(hand, keypoints, iterations=iterations, init=init)
        verts = None
        if with_mesh:
            verts = hand.forward(res.pose.to(hand.dtype), res.trans.to(hand.dtype)).vertices
        return res, verts


def hand_loss(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """The paper's L_Hand = ||J_h - J_h*||_2^2: squared keypoint error (m^2), summed over the
    three coordinates, mean over keypoints and the batch."""
    return ((pred - target) ** 2).sum(-1).mean()


def vote_loss(votes: HandVotes, points: torch.Tensor, target: torch.Tensor,
              radius: float) -> torch.Tensor:
    """Per-point vote loss (PVN3D / VoteNet style; not in the paper): mean over the (point,
    keypoint) pairs with ||P_i - J*_k|| < ``radius`` (m) of ||P_i + o_ik - J*_k|| (m). Points
    (B, N, 3) are those the votes live on, target (B, K, 3) m; 0 when no point is that near.
    Each point learns where the keypoints around it are, a dense signal that the weighted sum
    of L_Hand gives only through the softmax."""
    d = target[:, None] - points[:, :, None]                      # (B, N, K, 3) P_i -> J*_k
    near = (d.norm(dim=-1) < radius).to(points)                   # (B, N, K)
    err = (votes.offsets - d).norm(dim=-1)
    return (err * near).sum() / near.sum().clamp_min(1.0)
