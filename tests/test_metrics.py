"""recon.metrics on hand-made cases with known answers (boxes, spheres, placed hands, masks)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from recon import metrics as M


def _box(size=(0.1, 0.06, 0.04), centre=(0.0, 0.0, 0.0)):
    import open3d as o3d

    m = o3d.geometry.TriangleMesh.create_box(*size)
    v = np.asarray(m.vertices) - np.asarray(size) / 2 + np.asarray(centre)
    return v, np.asarray(m.triangles)


def _sphere(r, centre=(0.0, 0.0, 0.0), res=60):
    import open3d as o3d

    m = o3d.geometry.TriangleMesh.create_sphere(radius=r, resolution=res)
    return np.asarray(m.vertices) + np.asarray(centre), np.asarray(m.triangles)


def test_mpjpe_known_offsets():
    rng = np.random.default_rng(0)
    gt = rng.normal(size=(3, 21, 3)) * 0.05
    off = np.array([[0.005, 0, 0], [0, 0.003, 0.004], [0, 0, 0]])
    pred = gt + off[:, None, :]
    assert np.allclose(M.mpjpe_mm(pred, gt), [5.0, 5.0, 0.0])
    # one joint 21 mm off, the rest exact: mean 1 mm
    p2 = gt.copy()
    p2[0, 7, 2] += 0.021
    assert M.mpjpe_mm(p2, gt)[0] == pytest.approx(1.0)
    with pytest.raises(ValueError):
        M.mpjpe_mm(gt[:, :20], gt)


def test_signed_distance_box_sign_and_value():
    q = M.MeshQuery(*_box())
    sd = q.signed_distance(np.array([[0, 0, 0], [0.06, 0, 0], [0.0, 0.0, 0.015]]))
    assert sd[0] == pytest.approx(-0.02, abs=1e-6)   # centre: 20 mm below the z faces
    assert sd[1] == pytest.approx(0.01, abs=1e-6)
    assert sd[2] == pytest.approx(-0.005, abs=1e-6)


def test_pd_hand_at_known_penetration():
    """A 'hand' of vertices above a box face, one finger pushed 4 mm into it."""
    q = M.MeshQuery(*_box())
    xs, ys = np.meshgrid(np.linspace(-0.02, 0.02, 10), np.linspace(-0.01, 0.01, 8))
    hand = np.stack([xs.ravel(), ys.ravel(), np.full(xs.size, 0.02 + 0.002)], 1)  # 2 mm above
    frames = np.stack([hand, hand.copy()])
    frames[1, :5, 2] = 0.02 - 0.004   # 4 mm deep
    frames[1, 5:8, 2] = 0.02 - 0.001
    pd = M.penetration_depth_mm(M.hand_signed_distance(frames, q))
    assert pd[0] == 0.0
    assert pd[1] == pytest.approx(4.0, abs=1e-3)


def test_pd_sphere_centre_is_radius():
    q = M.MeshQuery(*_sphere(0.03, res=80))
    pd = M.penetration_depth_mm(M.hand_signed_distance(np.zeros((1, 1, 3)), q))
    assert pd[0] == pytest.approx(30.0, abs=0.1)


def test_contact_masks_identical_disjoint_partial():
    a = np.zeros((3, 10), bool)
    b = np.zeros((3, 10), bool)
    a[0, :4] = b[0, :4] = True            # identical
    a[1, :3], b[1, 5:8] = True, True      # disjoint
    a[2, :4], b[2, 2:6] = True, True      # 2 shared of 6
    assert np.allclose(M.contact_iou_pct(a, b), [100.0, 0.0, 100 * 2 / 6])
    # frames without ground-truth contact are left out of the mean
    a2 = np.concatenate([a, np.ones((1, 10), bool)])
    b2 = np.concatenate([b, np.zeros((1, 10), bool)])
    assert M.mean_ciou_pct(a2, b2) == pytest.approx((100 + 0 + 100 / 3) / 3)


def test_contact_mask_threshold_and_inside():
    sd = np.array([[-0.01, 0.0, 0.0029, 0.0031, 0.05]])
    assert M.contact_mask(sd).tolist() == [[True, True, True, False, False]]


def test_hand_metrics_placed_hand_against_box():
    q = M.MeshQuery(*_box())
    xs = np.linspace(-0.03, 0.03, 30)
    gt = np.stack([xs, np.zeros(30), np.full(30, 0.021)], 1)[None]   # 1 mm above: all contact
    pred = gt.copy()
    pred[0, :10, 2] = 0.018                                           # 2 mm inside
    pred[0, 20:, 2] = 0.030                                           # lifted 9 mm: no contact
    joints = np.zeros((1, 21, 3))
    res = M.hand_metrics(joints + 0.001, joints, pred, gt, [q])
    assert res.mpjpe_mm == pytest.approx(math.sqrt(3))
    assert res.pd_mm == pytest.approx(2.0, abs=1e-3)
    assert res.ciou_pct == pytest.approx(100 * 20 / 30)


def test_object_iou_box_shift_and_sphere_in_cube():
    a = M.MeshQuery(*_box((0.04, 0.04, 0.04)))
    b = M.MeshQuery(*_box((0.04, 0.04, 0.04), centre=(0.02, 0, 0)))   # half overlap
    assert M.object_iou_pct(a, b) == pytest.approx(100 / 3, abs=0.7)
    assert M.object_iou_pct(a, a) == pytest.approx(100.0)
    s = M.MeshQuery(*_sphere(0.02, res=80))
    assert M.object_iou_pct(s, a) == pytest.approx(100 * math.pi / 6, abs=1.0)
    with pytest.raises(ValueError):
        M.object_iou_pct(a, b, n_samples=1000)


def test_object_at_contact_sign_and_size():
    """A patch of hand vertices resting on a 3 cm ball: a prediction 5 mm too large reaches past
    the contact (-5 mm), one 4 mm too small falls short (+4 mm), the true ball gives ~0; no
    vertex in contact gives NaN."""
    gt = M.MeshQuery(*_sphere(0.03, res=80))
    rng = np.random.default_rng(0)
    d = rng.normal(size=(200, 3)) * [0.2, 0.2, 1.0] + [0, 0, 5.0]
    touch = 0.0301 * d / np.linalg.norm(d, axis=1, keepdims=True)      # 0.1 mm off the surface
    hand = np.vstack([touch, touch * 3.0])                               # and some far away
    assert M.object_sdf_at_contact_mm(M.MeshQuery(*_sphere(0.035, res=80)), gt, hand) \
        == pytest.approx(-4.9, abs=0.2)
    assert M.object_sdf_at_contact_mm(M.MeshQuery(*_sphere(0.026, res=80)), gt, hand) \
        == pytest.approx(4.1, abs=0.2)
    assert abs(M.object_sdf_at_contact_mm(gt, gt, hand)) < 0.3
    assert math.isnan(M.object_sdf_at_contact_mm(gt, gt, touch * 3.0))


def test_chamfer_concentric_spheres():
    a = M.MeshQuery(*_sphere(0.05, res=80))
    b = M.MeshQuery(*_sphere(0.06, res=80))
    # 10 mm each way, plus the sampling density's small NN bias
    assert M.chamfer_mm(a, b) == pytest.approx(20.0, abs=0.6)
    # identical surfaces: only the sampling bias, about the mean sample spacing (1.8 mm here)
    assert M.chamfer_mm(a, a) < 2.5
    with pytest.raises(ValueError):
        M.chamfer_mm(a, b, n_samples=100)
