"""The batched force-aware optimiser on a toy hand against a dense box (real KD-tree, real Adam).

The toy hand (tests/helpers/force_opt_toys.py) is a differentiable stand-in for the hand model: 22
keypoints on a plane, one of them a fingertip on a joint. The box's top face is z = 0.
"""
from __future__ import annotations

import numpy as np
import pytest
import torch

from helpers.force_opt_toys import TIP, ToyHand, dense_box, region_force
from recon.force_opt import ForceOptConfig, ObjectBatch, StreamingRefiner, refine
from recon.metrics import MeshQuery


@pytest.fixture(scope="module")
def box():
    v, f = dense_box()
    return v, f, MeshQuery(v, f)


def _tip_sd(hand, res, q, frame=0):
    kp = hand(torch.as_tensor(res.pose), torch.as_tensor(res.trans)).keypoints.numpy()[frame]
    return q.signed_distance(kp)


def _finger_pose(angle=0.0):
    """Rest pose with the toy finger bent about y (a bend, not a twist) by ``angle``."""
    p = np.zeros((1, 48))
    p[0, 4] = angle
    return p


def test_zero_force_pushes_penetrating_fingertip_out(box):
    v, f, q = box
    hand = ToyHand()
    # palm 6 mm above the box, fingertip bent down into it: tip 1.5 mm deep
    tz = 0.006
    ang = np.arcsin((tz + 0.0015) / 0.02)
    pose = _finger_pose(ang)
    sd0 = _tip_sd(hand, type("R", (), {"pose": pose, "trans": np.array([[0, 0, tz]])}), q)
    assert sd0[TIP] == pytest.approx(-0.0015, abs=1e-4)
    res = refine(hand, pose, [[0, 0, tz]], ObjectBatch([v], f), np.zeros((1, 24, 48)),
                 ForceOptConfig())
    sd = _tip_sd(hand, res, q)
    assert sd[TIP] > 0.0, "the fingertip must end outside the object"
    assert res.diagnostics["inside_points"][0] == 0
    assert np.isfinite(res.history).all()


def test_force_pulls_hovering_fingertip_onto_surface(box):
    v, f, q = box
    hand = ToyHand()
    tz = 0.010
    ang = np.arcsin((tz - 0.003) / 0.02)        # tip hovering 3 mm above the surface
    pose = _finger_pose(ang)
    force = region_force(TIP, 0.01)
    # M = 0.01 (force_scale 1): a light touch, so the barrier (exp(-kappa)) stays strong
    res = refine(hand, pose, [[0, 0, tz]], ObjectBatch([v], f), force,
                 ForceOptConfig(force_scale=1.0))
    sd = _tip_sd(hand, res, q)
    assert 0.0 <= sd[TIP] < 0.0008
    # without the force the same start stays where it is (nothing pulls, nothing pushes)
    res0 = refine(hand, pose, [[0, 0, tz]], ObjectBatch([v], f), np.zeros((1, 24, 48)),
                  ForceOptConfig())
    assert _tip_sd(hand, res0, q)[TIP] > 0.0028


def test_fixed_mode_pulls_near_regions_without_glove(box):
    v, f, q = box
    hand = ToyHand()
    tz = 0.010
    pose = _finger_pose(np.arcsin((tz - 0.002) / 0.02))   # tip 2 mm above: within 3 mm
    res = refine(hand, pose, [[0, 0, tz]], ObjectBatch([v], f), None,
                 ForceOptConfig(mode="fixed"))
    assert _tip_sd(hand, res, q)[TIP] < 0.0008


def test_lo_keeps_untouched_hand_still(box):
    v, f, _ = box
    hand = ToyHand()
    pose = _finger_pose(0.4)
    pose[0, :3] = [0.1, -0.2, 0.05]
    res = refine(hand, pose, [[0.01, 0.0, 0.08]], ObjectBatch([v], f), region_force(TIP, 0.01),
                 ForceOptConfig())
    assert res.diagnostics["pairs"][0] == 0
    assert np.allclose(res.pose, pose, atol=1e-7)
    assert np.allclose(res.trans, [[0.01, 0.0, 0.08]], atol=1e-7)


