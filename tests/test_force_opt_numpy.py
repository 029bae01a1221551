"""recon.force_opt_numpy (the keypoint path in numpy, gradients written out) against the torch
path's autograd: the same keypoints, gradients, energies and Adam iterates."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch


@pytest.fixture(scope="module")
def hand():
    from recon.force_hand import HotHandForward

    return HotHandForward.load(convention="model")


@pytest.fixture(scope="module")
def grasp():
    """12 frames around contact of a simulated sponge grasp (model convention): pose, trans,
    object vertices, faces, calibrated forces (the simulator's clean array)."""
    from drivers.glove_layout import default_layout
    from recon import hand as H
    from recon.sim import simulate as sim
    from recon.sim.grasp import HandRig
    from recon.sim.objects import make_object

    rng = np.random.default_rng(11)
    obj = make_object("sponge", rng, 1)
    _, fr = sim.simulate_sequence(obj, HandRig(H.load()), rng, 24)
    fr = fr[10:22]
    forces = default_layout().scatter(np.stack([f.force for f in fr]))
    assert forces.max() > 0
    return (np.stack([f.pose for f in fr]), np.stack([f.trans for f in fr]),
            [f.obj_vertices for f in fr], np.asarray(obj.faces), forces)


@pytest.mark.parametrize("convention", ["model", "hot"])
@pytest.mark.parametrize("per_frame", [False, True])
def test_keypoints_and_gradient_equal_autograd(hand, convention, per_frame):
    h = hand.with_convention(convention)
    rng = np.random.default_rng(3)
    B = 3
    pose, trans = rng.normal(0, 0.4, (B, 48)), rng.normal(0, 0.1, (B, 3))
    g = rng.normal(size=(B, 22, 3))
    if per_frame:
        reg = np.asarray(h.taxel_region)
        w = rng.random((B, 22, len(reg))) * (np.arange(22)[:, None] == reg[None])[None]
        w /= w.sum(-1, keepdims=True)
        basis_t, basis_n = h.region_basis(w), h.numpy_region_basis(w)
    else:
        basis_t, basis_n = None, h.numpy_region_basis()
    p = torch.tensor(pose, requires_grad=True)
    t = torch.tensor(trans, requires_grad=True)
    k = h.keypoints(p, t, basis_t)
    (k * torch.as_tensor(g)).sum().backward()
    kin = h.numpy_points()
    pts, state = kin.points(pose, trans, basis_n)
    gp, gt = kin.vjp(state, g)
    assert np.abs(pts - k.detach().numpy()).max() < 1e-12
    assert np.abs(gp - p.grad.numpy()).max() < 1e-12
    assert np.abs(gt - t.grad.numpy()).max() < 1e-12
    assert np.abs(p.grad.numpy()).max() > 0.1          # the check compares real gradients


def test_gradient_matches_central_differences(hand):
    rng = np.random.default_rng(4)
    pose, trans = rng.normal(0, 0.4, (1, 48)), rng.normal(0, 0.1, (1, 3))
    g = rng.normal(size=(1, 22, 3))
    kin, basis = hand.numpy_points(), hand.numpy_region_basis()
    f = lambda p: float((kin.points(p, trans, basis)[0] * g).sum())
    gp = kin.vjp(kin.points(pose, trans, basis)[1], g)[0]
    for i in rng.choice(48, 12, replace=False):
        d = np.zeros_like(pose)
        d[0, i] = 1e-6
        assert abs((f(pose + d) - f(pose - d)) / 2e-6 - gp[0, i]) < 1e-6


def test_pair_energies_and_derivatives_equal_autograd():
    """E and B per pair and d/dl, across every branch: inside, below l_min, the barrier's log
    range, beyond l_hat; kappa live and detached."""
    from recon import energies as en
    from recon.force_opt import ForceOptConfig
    from recon.force_opt_numpy import pair_energies_grad

    l = np.array([2e-6, 5e-6, 3e-5, 4e-4, 1.2e-3, 1.9e-3, 2.5e-3, 8e-3, 4e-4, 1e-3])
    sign = np.array([1, 1, 1, 1, 1, 1, 1, 1, -1, -1.0])
    force = np.array([0.0, 5e-6, 1e-5, 2e-4, 0.0, 1e-3, 1.0, 0.7, 4e-4, 0.0])   # kappa ~ 0 - 1
    for detach in (False, True):
        cfg = ForceOptConfig(detach_kappa=detach)
        e, b, de, db = pair_energies_grad(l, sign, force, cfg)
        lt = torch.tensor(l, requires_grad=True)
        k = en.kappa(torch.as_tensor(force), lt, cfg.l_min_m)
        if detach:
            k = k.detach()
        et = en.relative_energy(lt, k)
        bt = en.barrier(lt * torch.as_tensor(sign), k, cfg.l_hat_m, cfg.l_min_m)
        assert np.allclose(e, et.detach().numpy(), rtol=1e-12, atol=0)
        assert np.allclose(b, bt.detach().numpy(), rtol=1e-12, atol=1e-30)
        gt_e = torch.autograd.grad(et.sum(), lt, retain_graph=True)[0].numpy()
        gt_b = torch.autograd.grad(bt.sum(), lt)[0].numpy()
        assert np.allclose(de, gt_e, rtol=1e-10, atol=1e-12)
        assert np.allclose(db, gt_b, rtol=1e-10, atol=1e-12)
    assert (b != 0).sum() >= 7 and (db != 0).sum() >= 7 and (de != 0).sum() >= 6


def test_contact_slack_leaves_e_only_beyond_it():
    """E on max(l - slack, 0): nothing within the slack, the paper's E of the rest beyond it;
    the barrier does not change."""
    from recon.force_opt import ForceOptConfig
    from recon.force_opt_numpy import pair_energies_grad

    l = np.array([0.5e-3, 2.9e-3, 3.5e-3, 8e-3])
    sign, force = np.ones(4), np.full(4, 0.7)
    e0, b0, de0, _ = pair_energies_grad(l, sign, force, ForceOptConfig())
    e, b, de, _ = pair_energies_grad(l, sign, force, ForceOptConfig(contact_slack_m=0.003))
    assert np.all(e[:2] == 0) and np.all(de[:2] == 0)
    assert np.allclose(e[2:], 0.7 * (l[2:] - 0.003)) and np.allclose(de[2:], 0.7)
    assert np.allclose(e0, 0.7 * l) and np.array_equal(b, b0)
    with pytest.raises(ValueError, match="contact_slack_m"):
        ForceOptConfig(contact_slack_m=-0.001)


VARIANTS = [
    {}, {"mode": "fixed"}, {"mode": "fixed", "fixed_reach": True}, {"limits": "paper"},
    {"prior": "paper"}, {"temporal_weight": 1.0}, {"optimise_trans": False},
    {"optimise_fingers": False}, {"optimise_global_rot": False, "optimise_trans": False},
    {"detach_kappa": True}, {"use_b": False, "use_lo": False}, {"use_e": False, "use_lr": False},
    {"contact_keypoints": False}, {"force_rel_threshold": 0.1, "force_persist": 1},
    {"contact_slack_m": 0.003}, {"contact_slack_m": 0.003, "detach_kappa": True},
]


@pytest.mark.parametrize("kw", VARIANTS, ids=lambda kw: ",".join(kw) or "default")
def test_numpy_path_takes_the_torch_paths_iterates(hand, grasp, kw):
    """Every switch the numpy path implements, against the torch path in float64: the same
    poses, translations, loss history and diagnostics."""
    from recon.force_opt import ForceOptConfig, ObjectBatch, refine

    pose, trans, verts, faces, forces = grasp
    rng = np.random.default_rng(7)
    p0 = pose + rng.normal(0, 0.05, pose.shape)
    t0 = trans + rng.normal(0, 0.004, trans.shape)
    ob = ObjectBatch(verts, faces)
    c_t = ForceOptConfig(backend="torch", dtype="float64", iterations=40, **kw)
    c_n = replace(c_t, backend="numpy")
    rt = refine(hand, p0, t0, ob, forces, c_t, init_pose=p0 + 0.01, init_trans=t0 - 0.001)
    rn = refine(hand, p0, t0, ob, forces, c_n, init_pose=p0 + 0.01, init_trans=t0 - 0.001)
    assert rt.diagnostics["pairs"].sum() > 20              # the energies are in play
    assert np.abs(rt.pose - p0).max() > 1e-3                # and the pose moved
    assert np.allclose(rn.pose, rt.pose, atol=1e-9)
    assert np.allclose(rn.trans, rt.trans, atol=1e-10)
    assert np.allclose(rn.history, rt.history, rtol=1e-9, atol=1e-12)
    for k, v in rt.diagnostics.items():
        assert np.allclose(rn.diagnostics[k], v, rtol=1e-8, atol=1e-12), k
    assert rn.config["backend"] == "numpy" and rt.config["backend"] == "torch"


def test_numpy_batch_equals_frame_by_frame_and_streaming_uses_it(hand, grasp):
    from recon.force_opt import ForceOptConfig, ObjectBatch, StreamingRefiner, refine

    pose, trans, verts, faces, forces = grasp
    cfg = ForceOptConfig(iterations=30)
    batch = refine(hand, pose + 0.03, trans, ObjectBatch(verts, faces), forces, cfg)
    for k in (0, 5, 11):
        one = refine(hand, pose[k:k + 1] + 0.03, trans[k:k + 1], ObjectBatch([verts[k]], faces),
                     forces[k:k + 1], cfg)
        assert np.allclose(one.pose, batch.pose[k:k + 1], atol=1e-12)
        assert np.allclose(one.trans, batch.trans[k:k + 1], atol=1e-12)
    s = StreamingRefiner(hand, ForceOptConfig(stream_carry=0.0))
    r = s.step(pose[3] + 0.03, trans[3], verts[3], faces, forces[3])
    ref = refine(hand, pose[3:4] + 0.03, trans[3:4], ObjectBatch([verts[3]], faces), forces[3:4],
                 ForceOptConfig(iterations=ForceOptConfig().stream_iterations))
    assert r.config["backend"] == "numpy"
    assert np.allclose(r.pose, ref.pose, atol=1e-12)


def test_vertices_ablation_and_toy_hands_take_the_torch_path(hand):
    from recon.force_opt import ForceOptConfig
    from recon.force_opt_numpy import supports

    assert supports(hand, ForceOptConfig())
    assert not supports(hand, ForceOptConfig(pairs="vertices"))
    assert not supports(hand, ForceOptConfig(backend="torch"))
    assert not supports(object(), ForceOptConfig())
    with pytest.raises(ValueError, match="backend"):
        ForceOptConfig(backend="jax")
