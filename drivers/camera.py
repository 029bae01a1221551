"""Frame types shared by every depth source (OAK camera, replay of sessions and HOT data).

Frames: ``DepthFrame`` (a depth image with its intrinsics) or ``PointFrame`` (a point cloud, as
replayed HOT data provides). Both carry a host timestamp (time.monotonic_ns() domain, the same
clock as glove frames), a device timestamp (ns, device clock; equal to the host time for
sources without one) and a sequence number (device-assigned where available, so gaps reveal
drops).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of a depth image, pixels. Camera frame: x right, y down, z forward (m)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @property
    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_matrix(cls, K, width: int, height: int) -> "Intrinsics":
        K = np.asarray(K, dtype=np.float64)
        return cls(int(width), int(height), float(K[0, 0]), float(K[1, 1]), float(K[0, 2]),
                   float(K[1, 2]))

    def scaled(self, width: int, height: int) -> "Intrinsics":
        """Intrinsics of the same view resampled to width x height (pixel centres at integers,
        so a principal point c maps to (c + 0.5) * s - 0.5)."""
        sx, sy = width / self.width, height / self.height
        return Intrinsics(width, height, self.fx * sx, self.fy * sy,
                          (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5)


@dataclass(frozen=True)
class DepthFrame:
    """depth: (H, W) uint16 millimetres, 0 = no measurement. color (optional): the colour
    image of the same instant, with ``color_intrinsics`` / ``color_distortion`` of the colour
    camera itself (not the depth intrinsics rescaled; None where the source has none)."""

    depth: np.ndarray
    intrinsics: Intrinsics
    t_host_ns: int
    t_device_ns: int
    seq: int
    color: np.ndarray | None = None   # optional (H', W', 3) uint8 BGR
    # the colour camera's own intrinsics (at the colour image's size) and distortion
    # coefficients (OpenCV order: k1, k2, p1, p2, k3, ...), when the source knows them
    color_intrinsics: Intrinsics | None = None
    color_distortion: np.ndarray | None = None


@dataclass(frozen=True)
class PointFrame:
    """points: (N, 3) float32, metres, camera frame unless ``frame`` says otherwise."""

    points: np.ndarray
    t_host_ns: int
    t_device_ns: int
    seq: int
    frame: str = "camera"


CameraFrame = DepthFrame | PointFrame
