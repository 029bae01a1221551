"""Transformer fusion of the current frame's features F_t and the flow-propagated features F_t^f.

Per block: self-attention over F_t's points (with a positional embedding of P_t), then
cross-attention from F_t (queries, at P_t) to F_t^f (keys / values, at P_{t-1} + f), each with
a feed-forward layer; pre-norm residual blocks. Attention runs over the point axis of each
cloud separately, never over the batch axis (``batch_first=True``; LayerNorm is per point), so
the output is permutation-equivariant in P_t's points, invariant to the order of P_{t-1}'s and
each batch item is independent of the others. Points in metres.
"""
from __future__ import annotations

from torch import nn


class PositionalEmbedding(nn.Module):
    """xyz (B, N, 3) metres -> (B, N, dim): a small MLP of xyz / scale."""

    def __init__(self, dim: int, scale: float = 0.1):
        super().__init__()
        self.scale = float(scale)
        self.net = nn.Sequential(nn.Linear(3, dim), nn.ReLU(), nn.Linear(dim, dim))

    def forward(self, xyz):
        return self.net(xyz / self.scale)


class _Block(nn.Module):
    def __init__(self, dim: int, heads: int):
        super().__init__()
        self.n1, self.n2, self.n3, self.nkv = (nn.LayerNorm(dim) for _ in range(4))
        self.self_attn = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.cross_attn = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.ff = nn.Sequential(nn.Linear(dim, 2 * dim), nn.ReLU(), nn.Linear(2 * dim, dim))

    def forward(self, q, kv, pos_q, pos_kv):
        h = self.n1(q) + pos_q
        q = q + self.self_attn(h, h, self.n1(q), need_weights=False)[0]
        k = self.nkv(kv) + pos_kv
        q = q + self.cross_attn(self.n2(q) + pos_q, k, self.nkv(kv), need_weights=False)[0]
        return q + self.ff(self.n3(q))


class Fusion(nn.Module):
    """F_v = Fusion(F_t at P_t, F_t^f at P_{t-1} + f): (B, N, d), (B, N', d) -> (B, N, d)."""

    def __init__(self, dim: int, heads: int, layers: int = 1, pos_scale: float = 0.1):
        super().__init__()
        self.pos = PositionalEmbedding(dim, pos_scale)
        self.blocks = nn.ModuleList(_Block(dim, heads) for _ in range(layers))
        self.out = nn.LayerNorm(dim)

    @classmethod
    def from_config(cls, cfg) -> "Fusion":
        return cls(cfg.feat_dim, cfg.heads, cfg.fusion_layers, pos_scale=cfg.half_extent / 2)

    def forward(self, f_cur, xyz_cur, f_flow, xyz_flow):
        pq, pk = self.pos(xyz_cur), self.pos(xyz_flow)
        x = f_cur
        for blk in self.blocks:
            x = blk(x, f_flow, pq, pk)
        return self.out(x)
