"""recon.force_hand (the hand model as the optimiser sees it) against recon.hand's own forward,
and the optimiser with the real hand on the real HOT sample."""
from __future__ import annotations

import numpy as np
import pytest
import torch


@pytest.fixture(scope="module")
def hands():
    from recon import hand as H
    from recon.force_hand import HotHandForward

    model = H.load(dtype=torch.float64)
    return model, HotHandForward(model, convention="model")


def test_fast_keypoints_joints_vertices_match_hand_model(hands):
    model, fh = hands
    rng = np.random.default_rng(0)
    pose = torch.as_tensor(rng.normal(0, 0.3, (3, 48)))
    trans = torch.as_tensor(rng.normal(0, 0.1, (3, 3)))
    out = model.forward(pose, trans)
    assert torch.allclose(fh.keypoints(pose, trans), out.region_keypoints, atol=1e-9)
    assert torch.allclose(fh.joints_t(pose, trans), out.joints, atol=1e-9)
    assert torch.allclose(fh.vertices_t(pose, trans), out.vertices, atol=1e-9)
    assert torch.allclose(fh.limit_loss(pose), model.limit_loss(pose), atol=1e-9)


def test_hot_convention_applies_r_fix(hands):
    from recon.force_hand import R_FIX

    model, fh = hands
    hot = fh.with_convention("hot")
    pose = torch.zeros(1, 48, dtype=torch.float64)
    t = torch.tensor([[0.1, 0.2, 0.3]], dtype=torch.float64)
    a = fh.keypoints(pose, torch.zeros_like(t)).numpy()[0]
    b = hot.keypoints(pose, t).numpy()[0]
    assert np.allclose(b, a @ R_FIX.T + t.numpy(), atol=1e-12)


def test_detects_hot_convention_and_scores_gt_exactly(hot_sample_seq, hands):
    from recon.eval_refine import Evaluator, detect_convention, load_gt_sequence

    _, fh = hands
    seq = load_gt_sequence(hot_sample_seq, max_frames=3)
    assert detect_convention(seq, fh) == "hot"
    ev = Evaluator([seq], fh, noise_mm=0.0)
    assert ev._before[0].mpjpe_mm == 0.0


def test_real_hand_batch_matches_single_frames(hot_sample_seq, hands):
    """Frames 4-6 of the sample, perturbed: batched and one-by-one refinement agree."""
    from recon.eval_refine import load_gt_sequence, perturb
    from recon.force_opt import ForceOptConfig, ObjectBatch, refine

    _, fh = hands
    hot = fh.with_convention("hot")
    seq = load_gt_sequence(hot_sample_seq, max_frames=7)
    idx = [4, 5, 6]
    seq.pose, seq.trans = seq.pose[idx], seq.trans[idx]
    seq.forces, seq.obj_vertices = seq.forces[idx], [seq.obj_vertices[i] for i in idx]
    p, t, _ = perturb([seq], hot, 8.0, seed=1)
    cfg = ForceOptConfig(iterations=30)
    batch = refine(hot, p[0], t[0], ObjectBatch(seq.obj_vertices, seq.faces), seq.forces, cfg)
    assert batch.diagnostics["pairs"].sum() > 0
    for k in range(3):
        one = refine(hot, p[0][k:k + 1], t[0][k:k + 1], ObjectBatch([seq.obj_vertices[k]], seq.faces),
                     seq.forces[k:k + 1], cfg)
        assert np.allclose(one.pose, batch.pose[k:k + 1], atol=5e-5)
        assert np.allclose(one.trans, batch.trans[k:k + 1], atol=5e-6)


def test_refinement_improves_simulated_grasps():
    """Two short simulated grasps (rigid bottle, deformable sponge): the default tactile
    refinement lowers MPJPE and PD and raises CIoU, and beats fixed-M on CIoU."""
    from recon.sim import simulate as sim
    from drivers.glove_layout import default_layout
    from recon import hand as H
    from recon.eval_refine import Evaluator, GTSequence
    from recon.force_hand import HotHandForward
    from recon.force_opt import ForceOptConfig
    from recon.sim.grasp import HandRig
    from recon.sim.objects import make_object

    lay = default_layout()
    rng = np.random.default_rng(11)
    rig = HandRig(H.load())
    seqs = []
    for k, cat in enumerate(("bottle", "sponge")):
        obj = make_object(cat, rng, k)
        _, fr = sim.simulate_sequence(obj, rig, rng, 24)
        fr = fr[10:22]                                   # the frames around contact
        seqs.append(GTSequence(cat, None, 1.0, np.zeros(3), np.stack([f.pose for f in fr]),
                               np.stack([f.trans for f in fr]),
                               lay.scatter(np.stack([f.force for f in fr])),
                               [f.obj_vertices for f in fr], np.asarray(obj.faces),
                               np.stack([f.hand_vertices for f in fr])))
    ev = Evaluator(seqs, HotHandForward.load(), noise_mm=13.6, seed=5)
    full = ev.run(ForceOptConfig())
    fixed = ev.run(ForceOptConfig(mode="fixed"))
    b, a = full.before, full.after
    assert a["mpjpe_mm"] < b["mpjpe_mm"]
    assert a["pd_mm"] < b["pd_mm"]
    assert a["ciou_pct"] > b["ciou_pct"]
    assert a["ciou_pct"] > fixed.after["ciou_pct"]


