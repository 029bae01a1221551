"""Object decoder: per-point features -> a signed distance field -> a mesh.

Substitution (docs/network.md): the paper scatters F_v to a D^3 volume and runs a 3-D U-Net
(ConvOccNet's volume variant). On a CPU that is O(D^3) per frame, so features are scattered
to three axis-aligned D x D planes instead (ConvOccNet's tri-plane variant), each processed by
the same small 2-D U-Net (the planes of one cloud are stacked on a plane axis, never mixed
with other batch items). A query point reads the three planes bilinearly; the sum goes
through a 5-layer MLP to a signed distance (metres, negative inside).

Frame: the decoder covers the cube [-half_extent, half_extent]^3 (m) of the input frame (the
input cloud's centroid at the origin). ``extract_mesh`` runs marching cubes (scikit-image) on an
SDF grid sampled over ``bounds``.
"""
from __future__ import annotations

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

PLANE_AXES = ((0, 1), (0, 2), (1, 2))
"""The (width, height) coordinate axes of the xy, xz and yz planes."""
BAND_DIAGONALS = 0.75
"""Half-width of the exactly decoded band of ``sdf_grid_banded``, in coarse cell diagonals
(0.75 x 65 mm for the cpu config's 33^3 grid over 0.3 m). Measured against the full grid with
the shipped checkpoint on 136 frames (validation seed 2 and the real HOT sample): 0.75 gives
the same meshes (same vertex counts, vertices within 2e-6 m: float rounding); 0.5 moves
vertices by up to 0.3 mm; the former 1.5 decoded 3.5x the points for the same meshes."""


def scatter_planes(xyz: torch.Tensor, feats: torch.Tensor, grid: int, half_extent: float
                   ) -> torch.Tensor:
    """Mean of the features of the points falling into each cell of the three planes:
    xyz (B, N, 3) m, feats (B, N, C) -> (B, 3, C, grid, grid) (rows = height axis). Points
    outside the cube are clamped to its border cells."""
    B, N, C = feats.shape
    u = ((xyz / half_extent + 1.0) * 0.5 * grid).floor().long().clamp(0, grid - 1)
    out = []
    for a, b in PLANE_AXES:
        cell = u[..., b] * grid + u[..., a]                                # (B, N)
        s = feats.new_zeros(B, grid * grid, C).scatter_add_(1, cell[..., None].expand(-1, -1, C), feats)
        n = feats.new_zeros(B, grid * grid, 1).scatter_add_(1, cell[..., None], feats.new_ones(B, N, 1))
        out.append((s / n.clamp_min(1.0)).transpose(1, 2).reshape(B, C, grid, grid))
    return torch.stack(out, dim=1)


def sample_planes(planes: torch.Tensor, q: torch.Tensor, half_extent: float) -> torch.Tensor:
    """Bilinear read of planes (B, 3, C, D, D) at q (B, M, 3) m -> (B, M, C), summed over the
    three planes (zero padding outside the cube)."""
    g = (q / half_extent).to(planes.dtype)
    acc = 0
    for i, (a, b) in enumerate(PLANE_AXES):
        grid = torch.stack([g[..., a], g[..., b]], dim=-1)[:, :, None]        # (B, M, 1, 2)
        acc = acc + F.grid_sample(planes[:, i], grid, mode="bilinear", padding_mode="zeros",
                                  align_corners=False)[..., 0].transpose(1, 2)
    return acc


class UNet2D(nn.Module):
    """A small 2-D U-Net (channels c -> c), ``depth`` down/up steps; no batch norm."""

    def __init__(self, c: int, depth: int = 2):
        super().__init__()

        def block(i, o):
            return nn.Sequential(nn.Conv2d(i, o, 3, padding=1), nn.ReLU(),
                                 nn.Conv2d(o, o, 3, padding=1), nn.ReLU())
        chans = [c * 2 ** i for i in range(depth + 1)]
        self.inc = block(c, c)
        self.down = nn.ModuleList(block(chans[i], chans[i + 1]) for i in range(depth))
        self.up = nn.ModuleList(nn.ConvTranspose2d(chans[i + 1], chans[i], 2, stride=2)
                                for i in reversed(range(depth)))
        self.dec = nn.ModuleList(block(2 * chans[i], chans[i]) for i in reversed(range(depth)))
        self.outc = nn.Conv2d(c, c, 1)

    def forward(self, x):
        skips = [self.inc(x)]
        for d in self.down:
            skips.append(d(F.max_pool2d(skips[-1], 2)))
        y = skips.pop()
        for up, dec in zip(self.up, self.dec):
            y = dec(torch.cat([up(y), skips.pop()], dim=1))
        return self.outc(y)