def test_off_mode_returns_the_prediction(box):
    v, f, _ = box
    pose = _finger_pose(0.3)
    res = refine(ToyHand(), pose, [[0, 0, 0.001]], ObjectBatch([v], f), None,
                 ForceOptConfig(mode="off"))
    assert np.allclose(res.pose, pose) and res.diagnostics["iterations"][0] == 0


def test_batch_and_single_frame_results_agree(box):
    v, f, _ = box
    hand = ToyHand()
    poses = np.concatenate([_finger_pose(a) for a in (0.37, 0.35, 0.2)])
    trans = np.array([[0, 0, 0.006], [0.001, 0, 0.010], [0, 0.002, 0.05]])
    forces = np.concatenate([np.zeros((1, 24, 48)), region_force(TIP, 0.01), np.zeros((1, 24, 48))])
    # a different object per frame: the box shifted a little
    objs = [v + [0, 0, dz] for dz in (0.0, -0.0005, 0.001)]
    cfg = ForceOptConfig(iterations=40)
    batch = refine(hand, poses, trans, ObjectBatch(objs, f), forces, cfg)
    for i in range(3):
        one = refine(hand, poses[i:i + 1], trans[i:i + 1], ObjectBatch([objs[i]], f),
                     forces[i:i + 1], cfg)
        assert np.allclose(one.pose, batch.pose[i:i + 1], atol=2e-5)
        assert np.allclose(one.trans, batch.trans[i:i + 1], atol=2e-6)
        assert one.diagnostics["pairs"][0] == batch.diagnostics["pairs"][i]


def test_ablation_switches_change_the_objective(box):
    v, f, q = box
    hand = ToyHand()
    tz = 0.006
    pose = _finger_pose(np.arcsin((tz + 0.0015) / 0.02))
    res = refine(hand, pose, [[0, 0, tz]], ObjectBatch([v], f), np.zeros((1, 24, 48)),
                 ForceOptConfig(use_b=False))
    # without the barrier nothing resolves the penetration
    assert _tip_sd(hand, res, q)[TIP] < 0
    assert res.config["use_b"] is False and res.diagnostics["B"][0] == 0


def test_temporal_smoothness_couples_frames(box):
    v, f, _ = box
    hand = ToyHand()
    poses = np.concatenate([_finger_pose(0.35)] * 2)
    trans = np.array([[0, 0, 0.010], [0, 0, 0.06]])
    forces = np.concatenate([region_force(TIP, 0.01), np.zeros((1, 24, 48))])
    free = refine(hand, poses, trans, ObjectBatch([v, v], f), forces, ForceOptConfig())
    tied = refine(hand, poses, trans, ObjectBatch([v, v], f), forces,
                  ForceOptConfig(temporal_weight=10.0))
    assert np.allclose(free.pose[1], poses[1], atol=1e-7)     # independent: frame 2 untouched
    assert not np.allclose(tied.pose[1], poses[1], atol=1e-4)  # coupled: frame 2 follows


def test_streaming_warm_start(box):
    v, f, q = box
    hand = ToyHand()
    tz = 0.010
    pose = _finger_pose(np.arcsin((tz - 0.003) / 0.02))
    s = StreamingRefiner(hand, ForceOptConfig(stream_iterations=30))
    r1 = s.step(pose[0], [0, 0, tz], v, f, region_force(TIP, 0.01)[0])
    r2 = s.step(pose[0], [0, 0, tz], v, f, region_force(TIP, 0.01)[0])
    d1, d2 = _tip_sd(hand, r1, q)[TIP], _tip_sd(hand, r2, q)[TIP]
    assert abs(d2) < abs(d1)   # the second frame starts from the first one's correction
    assert r2.config["iterations"] == 30
    # stream_carry = 0: every frame starts cold from its prediction (same input, same result)
    cold = StreamingRefiner(hand, ForceOptConfig(stream_iterations=30, stream_carry=0.0))
    c1 = cold.step(pose[0], [0, 0, tz], v, f, region_force(TIP, 0.01)[0])
    c2 = cold.step(pose[0], [0, 0, tz], v, f, region_force(TIP, 0.01)[0])
    assert np.array_equal(c1.pose, c2.pose) and np.array_equal(c1.trans, c2.trans)
    assert np.allclose(c1.pose, r1.pose)
    with pytest.raises(ValueError, match="stream_carry"):
        ForceOptConfig(stream_carry=1.5).validate()