def test_region_basis_of_plain_means_reproduces_fast_keypoints(hands):
    """The per-frame basis with uniform taxel weights is exactly the fixed region-mean path."""
    from recon.force_opt import contact_weights

    _, fh = hands
    rng = np.random.default_rng(1)
    pose = torch.as_tensor(rng.normal(0, 0.3, (2, 48)))
    trans = torch.as_tensor(rng.normal(0, 0.1, (2, 3)))
    w = contact_weights(np.zeros((2, 24, 48)), np.zeros((2, 22), bool))
    assert np.allclose(w.sum(-1), 1.0)
    assert torch.allclose(fh.keypoints(pose, trans, fh.region_basis(w)),
                          fh.keypoints(pose, trans), atol=1e-12)


def test_contact_keypoint_is_the_force_weighted_taxel_centroid(hands):
    """A region with force gets the force-weighted centroid of its taxels on the posed skin;
    the others keep their plain mean."""
    from drivers.glove_layout import default_layout
    from recon.force_opt import contact_weights

    model, fh = hands
    lay = default_layout()
    rng = np.random.default_rng(2)
    pose = torch.as_tensor(rng.normal(0, 0.2, (1, 48)))
    trans = torch.zeros(1, 3, dtype=torch.float64)
    tax = np.zeros(lay.n_taxels)
    j = 3
    members = np.nonzero(np.asarray(lay.region) == j)[0]
    tax[members[:2]] = [1.0, 3.0]
    forces = lay.scatter(tax)[None]
    w = contact_weights(forces, np.arange(22)[None] == j)
    k = fh.keypoints(pose, trans, fh.region_basis(w)).numpy()[0]
    v = fh.vertices_t(pose, trans).numpy()[0]
    tri = fh.faces[np.asarray(model.taxel_tri)]
    taxels = np.einsum("tk,tkc->tc", np.asarray(model.taxel_bary, dtype=np.float64), v[tri])
    assert np.allclose(k[j], (taxels[members[0]] + 3 * taxels[members[1]]) / 4, atol=1e-9)
    plain = fh.keypoints(pose, trans).numpy()[0]
    others = np.arange(22) != j
    assert np.allclose(k[others], plain[others], atol=1e-12)
    assert not np.allclose(k[j], plain[j], atol=1e-4)


def test_net_prior_is_the_mahalanobis_distance_of_the_error_model(hot_sample_seq, hands):
    """prior="net": the reported L_o of a refined frame equals the pose change's Mahalanobis
    distance under the net's error model (finger components in each joint's anatomical frame);
    prior="paper": the plain squared change (radians, translation in trans_unit_m units)."""
    from recon.eval_refine import load_gt_sequence, perturb
    from recon.force_opt import ForceOptConfig, ObjectBatch, refine

    _, fh = hands
    hot = fh.with_convention("hot")
    seq = load_gt_sequence(hot_sample_seq, max_frames=6)
    p, t, _ = perturb([seq], hot, 10.0, seed=4)
    F = hot.limit_frames[1:]
    for prior in ("net", "paper"):
        cfg = ForceOptConfig(prior=prior, iterations=15)
        res = refine(hot, p[0], t[0], ObjectBatch(seq.obj_vertices, seq.faces), seq.forces, cfg)
        dp, dt = res.pose - p[0], res.trans - t[0]
        assert np.abs(dp).max() > 1e-3                       # it did move
        if prior == "net":
            comp = np.einsum("jck,bjk->bjc", F, dp[:, 3:].reshape(-1, 15, 3))
            expect = (((dp[:, :3] / cfg.prior_sigma_global_rad) ** 2).sum(1)
                      + ((comp / np.asarray(cfg.prior_sigma_finger_rad)) ** 2).sum((1, 2))
                      + ((dt / cfg.prior_sigma_trans_m) ** 2).sum(1))
        else:
            expect = (dp ** 2).sum(1) + ((dt / cfg.trans_unit_m) ** 2).sum(1)
        assert np.allclose(res.diagnostics["L_o"], expect, rtol=1e-3, atol=1e-9)
