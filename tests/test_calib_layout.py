"""The glove layout bound to the hand model (calib/layout.py): taxels and region keypoints K_j
follow the pose, K_j sit on the skin, taxels keep their documented offset outside it, the
layout scales with the hand size, any frame via a 4x4 transform, M_j honours the mask."""
from __future__ import annotations

import numpy as np
import pytest

from calib.layout import HandLayout, frame_region_forces, transform_points
from drivers.glove_convert import default_calibration
from drivers.glove_layout import REGION_NAMES, default_layout

import torch  # noqa: E402

LAYOUT = default_layout()


@pytest.fixture(scope="module")
def hl():
    return HandLayout()


def poses():
    """Rest; index finger flexed at all three joints; a fist-like grasp with a wrist turn."""
    rest = np.zeros(48)
    flex = np.zeros((16, 3))
    flex[1:4, 2] = [0.6, 0.8, 0.5]                 # index MCP/PIP/DIP about z (curl to palm)
    grasp = np.zeros((16, 3))
    grasp[0] = [0.3, -0.4, 0.2]
    for j in (1, 4, 7, 10):
        grasp[j:j + 3, 2] = [0.5, 0.7, 0.4]
    grasp[13:16] = [[0.2, 0.3, 0.3], [0.0, 0.0, 0.4], [0.0, 0.0, 0.3]]
    return np.stack([rest, flex.ravel(), grasp.ravel()])


def test_keypoints_move_with_pose_and_sit_on_the_skin(hl):
    from recon.geometry import nearest_surface_distance

    P = poses()
    trans = np.array([[0, 0, 0], [0, 0, 0], [0.1, -0.05, 0.3]])
    lp = hl.pose(P, trans)
    verts, faces = hl.mesh(P, trans)
    assert lp.taxels.shape == (3, 456, 3) and lp.keypoints.shape == (3, 22, 3)
    rest_gap = None
    for b in range(3):
        d_kp = nearest_surface_distance(lp.keypoints[b], verts[b], faces)
        assert d_kp.max() < 0.0005, (b, d_kp.max())
        d_tax = nearest_surface_distance(lp.taxels[b], verts[b], faces)
        assert d_tax.max() < 0.0055                 # taxels sit 0-5 mm outside the skin ...
        if rest_gap is None:
            rest_gap = d_tax
        else:
            # ... and keep that offset under any pose: the binding preserves it relative to its
            # skin triangle; only where the bent skin folds towards a taxel (creases at the
            # joints) does another part of the skin come nearer.
            assert np.all(d_tax <= rest_gap + 0.0005)
            assert np.median(np.abs(d_tax - rest_gap)) < 0.0001
    # Flexing the index finger moves its keypoints (distal most) and leaves the palm's alone.
    move = np.linalg.norm(lp.keypoints[1] - lp.keypoints[0], axis=1)
    idx = [REGION_NAMES.index(f"index_finger{i}") for i in (1, 2, 3)]
    assert move[idx[2]] > 0.02 and move[idx[2]] > move[idx[1]] > move[idx[0]] * 0.9
    palm = [j for j, n in enumerate(REGION_NAMES) if n.startswith(("palm", "thumb", "middle",
                                                                    "ring", "little"))]
    assert move[palm].max() < 0.001          # (skinning weights reach a little past the MCP)
    # Each K_j is the centre of its region's taxels brought onto the skin: within ~1.5 mm of
    # the hand model's anchor mean, and near the centre of the region's taxels.
    for b in range(3):
        assert np.linalg.norm(lp.keypoints[b] - lp.keypoints_mean[b], axis=1).max() < 0.0015
        centre = np.stack([lp.taxels[b][LAYOUT.region == j].mean(0) for j in range(22)])
        assert np.linalg.norm(centre - lp.keypoints[b], axis=1).max() < 0.008


def test_any_frame_via_transform(hl):
    P = poses()[1:2]
    a = np.radians(30)
    T = np.eye(4)
    T[:3, :3] = [[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]
    T[:3, 3] = [0.2, -0.1, 0.7]
    base = hl.pose(P)
    cam = hl.pose(P, T=T)
    np.testing.assert_allclose(cam.keypoints, transform_points(base.keypoints, T), atol=1e-9)
    np.testing.assert_allclose(cam.taxels, base.taxels @ T[:3, :3].T + T[:3, 3], atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(cam.normals, axis=-1), 1.0, atol=1e-5)
    with pytest.raises(ValueError):
        transform_points(base.taxels, np.eye(3))


def test_layout_scales_with_hand_size(hl):
    base_len = hl.rest_hand_length()
    big = HandLayout(hl.model, hand_length_m=base_len * 1.1)
    assert big.rest_hand_length() == pytest.approx(base_len * 1.1, abs=0.001)
    P = np.zeros((1, 48))
    a, b = hl.pose(P), big.pose(P)
    # the whole layout scales about the wrist (origin) by the same factor
    ratio = np.linalg.norm(b.keypoints[0], axis=1) / np.linalg.norm(a.keypoints[0], axis=1)
    np.testing.assert_allclose(ratio, 1.1, rtol=0.01)
    with pytest.raises(ValueError, match="implausible"):
        HandLayout(hl.model, hand_length_m=2.0)


def test_region_forces_honour_the_mask():
    cal = default_calibration()
    F = np.zeros((24, 48))
    j = REGION_NAMES.index("index_finger3")
    cells = LAYOUT.cells[LAYOUT.region_taxels("index_finger3")]
    F[cells[:, 0], cells[:, 1]] = 2.0
    raw = cal.raw_from_force(F)
    M = frame_region_forces(cal, raw)
    assert M.shape == (22,) and M[j] == pytest.approx(2.0, rel=0.02)
    assert np.delete(M, j).max() < 0.01      # (ADC quantisation of the zero-force level)
    # a stuck taxel reading full scale would dominate the region mean unless masked
    raw2 = raw.copy()
    raw2[cells[0, 0], cells[0, 1]] = 4095
    assert frame_region_forces(cal, raw2)[j] > 2.5
    cal.mask = np.zeros((24, 48), bool)
    cal.mask[cells[0, 0], cells[0, 1]] = True
    assert frame_region_forces(cal, raw2)[j] == pytest.approx(2.0, rel=0.02)
    cal.mask[cells[:, 0], cells[:, 1]] = True          # whole region masked: 0, not NaN
    assert frame_region_forces(cal, raw2)[j] == 0.0
    # batched frames
    assert frame_region_forces(cal, np.stack([raw, raw2])).shape == (2, 22)
