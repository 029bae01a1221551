"""HOT-sim end to end with the real hand model: the generator's output read back with the HOT
reader and checked against independent geometry (recon.geometry, full winding sums)."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from drivers.glove_layout import default_layout
from drivers.hot import HotSequence, find_sequences, load_npz_safe

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    from recon.sim.generate import SimConfig, generate

    out = tmp_path_factory.mktemp("hotsim")
    # the ideal sensor: these tests use the forces as a contact indicator (forces only near
    # the object, none after release); the realistic sensor is tested in test_sim_sensor.py
    cfg = SimConfig(categories=("box", "sponge", "plasticine"), sequences=3, frames=12, seed=7,
                    width=160, height=100, occupancy_points=4000, protocol="full",
                    sensor="ideal")
    res = generate(out, cfg, workers=1)
    return out, cfg, res


@pytest.fixture(scope="module")
def hand():
    from recon.hand import load

    return load()


def _seqs(out):
    return {HotSequence(p).name.split("-")[0]: HotSequence(p) for p in find_sequences(out)}


def _frame(seq, i):
    return load_npz_safe(seq[i].path / "pointcloud.npz"), load_npz_safe(seq[i].path / "points.npz")


def _metres(x, pc):
    c, s = pc["norm"][:3], pc["norm"][3]
    return np.asarray(x, np.float64) * s + c


def test_layout_reader_and_splits(run):
    out, cfg, res = run
    seqs = _seqs(out)
    assert set(seqs) == {"box00", "sponge00", "plasticine00"}
    for name, seq in seqs.items():
        assert len(seq) == cfg.frames
        assert seq.forces().shape == (cfg.frames, 24, 48)
        class_dir = seq.path.parents[2]
        listed = sum(((class_dir / f"{s}.lst").read_text().split() for s in ("train", "val", "test")), [])
        assert listed == [seq.name]
    pc, pt = _frame(seqs["box00"], 5)
    with np.load(seqs["box00"][5].path / "pointcloud.npz", allow_pickle=True) as z:
        assert z["normals"].dtype == object and z["normals"].item() is None
    assert pc["points"].dtype == np.float64 and pc["points"].shape[1] == 3
    assert pc["pc_ply"].shape == (10000, 3) and pc["pc_ply"].dtype == np.float32
    assert pt["points"].shape == (4000, 3) and pt["occupancies"].dtype == np.float32
    assert pt["faces"].dtype == np.int32 and pt["mano"].shape == (17, 3)
    np.testing.assert_array_equal(pt["wrist_rot"], pt["mano"][0])
    # normalisation as in docs/hot-format.md
    ply = pc["pc_ply"].astype(np.float64)
    c = ply.mean(0)
    assert pc["norm"][3] == pytest.approx(2 * np.linalg.norm(ply - c, axis=1).max(), rel=1e-6)


def test_matches_reference_sample_keys_and_dtypes(run, hot_sample_seq):
    out, _, _ = run
    mine = _seqs(out)["sponge00"][3].path
    ref = next(iter(sorted(hot_sample_seq.iterdir())))
    for fname in ("pointcloud.npz", "points.npz"):
        with np.load(ref / fname, allow_pickle=True) as r, np.load(mine / fname, allow_pickle=True) as m:
            assert set(r.files) <= set(m.files)
            for k in r.files:
                assert r[k].dtype == m[k].dtype, (fname, k)
                # sizes that legitimately differ: point counts, mesh sizes, the reduced
                # occupancy sample count of this test run, the hand model's vertex count
                if k not in ("points", "points_obj", "faces", "pc_hand", "occupancies",
                             "contact") and r[k].dtype != object:
                    assert r[k].shape == m[k].shape, (fname, k)


def test_mano_rows_reproduce_gt_hand(run, hand):
    from recon.hand.hot_adapter import pose_hot

    out, _, _ = run
    seq = _seqs(out)["sponge00"]
    pc, pt = _frame(seq, 8)
    c, s = pc["norm"][:3], pc["norm"][3]
    posed = pose_hot(hand, pt["mano"], c, s)
    np.testing.assert_allclose(posed["vertices"], pt["pc_hand"], atol=2e-4 / s)
    np.testing.assert_allclose(posed["joints"], pt["joints"], atol=2e-4 / s)


def test_occupancy_agrees_with_independent_inside_test(run):
    from recon.geometry import is_inside
    from recon.sim.winding import winding_numbers

    out, _, _ = run
    for seq in _seqs(out).values():
        for i in (0, 9):
            _, pt = _frame(seq, i)
            v, f, p, occ = pt["points_obj"], pt["faces"], pt["points"], pt["occupancies"]
            uni = p[:3200]
            ins = is_inside(uni, v, f, nsamples=5)
            assert ((occ[:3200] < -0.5) == ins).mean() >= 0.99
            sub = np.random.default_rng(0).choice(len(p), 150, replace=False)
            np.testing.assert_allclose(-occ[sub], winding_numbers(p[sub], v, f), atol=5e-3)


def test_point_cloud_on_gt_surfaces_within_noise(run, hand):
    from recon.geometry import nearest_surface_distance
    from recon.sim.camera import CameraConfig

    out, _, _ = run
    cfg = CameraConfig()
    for seq in _seqs(out).values():
        for i in (0, 10):
            pc, pt = _frame(seq, i)
            P = _metres(pc["points"], pc)
            assert len(P) > 200
            d = np.minimum(nearest_surface_distance(P, _metres(pt["points_obj"], pc), pt["faces"]),
                           nearest_surface_distance(P, _metres(pt["pc_hand"], pc), hand.faces))
            T = pc["camera_T_cw"]
            z = (P @ T[:3, :3].T + T[:3, 3])[:, 2]
            sigma = z ** 2 * cfg.sigma_disparity_px / (pc["camera_K"][0, 0] * cfg.baseline_m)
            assert np.median(d) < np.median(sigma) + 3e-4
            # depth noise is along the ray, so the surface distance is at most |dz| (+ float32)
            assert np.mean(d < 5 * sigma + 1e-4) > 0.99


def test_forces_only_on_layout_cells_and_near_the_object(run):
    from recon.geometry import signed_distance

    out, _, _ = run
    lay = default_layout()
    connected = lay.connected
    any_active = 0
    for seq in _seqs(out).values():
        F = seq.forces()
        assert (F >= 0).all() and (F[:, ~connected] == 0).all()
        assert (F[0] == 0).all()                         # frame 1: hand away from the object
        assert F.max() < 0.05
        for i in range(len(seq)):
            pc, pt = _frame(seq, i)
            active = lay.gather(pc["force"]) > 0
            if not active.any():
                continue
            any_active += 1
            tax = _metres(pt["taxels"], pc)[active]
            sd = signed_distance(tax, _metres(pt["points_obj"], pc), pt["faces"])
            assert sd.max() < 0.007, (seq.name, i, sd.max())
    assert any_active > 5


def test_raw_counts_replay_to_forces(run):
    from drivers.glove_convert import default_calibration
    from recon.sim.simulate import FORCE_SCALE

    out, _, _ = run
    seq = _seqs(out)["sponge00"]
    cal = default_calibration()
    for i in range(len(seq)):
        pc, _ = _frame(seq, i)
        assert pc["force_raw"].dtype == np.uint16
        back = cal.force(pc["force_raw"]) / FORCE_SCALE
        on = pc["force"] > 0.002
        if on.any():
            np.testing.assert_allclose(back[on], pc["force"][on], rtol=0.15, atol=5e-4)  # ADC noise


def test_rigid_keeps_shape_deformables_dent_plasticine_stays(run):
    out, _, _ = run
    seqs = _seqs(out)

    def disp(seq):
        pc0, pt0 = _frame(seq, 0)
        s = pc0["norm"][3]
        out = []
        for i in range(len(seq)):
            _, pt = _frame(seq, i)
            rest = pt0["points_obj"] + (pt["obj_translation"] - pt0["obj_translation"]) / s
            out.append(np.linalg.norm(pt["points_obj"] - rest, axis=1).max() * s)
        return np.array(out), np.array([lay_force(seq, i) for i in range(len(seq))])

    def lay_force(seq, i):
        return seq[i].force().sum()

    d_box, f_box = disp(seqs["box00"])
    assert d_box.max() < 1e-6 and f_box.max() > 0
    d_sp, f_sp = disp(seqs["sponge00"])
    loaded = np.argmax(f_sp)
    assert d_sp[loaded] > 0.001
    assert d_sp[-1] < 0.5 * d_sp.max()               # elastic: recovers after release
    d_pl, f_pl = disp(seqs["plasticine00"])
    assert d_pl.max() > 0.001
    assert f_pl[-1] == 0 and d_pl[-1] > 0.9 * d_pl.max()    # plastic: dent stays


def test_no_interpenetration_beyond_skin_tolerance(run):
    from recon.geometry import signed_distance
    from recon.sim.contact import SKIN_TOL_M

    out, _, _ = run
    for seq in _seqs(out).values():
        touched = False
        for i in range(len(seq)):
            pc, pt = _frame(seq, i)
            sd = signed_distance(_metres(pt["pc_hand"], pc), _metres(pt["points_obj"], pc), pt["faces"])
            assert -sd.min() <= SKIN_TOL_M + 2e-4, (seq.name, i, -sd.min())
            touched |= bool((sd < 0.003).any())
            # true contact labels per hand vertex: inside or within 3 mm
            assert ((sd < 0.003) == (pt["contact_hand"] > 0)).mean() > 0.99
        assert touched


def test_sequences_import_as_sessions(run, tmp_path):
    from recon.sim.generate import write_sessions
    from sessions.reader import open_session

    out, cfg, _ = run
    sub = out / "003"                      # the sponge class only: one sequence
    paths = write_sessions(sub, tmp_path / "sess")
    assert len(paths) == 1
    with open_session(paths[0]) as s:
        assert len(s.glove) == cfg.frames and len(s.camera) == cfg.frames
        seq = _seqs(out)["sponge00"]
        np.testing.assert_allclose(s.glove.force(), seq.forces())


def _cli(*args, timeout=240):
    # via main() (as the `capture` script does), not `-m capture.cli`, whose __main__ module
    # would hold a second CommandError class
    code = "import sys; from capture.cli import main; sys.exit(main(sys.argv[1:]))"
    return subprocess.run([sys.executable, "-c", code, *args], cwd=REPO,
                          capture_output=True, text=True, timeout=timeout)


def test_cli_deterministic_by_seed_and_independent_of_workers(tmp_path):
    common = ["--categories", "sphere,toy", "--sequences", "2", "--frames", "8", "--seed", "3",
              "--views", "2", "--resolution", "96x60", "--occupancy-points", "1000", "--quiet"]
    a = _cli("simulate", "--out", str(tmp_path / "a"), *common)
    assert a.returncode == 0, a.stderr
    assert "wrote 2 sequences" in a.stdout
    b = _cli("simulate", "--out", str(tmp_path / "b"), "--workers", "2", *common)
    assert b.returncode == 0, b.stderr
    fa = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*.npz"))
    fb = sorted(p.relative_to(tmp_path / "b") for p in (tmp_path / "b").rglob("*.npz"))
    assert fa == fb and len(fa) == 2 * 2 * 8 * 2          # sequences x views x frames x files
    lst = (tmp_path / "a" / "005" / "train.lst").read_text().split() + \
        (tmp_path / "a" / "005" / "val.lst").read_text().split() + \
        (tmp_path / "a" / "005" / "test.lst").read_text().split()
    assert sorted(lst) == ["toy00-Sequence001-Depth001", "toy00-Sequence001-Depth002"]
    for rel in fa:
        A, B = load_npz_safe(tmp_path / "a" / rel), load_npz_safe(tmp_path / "b" / rel)
        assert A.keys() == B.keys()
        for k in A:
            np.testing.assert_array_equal(A[k], B[k], err_msg=f"{rel}:{k}")


def test_seed_changes_objects_and_grasps():
    from recon.sim.generate import SimConfig, object_for
    from recon.sim.grasp import make_plan

    a, b = SimConfig(seed=1), SimConfig(seed=2)
    (oa, pa), (ob, pb) = object_for(a, "toy", 0), object_for(b, "toy", 0)
    assert not np.allclose(oa.extent, ob.extent)
    oa2, pa2 = object_for(a, "toy", 0)
    np.testing.assert_array_equal(pa, pa2)
    pl1 = make_plan(oa, np.random.default_rng([1, 2, 0]), 60)
    pl2 = make_plan(oa, np.random.default_rng([2, 2, 0]), 60)
    assert not np.allclose(pl1.approach_dir, pl2.approach_dir)


@pytest.mark.parametrize("args, msg", [
    (["--categories", "bottle,teapot"], "unknown object categories"),
    (["--frames", "1"], "--frames"),
    (["--resolution", "640"], "--resolution"),
    (["--workers", "0"], "--workers"),
    (["--camera", "kinect"], "--camera"),
    (["--sensor", "perfect"], "--sensor"),
])
def test_cli_bad_input_one_line_error(tmp_path, args, msg):
    r = _cli("simulate", "--out", str(tmp_path / "o"), *args, timeout=60)
    assert r.returncode != 0
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and msg in lines[0] and "internal error" not in lines[0]


def test_hot_protocol_grasps_early_and_holds_to_the_end(hand):
    """The default (HOT) protocol: contact within the first few frames, never released; the
    full protocol approaches for longer and ends with the hand off the object."""
    from recon.sim.generate import SimConfig, get_rig, object_for
    from recon.sim.simulate import simulate_sequence

    cfg = SimConfig(seed=11)
    obj, _ = object_for(cfg, "bottle", 0)
    rig = get_rig(cfg.hand)
    seen = {}
    for protocol in ("hot", "full"):
        plan, frames = simulate_sequence(obj, rig, np.random.default_rng([11, 2, 0]), 50,
                                         protocol=protocol)
        touching = np.array([f.force_gt.sum() > 0 for f in frames])    # true contact
        seen[protocol] = (plan, [f.phase for f in frames], touching)
    plan, phases, touching = seen["hot"]
    assert "release" not in phases and phases[0] == "approach" and phases[-1] == "hold"
    assert phases.count("approach") <= 3
    assert touching[-1] and touching.mean() > 0.75
    _, phases_f, touching_f = seen["full"]
    assert phases_f[-1] == "release" and phases_f.count("approach") >= 10
    assert not touching_f[-1] and touching_f.mean() < touching.mean()
    with pytest.raises(ValueError, match="protocol"):
        SimConfig(protocol="bogus")
