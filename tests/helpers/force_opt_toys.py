"""Tiny differentiable stand-ins for the hand model and dense test objects (force-opt tests)."""
from __future__ import annotations

import numpy as np
import torch

from recon.force_opt import HandPoints

TIP = 4            # the toy's fingertip keypoint (region 4 = index_finger3)
PIVOT = 3          # it swings about keypoint 3 with finger joint 0 (pose[3:6])


def rodrigues(aa: torch.Tensor) -> torch.Tensor:
    """(B, 3) axis-angle -> (B, 3, 3) rotation matrices (smooth at 0)."""
    th = torch.sqrt((aa * aa).sum(-1, keepdim=True) + 1e-16)
    k = aa / th
    z = torch.zeros_like(k[:, 0])
    K = torch.stack([z, -k[:, 2], k[:, 1], k[:, 2], z, -k[:, 0], -k[:, 1], k[:, 0], z],
                    -1).reshape(-1, 3, 3)
    s, c = torch.sin(th)[..., None], torch.cos(th)[..., None]
    eye = torch.eye(3, dtype=aa.dtype).expand_as(K)
    return eye + s * K + (1 - c) * (K @ K)


class ToyHand:
    """22 keypoints on a flat 'palm' (z = 0 plane, metres); keypoint TIP swings about PIVOT.

    Global rotation pose[:3] about the origin, then translation; finger joint pose[3:6] rotates
    the tip about the pivot. Twist axis of that joint: the pivot->tip bone (+x).
    """

    def __init__(self):
        g = np.stack(np.meshgrid(np.linspace(-0.03, 0.03, 11), [0.0, 0.02]), -1).reshape(-1, 2)
        base = np.zeros((22, 3))
        base[:, :2] = g
        base[PIVOT] = [0.0, -0.02, 0.0]
        base[TIP] = [0.02, -0.02, 0.0]
        self.base = torch.as_tensor(base)
        self.twist_axes = torch.zeros(15, 3)
        self.twist_axes[:, 0] = 1.0
        self.vertex_taxel = None

    def limit_loss(self, pose):
        """Anatomical limits of the toy: every component within +-1 rad."""
        return ((pose[:, 3:].abs() - 1.0).clamp_min(0) ** 2).sum(-1)

    def __call__(self, pose, trans, vertices=False):
        B = pose.shape[0]
        base = self.base.to(pose.dtype).expand(B, 22, 3)
        rf = rodrigues(pose[:, 3:6])
        tip = ((base[:, TIP] - base[:, PIVOT])[:, None] @ rf.transpose(1, 2))[:, 0] + base[:, PIVOT]
        local = torch.cat([base[:, :TIP], tip[:, None], base[:, TIP + 1:]], 1)
        out = local @ rodrigues(pose[:, :3]).transpose(1, 2) + trans[:, None]
        return HandPoints(out, out if vertices else None)


def dense_box(size=(0.12, 0.12, 0.04), centre=(0.0, 0.0, -0.02), subdiv=6):
    """Closed box mesh with ~size/2^subdiv vertex spacing; top face at z = centre_z + size_z/2."""
    import open3d as o3d

    m = o3d.geometry.TriangleMesh.create_box(*size).subdivide_midpoint(subdiv)
    v = np.asarray(m.vertices) - np.asarray(size) / 2 + np.asarray(centre)
    return v, np.asarray(m.triangles)


def region_force(region: int, value: float, frames: int = 1) -> np.ndarray:
    """(frames, 24, 48) tactile arrays with ``value`` on every taxel of one region."""
    from drivers.glove_layout import default_layout

    lay = default_layout()
    vals = np.where(lay.region == region, value, 0.0)
    return np.repeat(lay.scatter(vals)[None], frames, 0)
