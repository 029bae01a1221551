"""recon.net.orientation: the six up-axis candidates, the exact mapping of the object's SDF grid
back to the input frame, the fit score, and the run modes; the tracker's search with the
shipped checkpoint is tested in test_net_shipped.py."""
from __future__ import annotations

import numpy as np
import pytest

from recon.net import orientation as O


@pytest.mark.parametrize("name", list(O.UP_CANDIDATES))
def test_each_candidate_is_a_rotation_that_turns_its_axis_up(name):
    R = O.UP_CANDIDATES[name]
    assert np.allclose(R @ R.T, np.eye(3)) and np.isclose(np.linalg.det(R), 1.0)
    axis = np.zeros(3)
    axis["xyz".index(name[1])] = 1.0 if name[0] == "+" else -1.0
    assert np.allclose(R @ axis, [0.0, 0.0, 1.0])
    rng = np.random.default_rng(0)
    p, c = rng.normal(size=(50, 3)), rng.normal(size=3)
    assert np.allclose(O.from_net(O.to_net(p, R, c), R, c), p)
    assert np.allclose(O.to_net(c[None], R, c), c)               # the pivot stays put


def _box_sdf(q, centre, half):
    d = np.abs(q - centre) - half
    return np.linalg.norm(np.maximum(d, 0), axis=-1) + np.minimum(d.max(-1), 0)


@pytest.mark.parametrize("name", list(O.UP_CANDIDATES))
def test_the_sdf_grid_maps_back_exactly(name):
    """A grid sampled in the net's frame, mapped back, holds at each of its nodes the value of
    the net-frame field at that node's image: the same object in the input frame."""
    R, pivot = O.UP_CANDIDATES[name], np.array([0.02, -0.01, 0.05])
    lo, hi = np.array([-0.05, -0.03, -0.02]), np.array([0.07, 0.05, 0.10])
    n = (13, 9, 11)                                   # unequal, so a wrong transpose fails
    axes = [np.linspace(lo[i], hi[i], n[i]) for i in range(3)]
    q = np.stack(np.meshgrid(*axes, indexing="ij"), -1)
    centre, half = np.array([0.01, 0.01, 0.04]), np.array([0.03, 0.015, 0.05])
    grid = _box_sdf(q, centre, half)
    g, (lo2, hi2) = O.grid_from_net(grid, (lo, hi), R, pivot)
    axes2 = [np.linspace(lo2[j], hi2[j], g.shape[j]) for j in range(3)]
    p = np.stack(np.meshgrid(*axes2, indexing="ij"), -1)
    assert np.allclose(g, _box_sdf(O.to_net(p, R, pivot), centre, half), atol=1e-12)
    from recon.net.object_decoder import extract_mesh
    v_net, _ = extract_mesh(grid, (lo, hi))
    v_in, _ = extract_mesh(g, (lo2, hi2))
    from scipy.spatial import cKDTree
    assert cKDTree(O.from_net(v_net, R, pivot)).query(v_in)[0].max() < 1e-6     # marching cubes in float32
    with pytest.raises(ValueError):
        O.grid_from_net(grid, (lo, hi), np.eye(3) * 0.5, pivot)


def test_the_fit_score_prefers_the_prediction_that_explains_the_cloud():
    rng = np.random.default_rng(1)
    hand = rng.normal(scale=0.03, size=(400, 3))
    obj = rng.normal(scale=0.03, size=(400, 3)) + [0.1, 0, 0]
    cloud = np.vstack([hand[::2], obj[::2]]) + rng.normal(scale=1e-3, size=(400, 3))
    good = O.fit_score(cloud, hand, obj, 0.004)
    moved = O.fit_score(cloud, hand + [0, 0.05, 0], obj, 0.004)
    assert good < moved and good < 0.004 + 0.005
    # every point unexplained: each counts the truncation, and the IK residual adds on
    far = O.fit_score(cloud, hand + 10.0, np.zeros((0, 3)), 0.002)
    assert far == pytest.approx(O.SCORE_TRUNCATION_M + 0.002)
    assert O.fit_score(cloud, None, obj + 10.0, 0.0) == pytest.approx(O.SCORE_TRUNCATION_M)
    assert len(O.score_subset(np.zeros((10_000, 3)))) == O.SCORE_POINTS


def test_auto_searches_only_where_up_is_unknown():
    assert O.resolve("auto", True) == "fixed" and O.resolve("auto", False) == "search"
    assert O.resolve("fixed", False) == "fixed" and O.resolve("search", True) == "search"
    with pytest.raises(ValueError):
        O.resolve("up", True)
    names = [O.random_turn(np.random.default_rng(s))[0] for s in range(40)]
    assert set(names) == set(O.UP_CANDIDATES)
    name, Q = O.random_turn(np.random.default_rng(1))
    assert np.allclose(O.UP_CANDIDATES[name] @ Q, np.eye(3))


def test_a_tracker_refuses_an_unknown_orientation():
    import torch
    from recon.net.config import NetConfig
    from recon.net.model import TrackingNet
    from recon.net.tracker import Tracker
    torch.manual_seed(0)
    with pytest.raises(ValueError, match="orientation"):
        Tracker(TrackingNet(NetConfig.tiny()), orientation="down")


def test_a_reconstruct_config_refuses_an_unknown_orientation():
    from recon.reconstruct import ReconstructConfig
    assert ReconstructConfig().orientation == "auto"
    with pytest.raises(ValueError, match="orientation"):
        ReconstructConfig(orientation="sideways")
