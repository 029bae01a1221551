"""The glove layout bound to the hand model (recon/hand/taxels.py): taxels and region
keypoints K_j follow the pose, K_j sit on the skin, taxels keep their documented offset outside
it, the layout scales with the hand size, any frame via a 4x4 transform."""
from __future__ import annotations

import numpy as np
import pytest

from drivers.glove_layout import N_REGIONS, REGION_NAMES, default_layout
from recon.hand.taxels import HandLayout, transform_points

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
    assert lp.taxels.shape == (3, LAYOUT.n_taxels, 3) and lp.keypoints.shape == (3, N_REGIONS, 3)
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
        centre = np.stack([lp.taxels[b][LAYOUT.region == j].mean(0) for j in range(N_REGIONS)])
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


def test_a_model_that_does_not_bind_this_glove_is_refused(hl):
    from types import SimpleNamespace

    from drivers.errors import CalibrationError

    wrong_regions = SimpleNamespace(region_names=tuple(reversed(REGION_NAMES)),
                                    n_taxels=LAYOUT.n_taxels)
    with pytest.raises(CalibrationError, match="regions"):
        HandLayout(wrong_regions)
    wrong_count = SimpleNamespace(region_names=REGION_NAMES, n_taxels=LAYOUT.n_taxels - 1)
    with pytest.raises(CalibrationError, match="taxels"):
        HandLayout(wrong_count)
    with pytest.raises(ValueError, match="not both"):
        HandLayout(hl.model, shape=np.zeros(10), hand_length_m=0.19)
