"""Depth -> points against analytic scenes, each preparation step, and prepare_points."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.camera import Intrinsics
from drivers.pointcloud import (PointCloudConfig, crop_box, depth_to_points, farthest_point_sample,
                                fit_to_n, prepare_points, prepare_points_info,
                                statistical_outlier_mask, valid_pixel_indices, voxel_downsample)
from drivers.synthetic_depth import (Plane, Sphere, default_intrinsics, hand_scene, ray_grid,
                                     render_depth_m, render_depth_mm)

K640 = default_intrinsics(640, 400)
PLANE = Plane((0.1, -0.2, 1.0), 0.8)        # tilted plane, ~0.8 m away
SPHERE = Sphere((0.05, -0.02, 0.45), 0.06)  # 6 cm ball in front of it


def plane_dist(p, pl=PLANE):
    n = np.asarray(pl.normal)
    return np.abs(p.astype(np.float64) @ n - pl.d) / np.linalg.norm(n)


def sphere_dist(p, s=SPHERE):
    return np.abs(np.linalg.norm(p.astype(np.float64) - np.asarray(s.center), axis=1) - s.radius)


def surface_dist(p):
    return np.minimum(plane_dist(p), sphere_dist(p))


def fit_sphere(p):
    """Least-squares sphere: |p|^2 = 2 c.p + (r^2 - |c|^2)."""
    p = p.astype(np.float64)
    A = np.c_[2 * p, np.ones(len(p))]
    sol, *_ = np.linalg.lstsq(A, (p * p).sum(1), rcond=None)
    c = sol[:3]
    return c, float(np.sqrt(sol[3] + c @ c))


# ---- back-projection ---------------------------------------------------------------------------
def test_exact_depth_backprojects_onto_the_analytic_surfaces():
    z = render_depth_m(K640, [PLANE, SPHERE])
    pts = depth_to_points(z, K640, depth_scale_m=1.0)
    assert len(pts) == np.count_nonzero(z)
    # float32 storage limits this to ~1e-7 m; the criterion is 0.5 mm
    assert surface_dist(pts).max() < 1e-5
    # both surfaces are really seen
    assert (sphere_dist(pts) < 1e-5).sum() > 1000 and (plane_dist(pts) < 1e-5).sum() > 50000


def test_millimetre_depth_error_is_only_the_rounding():
    z = render_depth_m(K640, [PLANE, SPHERE])
    d = render_depth_mm(K640, [PLANE, SPHERE])
    pts = depth_to_points(d, K640)
    rays = ray_grid(K640).reshape(-1, 3)[np.flatnonzero(d)]
    exact = rays * z.reshape(-1)[np.flatnonzero(d), None]
    err = np.linalg.norm(pts - exact, axis=1)
    # |dz| <= 0.5 mm along each ray, so |dp| <= 0.5 mm * |ray|
    assert np.all(err <= 0.5e-3 * np.linalg.norm(rays, axis=1) + 1e-6)
    assert surface_dist(pts).mean() < 0.3e-3


def test_pixel_convention_centre_pixel_is_on_the_axis():
    intr = Intrinsics(5, 3, 10.0, 10.0, 2.0, 1.0)
    d = np.zeros((3, 5), np.uint16)
    d[1, 2] = 1000
    d[0, 4] = 500
    pts = depth_to_points(d, intr)
    np.testing.assert_allclose(pts, [[0.1, -0.05, 0.5], [0.0, 0.0, 1.0]], atol=1e-7)


def test_distance_band_and_pixel_budget():
    d = render_depth_mm(K640, [PLANE, SPHERE])
    pts = depth_to_points(d, K640, min_depth_m=0.3, max_depth_m=0.6)
    assert len(pts) and pts[:, 2].min() >= 0.3 and pts[:, 2].max() <= 0.6
    assert sphere_dist(pts).max() < 1e-3          # only the ball is that close
    idx = valid_pixel_indices(d, 0.0, 10.0, max_pixels=5000)
    assert 2500 < len(idx) <= 5000 and np.all(np.diff(idx) > 0)


def test_intrinsics_size_must_match_depth():
    with pytest.raises(ValueError, match="640x400"):
        depth_to_points(np.zeros((800, 1280), np.uint16), K640)
    with pytest.raises(ValueError, match="2-D"):
        depth_to_points(np.zeros((400, 640, 1), np.uint16), K640)


# ---- steps -------------------------------------------------------------------------------------
def test_crop_box_is_inclusive_and_axis_aligned():
    p = np.array([[0, 0, 0.5], [0.2, 0, 0.5], [0.1, 0.1, 0.9], [-0.1, 0, 0.4]], np.float32)
    out = crop_box(p, ((-0.1, -0.1, 0.4), (0.1, 0.1, 0.8)))
    np.testing.assert_array_equal(out, p[[0, 3]])


def test_voxel_downsample_gives_one_centroid_per_voxel():
    p = np.array([[0.001, 0.001, 0.001], [0.003, 0.001, 0.001],   # voxel (0,0,0)
                  [0.011, 0.001, 0.001],                            # voxel (1,0,0)
                  [0.001, 0.001, 0.019], [0.001, 0.003, 0.017]], np.float32)  # voxel (0,0,1)
    out = voxel_downsample(p, 0.01)
    assert out.dtype == np.float32 and len(out) == 3
    got = {tuple(np.round(r, 6)) for r in voxel_downsample(p, 0.01, "centroid").tolist()}
    assert got == {(0.002, 0.001, 0.001), (0.011, 0.001, 0.001), (0.001, 0.002, 0.018)}
    # "nearest" (the default) keeps a real input row per voxel
    rows = {tuple(r) for r in p.tolist()}
    assert all(tuple(r) in rows for r in out.tolist())
    with pytest.raises(ValueError, match="voxel mode"):
        voxel_downsample(p, 0.01, "median")


def test_statistical_outlier_removal_drops_flying_pixels():
    rng = np.random.default_rng(1)
    surf = np.c_[rng.uniform(-0.1, 0.1, (2000, 2)), np.full(2000, 0.5)].astype(np.float32)
    stray = np.array([[0, 0, 0.3], [0.05, 0.05, 0.7], [-0.2, 0.1, 0.45]], np.float32)
    p = np.vstack([surf, stray])
    keep = statistical_outlier_mask(p, 12, 2.0)
    assert not keep[-3:].any()
    assert keep[:-3].mean() > 0.97


def test_farthest_point_sampling_spreads_and_is_a_subset():
    rng = np.random.default_rng(2)
    p = rng.uniform(0, 1, (3000, 3)).astype(np.float32)
    s = farthest_point_sample(p, 256)
    assert s.shape == (256, 3)
    rows = {tuple(r) for r in p.tolist()}
    assert all(tuple(r) in rows for r in s.tolist()) and len({tuple(r) for r in s.tolist()}) == 256

    def coverage(sub):   # largest distance from any point to its nearest sample
        d = ((p[:, None, :] - sub[None, :, :]) ** 2).sum(-1)
        return float(np.sqrt(d.min(1)).max())

    rand = p[rng.choice(len(p), 256, replace=False)]
    assert coverage(s) < 0.8 * coverage(rand)


def test_fps_picks_the_extremes_of_a_line_first():
    p = np.c_[np.linspace(0, 1, 101), np.zeros(101), np.zeros(101)].astype(np.float32)
    s = farthest_point_sample(p, 3)
    assert sorted(np.round(s[:, 0], 3).tolist()) == [0.0, 0.5, 1.0]


def test_fit_to_n_pads_by_tiling_and_zero_fills_empty():
    p = np.arange(15, dtype=np.float32).reshape(5, 3)
    out = fit_to_n(p, 12)
    assert out.shape == (12, 3)
    np.testing.assert_array_equal(out[:5], p)
    np.testing.assert_array_equal(out[5:10], p)
    assert np.all(fit_to_n(np.zeros((0, 3), np.float32), 4) == 0)


# ---- prepare_points ----------------------------------------------------------------------------
@pytest.mark.parametrize("size", [(640, 400), (1280, 800)])
def test_prepare_points_returns_exactly_n_on_the_surfaces(size):
    K = default_intrinsics(*size)
    d = render_depth_mm(K, [PLANE, SPHERE])
    res = prepare_points_info(d, K, PointCloudConfig(n_points=1024, remove_outliers=True))
    assert res.points.shape == (1024, 3) and res.points.dtype == np.float32
    assert not res.padded and res.n_valid == 1024
    assert len(np.unique(res.points, axis=0)) == 1024
    # every point is a measured pixel: only the 0.5 mm depth rounding (along the ray) remains
    p = res.points
    ray_len = np.linalg.norm(p, axis=1) / p[:, 2]
    assert np.all(surface_dist(p) <= 0.5e-3 * ray_len + 1e-6)
    assert surface_dist(p).mean() < 0.3e-3
    assert prepare_points(d, K).shape == (1024, 3)


def test_prepared_sphere_fits_the_true_ball_within_half_a_millimetre():
    K = K640
    d = render_depth_mm(K, [PLANE, SPHERE])
    cfg = PointCloudConfig(n_points=1024, min_depth_m=0.3, max_depth_m=0.6)
    pts = prepare_points(d, K, cfg)
    c, r = fit_sphere(pts)
    assert np.linalg.norm(c - np.asarray(SPHERE.center)) < 0.5e-3
    assert abs(r - SPHERE.radius) < 0.5e-3


def test_crop_box_in_prepare_points_and_noise_robustness():
    d = render_depth_mm(K640, hand_scene(K640), noise_mm=1.5, rng=np.random.default_rng(3))
    box = ((-0.1, -0.1, 0.4), (0.15, 0.15, 0.6))
    res = prepare_points_info(d, K640, PointCloudConfig(crop_box=box))
    assert res.points.shape == (1024, 3)
    lo, hi = np.asarray(box[0]) - 1e-6, np.asarray(box[1]) + 1e-6
    assert np.all((res.points >= lo) & (res.points <= hi))
    assert res.counts["crop"] <= res.counts["band"]


def test_fewer_valid_points_than_n_are_padded_and_flagged():
    d = np.zeros((400, 640), np.uint16)
    d[200:210, 300:310] = 500                    # 100 valid pixels
    cfg = PointCloudConfig(n_points=1024, voxel_size_m=0, remove_outliers=False)
    res = prepare_points_info(d, K640, cfg)
    assert res.points.shape == (1024, 3) and res.padded and res.n_valid == 100
    assert len(np.unique(res.points, axis=0)) == 100
    empty = prepare_points_info(np.zeros((400, 640), np.uint16), K640)
    assert empty.points.shape == (1024, 3) and empty.n_valid == 0 and empty.padded
    assert not empty.points.any()


def test_other_sampling_modes():
    d = render_depth_mm(K640, [PLANE, SPHERE])
    r = prepare_points_info(d, K640, PointCloudConfig(n_points=500, sampling="random", seed=4))
    assert r.points.shape == (500, 3)
    r2 = prepare_points_info(d, K640, PointCloudConfig(n_points=500, sampling="random", seed=4))
    np.testing.assert_array_equal(r.points, r2.points)
    raw = prepare_points_info(d, K640, PointCloudConfig(sampling="none", voxel_size_m=0.01))
    assert raw.points.shape[0] == raw.n_valid and not raw.padded


@pytest.mark.parametrize("kw,msg", [
    ({"n_points": 0}, "n_points"), ({"min_depth_m": 1.0, "max_depth_m": 0.5}, "min_depth_m"),
    ({"sampling": "poisson"}, "sampling"), ({"crop_box": ((0, 0, 1), (1, 1, 0))}, "crop_box"),
    ({"voxel_size_m": -1}, "voxel")])
def test_config_validation(kw, msg):
    with pytest.raises(ValueError, match=msg):
        PointCloudConfig(**kw)


def test_config_round_trip():
    c = PointCloudConfig(n_points=2048, crop_box=((-1, -1, 0), (1, 1, 2)))
    assert PointCloudConfig.from_dict(c.to_dict()) == c


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 1500),
       fill=st.floats(0.0, 1.0), w=st.sampled_from([64, 160, 640]))
def test_prepare_points_always_returns_n_finite_points_in_the_band(seed, n, fill, w):
    rng = np.random.default_rng(seed)
    h = w * 5 // 8
    intr = default_intrinsics(640, 400).scaled(w, h)
    d = rng.integers(100, 2000, size=(h, w)).astype(np.uint16)
    d[rng.random((h, w)) > fill] = 0
    cfg = PointCloudConfig(n_points=n)
    res = prepare_points_info(d, intr, cfg)
    assert res.points.shape == (n, 3) and res.points.dtype == np.float32
    assert np.isfinite(res.points).all()
    assert res.n_valid <= n and res.padded == (res.n_valid < n)
    if res.n_valid:
        z = res.points[:, 2]
        assert z.min() >= cfg.min_depth_m - 1e-6 and z.max() <= cfg.max_depth_m + 1e-6
    else:
        assert not res.points.any()
