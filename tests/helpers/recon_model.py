"""A tiny random-init tracking-net checkpoint for reconstruction tests (no trained weights
needed: the pipeline's plumbing, files and resumption do not depend on what the net learned)."""
from __future__ import annotations

from pathlib import Path


def tiny_checkpoint(path: str | Path, seed: int = 0, grid: int = 8) -> Path:
    """Write a NetConfig.tiny() net with seeded random weights to ``path``; returns it."""
    import torch

    from recon.net.checkpoint import save_checkpoint
    from recon.net.config import NetConfig
    from recon.net.model import TrackingNet

    torch.manual_seed(seed)
    net = TrackingNet(NetConfig.tiny(grid=grid)).eval()
    return save_checkpoint(path, net, meta={"note": "random init (tests)", "seed": seed})
