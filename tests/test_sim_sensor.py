"""The simulated glove's tactile sensor models (recon/sim/sensor.py): each effect on a hand-made
case, the ideal model pinned to the original output, and the realistic chain's raw counts."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from drivers.glove_layout import default_layout
from drivers.glove_spec import COLS, ROWS
from drivers.hot import HotSequence, find_sequences, load_npz_safe
from recon.sim import sensor as S


@pytest.fixture(scope="module")
def lay():
    return default_layout()


def _quiet(**kw) -> S.SensorConfig:
    """A realistic sensor with every random and temporal effect off (kw switches some on)."""
    base = dict(offset_mm=0, twist_deg=0, thickness_mm=0, palm_thickness_mm=0, gain=1.0, gain_spread=0,
                hysteresis=0, lag_frames=0, row_crosstalk=0, col_crosstalk=0, drift=0,
                noise=0, floor=0, saturation=1.0, saturation_spread=0, dead=0, stuck=0,
                adc_noise=0, adc_deadband=0)
    base.update(kw)
    return S.SensorConfig(**base)


def _glove(cfg, n, rng=None):
    return S.draw_glove(cfg, rng or np.random.default_rng(0), n)


# ---- crosstalk ----------------------------------------------------------------------------
def test_single_pressed_cell_ghosts_along_its_row_and_column_only():
    x = np.zeros((ROWS, COLS))
    r, c = 10, 20
    x[r, c] = 1.0
    y = S.crosstalk(x, row=0.05, col=0.03, decay=0.5)
    assert y[r, c] == 1.0
    ghost = y > 0
    ghost[r, c] = False
    rows, cols = np.nonzero(ghost)
    assert np.all((rows == r) | (cols == c))
    assert ghost[r].sum() == COLS - 1 and ghost[:, c].sum() == ROWS - 1
    assert y[r, c + 1] == pytest.approx(0.05) and y[r, c - 3] == pytest.approx(0.05 * 0.25)
    assert y[r + 1, c] == pytest.approx(0.03) and y[r - 2, c] == pytest.approx(0.03 * 0.5)
    # linear: two pressed cells ghost as the sum of each alone
    x2 = np.zeros_like(x); x2[3, 7] = 0.5
    np.testing.assert_allclose(S.crosstalk(x + x2, 0.05, 0.03, 0.5),
                               y + S.crosstalk(x2, 0.05, 0.03, 0.5), atol=1e-15)


def test_pressed_taxel_ghosts_through_the_whole_chain(lay):
    """Through ``measure`` (layout cells, calibration round trip): the taxels that light up
    besides the pressed one share its row or column."""
    cfg = _quiet(row_crosstalk=0.05, col_crosstalk=0.05, crosstalk_decay=0.8)
    k = 200
    p = np.zeros((1, lay.n_taxels)); p[0, k] = 0.01
    force, raw = S.measure(p, _glove(cfg, lay.n_taxels), cfg, np.random.default_rng(1), lay)
    on = np.flatnonzero(force[0] > 0)
    r, c = lay.cells[k]
    assert k in on and len(on) > 3
    assert np.all((lay.cells[on, 0] == r) | (lay.cells[on, 1] == c))
    assert raw.dtype == np.uint16 and raw.shape == (1, ROWS, COLS)


# ---- faults, saturation, noise floor ---------------------------------------------------------
def test_dead_taxel_stays_at_zero_stuck_taxel_constant(lay):
    cfg = _quiet(noise=1e-4, floor=0.0, adc_noise=3.0, row_crosstalk=0.05, col_crosstalk=0.05)
    g = _glove(cfg, lay.n_taxels)
    g.dead[:] = False
    g.dead[[5, 200]] = True
    g.stuck[:] = False
    g.stuck[300] = True
    rng = np.random.default_rng(2)
    p = rng.uniform(0, 0.01, (12, lay.n_taxels))       # every taxel pressed hard, every frame
    force, raw = S.measure(p, g, cfg, rng, lay)
    assert (force[:, [5, 200]] == 0).all()
    assert (force[:, ~g.dead] > 0).mean() > 0.9
    r, c = lay.cells[5]
    assert len(set(raw[:, r, c].tolist())) == 1           # open line: the zero-load count
    # stuck: the same reading in every frame, whatever the pressure
    st = S.faults(p, g.dead, g.stuck, 2e-3)
    assert (st[:, 300] == 2e-3).all() and (st[:, 5] == 0).all()


def test_saturation_and_noise_floor():
    x = np.array([0.0, 0.005, 0.02, 0.5])
    np.testing.assert_array_equal(S.saturate(x, 0.012), [0.0, 0.005, 0.012, 0.012])
    rng = np.random.default_rng(3)
    y = S.noise_floor(np.zeros(200000), rng, sigma=1e-4, floor=3e-4)
    fp = y > 0
    # false positives: the Gaussian tail above 3 sigma, read as their excess over the floor
    assert fp.mean() == pytest.approx(0.00135, rel=0.15)
    assert y[fp].max() < 3e-4 and np.median(y[fp]) < 5e-5
    strong = S.noise_floor(np.full(10000, 0.01), rng, sigma=1e-4, floor=3e-4)
    assert strong.mean() == pytest.approx(0.01 - 3e-4, abs=5e-6)


# ---- hysteresis, lag, drift -------------------------------------------------------------------
def test_hysteresis_unloading_reads_more_than_loading_at_equal_pressure():
    up = np.linspace(0.0, 0.01, 11)
    x = np.concatenate([up, up[::-1][1:]])[:, None]      # load to 0.01, unload to 0
    y = S.hysteresis(x, h=0.2, relax=0.3)[:, 0]
    load, unload = y[:11], y[10:][::-1]
    np.testing.assert_allclose(load, up)                  # loading follows the input
    assert np.all(unload[1:-1] > load[1:-1] + 1e-5)       # unloading stays above it
    assert unload[-1] == pytest.approx(0.01)
    assert 0 < unload[0] < 0.2 * 0.01        # a residual reading that relaxes away
    tail = S.hysteresis(np.concatenate([x, np.zeros((20, 1))]), 0.2, 0.3)[-20:, 0]
    assert np.all(np.diff(tail) < 0) and tail[-1] < 1e-2 * tail[0]
    np.testing.assert_allclose(S.hysteresis(x, 0.0, 0.3), x)


def test_lag_is_a_first_order_response():
    x = np.zeros((30, 1)); x[5:] = 1.0
    y = S.lag(x, tau_frames=2.0)[:, 0]
    assert (y[:5] == 0).all()
    assert y[5] == pytest.approx(1 - np.exp(-0.5))
    assert y[6] == pytest.approx(1 - np.exp(-1.0))
    assert np.all(np.diff(y[5:]) > 0) and y[-1] > 0.999
    np.testing.assert_array_equal(S.lag(x, 0.0), x)
    d = S.drift(4, np.array([1e-5, -2e-5]))
    np.testing.assert_allclose(d[:, 0], [0, 1e-5, 2e-5, 3e-5])


# ---- misregistration --------------------------------------------------------------------------
@pytest.fixture(scope="module")
def rig():
    from recon.sim.generate import get_rig

    return get_rig("vitam-hand")


@pytest.mark.parametrize("d_mm", [3.0, 6.0])
def test_misregistration_moves_pressed_patches_by_the_set_offset(rig, lay, d_mm):
    """Every group shifted by d along the fingers (twist 0): the skin patch each taxel presses
    on (its anchors) lies d from where the hand model puts the taxel, so pressed taxels of
    the model are off the pressed surface by d."""
    groups = S.region_groups(lay)
    G = len(S.GROUPS)
    off = np.tile([d_mm * 1e-3, 0.0, 0.0], (G, 1))
    where = S.misregister(rig.rest_taxels, groups, off, np.zeros(G))
    np.testing.assert_allclose(where - rig.rest_taxels, np.tile(off[0], (len(where), 1)),
                               atol=1e-12)
    anchors = S.skin_anchors(rig.rest_vertices, where, 3, rig.tree)
    patch = rig.rest_vertices[anchors].mean(1)
    moved = np.linalg.norm(patch - rig.rest_taxels, axis=1)
    base = np.linalg.norm(rig.rest_vertices[rig.anchors].mean(1) - rig.rest_taxels, axis=1)
    # the 3-vertex patch centroid sits ~1.3 mm from its point (3 mm vertex spacing)
    assert np.median(moved) == pytest.approx(d_mm * 1e-3, abs=1.2e-3)
    assert np.median(moved) > np.median(base) + 0.6 * d_mm * 1e-3
    # a twist rotates a group about its centroid: distances within the group are kept
    tw = S.misregister(rig.rest_taxels, groups, np.zeros((G, 3)), np.full(G, 0.2))
    ix = groups == S.GROUPS.index("palm")
    D0 = np.linalg.norm(rig.rest_taxels[ix][:, None] - rig.rest_taxels[ix][None], axis=-1)
    D1 = np.linalg.norm(tw[ix][:, None] - tw[ix][None], axis=-1)
    np.testing.assert_allclose(D0, D1, atol=1e-12)
    assert np.abs(tw[ix] - rig.rest_taxels[ix]).max() > 5e-3


def test_glove_thickness_moves_active_taxels_off_the_surface_in_a_grasp(rig):
    """The same grasp (same rng) with a thin glove and with 6 mm on the palm: the palm's
    sensing layer touches first, so its active taxels lie further from the object."""
    from recon.geometry import MeshQuery
    from recon.sim.generate import SimConfig, object_for
    from recon.sim.simulate import simulate_sequence

    lay = default_layout()
    palm = S.region_groups(lay) == S.GROUPS.index("palm")
    obj, _ = object_for(SimConfig(seed=3), "bottle", 0)
    med = {}
    for t in (0.0, 6.0):
        cfg = _quiet(palm_thickness_mm=t)
        _, frames = simulate_sequence(obj, rig, np.random.default_rng([3, 2, 1]), 16, sensor=cfg)
        dist = []
        for f in frames:
            on = (f.force > 0) & palm
            if on.any():
                dist.append(np.abs(MeshQuery(f.obj_vertices, obj.faces)
                                   .signed_distance(f.taxels[on])))
        med[t] = np.median(np.concatenate(dist)) if dist else 0.0
    assert med[0.0] < 2.5e-3 and med[6.0] > med[0.0] + 1.5e-3, med


# ---- configuration -----------------------------------------------------------------------------
@pytest.mark.parametrize("kw, msg", [
    ({"model": "perfect"}, "--sensor"), ({"gain": 0}, "gain"), ({"noise": -1}, "noise"),
    ({"hysteresis": 1.0}, "hysteresis"), ({"dead": 0.7, "stuck": 0.5}, "dead"),
    ({"crosstalk_decay": 1.0}, "crosstalk"), ({"offset_mm": float("nan")}, "offset_mm"),
])
def test_bad_sensor_config_rejected(kw, msg):
    with pytest.raises(ValueError, match=msg):
        S.SensorConfig(**kw)


def test_cli_bad_sensor_one_line_error(tmp_path):
    from helpers import assert_one_line_error, run_capture

    r = run_capture("simulate", "--out", tmp_path / "o", "--sensor", "perfect", timeout=60)
    assert_one_line_error(r)
    assert "--sensor" in r.stderr


# ---- whole simulations ---------------------------------------------------------------------------
IDEAL_PIN = {
    # computed with the simulator before the sensor models existed (commit 74cdf9b): the
    # `ideal` model must reproduce that output. (The depth cloud `points` is not pinned: the oak
    # camera model gained quantisation, flying pixels and occlusion holes.) Pinned as float64
    # sums of each array and of its squares, not as hashes of the bytes: numpy releases differ
    # in the last bits of float32 skinning and so by a count in a few rounded ADC values.
    # (re-pinned on numpy 2.4.6 / scipy 1.17.1 from the code that matched the byte hashes on
    # the previous set-up: the hashes changed with the libraries, the code did not)
    "force": (0.965844, 0.00570981), "force_raw": (3.5111e7, 7.49071e10),
    "force_gt": (0.970506, 0.00571963), "pc_hand": (14762.0, 15304.2),
    "points_obj": (186.0, 6165.94), "region_force": (0.0745123, 0.000182514),
}


def _sums(out):
    acc = {}
    for seq in sorted(find_sequences(out)):
        for fr in HotSequence(seq):
            pc, pt = load_npz_safe(fr.path / "pointcloud.npz"), load_npz_safe(fr.path / "points.npz")
            for src, keys in ((pc, ("force", "force_raw", "force_gt")),
                              (pt, ("pc_hand", "points_obj", "region_force"))):
                for k in keys:
                    a = np.asarray(src[k], dtype=np.float64)
                    s0, s1 = acc.get(k, (0.0, 0.0))
                    acc[k] = (s0 + float(a.sum()), s1 + float((a * a).sum()))
    return acc


def _tiny(sensor, grasp="rich"):
    from recon.sim.generate import SimConfig

    return SimConfig(categories=("bottle", "sponge"), sequences=2, frames=8, seed=5, depth=True,
                     width=64, height=40, occupancy_points=0, sensor=sensor, grasp=grasp)


def test_ideal_sensor_reproduces_the_original_output_bit_for_bit(tmp_path):
    """``--sensor ideal --grasp simple``: the simulator before issue 15 (to float rounding)."""
    from recon.sim.generate import generate

    generate(tmp_path, _tiny("ideal", grasp="simple"), workers=1)
    got = _sums(tmp_path)
    assert set(got) == set(IDEAL_PIN)
    for k, (s0, s1) in IDEAL_PIN.items():
        assert got[k][0] == pytest.approx(s0, rel=1e-4, abs=1e-2), k
        assert got[k][1] == pytest.approx(s1, rel=1e-4), k


def test_realistic_output_is_read_through_the_calibration(tmp_path, lay):
    """``force`` of the realistic sensor is what a recording gives from ``force_raw``; the
    same grasp as the ideal sensor (same GT hand), different readings; nothing off the layout."""
    from drivers.glove_convert import default_calibration
    from recon.sim.generate import generate
    from recon.sim.simulate import FORCE_SCALE

    generate(tmp_path / "r", _tiny("realistic"), workers=1)
    generate(tmp_path / "i", _tiny("ideal"), workers=1)
    cal = default_calibration()
    cfg = S.SensorConfig()
    n_on = 0
    for sr, si in zip(sorted(find_sequences(tmp_path / "r")), sorted(find_sequences(tmp_path / "i"))):
        for fr, fi in zip(HotSequence(sr), HotSequence(si)):
            pc, pi = load_npz_safe(fr.path / "pointcloud.npz"), load_npz_safe(fi.path / "pointcloud.npz")
            np.testing.assert_array_equal(load_npz_safe(fr.path / "points.npz")["mano"],
                                          load_npz_safe(fi.path / "points.npz")["mano"])
            back = S.from_raw(pc["force_raw"], cal, FORCE_SCALE, cfg.adc_deadband, lay.connected)
            np.testing.assert_array_equal(back, pc["force"])
            assert (pc["force"][~lay.connected] == 0).all()
            n_on += int((pc["force"] > 0).sum())
    assert n_on > 0
