"""PointNet++ backbone in plain PyTorch: set abstraction (SA) + feature propagation (FP).

No custom CUDA ops. Farthest-point sampling (FPS) and k-nearest-neighbour indices exist twice:
in torch (``fps``, ``knn``; used inside the model when no indices are given) and in numpy /
scipy (``fps_numpy``, ``knn_numpy``; for a data loader that precomputes them with
``precompute_indices``). Both give the same indices for the same input (FPS starts at the point
farthest from the centroid, so the sampled set does not depend on the input order).

Shapes: points ``xyz`` (B, N, 3) metres in the input frame (centroid-centred, see
docs/network.md), features (B, N, C). Nothing here mixes batch items.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn


# --- sampling and neighbours -------------------------------------------------------------------

def fps(xyz: torch.Tensor, m: int) -> torch.Tensor:
    """Farthest-point sampling: (B, N, 3) -> (B, m) long indices. Starts at the point farthest
    from the centroid (order-independent up to exact ties); no gradient."""
    with torch.no_grad():
        B, N, _ = xyz.shape
        if m > N:
            raise ValueError(f"cannot sample {m} of {N} points")
        c = xyz.mean(dim=1, keepdim=True)
        cur = ((xyz - c) ** 2).sum(-1).argmax(dim=1)
        out = torch.empty(B, m, dtype=torch.long, device=xyz.device)
        dist = torch.full((B, N), float("inf"), dtype=xyz.dtype, device=xyz.device)
        ar = torch.arange(B, device=xyz.device)
        for i in range(m):
            out[:, i] = cur
            d = ((xyz - xyz[ar, cur][:, None]) ** 2).sum(-1)
            dist = torch.minimum(dist, d)
            cur = dist.argmax(dim=1)
        return out


def fps_numpy(xyz: np.ndarray, m: int) -> np.ndarray:
    """Farthest-point sampling of one cloud (N, 3) -> (m,) int64, the same rule as ``fps``."""
    xyz = np.asarray(xyz, dtype=np.float64)
    n = len(xyz)
    if m > n:
        raise ValueError(f"cannot sample {m} of {n} points")
    out = np.empty(m, dtype=np.int64)
    cur = int(((xyz - xyz.mean(0)) ** 2).sum(1).argmax())
    # per-axis contiguous columns and in-place ufuncs: the loop is bound by numpy's per-call
    # overhead, not by the arithmetic (same sums in the same order as ((p - q) ** 2).sum(1))
    x, y, z = (np.ascontiguousarray(xyz[:, i]) for i in range(3))
    dist = np.full(n, np.inf)
    d, tmp = np.empty(n), np.empty(n)
    for i in range(m):
        out[i] = cur
        np.subtract(x, x[cur], out=d)
        np.multiply(d, d, out=d)
        np.subtract(y, y[cur], out=tmp)
        np.multiply(tmp, tmp, out=tmp)
        np.add(d, tmp, out=d)
        np.subtract(z, z[cur], out=tmp)
        np.multiply(tmp, tmp, out=tmp)
        np.add(d, tmp, out=d)
        np.minimum(dist, d, out=dist)
        cur = int(dist.argmax())
    return out


def knn(query: torch.Tensor, ref: torch.Tensor, k: int) -> torch.Tensor:
    """Indices (B, M, k) of the k nearest ``ref`` (B, N, 3) points of each ``query`` (B, M, 3)
    point, nearest first; no gradient."""
    with torch.no_grad():
        if k > ref.shape[1]:
            raise ValueError(f"k = {k} exceeds the {ref.shape[1]} reference points")
        d = torch.cdist(query, ref, compute_mode="donot_use_mm_for_euclid_dist")
        return d.topk(k, dim=-1, largest=False).indices


def knn_numpy(query: np.ndarray, ref: np.ndarray, k: int) -> np.ndarray:
    """(M, k) int64 indices of the k nearest ``ref`` (N, 3) points per ``query`` (M, 3) point
    (scipy cKDTree), nearest first."""
    from scipy.spatial import cKDTree
    if k > len(ref):
        raise ValueError(f"k = {k} exceeds the {len(ref)} reference points")
    _, idx = cKDTree(np.asarray(ref, dtype=np.float64)).query(np.asarray(query, np.float64), k=k)
    return np.asarray(idx, dtype=np.int64).reshape(len(query), k)


def gather(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """x (B, N, C) gathered at idx (B, *S) -> (B, *S, C)."""
    B = x.shape[0]
    flat = idx.reshape(B, -1)
    out = torch.gather(x, 1, flat[..., None].expand(-1, -1, x.shape[-1]))
    return out.reshape(*idx.shape, x.shape[-1])


@dataclass
class LevelIndices:
    """Precomputed indices of one SA level: ``centres`` (B, m) into the level's input points,
    ``groups`` (B, m, k) into the same points (kNN of each centre), ``up`` (B, n_in, 3) the 3
    nearest centres of each input point (for feature propagation)."""

    centres: torch.Tensor
    groups: torch.Tensor
    up: torch.Tensor


def precompute_indices(xyz: np.ndarray, npoints, ks) -> list[dict]:
    """numpy version of the indices ``PointNet2`` computes itself, for one cloud (N, 3): a list
    (one dict per level) of {'centres' (m,), 'groups' (m, k), 'up' (n_in, 3)} int64 arrays,
    for a data loader (stack them over the batch and pass them to ``PointNet2.forward``)."""
    out, cur = [], np.asarray(xyz, dtype=np.float64)
    for m, k in zip(npoints, ks):
        c = fps_numpy(cur, m)
        centres = cur[c]
        out.append({"centres": c, "groups": knn_numpy(centres, cur, min(k, len(cur))),
                    "up": knn_numpy(cur, centres, min(3, m))})
        cur = centres
    return out


def stack_indices(per_cloud: list[list[dict]]) -> list[LevelIndices]:
    """Batch the ``precompute_indices`` results of B clouds into torch ``LevelIndices``."""
    levels = []
    for lv in range(len(per_cloud[0])):
        t = {k: torch.from_numpy(np.stack([c[lv][k] for c in per_cloud])) for k in per_cloud[0][lv]}
        levels.append(LevelIndices(t["centres"], t["groups"], t["up"]))
    return levels


def compute_indices(xyz: torch.Tensor, npoints, ks) -> list[LevelIndices]:
    """The torch version of ``precompute_indices`` for a batch (B, N, 3)."""
    levels, cur = [], xyz
    for m, k in zip(npoints, ks):
        c = fps(cur, m)
        centres = gather(cur, c)
        levels.append(LevelIndices(c, knn(centres, cur, min(k, cur.shape[1])),
                                   knn(cur, centres, min(3, m))))
        cur = centres
    return levels


# --- layers ------------------------------------------------------------------------------------

def mlp(dims, last_act: bool = True) -> nn.Sequential:
    """Shared per-point MLP (Linear + ReLU); no batch normalisation (it would couple the batch).

    He (Kaiming) initialisation with zero biases: with torch's default Linear init (weights
    of variance 1 / (3 fan_in), biases of the same size) the per-point part of the signal
    shrinks at every layer, and after the ~20 layers of the backbone the features were the
    same at every point (std over the points ~1e-4 of their size): nothing for the votes to
    select."""
    layers = []
    for i, (a, b) in enumerate(zip(dims[:-1], dims[1:])):
        lin = nn.Linear(a, b)
        act = last_act or i < len(dims) - 2
        nn.init.kaiming_normal_(lin.weight, nonlinearity="relu" if act else "linear")
        nn.init.zeros_(lin.bias)
        layers.append(lin)
        if act:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


def interpolate(xyz: torch.Tensor, centres: torch.Tensor, feats: torch.Tensor,
                up: torch.Tensor | None = None) -> torch.Tensor:
    """Inverse-distance interpolation of ``feats`` (B, m, C) at ``centres`` (B, m, 3) to ``xyz``
    (B, n, 3) from the 3 nearest centres (``up`` (B, n, <=3) their indices, or computed)."""
    if up is None:
        up = knn(xyz, centres, min(3, centres.shape[1]))
    nb = gather(centres, up)                                   # (B, n, 3, 3)
    d = ((xyz[:, :, None] - nb) ** 2).sum(-1).clamp_min(1e-10).sqrt()
    w = 1.0 / d
    w = w / w.sum(-1, keepdim=True)
    return (gather(feats, up) * w[..., None]).sum(2)


class SetAbstraction(nn.Module):
    """One SA level: FPS centres, kNN groups (neighbours beyond ``radius`` are replaced by the
    centre's nearest, a ball query with a fixed group size), local coordinates / radius
    concatenated with the neighbours' features, shared MLP, max-pool."""

    def __init__(self, in_dim: int, out_dim: int, npoint: int, k: int, radius: float):
        super().__init__()
        self.npoint, self.k, self.radius = npoint, k, float(radius)
        self.mlp = mlp([in_dim + 3, out_dim // 2 if out_dim >= 8 else out_dim, out_dim, out_dim])

    def forward(self, xyz, feats, idx: LevelIndices | None = None):
        """xyz (B, n, 3), feats (B, n, C) or None -> centres (B, m, 3), features (B, m, out),
        the indices used."""
        if idx is None:
            c = fps(xyz, self.npoint)
            centres = gather(xyz, c)
            idx = LevelIndices(c, knn(centres, xyz, min(self.k, xyz.shape[1])),
                               knn(xyz, centres, min(3, self.npoint)))
        centres = gather(xyz, idx.centres)
        groups = idx.groups
        local = gather(xyz, groups) - centres[:, :, None]            # (B, m, k, 3)
        far = (local ** 2).sum(-1) > self.radius ** 2
        far[..., 0] = False
        if far.any():
            groups = torch.where(far, groups[..., :1].expand_as(groups), groups)
            local = gather(xyz, groups) - centres[:, :, None]
        x = local / self.radius
        if feats is not None:
            x = torch.cat([x, gather(feats, groups)], dim=-1)
        return centres, self.mlp(x).max(dim=2).values, idx


class FeaturePropagation(nn.Module):
    """One FP level: interpolate coarse features to the finer points, concatenate the skip
    features, shared MLP."""

    def __init__(self, coarse_dim: int, skip_dim: int, out_dim: int):
        super().__init__()
        self.mlp = mlp([coarse_dim + skip_dim, out_dim, out_dim])

    def forward(self, xyz, skip, centres, coarse, up=None):
        x = interpolate(xyz, centres, coarse, up)
        if skip is not None:
            x = torch.cat([x, skip], dim=-1)
        return self.mlp(x)


class PointNet2(nn.Module):
    """3 SA + 3 FP levels (the paper's backbone I): (B, N, 3) points (+ (B, N, C) input
    features) -> (B, N, out_dim) per-point features. Only relative coordinates enter (local
    group coordinates, interpolation distances), so the features do not change when the cloud
    is translated: they can be computed in any frame and cached from one frame to the next. ``forward`` also returns the SA levels
    [(xyz, features)] from fine to coarse, the flow module matches at one of them."""

    def __init__(self, in_dim: int, out_dim: int, npoints, ks, radii, dims):
        super().__init__()
        self.npoints, self.ks = tuple(npoints), tuple(ks)
        self.sa = nn.ModuleList()
        d = in_dim
        for m, k, r, o in zip(npoints, ks, radii, dims):
            self.sa.append(SetAbstraction(d, o, m, k, r))
            d = o
        self.fp = nn.ModuleList()
        skips = [in_dim] + list(dims[:-1])
        for i in reversed(range(len(dims))):
            self.fp.append(FeaturePropagation(d, skips[i], out_dim if i == 0 else dims[i - 1]))
            d = out_dim if i == 0 else dims[i - 1]

    @classmethod
    def from_config(cls, cfg, in_dim: int = 0, out_dim: int | None = None) -> "PointNet2":
        return cls(in_dim, out_dim or cfg.feat_dim, cfg.sa_npoints, cfg.sa_k, cfg.sa_radius,
                   cfg.sa_dims)

    def indices(self, xyz: torch.Tensor) -> list[LevelIndices]:
        """The FPS / kNN indices ``forward`` would compute for ``xyz``."""
        return compute_indices(xyz, self.npoints, self.ks)

    def forward(self, xyz: torch.Tensor, feats: torch.Tensor | None = None,
                indices: list[LevelIndices] | None = None):
        """-> (features (B, N, out_dim), levels [(xyz (B, m, 3), feats (B, m, C))], indices)."""
        levels, used = [(xyz, feats)], []
        cur_xyz, cur_f = xyz, feats
        for i, sa in enumerate(self.sa):
            cur_xyz, cur_f, idx = sa(cur_xyz, cur_f, None if indices is None else indices[i])
            levels.append((cur_xyz, cur_f))
            used.append(idx)
        f = levels[-1][1]
        for j, fp in enumerate(self.fp):
            i = len(self.sa) - 1 - j                     # propagate from level i+1 to level i
            fine_xyz, fine_f = levels[i]
            f = fp(fine_xyz, fine_f, levels[i + 1][0], f, used[i].up)
        return f, levels[1:], used
