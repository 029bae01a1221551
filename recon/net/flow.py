"""Flow prediction module F_f: point-cloud flow f_{t-1 -> t} from matching the features of two
frames.

Substitution (docs/network.md): the paper forms the dense N x N Cartesian product of the two
frames' features (N x N x 2d, MLPs and 2-D convolutions over it). That is O(N^2 d) memory and
does not fit a CPU. Here, as in FlowNet3D's flow embedding, each point i of frame t-1 at a
coarse set-abstraction level is matched only against its k nearest points j of frame t (k x m
pairs instead of N x N):

- pair features C_v = MLP([F_{t-1,i}, F_{t,j}, D_ij / r]) with disparity D_ij = P_t^j - P_{t-1}^i;
- matching probability p_c = softmax_j(head(C_v) + alpha * cos(F_{t-1,i}, F_{t,j})) over the k
  candidates, and a matched-ness C_c = sigmoid(head'(max_j C_v)); p_m = p_c * C_c (the paper's
  p_m = p_c x C_c);
- disparity features F_d (d') = sum_j p_c,ij MLP([D_ij / r, p_m,ij, C_v]);
- coarse flow = sum_j p_c,ij D_ij (soft correspondence) + a residual regressed from
  [F_d, F_{t-1}] (zero at initialisation);
- dense flow at the N points of P_{t-1}: inverse-distance interpolation of the coarse flow and
  F_d (feature propagation) plus a per-point residual MLP (zero at initialisation), instead of
  the paper's final PointNet++ regression.

Points in metres (input frame), flow in metres.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

from .pointnet2 import gather, interpolate, knn, mlp


@dataclass
class FlowOutput:
    """flow (B, N, 3) m at the points of P_{t-1}; coarse_flow (B, m, 3) m at the coarse points;
    prob (B, m, k) matching probability p_c; matched (B, m) C_c; neighbours (B, m, k) indices
    into frame t's coarse points; disparity (B, m, d') F_d; dense_features (B, N, d')."""

    flow: torch.Tensor
    coarse_flow: torch.Tensor
    prob: torch.Tensor
    matched: torch.Tensor
    neighbours: torch.Tensor
    disparity: torch.Tensor
    dense_features: torch.Tensor


class FlowModule(nn.Module):
    """Local matching flow (see the module docstring). ``feat_dim``: coarse feature size C;
    ``disp_dim``: d'; ``k``: candidates per point; ``radius``: length scale (m) of the
    disparities fed to the MLPs."""

    def __init__(self, feat_dim: int, disp_dim: int, k: int, radius: float, hidden: int | None = None):
        super().__init__()
        h = hidden or max(disp_dim, 16)
        self.k, self.radius = k, float(radius)
        self.pair = mlp([2 * feat_dim + 3, h, h, h])               # 3-layer MLP -> C_v
        self.logit = nn.Linear(h, 1)
        self.log_alpha = nn.Parameter(torch.tensor(math.log(5.0)))
        self.matched_head = nn.Linear(h, 1)
        self.disp = mlp([3 + 1 + h, disp_dim, disp_dim])
        self.residual = mlp([disp_dim + feat_dim, h, 3], last_act=False)
        self.dense = mlp([disp_dim + 3, h, 3], last_act=False)
        for head in (self.residual[-1], self.dense[-1]):
            nn.init.zeros_(head.weight)
            nn.init.zeros_(head.bias)

    @classmethod
    def from_config(cls, cfg) -> "FlowModule":
        lv = cfg.flow_level - 1
        return cls(cfg.sa_dims[lv], cfg.disp_dim, cfg.flow_k, 2 * cfg.sa_radius[lv])

    def forward(self, xyz_prev, f_prev, xyz_cur, f_cur, dense_prev, neighbours=None) -> FlowOutput:
        """xyz_prev (B, m, 3), f_prev (B, m, C): coarse points / features of frame t-1;
        xyz_cur (B, m', 3), f_cur (B, m', C): those of frame t; dense_prev (B, N, 3): P_{t-1};
        ``neighbours`` (B, m, k) precomputed kNN of xyz_prev in xyz_cur (optional)."""
        k = min(self.k, xyz_cur.shape[1])
        if neighbours is None:
            neighbours = knn(xyz_prev, xyz_cur, k)
        cand = gather(xyz_cur, neighbours)                          # (B, m, k, 3)
        D = cand - xyz_prev[:, :, None]
        fc = gather(f_cur, neighbours)                              # (B, m, k, C)
        fp = f_prev[:, :, None].expand_as(fc)
        cv = self.pair(torch.cat([fp, fc, D / self.radius], dim=-1))
        cos = torch.nn.functional.cosine_similarity(fp, fc, dim=-1, eps=1e-8)
        logits = self.logit(cv)[..., 0] + self.log_alpha.exp() * cos
        p = torch.softmax(logits, dim=-1)                           # p_c (B, m, k)
        matched = torch.sigmoid(self.matched_head(cv.max(dim=2).values))[..., 0]
        pm = p * matched[..., None]
        fd = (p[..., None] * self.disp(torch.cat([D / self.radius, pm[..., None], cv], -1))).sum(2)
        coarse = (p[..., None] * D).sum(2) + self.residual(torch.cat([fd, f_prev], -1))
        dense_in = interpolate(dense_prev, xyz_prev, torch.cat([coarse, fd], -1))
        flow = dense_in[..., :3] + self.dense(torch.cat([dense_in[..., 3:], dense_in[..., :3]], -1))
        return FlowOutput(flow, coarse, p, matched, neighbours, fd, dense_in[..., 3:])


def chamfer(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Symmetric Chamfer distance (B,): mean nearest distance a -> b plus b -> a (metres)."""
    d = torch.cdist(a, b, compute_mode="donot_use_mm_for_euclid_dist")
    return d.min(dim=2).values.mean(1) + d.min(dim=1).values.mean(1)


def flow_loss(p_prev: torch.Tensor, flow: torch.Tensor, p_cur: torch.Tensor) -> torch.Tensor:
    """The paper's L_flow: Chamfer distance between the forward-shifted P_{t-1} + f and P_t,
    and the backward-shifted P_t - f~ and P_{t-1} (f~: f carried to P_t by nearest
    neighbour); scalar, metres (mean over the batch)."""
    fwd = p_prev + flow
    nn_idx = knn(p_cur, fwd, 1)[..., 0]
    back = p_cur - gather(flow, nn_idx)
    return 0.5 * (chamfer(fwd, p_cur) + chamfer(back, p_prev)).mean()
