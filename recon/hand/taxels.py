"""The glove's taxels bound to the posed hand mesh: for any pose and hand size, the 456 taxel
positions and the 22 region keypoints K_j in any frame (docs/hand-model.md).

The binding itself (each taxel anchored to a triangle of the hand model's rest skin by
barycentric coordinates, plus its offset from the skin in the triangle's frame) is built into
the hand model (recon.hand.model); this module is the layout-level view of it:
- K_j: the centre of region j's taxels *on the hand surface*: the mean of the region's taxel
  anchors (what the hand model returns as ``region_keypoints``; on a curved finger segment that
  mean lies up to ~1.3 mm inside the skin) projected onto the rest skin and bound to that
  triangle by barycentric coordinates, so it stays exactly on the skin under any pose and size;
- taxels: anchor + the layout's own offset (the glove's taxels sit 0-5 mm outside the skin),
  which the binding keeps under any pose;
- hand size: the built-in model scales about the wrist with beta[0] (1 + 0.04 beta[0]);
  ``HandLayout(hand_length_m=...)`` picks the beta[0] that gives the user's hand length
  (wrist joint to middle fingertip, flat hand).
Frames: the model's positions are in the world frame the pose lives in (reconstruction works
in world = table coordinates, calib.extrinsics); ``T`` (4, 4) maps them to any other frame,
e.g. ``Extrinsics.T_camera_world`` for the camera frame. Metres throughout.

The glove-only side (the 2-D layout and region table, drivers.glove_layout; region forces M_j
from raw frames through a calibration, calib.layout) stays with the glove.
torch is imported only when a hand model is loaded (importing recon.hand must stay cheap).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calib.layout import frame_region_forces
from drivers.errors import CalibrationError
from drivers.glove_convert import GloveCalibration
from drivers.glove_layout import GloveLayout, default_layout
from recon.geometry import closest_points

SIZE_PER_BETA0 = 0.04
"""Built-in hand model: the hand scales about the wrist by 1 + 0.04 * beta[0]."""
MIDDLE_TIP = 18     # MANO keypoint order: 16 joints + tips (thumb 16, index 17, middle 18, ...)


@dataclass
class LayoutPose:
    """Posed layout (numpy float64, metres, in the requested frame).

    taxels: (B, N_TAXELS, 3) layout order; keypoints: (B, N_REGIONS, 3) K_j in REGION_NAMES
    order, on the skin; keypoints_mean: (B, N_REGIONS, 3) the hand model's anchor means
    (slightly inside the skin); normals: (B, N_TAXELS, 3) outward skin normal under each taxel
    (rotated into the frame). N_TAXELS = the layout's taxel count (456), N_REGIONS = 22."""

    taxels: np.ndarray
    keypoints: np.ndarray
    keypoints_mean: np.ndarray
    normals: np.ndarray | None = None


def transform_points(points: np.ndarray, T: np.ndarray | None) -> np.ndarray:
    """Apply a 4x4 rigid transform to (..., 3) points (None = identity)."""
    p = np.asarray(points, dtype=np.float64)
    if T is None:
        return p
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"transform must be 4x4, got {T.shape}")
    return p @ T[:3, :3].T + T[:3, 3]