def test_vertex_pairs_use_nearest_taxel_force(box):
    v, f, q = box
    hand = ToyHand()
    from drivers.glove_layout import default_layout

    lay = default_layout()
    hand.vertex_taxel = torch.as_tensor([int(np.flatnonzero(lay.region == j)[0]) for j in range(22)])
    tz = 0.010
    pose = _finger_pose(np.arcsin((tz - 0.003) / 0.02))
    res = refine(hand, pose, [[0, 0, tz]], ObjectBatch([v], f), region_force(TIP, 0.01),
                 ForceOptConfig(pairs="vertices"))
    assert _tip_sd(hand, res, q)[TIP] < 0.0008


def test_bad_config_and_inputs_are_rejected(box):
    v, f, _ = box
    with pytest.raises(ValueError, match="mode"):
        ForceOptConfig(mode="magic").validate()
    with pytest.raises(ValueError, match="pairs"):
        ForceOptConfig(pairs="faces").validate()
    with pytest.raises(ValueError, match="prior"):
        ForceOptConfig(prior="flat").validate()
    with pytest.raises(ValueError, match="sigmas"):
        ForceOptConfig(prior_sigma_trans_m=0.0).validate()
    with pytest.raises(ValueError, match="tactile"):
        refine(ToyHand(), np.zeros((1, 48)), np.zeros((1, 3)), ObjectBatch([v], f), None)
    with pytest.raises(ValueError, match="frames|poses"):
        refine(ToyHand(), np.zeros((2, 48)), np.zeros((2, 3)), ObjectBatch([v], f), None,
               ForceOptConfig(mode="fixed"))


def test_config_is_validated_on_construction_and_round_trips():
    import dataclasses
    import json

    # invalid settings fail where they are made, not at the first refine
    for bad in ({"mode": "magic"}, {"limits": "loose"}, {"dtype": "int8"}, {"dtype": "nope"},
                {"iterations": -1}):
        with pytest.raises(ValueError):
            ForceOptConfig(**bad)
    # a config changed in place is caught by validate() (refine calls it)
    cfg = ForceOptConfig()
    cfg.pairs = "faces"
    with pytest.raises(ValueError, match="pairs"):
        cfg.validate()
    # to_dict / from_dict, also through JSON (the tuple comes back as a list)
    cfg = ForceOptConfig(mode="fixed", prior="paper", prior_sigma_finger_rad=(0.1, 0.2, 0.3),
                         threads=None, dtype="float64")
    assert ForceOptConfig.from_dict(cfg.to_dict()) == cfg
    assert ForceOptConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    assert set(cfg.to_dict()) == {f.name for f in dataclasses.fields(ForceOptConfig)}
    with pytest.raises(ValueError, match="iteratons"):
        ForceOptConfig.from_dict({"iteratons": 3})


def test_result_config_restores_the_run(box):
    """RefineResult.config is the run's to_dict(): refining again from it repeats the run."""
    v, f, _ = box
    hand = ToyHand()
    pose = _finger_pose(0.2)
    cfg = ForceOptConfig(iterations=12, refresh_every=3)
    a = refine(hand, pose, [[0, 0, 0.004]], ObjectBatch([v], f), region_force(TIP, 0.01), cfg)
    b = refine(hand, pose, [[0, 0, 0.004]], ObjectBatch([v], f), region_force(TIP, 0.01),
               ForceOptConfig.from_dict(a.config))
    assert len(a.history) == 13 and a.history == b.history
    np.testing.assert_array_equal(a.pose, b.pose)
    assert not np.array_equal(a.pose, pose)          # it did move
