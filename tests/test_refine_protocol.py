"""The realistic protocol of the force-aware refinement (issue 17): the start model's AR(1) and
heavy-tailed statistics, the ray bias and the occluded/contact fingers, the object degradation
reaching the requested IoU, forces read through the calibration, the prior file round trip, and
the check that the prior is not the start model's noise parameters."""
from __future__ import annotations

import json

import numpy as np
import pytest

from recon.refine_start import StartModel, ar1, finger_visibility, realistic_start, unit_errors


@pytest.fixture(scope="module")
def hand():
    from recon.force_hand import HotHandForward

    return HotHandForward.load(convention="model")


@pytest.fixture(scope="module")
def sphere_seqs(hand):
    """Two 6-frame sequences: the flat hand at rest above a 4 cm sphere (model frame)."""
    import open3d as o3d

    from recon.eval_refine import GTSequence

    m = o3d.geometry.TriangleMesh.create_sphere(0.04, 16)
    v, f = np.asarray(m.vertices) + [-0.08, -0.05, 0.0], np.asarray(m.triangles)
    T = 6
    return [GTSequence(f"s{k}", None, 1.0, np.zeros(3), np.zeros((T, 48)), np.zeros((T, 3)),
                       np.zeros((T, 24, 48)), [v] * T, f, camera=np.array([0.0, -0.5, 0.0]),
                       category="sphere") for k in range(2)]


@pytest.fixture(scope="module")
def sim_dir(tmp_path_factory):
    """Two 6-frame simulated grasps (box, sponge) with the realistic sensor, no depth."""
    from recon.sim.generate import SimConfig, generate

    out = tmp_path_factory.mktemp("refine_sim")
    generate(out, SimConfig(categories=("box", "sponge"), sequences=2, frames=6, seed=11,
                            depth=False, occupancy_points=0), workers=1)
    return out


# ---- the start model ----------------------------------------------------------------------------
def test_ar1_keeps_variance_and_correlates():
    x = np.random.default_rng(0).normal(size=(40000, 2))
    y = ar1(x, 0.9)
    assert np.allclose(y.std(0), 1.0, atol=0.06)
    lag1 = (y[1:] * y[:-1]).mean(0) / y.var(0)
    assert np.allclose(lag1, 0.9, atol=0.02)


def test_start_errors_are_correlated_heavy_tailed_and_biased_along_the_ray(hand):
    model = StartModel()
    rng = np.random.default_rng(1)
    T, n = 400, 60
    ray = np.tile([0.0, 0.0, 1.0], (T, 1))
    gain = np.ones((T, 5))
    gain[:, 4] = 2.0    # the thumb occluded / touching in every frame
    dp, dt = zip(*[unit_errors(model, T, rng, hand.limit_frames, ray, gain) for _ in range(n)])
    dp, dt = np.stack(dp), np.stack(dt)                       # (n, T, 48), (n, T, 3)
    # AR(1): lag-1 correlation of every component about rho
    g = dp[:, :, :3]
    g = g - g.mean(1, keepdims=True)
    lag1 = (g[:, 1:] * g[:, :-1]).mean((0, 1)) / (g * g).mean((0, 1))
    assert np.all(np.abs(lag1 - model.rho) < 0.05), lag1
    # heavy tails over the data set (per-sequence scales + t innovations): excess kurtosis > 1
    z = dp[:, :, 3:].reshape(-1)
    kurt = np.mean(z ** 4) / np.mean(z ** 2) ** 2 - 3.0
    assert kurt > 1.0, kurt
    # ray bias: the error along the ray has the model's mean, the others none
    assert dt[..., 2].mean() == pytest.approx(model.ray_bias_m, abs=0.0015)
    assert abs(dt[..., 0].mean()) < 0.0015 and abs(dt[..., 1].mean()) < 0.0015
    # the thumb (joints 13-15) errors are scaled by its gain
    from recon.hand.skeleton import FINGER_JOINTS

    rms = lambda j: np.sqrt(np.mean(dp[:, :, 3 * j:3 * j + 3] ** 2))
    thumb = np.mean([rms(j) for j in FINGER_JOINTS["thumb"]])
    index = np.mean([rms(j) for j in FINGER_JOINTS["index"]])
    assert 1.4 < thumb / index < 2.8


def test_start_model_is_not_the_prior_defaults():
    from recon.force_opt import NET_SIGMA_FINGER_RAD, NET_SIGMA_GLOBAL_RAD, NET_SIGMA_TRANS_M

    m = StartModel()
    assert m.trans_m != NET_SIGMA_TRANS_M and m.global_rad != NET_SIGMA_GLOBAL_RAD
    assert tuple(m.finger_rad) != tuple(NET_SIGMA_FINGER_RAD)
    with pytest.raises(ValueError, match="rho"):
        StartModel(rho=1.0)
    with pytest.raises(ValueError, match="dof"):
        StartModel(dof=2.0)


