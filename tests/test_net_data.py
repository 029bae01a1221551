"""recon.net.data: frame pairs from a tiny simulated HOT directory, splits, targets, a few
training steps of the tiny net on them."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from recon.net.config import NetConfig
from recon.net.data import HotPairs, collate, split_names, split_sequences


@pytest.fixture(scope="module")
def sim(tiny_box_sim):
    return tiny_box_sim


def test_splits_come_from_the_lst_files(sim):
    from drivers.hot import HotSequence
    tr, va, te = (split_names(sim, k) for k in ("train", "val", "test"))
    assert tr and not (tr & va or tr & te or va & te)
    assert {HotSequence(p).name for p in split_sequences(sim, None)} == tr | va | te
    assert len(split_sequences(sim, "train")) == len(tr)
    with pytest.raises(ValueError):
        split_names(sim, "dev")


def test_samples_have_targets_in_metres_in_one_frame(sim):
    from recon.force_hand import HotHandForward
    cfg = NetConfig.tiny()
    ds = HotPairs(sim, None, cfg)
    assert len(ds) == 4
    s = ds[1]
    assert s["cur"].shape == (cfg.n_points, 3) and s["prev"].shape == (cfg.n_points, 3)
    assert s["queries"].shape == (cfg.sdf_samples, 3) and s["sdf"].shape == (cfg.sdf_samples,)
    assert s["forces"].shape == (24, 48) and s["contact"].dtype == bool
    # the ground-truth joints are the evaluation's (HotHandForward) and lie near the cloud
    i, t = ds.index[1]
    h = HotHandForward(ds.hand.model, ds.conv[i])
    ref, _ = h.posed(ds.seqs[i].pose[t:t + 1], ds.seqs[i].trans[t:t + 1])
    assert np.abs(s["joints"] - ref[0]).max() < 1e-5
    assert np.linalg.norm(s["joints"].mean(0) - s["cur"].mean(0)) < 0.25
    # near-surface samples have small |sdf|; both signs occur
    half = cfg.sdf_samples // 2
    assert np.median(np.abs(s["sdf"][:half])) < 0.02 and (s["sdf"] < 0).any() and (s["sdf"] > 0).any()
    # deterministic per (seed, index)
    assert np.array_equal(ds[1]["queries"], s["queries"])


def test_a_few_training_steps_reduce_the_loss(sim):
    from recon.net.model import TrackingNet, losses
    cfg = NetConfig.tiny()
    ds = HotPairs(sim, None, cfg)
    b = collate([ds[k] for k in range(len(ds))])
    torch.manual_seed(0)
    net = TrackingNet(cfg)
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    hist = []
    for _ in range(8):
        out = net(b["prev"], b["cur"], b["forces"], b["queries"])
        lt = losses(cfg, out, b["prev"], b["sdf"], b["joints"], b["contact"])
        opt.zero_grad()
        lt.total.backward()
        opt.step()
        hist.append(lt.total.item())
    assert hist[-1] < hist[0]


def test_augmented_samples_are_one_similarity_of_the_frame_and_seeded(sim):
    """Rotation about +z and scale: the targets move with the clouds (the SDF at the augmented
    queries is that of the transformed ground-truth mesh); a sample is a function of (seed,
    epoch, index)."""
    from recon.geometry import MeshQuery
    from recon.net.data import Augment
    cfg = NetConfig.tiny()
    ds = HotPairs(sim, None, cfg, augment=Augment())
    a = ds.draw(1, 3)
    assert np.array_equal(a["cur"], ds.draw(1, 3)["cur"])
    assert not np.array_equal(a["cur"], ds.draw(1, 4)["cur"])
    i, t = ds.index[1]
    J0 = ds._bank(i, t).joints.astype(np.float64)
    J1 = a["joints"].astype(np.float64)
    c0, c1 = J0.mean(0), J1.mean(0)
    s = np.linalg.norm(J1 - c1) / np.linalg.norm(J0 - c0)
    U, _, Vt = np.linalg.svd((J1 - c1).T @ (J0 - c0))
    R = U @ np.diag([1, 1, np.linalg.det(U @ Vt)]) @ Vt
    assert 0.9 - 1e-6 <= s <= 1.1 + 1e-6 and abs(R[2, 2] - 1) < 1e-5       # about the vertical
    assert np.abs(s * (J0 - c0) @ R.T + c1 - J1).max() < 1e-5
    seq = ds.seqs[i]
    v = s * (seq.obj_vertices[t] - c0) @ R.T + c1
    ref = MeshQuery(v, seq.faces).signed_distance(a["queries"].astype(np.float64))
    assert np.abs(ref - a["sdf"]).max() < 2e-5
    assert (a["forces"] >= 0).all() and not np.array_equal(a["forces"], ds[1]["forces"])
    assert np.array_equal(ds[1]["cur"], ds[1]["cur"])              # un-augmented: fixed