class ObjectDecoder(nn.Module):
    """F_v (B, N, d) at points (B, N, 3) -> tri-plane features; SDF (m) at query points."""

    def __init__(self, feat_dim: int, grid: int, half_extent: float, unet_depth: int = 2,
                 hidden: int = 128, layers: int = 5, plane_dim: int = 0):
        super().__init__()
        self.grid, self.half_extent = grid, float(half_extent)
        c = plane_dim or feat_dim
        # A narrower plane than F_v: the U-Net's convolutions dominate a CPU frame (~c^2).
        self.proj = nn.Linear(feat_dim, c) if c != feat_dim else None
        self.unet = UNet2D(c, unet_depth)
        dims = [c + 3] + [hidden] * (layers - 1) + [1]
        mods = []
        for i, (a, b) in enumerate(zip(dims[:-1], dims[1:])):
            mods.append(nn.Linear(a, b))
            if i < len(dims) - 2:
                mods.append(nn.ReLU())
        self.mlp = nn.Sequential(*mods)

    @classmethod
    def from_config(cls, cfg) -> "ObjectDecoder":
        if cfg.planes != "triplane":
            raise NotImplementedError("only the tri-plane object decoder is implemented")
        return cls(cfg.feat_dim, cfg.grid, cfg.half_extent, cfg.unet_depth, cfg.decoder_hidden,
                   cfg.decoder_layers, cfg.plane_dim)

    def planes(self, fv: torch.Tensor, xyz: torch.Tensor) -> torch.Tensor:
        """(B, 3, c, D, D) processed tri-plane features (c = plane_dim or d)."""
        if self.proj is not None:
            fv = self.proj(fv)
        p = scatter_planes(xyz, fv, self.grid, self.half_extent)
        B, P, C, D, _ = p.shape
        return self.unet(p.reshape(B * P, C, D, D)).reshape(B, P, C, D, D)

    def query(self, planes: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        """Signed distance (B, M) in metres (negative inside) at q (B, M, 3)."""
        f = sample_planes(planes, q, self.half_extent)
        return self.mlp(torch.cat([f, q / self.half_extent], -1))[..., 0] * (0.1 * self.half_extent)

    def forward(self, fv, xyz, q):
        return self.query(self.planes(fv, xyz), q)

    def sdf_grid(self, planes: torch.Tensor, resolution: int, chunk: int = 65536, query=None):
        """SDF (B, R, R, R) on a regular grid over the decoder's cube (index order x, y, z) and
        its bounds ((3,), (3,)) in metres, for ``extract_mesh``. ``query``: what reads the SDF
        at (B, M, 3) points (default ``self.query`` of ``planes``; the tracker's test-time
        turns pass their average)."""
        h = self.half_extent
        read = query or (lambda q: self.query(planes, q))
        lin = torch.linspace(-h, h, resolution, dtype=planes.dtype)
        q = torch.stack(torch.meshgrid(lin, lin, lin, indexing="ij"), -1).reshape(1, -1, 3)
        q = q.expand(planes.shape[0], -1, -1)
        out = torch.cat([read(q[:, i:i + chunk]) for i in range(0, q.shape[1], chunk)], 1)
        return out.reshape(-1, resolution, resolution, resolution), (np.full(3, -h), np.full(3, h))

    def sdf_grid_banded(self, planes: torch.Tensor, resolution: int, stride: int = 4,
                        band: float = BAND_DIAGONALS, query=None):
        """Like ``sdf_grid`` for one cloud (B = 1), but coarse to fine: the SDF is decoded at
        every ``stride``-th grid point (per axis), trilinearly upsampled, and decoded exactly
        only where the upsampled value is within ``band`` coarse cell diagonals of zero. Far
        from the surface the grid holds the interpolated value (right sign, approximate
        magnitude), which marching cubes does not use. ``resolution - 1`` must be a multiple
        of ``stride``. A ~5-10x saving of MLP evaluations for an object filling a fraction of
        the cube. ``query``: as in ``sdf_grid``."""
        if planes.shape[0] != 1 or (resolution - 1) % stride:
            return self.sdf_grid(planes, resolution, query=query)
        read = query or (lambda q: self.query(planes, q))
        h = self.half_extent
        rc = (resolution - 1) // stride + 1
        coarse, _ = self.sdf_grid(planes, rc, query=query)
        fine = F.interpolate(coarse[:, None], size=(resolution,) * 3, mode="trilinear",
                             align_corners=True)[0, 0]
        thr = band * np.sqrt(3.0) * 2 * h / (rc - 1)
        sel = (fine.abs() < thr).nonzero()
        if len(sel):
            step = 2 * h / (resolution - 1)
            q = (sel.to(planes.dtype) * step - h)[None]
            fine[sel[:, 0], sel[:, 1], sel[:, 2]] = read(q)[0]
        return fine[None], (np.full(3, -h), np.full(3, h))


def extract_mesh(sdf_grid, bounds, level: float = 0.0, closed: bool = True):
    """Marching cubes on an SDF grid (R0, R1, R2) sampled at the corners of ``bounds``
    ((lo (3,), hi (3,)) metres, index order x, y, z; negative inside) -> (vertices (V, 3)
    float64 m, faces (F, 3) int64, outward-wound). No zero crossing gives empty arrays.
    ``closed``: the border layer of the grid counts as outside, so the mesh is always closed
    (inside tests by ray parity need that) even where the object reaches the grid's edge."""
    from skimage.measure import marching_cubes
    s = np.asarray(sdf_grid.detach().cpu().numpy() if torch.is_tensor(sdf_grid) else sdf_grid,
                   dtype=np.float64)
    lo, hi = (np.asarray(b, dtype=np.float64).reshape(3) for b in bounds)
    if s.ndim != 3 or min(s.shape) < 2:
        raise ValueError(f"sdf_grid must be a 3-D grid of at least 2^3, got {s.shape}")
    if closed and min(s.shape) >= 3:
        s = s.copy()
        out = max(float(s.max()), level + 1e-6)
        for ax in range(3):
            idx = [slice(None)] * 3
            for end in (0, -1):
                idx[ax] = end
                s[tuple(idx)] = np.maximum(s[tuple(idx)], out)
    if not (s.min() < level < s.max()):
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    spacing = (hi - lo) / (np.array(s.shape) - 1)
    v, f, _, _ = marching_cubes(s, level=level, spacing=tuple(spacing), gradient_direction="descent")
    return v + lo, f.astype(np.int64)
