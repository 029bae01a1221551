"""recon.net.checkpoint and recon.net.tracker: safetensors round trip, a tracking step."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from drivers.glove_spec import COLS, ROWS
from recon.net.checkpoint import load_checkpoint, read_header, save_checkpoint
from recon.net.config import NetConfig
from recon.net.model import TrackingNet
from recon.net.tracker import Tracker, load, sample_points


def _net():
    torch.manual_seed(0)
    return TrackingNet(NetConfig.tiny()).eval()


def test_checkpoint_round_trip_without_pickle(tmp_path):
    net = _net()
    p = save_checkpoint(tmp_path / "m.safetensors", net, {"epoch": 3, "iou": 0.5},
                        extra={"step": torch.tensor([7])})
    raw = p.read_bytes()
    assert raw[8:9] == b"{"            # safetensors: 8-byte length, then a JSON header
    net2, meta, extra = load_checkpoint(p)
    assert meta == {"epoch": 3, "iou": 0.5} and int(extra["step"]) == 7
    assert net2.cfg == net.cfg
    for (k, a), (_, b) in zip(net.state_dict().items(), net2.state_dict().items()):
        assert torch.equal(a, b), k
    assert read_header(p)["version"] == 1
    bad = tmp_path / "x.safetensors"
    from safetensors.torch import save_file
    save_file({"a": torch.zeros(1)}, str(bad))
    with pytest.raises(ValueError, match="not a vitam-net"):
        read_header(bad)
    with pytest.raises(FileNotFoundError):
        load(tmp_path / "missing.safetensors")


def test_sample_points():
    p = np.random.default_rng(0).random((500, 3))
    s = sample_points(p, 64)
    assert s.shape == (64, 3) and s.dtype == np.float32 and len(np.unique(s, axis=0)) == 64
    assert sample_points(p[:10], 64).shape == (64, 3)
    with pytest.raises(ValueError):
        sample_points(np.full((4, 3), np.nan), 8)


def test_tracker_steps_with_and_without_a_glove():
    tr = Tracker(_net(), ik_iterations=2, mesh_resolution=8)
    rng = np.random.default_rng(1)
    cloud = rng.random((400, 3)) * 0.15 + [0.0, 0.1, 0.5]
    a = tr.step(cloud, np.zeros((ROWS, COLS)))
    assert a.flow.shape == (tr.cfg.n_points, 3)   # first frame: matched against itself
    b = tr.step(cloud + [0.003, 0, 0], None)
    assert b.keypoints.shape == (21, 3) and b.pose.shape == (48,) and b.vertices.shape[1] == 3
    assert b.sdf_grid.shape == (8, 8, 8) and b.contact.shape == (456,)
    assert {"backbone", "net", "mesh", "hand", "total"} <= set(b.timings)
    assert min(b.timings.values()) >= 0 and b.timings["total"] >= b.timings["net"]
    assert not a.contact.any()
    tr.reset()
    assert tr._prev is None


def test_sample_points_covers_the_cloud_evenly_and_is_deterministic():
    rng = np.random.default_rng(2)
    # a dense blob and a sparse plate: voxel sampling must not spend every point on the blob
    blob = rng.normal([0, 0, 0.5], 0.005, (20000, 3))
    plate = np.c_[rng.uniform(-0.1, 0.1, (2000, 2)), np.full(2000, 0.45)]
    cloud = np.concatenate([blob, plate])
    s = sample_points(cloud, 256)
    assert s.shape == (256, 3) and np.array_equal(s, sample_points(cloud, 256))
    on_plate = np.abs(s[:, 2] - 0.45) < 1e-6
    # a random subset gives ~9 %; the voxel grid takes nearly every plate point of the random
    # pool of 3 x 256 (~70 of them), i.e. > 25 %
    assert on_plate.mean() > 0.25
    # every sampled point is a point of the cloud
    from scipy.spatial import cKDTree
    assert cKDTree(cloud).query(s)[0].max() < 1e-6


def test_ik_warm_start_tracks_a_moving_hand_with_few_iterations():
    from recon.hand import load as load_hand
    from recon.net.ik import solve
    hand = load_hand()
    rng = np.random.default_rng(3)
    pose = torch.as_tensor(rng.normal(0, 0.15, (1, 48)))
    trans = torch.tensor([[0.0, 0.05, 0.4]], dtype=torch.float64)
    target = hand.forward(pose.to(hand.dtype), trans.to(hand.dtype), with_mesh=False).joints
    first = solve(hand, target, iterations=30)
    moved = pose + torch.as_tensor(rng.normal(0, 0.03, (1, 48)))
    t2 = hand.forward(moved.to(hand.dtype), (trans + 0.003).to(hand.dtype), with_mesh=False).joints
    before = float((first.joints - t2).norm(dim=-1).mean())
    warm = solve(hand, t2, iterations=5, init=(first.pose, first.trans))
    assert float(warm.error) < 3e-3 and float(warm.error) < 0.5 * before


def test_the_up_axis_search_scores_with_its_own_ik_and_answers_with_the_trackers(monkeypatch):
    """The six candidates are scored with ``orientation.SEARCH_IK_ITERATIONS`` of IK; the
    chosen axis's first frame then carries the tracker's own IK (a fresh solve of its votes)."""
    from recon.net import orientation as O
    from recon.net import tracker as T
    from recon.net.ik import solve
    counts = []
    real = T.HandDecoder.pose

    def counted(hand, kp, iterations=30, **kw):
        counts.append(iterations)
        return real(hand, kp, iterations, **kw)
    monkeypatch.setattr(T.HandDecoder, "pose", staticmethod(counted))
    tr = Tracker(_net(), ik_iterations=2, mesh_resolution=8, orientation="search")
    pred = tr.step(np.random.default_rng(1).random((400, 3)) * 0.2)
    assert counts == [O.SEARCH_IK_ITERATIONS] * len(O.UP_CANDIDATES) + [2]
    assert pred.up_axis == tr.up_axis and "orient" in pred.timings
    fresh = solve(tr.hand, torch.as_tensor(pred.keypoints)[None], iterations=2)
    assert np.allclose(pred.pose, fresh.pose[0].numpy())
    assert np.allclose(pred.trans, fresh.trans[0].numpy())
    tr.step(np.random.default_rng(2).random((400, 3)) * 0.2)
    assert counts[-1] == 2                                  # later frames: no search
