"""The tracker's test-time turns (``recon.net.Tracker(turns=N)``, ``ReconstructConfig.turns``,
``--turns``): each frame read turned about the vertical, votes and SDF averaged over the turns."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import torch

from recon.net import orientation as O
from recon.net import tracker as T
from recon.net.config import NetConfig
from recon.net.model import TrackingNet


def _net():
    torch.manual_seed(0)
    return TrackingNet(NetConfig.tiny()).eval()


def _cloud(seed=1, shift=(0.0, 0.0, 0.0)):
    rng = np.random.default_rng(seed)
    return rng.random((400, 3)) * [0.15, 0.1, 0.12] + [0.02, 0.1, 0.5] + np.asarray(shift)


@pytest.mark.parametrize("up", sorted(O.UP_CANDIDATES))
@pytest.mark.parametrize("turns", [2, 3, 4])
def test_each_turn_is_a_rotation_about_the_nets_up_after_the_up_axis(up, turns):
    R = O.UP_CANDIDATES[up]
    for k in range(turns):
        Rk = O.turned(R, k, turns)
        assert np.allclose(Rk @ Rk.T, np.eye(3)) and np.isclose(np.linalg.det(Rk), 1.0)
        # the net's up stays up: the turn is about +z of the net's frame
        assert np.allclose(Rk.T @ [0, 0, 1.0], R.T @ [0, 0, 1.0])
        angle = np.arctan2(*(Rk @ R.T)[[1, 0], 0])
        assert np.isclose(np.mod(angle, 2 * np.pi), 2 * np.pi * k / turns, atol=1e-12)
    assert np.array_equal(O.turned(R, 0, turns), R)
    if 4 % turns == 0:           # quarter turns: exact entries, the grid maps back exactly
        assert all(set(np.unique(O.turned(R, k, turns))) <= {-1.0, 0.0, 1.0} for k in range(turns))


def test_two_turns_average_the_votes_and_the_sdf_of_both_readings(monkeypatch):
    seen = []
    real = T.Tracker._combine

    def spy(self, passes):
        seen.append(passes)
        return real(self, passes)
    monkeypatch.setattr(T.Tracker, "_combine", spy)
    net = _net()
    tr = T.Tracker(net, ik_iterations=2, mesh_resolution=9, orientation="fixed", turns=2)
    pred = tr.step(_cloud(), None)
    (p0, p1), = seen
    # the votes: the two readings' mean, each mapped back to the input frame
    assert np.allclose(pred.keypoints, (p0.kp[0].numpy() + p1.kp[0].numpy()) / 2, atol=1e-6)
    assert not np.allclose(p0.kp, p1.kp)           # the second turn reads a different cloud
    assert np.allclose(p1.frame[1], O.turned(np.eye(3), 1, 2))
    # the SDF at grid points both decoder cubes hold: the mean of the two decoders
    dec, h = net.object, net.object.half_extent
    lo, hi = pred.bounds
    axes = [np.linspace(lo[i], hi[i], pred.sdf_grid.shape[i]) for i in range(3)]
    X = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    pivot = p0.frame[2]

    def sdf(p, x):
        q = O.to_net(x, p.frame[1], pivot) - p.out.centre[0].numpy()
        with torch.no_grad():
            v = dec.query(p.out.planes, torch.from_numpy(q.astype(np.float32))[None])[0].numpy()
        return v, (np.abs(q) <= h).all(1)
    v0, in0 = sdf(p0, X)
    v1, in1 = sdf(p1, X)
    # banded decoding: exact near the surface; compare there (where the grid is decoded)
    g = pred.sdf_grid.reshape(-1)
    band = in0 & in1 & (np.abs(g) < 0.01)
    assert band.sum() > 10
    assert np.allclose(g[band], ((v0 + v1) / 2)[band], rtol=0, atol=1e-7)
    assert np.abs(v0 - v1)[band].max() > 1e-5     # (an untrained net: small SDF differences)


def test_turns_are_deterministic_and_track_with_their_own_features():
    frames = [_cloud(1), _cloud(1, (0.004, 0, 0)), _cloud(1, (0.008, 0.002, 0))]
    runs = []
    for _ in range(2):
        tr = T.Tracker(_net(), ik_iterations=2, mesh_resolution=9, orientation="fixed", turns=3)
        runs.append([tr.step(f, None) for f in frames])
        assert len(tr._prev) == 3
    for a, b in zip(*runs):
        assert np.array_equal(a.keypoints, b.keypoints) and np.array_equal(a.sdf_grid, b.sdf_grid)
    one = T.Tracker(_net(), ik_iterations=2, mesh_resolution=9, orientation="fixed")
    single = [one.step(f, None) for f in frames]
    assert not np.allclose(single[-1].keypoints, runs[0][-1].keypoints)
    t = runs[0][-1].timings
    assert {"sample", "backbone", "net", "mesh", "hand", "total"} <= set(t)
    assert t["total"] >= t["backbone"] + t["net"]


def test_a_resumed_run_with_turns_continues_as_the_uninterrupted_one():
    """As ``recon.reconstruct.pipeline`` resumes: the sequence's frame chosen on its first
    frame (``orient``), the previous frame's features rebuilt by stepping it, the stored
    previous pose as the IK's warm start."""
    frames = [_cloud(1), _cloud(1, (0.004, 0, 0)), _cloud(1, (0.008, 0.002, 0))]
    net = _net()
    tr = T.Tracker(net, ik_iterations=2, mesh_resolution=9, orientation="search", turns=2)
    full = [tr.step(f, None) for f in frames]
    tr.reset()
    tr.orient(frames[0], None)
    tr.step(frames[1], None)
    tr.set_warm_start(full[1].pose, full[1].trans)
    again = tr.step(frames[2], None)
    assert again.up_axis == full[2].up_axis
    assert np.allclose(again.keypoints, full[2].keypoints, atol=1e-6)
    assert np.allclose(again.sdf_grid, full[2].sdf_grid, atol=1e-6)
    assert np.allclose(again.pose, full[2].pose, atol=1e-5)


@pytest.mark.parametrize("bad", [0, 9, 2.0, True, "2"])
def test_a_bad_turn_count_is_refused(bad):
    from recon.reconstruct import ReconstructConfig
    with pytest.raises(ValueError, match="turns"):
        T.Tracker(_net(), turns=bad)
    with pytest.raises(ValueError, match="turns"):
        ReconstructConfig(turns=bad)


def test_the_config_stores_its_turns_and_a_run_with_other_turns_is_another_run():
    from recon.reconstruct import ReconstructConfig
    a, b = ReconstructConfig(), ReconstructConfig(turns=4)
    assert a.turns == 1 and ReconstructConfig.from_dict(b.to_dict()).turns == 4
    assert not a.same_run(b)


@pytest.mark.parametrize("cmd", [["reconstruct", "S.h5"], ["eval", "net", "--data", "."],
                                 ["eval", "reconstruct", "--data", "."]])
def test_the_cli_refuses_a_bad_turn_count_in_one_line(cmd):
    r = subprocess.run([sys.executable, "-m", "capture", *cmd, "--turns", "0"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "--turns" in r.stderr and len(r.stderr.strip().splitlines()) == 1