def test_visibility_and_realistic_start_hit_target(hand, sphere_seqs):
    s = sphere_seqs[0]
    # camera below the hand (palm side, -y): the sphere sits between it and some fingers
    occl, touch = finger_visibility(hand, s.pose, s.trans, s.obj_vertices, s.faces, s.camera)
    assert occl.shape == (6, 5) and occl.any() and not occl.all()
    far = finger_visibility(hand, s.pose, s.trans, s.obj_vertices, s.faces,
                            np.array([0.0, 0.5, 0.0]))[0]     # from the back of the hand
    assert not far.any()
    sp, st, alpha, info = realistic_start(sphere_seqs, hand, StartModel(target_mpjpe_mm=10.0),
                                          seed=3, cameras=[x.camera for x in sphere_seqs])
    from recon import metrics as M

    err = np.concatenate([M.mpjpe_mm(hand.joints(p, t), hand.joints(x.pose, x.trans))
                          for p, t, x in zip(sp, st, sphere_seqs)])
    assert err.mean() == pytest.approx(10.0, rel=1e-3) and alpha > 0
    sp2 = realistic_start(sphere_seqs, hand, StartModel(target_mpjpe_mm=10.0), seed=3,
                          cameras=[x.camera for x in sphere_seqs])[0]
    sp3 = realistic_start(sphere_seqs, hand, StartModel(target_mpjpe_mm=10.0), seed=4,
                          cameras=[x.camera for x in sphere_seqs])[0]
    assert np.array_equal(sp[0], sp2[0]) and not np.array_equal(sp[0], sp3[0])
    assert info["occluded"][0].shape == (6, 5)


# ---- the object --------------------------------------------------------------------------------
def test_object_degradation_reaches_the_requested_iou(sphere_seqs):
    from recon.refine_object import ObjectDegradation, degrade, object_error

    cfg = ObjectDegradation(target_iou_pct=81.0, calibration_frames=2)
    objs, info = degrade(sphere_seqs, [False, False], [None, None], cfg, seed=5)
    assert info["iou_pct"] == pytest.approx(81.0, abs=2.0)
    assert 1.0 < info["cd_mm"] < 20.0 and info["amplitude_rel"] > 0
    # every frame (not only the calibration frames) is off by about the same amount
    iou, cd = object_error(objs[1][3], sphere_seqs[1].obj_vertices[3], sphere_seqs[1].faces)
    assert 70.0 < iou < 92.0 and cd > 1.0
    # the topology is kept; the frames differ (per-frame jitter) but stay correlated
    assert objs[0][0].shape == sphere_seqs[0].obj_vertices[0].shape
    assert not np.array_equal(objs[0][0], objs[0][1])


def test_deformables_get_their_rest_shape():
    from recon.refine_object import rest_shapes

    v0 = np.random.default_rng(0).normal(size=(20, 3))
    dented = v0.copy()
    dented[:5] *= 0.9
    lift = np.array([[0, 0, 0], [0, 0, 0.01]], float)
    rest = rest_shapes([v0, dented + lift[1]], lift, deformable=True)
    assert np.allclose(rest[1], v0 + lift[1])          # undeformed, moved with the object
    rigid = rest_shapes([v0, dented], None, deformable=False)
    assert np.array_equal(rigid[1], dented)


# ---- forces --------------------------------------------------------------------------------------
def test_forces_are_read_through_the_calibration(sim_dir):
    from drivers.glove_convert import default_calibration
    from recon.eval_refine import load_gt_dataset
    from recon.refine_protocol import read_forces

    seqs = load_gt_dataset(sim_dir)
    s = max(seqs, key=lambda x: x.forces.sum())
    assert s.force_raw is not None and s.forces.sum() > 0
    f = read_forces(s.force_raw)
    # what a recording reads (the simulator's `force` came the same way), not the clean array
    assert np.allclose(f, s.forces, atol=1e-9)
    from drivers.hot import HotSequence

    gt = np.stack([fr.pointcloud()["force_gt"] for fr in HotSequence(s.path).frames])
    assert not np.allclose(f, gt)
    # another calibration gives other forces from the same counts
    cal = default_calibration()
    doc = cal.to_json()
    for b in doc["blocks"]:
        b["A"] = b["A"] * 1.5
    other = type(cal).from_json(doc)
    assert not np.allclose(read_forces(s.force_raw, other), f)


