"""recon.cloud_fit: the data term's gradient, the object's points left out, a perturbed hand
pulled back onto a cloud of its own surface, points far from the starting hand never counting,
a barely seen hand kept as it started, the settings' validation, and the cloud fit as the
reconstruction's first refinement step."""
from __future__ import annotations

import numpy as np
import pytest

from recon.cloud_fit import CloudFitConfig, energy_grad, fit_to_cloud, hand_points, subsample


@pytest.fixture(scope="module")
def hand():
    from recon.force_hand import HotHandForward
    return HotHandForward.load(convention="model")


def _pose(rng, scale=0.25):
    p = np.zeros(48)
    p[:3] = [0.3, -0.2, 0.1]
    p[3:] = rng.uniform(0, scale, 45)
    return p


def test_the_data_term_gradient_matches_central_differences():
    rng = np.random.default_rng(0)
    v = rng.normal(0, 0.03, (40, 3))
    pts = v[rng.integers(0, 40, 100)] + rng.normal(0, 0.01, (100, 3))
    nn = np.array([np.argmin(((v - p) ** 2).sum(1)) for p in pts])
    e, g = energy_grad(v, pts, nn, 0.01)
    assert 0 < e < 1
    h = 1e-7
    for k, c in [(0, 0), (7, 1), (23, 2), (39, 0)]:
        vp, vm = v.copy(), v.copy()
        vp[k, c] += h
        vm[k, c] -= h
        num = (energy_grad(vp, pts, nn, 0.01)[0] - energy_grad(vm, pts, nn, 0.01)[0]) / (2 * h)
        assert g[k, c] == pytest.approx(num, rel=1e-5, abs=1e-9)
    assert energy_grad(v, np.zeros((0, 3)), np.zeros(0, int), 0.01)[0] == 0.0


def test_points_on_or_inside_the_object_are_left_out():
    verts, faces = _sphere(0.05)
    pts = np.array([[0, 0, 0], [0.051, 0, 0], [0.06, 0, 0], [0, 0.1, 0]], np.float64)
    kept = hand_points(pts, verts, faces, 0.004)
    assert len(kept) == 2 and np.allclose(kept, pts[2:])
    assert len(hand_points(pts, None, None, 0.004)) == 4
    big = np.random.default_rng(1).normal(size=(5000, 3))
    big[0] = np.nan
    s = subsample(big, 100)
    assert s.shape == (100, 3) and np.isfinite(s).all()
    assert np.array_equal(s, subsample(big, 100))            # deterministic


def _sphere(r):
    import open3d as o3d
    m = o3d.geometry.TriangleMesh.create_sphere(radius=r, resolution=20)
    return np.asarray(m.vertices), np.asarray(m.triangles)


def test_a_perturbed_hand_is_pulled_back_onto_a_cloud_of_its_surface(hand):
    """The cloud: the true hand's skin (every vertex, plus 1 mm noise) and points of another
    surface 10 cm away; the start: 1 - 1.2 cm and ~0.1 rad off. The fit more than halves the
    joints' error; batched equals frame by frame; disabled, it returns the start."""
    rng = np.random.default_rng(3)
    poses = np.stack([_pose(rng) for _ in range(2)])
    trans = np.array([[0.0, 0.0, 0.4], [0.05, -0.02, 0.45]])
    j_true, v_true = hand.posed(poses, trans)
    clouds = [np.concatenate([v + rng.normal(0, 0.001, v.shape),
                              v.mean(0) + [0.1, 0, 0] + rng.normal(0, 0.01, (300, 3))])
              for v in v_true]
    p0 = poses.copy()
    p0[:, :3] += rng.normal(0, 0.1, (2, 3))
    p0[:, 3:] += rng.normal(0, 0.08, (2, 45))
    t0 = trans + np.array([[0.012, 0.0, 0.0], [0.0, -0.01, 0.006]])
    err = lambda p, t: 1e3 * np.linalg.norm(hand.joints(p, t) - j_true, axis=-1).mean(1)   # noqa: E731
    before = err(p0, t0)
    cfg = CloudFitConfig(iterations=80)
    r = fit_to_cloud(hand, p0, t0, clouds, None, cfg)
    after = err(r.pose, r.trans)
    # measured: 17.5 -> 8.5 and 8.1 -> 2.0 mm
    assert (before > 7).all() and (after < 0.6 * before).all() and (after < 10).all(), (before, after)
    assert (r.points > 0).all() and r.ms_per_frame > 0
    one = fit_to_cloud(hand, p0[1:], t0[1:], clouds[1:], None, cfg)
    assert np.allclose(one.pose, r.pose[1:], atol=1e-9) and np.allclose(one.trans, r.trans[1:], atol=1e-12)
    off = fit_to_cloud(hand, p0, t0, clouds, None, CloudFitConfig(enabled=False))
    assert np.array_equal(off.pose, p0) and np.array_equal(off.trans, t0)


