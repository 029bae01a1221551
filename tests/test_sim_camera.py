"""Depth camera models (recon/sim/camera.py, capture simulate --camera oak|photoneo) on
hand-made scenes: a plane, a bar in front of a plane."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from drivers.camera import Intrinsics
from recon.sim import camera as cam


def _quad(z, half=1.0):
    """A square facing the camera (camera frame = world frame: z forward) at depth z."""
    v = np.array([[-half, -half, z], [half, -half, z], [half, half, z], [-half, half, z]])
    return v, np.array([[0, 2, 1], [0, 3, 2]])


def _bar(x0, x1, z0, z1, y=1.0):
    """A closed box x0..x1, -y..y, z0..z1 (a finger-like bar when thin)."""
    v = np.array([[x, yy, z] for x in (x0, x1) for yy in (-y, y) for z in (z0, z1)], float)
    f = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    return v, f


def _camera(cfg, W=160, H=100):
    f = cfg.fx * W / cfg.fx_width
    return cam.VirtualCamera(Intrinsics(W, H, f, f, W / 2, H / 2), np.eye(4), cfg)


def _depth_err(cfg, z, seed=0):
    c = _camera(replace(cfg, grazing_cos=0.0, speckle=0.0))
    pts, _ = cam.render_points(c, [_quad(z)], np.random.default_rng(seed))
    return pts[:, 2] - z


def test_oak_depth_error_grows_with_z_squared_and_is_quantised():
    oak = cam.camera_preset("oak")
    e1, e2 = _depth_err(oak, 0.3), _depth_err(oak, 0.6)
    assert np.std(e2) / np.std(e1) == pytest.approx(4.0, rel=0.25)
    c = _camera(oak)
    assert np.std(e1) == pytest.approx(cam.depth_sigma(c, 0.3), rel=0.2)
    # without matching noise only the quantisation is left: depth takes the levels f B / (k q)
    q = replace(oak, sigma_disparity_px=0.0, grazing_cos=0.0, speckle=0.0)
    cq = _camera(q)
    pts, _ = cam.render_points(cq, [_quad(0.45)], np.random.default_rng(1))
    fB = cq.intrinsics.fx * q.baseline_m
    k = fB / pts[:, 2] / q.quantisation_px
    np.testing.assert_allclose(k, np.round(k), atol=1e-4)
    assert np.abs(pts[:, 2] - 0.45).max() <= 0.45 ** 2 * q.quantisation_px / fB


def test_photoneo_is_sub_millimetre():
    e = _depth_err(cam.camera_preset("photoneo"), 0.55)
    assert np.median(np.abs(e)) < 1e-3 and np.std(e) < 1e-3
    assert np.std(e) < np.std(_depth_err(cam.camera_preset("oak"), 0.55))


def test_oak_flying_pixels_and_occlusion_holes_at_a_thin_bar():
    """A 12 mm bar 10 cm in front of a plane: the stereo model leaves a hole beside the bar
    (the second camera cannot see that part of the plane) and flying pixels between bar and
    plane; without those effects the plane is seen right up to the bar and nothing lies
    between the two depths."""
    oak = replace(cam.camera_preset("oak"), speckle=0.0, grazing_cos=0.0, edge_drop=0.0,
                  sigma_disparity_px=0.0, quantisation_px=0.0)
    scene = [_quad(0.5), _bar(-0.006, 0.006, 0.39, 0.40)]
    plain = replace(oak, flying=0.0, shadow=False)
    got = {}
    for name, cfg in (("oak", oak), ("plain", plain)):
        pts, depth = cam.render_points(_camera(cfg, 320, 200), scene, np.random.default_rng(2))
        got[name] = (pts, depth)
    mid = lambda p: ((p[:, 2] > 0.401) & (p[:, 2] < 0.499)).sum()    # noqa: E731
    assert mid(got["plain"][0]) == 0 and mid(got["oak"][0]) > 5
    holes = (got["oak"][1] == 0) & (got["plain"][1] > 0)
    assert holes.sum() > 100
    # the holes: plane points whose line of sight to the second camera (+7.5 cm in x) crosses
    # the bar, x = -27 .. -12 mm on the plane, i.e. image columns 148 .. 156
    cols = np.nonzero(holes)[1]
    assert 146 <= cols.min() and cols.max() <= 158


def test_presets_and_bad_names():
    assert cam.camera_preset("oak").width == 640 and cam.camera_preset("photoneo").width == 1032
    c = cam.camera_preset("photoneo", 320, 240)
    assert (c.width, c.height, c.fx_width) == (320, 240, 1032)
    with pytest.raises(ValueError, match="--camera"):
        cam.camera_preset("kinect")
    from recon.sim.generate import SimConfig

    assert (SimConfig(camera="photoneo").width, SimConfig().width) == (1032, 640)
    with pytest.raises(ValueError, match="--camera"):
        SimConfig(camera="kinect")


def test_the_ray_window_holds_every_hit_and_its_neighbours():
    """render_points casts only the window of the meshes' projection: every ray of the whole
    image that hits lies inside it with a pixel to spare (so the per-pixel steps see the same
    neighbours), the depth image is empty outside it, and a mesh behind the camera gets the
    whole image."""
    import open3d as o3d

    oak = cam.camera_preset("oak")
    c = _camera(oak)
    bar, quad = _bar(-0.03, 0.01, 0.4, 0.45, y=0.05), _quad(0.6, half=0.08)
    meshes = [bar, (quad[0] + [0.05, 0.02, 0.0], quad[1])]
    scene = o3d.t.geometry.RaycastingScene()
    for v, f in meshes:
        scene.add_triangles(o3d.core.Tensor(v.astype(np.float32)),
                            o3d.core.Tensor(f.astype(np.uint32)))
    _, _, rays = cam._rays(c)
    hit = np.isfinite(scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()).reshape(100, 160)
    rows, cols = cam._ray_window(c, [v for v, _ in meshes])
    r, k = np.nonzero(hit)
    assert len(r) > 200 and (rows.stop - rows.start) * (cols.stop - cols.start) < 0.5 * hit.size
    assert r.min() >= rows.start + 1 and r.max() <= rows.stop - 2
    assert k.min() >= cols.start + 1 and k.max() <= cols.stop - 2
    _, depth = cam.render_points(c, meshes, np.random.default_rng(0), noise=False)
    assert np.array_equal(depth > 0, hit)
    behind = [(bar[0] - [0, 0, 0.5], bar[1])]
    assert cam._ray_window(c, [v for v, _ in behind]) == (slice(0, 100), slice(0, 160))