# ---- the prior -----------------------------------------------------------------------------------
def test_prior_file_round_trip_and_config(tmp_path, hand, sphere_seqs):
    from recon.force_opt import ForceOptConfig, prior_parameterisation
    from recon.refine_prior import fit_prior, load_prior, prior_config, save_prior

    sp, st, _, _ = realistic_start(sphere_seqs, hand, StartModel(target_mpjpe_mm=12.0), seed=9,
                                   cameras=[x.camera for x in sphere_seqs])
    doc = fit_prior(hand, [x.pose for x in sphere_seqs], [x.trans for x in sphere_seqs], sp, st,
                    source={"seed": 9})
    assert doc["mpjpe_mm"] == pytest.approx(12.0, rel=1e-3)
    assert np.asarray(doc["sigma_joint_rad"]).shape == (15, 3)
    p = tmp_path / "prior.json"
    save_prior(doc, p)
    back = load_prior(p)
    assert back == json.loads(json.dumps(doc))
    cfg = ForceOptConfig(**prior_config(back))
    assert cfg.prior_sigma_trans_m == doc["sigma_trans_m"]
    A, t_unit, _ = prior_parameterisation(cfg, hand)
    # the per-joint sigmas set the whitening: column norms of A_j = sigma_j x prior_step
    cols = np.linalg.norm(A.numpy()[1:], axis=1)
    assert np.allclose(cols, np.asarray(doc["sigma_joint_rad"]) * cfg.prior_step, rtol=1e-6)
    assert ForceOptConfig.from_dict(cfg.to_dict()) == cfg
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"format": "vitam-prior", "version": 1, "sigma_trans_m": -1}))
    with pytest.raises(ValueError, match="sigma"):
        load_prior(bad)
    with pytest.raises(ValueError, match="no such file"):
        load_prior(tmp_path / "missing.json")


def test_prior_must_not_be_the_noise_parameters(hand, sphere_seqs):
    """A prior fitted on another seed passes; one copied from the start model's parameters
    (x alpha) is refused - and the fitted one is measurably different from them."""
    from recon.refine_prior import assert_not_noise, fit_prior

    model = StartModel(target_mpjpe_mm=12.0)
    cams = [x.camera for x in sphere_seqs]
    _, _, alpha, _ = realistic_start(sphere_seqs, hand, model, seed=1, cameras=cams)
    vp, vt, _, _ = realistic_start(sphere_seqs, hand, model, seed=2, cameras=cams)  # validation
    fitted = fit_prior(hand, [x.pose for x in sphere_seqs], [x.trans for x in sphere_seqs],
                       vp, vt)
    assert_not_noise(fitted, model, alpha)
    noise = np.array([alpha * model.trans_m, alpha * model.global_rad,
                      *(alpha * np.asarray(model.finger_rad))])
    got = np.array([fitted["sigma_trans_m"], fitted["sigma_global_rad"],
                    *fitted["sigma_finger_rad"]])
    assert np.all(np.abs(got / noise - 1) > 0.02), got / noise
    copied = dict(fitted, sigma_trans_m=noise[0], sigma_global_rad=noise[1],
                  sigma_finger_rad=list(noise[2:]))
    with pytest.raises(ValueError, match="noise parameters"):
        assert_not_noise(copied, model, alpha)


# ---- the CLI -------------------------------------------------------------------------------------
def test_cli_prior_and_table(sim_dir, tmp_path):
    from capture.cli import main

    out = tmp_path / "prior.json"
    assert main(["eval", "prior", "--data", str(sim_dir), "--out", str(out), "--seed", "5",
                 "--max-frames", "3"]) == 0
    doc = json.loads(out.read_text())
    assert doc["format"] == "vitam-prior" and doc["source"]["seed"] == 5
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["eval", "table", "--data", str(sim_dir), str(sim_dir), "--prior", str(out),
                   "--iterations", "5", "--max-frames", "3", "--bootstrap", "20", "--json",
                   "--quiet"])
    assert rc == 0
    rep = json.loads(buf.getvalue())
    assert set(rep["rows"]) == {"tactile", "fixed-M (same pairing)", "fixed-M (3 mm rule)",
                                "strict-paper tactile", "strict-paper fixed-M"}
    row = rep["rows"]["tactile"]
    assert {"all", "box", "sponge"} <= set(row) and row["all"]["sequences"] == 4
    lo, hi = row["all"]["ci95_pct"]["mpjpe_mm"]
    assert lo <= row["all"]["change_pct"]["mpjpe_mm"] <= hi
    assert [s["seed"] for s in rep["sets"]] == [0, 1] and rep["sets"][0]["raw_forces"] == 2
    strict = rep["rows"]["strict-paper tactile"]["config"]
    assert strict["prior"] == "paper" and strict["force_reach_m"] == 0.0
    assert not strict["contact_keypoints"]
    assert rep["rows"]["tactile"]["config"]["prior_sigma_trans_m"] == doc["sigma_trans_m"]