def _offset_hand(hand, seed=5):
    """A true hand, its skin as a cloud (1 mm noise) and a start 12 mm off along +x."""
    rng = np.random.default_rng(seed)
    pose = _pose(rng)[None]
    trans = np.array([[0.0, 0.0, 0.4]])
    _, v = hand.posed(pose, trans)
    skin = v[0] + rng.normal(0, 0.001, v[0].shape)
    return pose, trans, skin, trans + [0.012, 0.0, 0.0]


def test_points_beyond_the_gate_of_the_starting_hand_never_count(hand):
    """Points 31 - 40 mm from the starting hand lie on the side the fit moves it towards: once
    the hand has moved they would be within the gate, but the pool is fixed at the start, so
    the fit equals the fit without them (every point kept: max_points above the cloud's size)."""
    pose, trans, skin, t0 = _offset_hand(hand)
    _, v0 = hand.posed(pose, t0)
    from scipy.spatial import cKDTree
    rng = np.random.default_rng(6)
    side = v0[0][np.argsort(v0[0][:, 0])[:200]]                 # the start's -x side
    far = side + [-0.036, 0.0, 0.0] + rng.normal(0, 0.002, side.shape)
    d = cKDTree(v0[0]).query(far)[0]
    far = far[(d > 0.031) & (d < 0.04)]
    assert len(far) > 50
    cfg = CloudFitConfig(iterations=40, max_points=10_000)
    with_far = fit_to_cloud(hand, pose, t0, [np.concatenate([skin, far])], None, cfg)
    without = fit_to_cloud(hand, pose, t0, [skin], None, cfg)
    assert np.array_equal(with_far.pose, without.pose) and np.array_equal(with_far.trans, without.trans)
    assert with_far.points[0] == without.points[0] > 0
    # and the fit does move the hand towards them (so they would have come within the gate)
    assert without.trans[0, 0] < t0[0, 0] - 0.006


def test_a_hand_the_camera_barely_sees_keeps_its_start(hand):
    """Fewer than min_points hand points near the start (the object hides the hand; what lies
    near it is the object's, which the predicted mesh missed): the start is returned."""
    pose, trans, skin, t0 = _offset_hand(hand)
    few = skin[np.random.default_rng(7).choice(len(skin), 150, replace=False)]
    kept = fit_to_cloud(hand, pose, t0, [few], None, CloudFitConfig(iterations=20))
    assert np.array_equal(kept.pose, pose) and np.array_equal(kept.trans, t0) and kept.points[0] == 0
    fitted = fit_to_cloud(hand, pose, t0, [few], None, CloudFitConfig(iterations=20, min_points=100))
    assert not np.array_equal(fitted.trans, t0) and fitted.points[0] > 0


def test_settings_are_validated():
    for bad in ({"iterations": -1}, {"gate_m": 0.0}, {"scale_m": float("inf")},
                {"prior_weight": -1.0}, {"vertex_stride": 0}, {"max_points": 1.5},
                {"min_points": -1}):
        with pytest.raises(ValueError, match="cloud fit"):
            CloudFitConfig(**bad)
    from recon.reconstruct import ReconstructConfig
    with pytest.raises(ValueError, match="unknown cloud_fit"):
        ReconstructConfig(cloud_fit={"gate": 0.1})
    cfg = ReconstructConfig(cloud_fit={"iterations": 20})
    assert cfg.cloud_fit_config().iterations == 20
    assert ReconstructConfig.from_dict(cfg.to_dict()).cloud_fit == {"iterations": 20}
