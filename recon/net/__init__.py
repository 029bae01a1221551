"""The visual-tactile tracking network of ViTaM-D (issue 16; docs/network.md).

One module per part of the paper's net (section 3):

- ``config``         ``NetConfig`` (the ``paper`` and ``cpu`` presets, loss weights)
- ``pointnet2``      PointNet++ set abstraction + feature propagation, FPS / kNN (torch & numpy)
- ``flow``           local (kNN) matching flow module, FlowNet3D-style
- ``fusion``         self- and cross-attention fusion over points
- ``object_decoder`` tri-plane scatter, 2-D U-Net, MLP -> SDF; ``extract_mesh`` (marching cubes)
- ``hand_decoder``   per-point keypoint voting J = O_t + P^T T
- ``ik``             inverse kinematics from 21 keypoints to the built-in hand's pose
- ``contact``        contact constraint loss (SDF at taxels) and a PointNet contact classifier
- ``model``          ``TrackingNet`` and its losses; ``checkpoint`` safetensors + JSON header
- ``data``, ``train`` HOT-layout frame pairs with augmentation; the seeded, resumable loop
- ``tracker``        ``Tracker`` (per-frame inference with the feature cache), ``load``
- ``evaluate``, ``error_model``  metrics of ``capture eval net``; the L_o prior of the net

    tracker = recon.net.load()       # the shipped cpu checkpoint (or load(path))

Importing ``recon.net`` does not import torch; the submodules do.
"""
from __future__ import annotations


def load(path=None, **kw):
    """A ``Tracker`` over the checkpoint at ``path`` (default: the shipped cpu checkpoint,
    ``recon/net/data/vitam-net-cpu.safetensors``); keyword arguments go to ``Tracker``."""
    from .tracker import load as _load
    return _load(path, **kw)