class HandLayout:
    """The glove layout on a hand model of a given size.

    model: a recon.hand HandModel (default: ``recon.hand.load("vitam-hand")``);
    shape: (10,) betas; or hand_length_m: the user's hand length (wrist to middle fingertip,
    metres), converted to beta[0] (built-in model only).
    """

    def __init__(self, model=None, layout: GloveLayout | None = None, shape=None,
                 hand_length_m: float | None = None) -> None:
        if model is None:
            from . import load   # lazy: loading the model imports torch

            model = load("vitam-hand")
        self.model = model
        self.layout = layout or default_layout()
        if tuple(model.region_names) != tuple(self.layout.region_names):
            raise CalibrationError("the hand model's regions do not match the glove layout's")
        if int(model.n_taxels) != self.layout.n_taxels:
            raise CalibrationError(f"the hand model binds {model.n_taxels} taxels, the glove "
                                   f"layout has {self.layout.n_taxels}")
        betas = np.zeros(10) if shape is None else np.asarray(shape, dtype=np.float64).ravel()
        betas = np.pad(betas, (0, max(0, 10 - betas.size)))[:10]
        if hand_length_m is not None:
            if shape is not None:
                raise ValueError("give shape or hand_length_m, not both")
            betas[0] = self.beta0_for_length(hand_length_m)
        self.shape = betas
        self._bind_keypoints()

    def _bind_keypoints(self) -> None:
        """Bind each K_j to the rest skin: project the model's anchor mean onto the template
        mesh (beta = 0, theta = 0) and keep (triangle, barycentric weights)."""
        import torch

        with torch.no_grad():
            rest = self.model.forward(torch.zeros(1, 48, dtype=self.model.dtype))
        v = rest.vertices[0].double().cpu().numpy()
        kp = rest.region_keypoints[0].double().cpu().numpy()
        faces = np.asarray(self.model.faces, dtype=np.int64)
        cp = closest_points(kp, v, faces)
        self.kp_corners = faces[cp["tri"]]                  # (N_REGIONS, 3) vertex indices
        self.kp_bary = cp["bary"]                           # (N_REGIONS, 3)
        self.kp_rest_depth = cp["distance"]                 # how far inside the mean was (m)

    # ---- size ------------------------------------------------------------------------------
    def rest_hand_length(self, shape=None) -> float:
        """Wrist joint to middle fingertip of the flat hand (m) for ``shape`` (default: ours)."""
        import torch

        betas = self.shape if shape is None else np.asarray(shape, dtype=np.float64)
        out = self.model.forward(torch.zeros(1, 48), shape=torch.as_tensor(betas[None]),
                                 with_mesh=False)
        j = out.joints[0].detach().cpu().double().numpy()
        return float(np.linalg.norm(j[MIDDLE_TIP] - j[0]))

    def beta0_for_length(self, hand_length_m: float) -> float:
        """beta[0] giving a flat-hand length of ``hand_length_m`` (built-in model: linear)."""
        if not 0.08 <= hand_length_m <= 0.35:
            raise ValueError(f"hand length {hand_length_m} m is implausible (0.08-0.35 m)")
        base = self.rest_hand_length(np.zeros(10))
        return (hand_length_m / base - 1.0) / SIZE_PER_BETA0

    # ---- posing ----------------------------------------------------------------------------
    def _forward(self, pose, trans):
        """The model posed with this layout's hand shape (no gradients), mesh included."""
        import torch

        pose_t = torch.as_tensor(np.asarray(pose, dtype=np.float64), dtype=self.model.dtype)
        if pose_t.dim() == 1:
            pose_t = pose_t[None]
        B = pose_t.shape[0]
        shape = torch.as_tensor(np.broadcast_to(self.shape, (B, 10)).copy(), dtype=self.model.dtype)
        tr = None if trans is None else torch.as_tensor(np.asarray(trans, dtype=np.float64),
                                                        dtype=self.model.dtype).reshape(B, 3)
        with torch.no_grad():
            return self.model.forward(pose_t, tr, shape, with_mesh=True)

    def pose(self, pose, trans=None, T: np.ndarray | None = None) -> LayoutPose:
        """Taxels and K_j for pose (B, 48) axis-angle (MANO order) and trans (B, 3) m, mapped
        by the 4x4 ``T`` (model/world -> target frame; None = stay in the model's frame)."""
        out = self._forward(pose, trans)
        tax = out.taxels.double().cpu().numpy()
        kp_mean = out.region_keypoints.double().cpu().numpy()
        v = out.vertices.double().cpu().numpy()
        kp = np.einsum("rk,brkc->brc", self.kp_bary, v[:, self.kp_corners])
        nrm = None if out.taxel_normals is None else out.taxel_normals.double().cpu().numpy()
        if T is not None:
            tax, kp, kp_mean = (transform_points(x, T) for x in (tax, kp, kp_mean))
            if nrm is not None:
                nrm = nrm @ np.asarray(T, dtype=np.float64)[:3, :3].T
        return LayoutPose(tax, kp, kp_mean, nrm)

    def mesh(self, pose, trans=None, T: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(vertices (B, V, 3), faces (F, 3)) of the posed skin in the same frame as ``pose``."""
        v = self._forward(pose, trans).vertices.double().cpu().numpy()
        return transform_points(v, T), np.asarray(self.model.faces)

    # ---- forces ------------------------------------------------------------------------------
    def region_forces(self, calib: GloveCalibration, raw: np.ndarray) -> np.ndarray:
        """M_j (..., N_REGIONS) from raw glove frames, honouring the calibration's mask."""
        return frame_region_forces(calib, raw, self.layout)

    def active_regions(self, M: np.ndarray, threshold: float) -> np.ndarray:
        """(..., N_REGIONS) bool: regions whose force is above ``threshold`` (calibration
        units)."""
        return np.asarray(M) > threshold
