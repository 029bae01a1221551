"""The virtual glove's synthetic patterns read forces of a real glove's size after calibration
(drivers/glove_patterns.py; docs/glove-protocol.md, "Virtual glove")."""
from __future__ import annotations

import numpy as np

from drivers.glove_convert import default_calibration
from drivers.glove_layout import default_layout
from drivers.glove_patterns import PEAK_FORCE, load_to_raw, press_pattern
from drivers.glove_spec import V_FULL_SCALE
from drivers.hot import FORCE_UNITS_PER_HOT, HotSequence
from drivers.virtual_glove import VirtualGlove

RATE_HZ = 40.0
PERIOD_S = 4.0          # press_pattern's default period


def _period_forces(pattern: str, calib=None, seed: int = 0) -> np.ndarray:
    """(frames, taxels) calibrated forces (N) of one pattern period, as a reader decodes them."""
    g = VirtualGlove(pattern=pattern, rate_hz=RATE_HZ, seed=seed, calibration=calib)
    layout, cal = g.layout, g.calib
    raw = np.stack([g.frame(i) for i in range(int(PERIOD_S * RATE_HZ))])
    return np.stack([layout.gather(f) for f in cal.force(raw)])


def test_press_peaks_like_the_real_sample(hot_sample_seq):
    """The strongest press taxel is of the real recording's strongest (0.0124 HOT = 12.4 N), not
    20x it (the old load, a fraction of each block's voltage span, read 270 N on some blocks)."""
    real_n = HotSequence(hot_sample_seq).forces().max() * FORCE_UNITS_PER_HOT
    assert 11.0 < real_n < 13.0
    for seed in (0, 1, 2):
        peak = _period_forces("press", seed=seed).max()
        assert 0.8 * real_n < peak <= 15.0, (seed, peak, real_n)


def test_press_keeps_its_shape_and_timing():
    """Force = load u x PEAK_FORCE (up to ADC steps and noise): rest at the start and after the
    release, fingers one after another (thumb first, little last), distal segments hardest,
    the palm last and weaker."""
    layout = default_layout()
    pat = press_pattern(layout, PERIOD_S)
    f = _period_forces("press")
    t = np.arange(len(f)) / RATE_HZ
    u = np.stack([pat(x) for x in t])
    held = u > 0.2                                       # away from the noisy rest level
    err = np.abs(f[held] / PEAK_FORCE - u[held])
    # (flat curves: one ADC count is up to ~0.5 N near 12 N, and the noise is 1.5 counts)
    assert np.median(err) < 0.01 and err.max() < 0.1, (np.median(err), err.max())
    assert f[0].max() < 0.5 and f[-1].max() < 0.5        # rest: noise only
    names = np.array(layout.region_names)[layout.region]

    def onset(prefix: str) -> float:
        sel = np.char.startswith(names.astype(str), prefix)
        return t[np.argmax(f[:, sel].max(axis=1) > 1.0)]
    order = [onset(p) for p in ("thumb", "index", "middle", "ring", "little", "palm")]
    assert order == sorted(order) and order[0] < order[-1], order
    tip = f[:, names == "index_finger3"].max()
    base = f[:, names == "index_finger1"].max()
    palm = f[:, np.char.startswith(names.astype(str), "palm")].max()
    assert tip > base > palm > 0.3 * tip


def test_every_taxel_reaches_the_peak_force_through_any_calibration():
    """u = 1 is PEAK_FORCE on every taxel, whatever its block's curve (the old span-fraction
    load gave 0.004 N on some blocks), and the counts honour the calibration's tare."""
    layout = default_layout()
    calib = default_calibration()
    raw = load_to_raw(np.ones(len(layout.region)), layout, calib)
    np.testing.assert_allclose(layout.gather(calib.force(raw)), PEAK_FORCE, rtol=0.1)
    tared = default_calibration()
    _, b, _, _ = tared.params()
    tared.tare = np.rint(b * 4095 / V_FULL_SCALE) + 40.0    # a glove resting 40 counts above the blocks' b
    raw = load_to_raw(np.full(len(layout.region), 0.5), layout, tared)
    np.testing.assert_allclose(layout.gather(tared.force(raw)), 0.5 * PEAK_FORCE, rtol=0.1)
