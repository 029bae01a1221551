"""Contact constraint and the PointNet contact classifier.

With a glove: taxels are placed on the predicted hand (``recon.hand`` ``out.taxels``, layout
order of ``drivers.glove_layout.default_layout()``); a taxel is active when its calibrated force
exceeds a threshold; an SDF sample position x is "in contact" (c_x = 1) when it lies within
l_c = 3 mm of an active taxel. The paper's L_C = sum_x s_x 1[c_x = 1] pulls the object's signed
distance to zero there; here |s_x| (s can be negative), averaged over the contact samples.

Without a glove: ``ContactClassifier``, a PointNet over sample positions and the fused visual
features F_v interpolated to them, predicts c_x (trained with binary cross-entropy against the
glove-derived labels). Metres throughout.
"""
from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from drivers.glove_layout import default_layout
from drivers.glove_spec import COLS, ROWS

from .pointnet2 import interpolate, mlp

LC_M = 0.003
"""The paper's l_c (m)."""


def taxel_forces(forces: torch.Tensor, layout=None) -> torch.Tensor:
    """(B, ROWS, COLS) calibrated tactile arrays, or (B, T) per-taxel forces already in layout
    order -> (B, T) per-taxel forces (T = 456 for the ViTaM glove)."""
    lay = layout or default_layout()
    f = torch.as_tensor(forces)
    if f.shape[-2:] == (ROWS, COLS):
        idx = torch.as_tensor(lay.flat_index, dtype=torch.long, device=f.device)
        return f.reshape(*f.shape[:-2], ROWS * COLS)[..., idx]
    if f.shape[-1] != lay.n_taxels:
        raise ValueError(f"forces must be (..., {ROWS}, {COLS}) or (..., {lay.n_taxels}), "
                         f"got {tuple(f.shape)}")
    return f


def active_taxels(forces: torch.Tensor, threshold: float, layout=None) -> torch.Tensor:
    """(B, T) bool: taxels whose force exceeds ``threshold`` (calibration units, N)."""
    return taxel_forces(forces, layout) > threshold


def contact_labels(samples: torch.Tensor, taxels: torch.Tensor, active: torch.Tensor,
                   lc: float = LC_M) -> torch.Tensor:
    """c_x (B, M) bool: sample positions (B, M, 3) within ``lc`` of an active taxel (taxel
    positions (B, T, 3), active (B, T) bool), all in the same frame."""
    d = torch.cdist(samples, taxels, compute_mode="donot_use_mm_for_euclid_dist")
    d = d.masked_fill(~active[:, None, :], float("inf"))
    return d.min(dim=-1).values <= lc


def samples_near_taxels(taxels: torch.Tensor, active: torch.Tensor, per_taxel: int,
                        lc: float = LC_M, generator: torch.Generator | None = None) -> torch.Tensor:
    """(B, T * per_taxel, 3) positions uniform in the l_c balls of the taxels and a (B, T *
    per_taxel) bool mask of those around active taxels: where to apply the contact loss."""
    B, T, _ = taxels.shape
    d = torch.randn(B, T, per_taxel, 3, generator=generator, dtype=taxels.dtype)
    d = d / d.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    r = torch.rand(B, T, per_taxel, 1, generator=generator, dtype=taxels.dtype) ** (1 / 3) * lc
    pts = taxels[:, :, None] + d * r
    return pts.reshape(B, -1, 3), active[:, :, None].expand(-1, -1, per_taxel).reshape(B, -1)


def contact_loss(sdf: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """L_C: mean |s_x| (m) over the samples with c_x = 1 (sdf, labels (B, M)); 0 without any."""
    w = labels.to(sdf.dtype)
    return (sdf.abs() * w).sum() / w.sum().clamp_min(1.0)


class ContactClassifier(nn.Module):
    """PointNet contact classifier: logits (B, M) of c_x at sample positions q (B, M, 3) from
    F_v (B, N, d) at points (B, N, 3): per-sample [q / scale, F_v interpolated at q] -> MLP,
    concatenated with the max-pooled global feature of the samples -> MLP -> logit."""

    def __init__(self, feat_dim: int, hidden: int = 64, scale: float = 0.1):
        super().__init__()
        self.scale = float(scale)
        self.local = mlp([feat_dim + 3, hidden, hidden])
        self.head = mlp([2 * hidden, hidden, 1], last_act=False)

    @classmethod
    def from_config(cls, cfg) -> "ContactClassifier":
        return cls(cfg.feat_dim, max(cfg.feat_dim, 16), cfg.half_extent / 2)

    def forward(self, q, fv, xyz):
        f = interpolate(q, xyz, fv)
        h = self.local(torch.cat([q / self.scale, f], -1))
        g = h.max(dim=1, keepdim=True).values.expand_as(h)
        return self.head(torch.cat([h, g], -1))[..., 0]


def classifier_loss(logits: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """Binary cross-entropy of the classifier against contact labels (B, M), positives
    re-weighted by the negative / positive ratio (contacts are rare)."""
    y = labels.to(logits.dtype)
    pos = y.sum().clamp_min(1.0)
    w = ((y.numel() - pos) / pos).clamp(1.0, 100.0)
    return F.binary_cross_entropy_with_logits(logits, y, pos_weight=w)
