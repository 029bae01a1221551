"""Tare: per-taxel zero-load baseline from a few seconds of an unloaded glove, and detection of
taxels to ignore (the calibration mask).

Input: raw ADC counts (N, 24, 48) recorded at rest. Output: ``TareResult`` with the baseline
(raw counts, float, the per-taxel median), the per-taxel noise (robust standard deviation,
counts) and the mask with the reason for every masked taxel:
- dead:  reads 0 (open circuit) in at least ``rail_fraction`` of the frames although a live
  taxel would read more at rest: its calibration's zero-load voltage b (when a calibration is
  given), else its region's median rest level, is above ``dead_min_expected_counts`` (taxels
  whose curve starts at b ~ 0 V read 0 at rest when healthy and cannot be judged at rest);
- stuck: reads the top rail 4095 in at least ``rail_fraction`` of the frames (short), or is
  frozen at one value (zero spread) while its region's other taxels show ADC noise;
- noisy: noise above ``noise_factor`` x the median noise of the live taxels of its region (its
  neighbours on the hand) and above ``noise_floor_counts``.
Only connected cells (the glove layout's 456 taxels) are judged; the others are never masked
(no consumer reads them).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from drivers.errors import CalibrationError
from drivers.glove_convert import GloveCalibration
from drivers.glove_layout import GloveLayout, default_layout
from drivers.glove_spec import ADC_MAX, COLS, ROWS, SAMPLE_MASK, V_FULL_SCALE


class TareError(CalibrationError):
    """Tare input that cannot give a baseline (too few frames, no signal)."""


@dataclass
class TareConfig:
    min_frames: int = 10
    rail_fraction: float = 0.95       # share of frames at 0 / 4095 that makes a taxel dead/stuck
    noise_factor: float = 5.0         # noisy: noise > factor x median of its region's live taxels
    noise_floor_counts: float = 4.0   # ... and > this (a quiet ADC makes factors meaningless)
    flat_min_region_noise: float = 0.5  # "frozen" only judged when the region's median noise is above this
    dead_min_expected_counts: float = 20.0  # reading 0 is "dead" only where rest should read more


@dataclass
class TareResult:
    """baseline: (24, 48) float64 raw counts; noise: (24, 48) robust std (counts);
    mask: (24, 48) bool, True = ignore; reasons: {(row, col): 'dead'|'stuck'|'noisy'}."""

    baseline: np.ndarray
    noise: np.ndarray
    mask: np.ndarray
    reasons: dict = field(default_factory=dict)
    n_frames: int = 0

    def counts(self) -> dict:
        out = {"dead": 0, "stuck": 0, "noisy": 0}
        for r in self.reasons.values():
            out[r] += 1
        return out

    def summary(self) -> str:
        c = self.counts()
        return (f"tare from {self.n_frames} frames: {int(self.mask.sum())} taxels masked "
                f"({c['dead']} dead, {c['stuck']} stuck, {c['noisy']} noisy)")

    def apply(self, calib: GloveCalibration) -> GloveCalibration:
        """A copy of ``calib`` with this baseline and mask (meta records the tare)."""
        meta = dict(calib.meta)
        meta["tare"] = {"frames": self.n_frames, **self.counts(),
                        "masked": [[int(r), int(c), why] for (r, c), why in sorted(self.reasons.items())]}
        return GloveCalibration(list(calib.blocks), self.baseline.copy(), self.mask.copy(),
                                calib.source, meta, calib.taxel_params, calib.drift)


def _robust_std(x: np.ndarray, axis: int = 0) -> np.ndarray:
    """1.4826 x MAD, falling back to the plain std where the MAD is 0 (quantised, quiet ADC)."""
    med = np.median(x, axis=axis)
    mad = 1.4826 * np.median(np.abs(x - med), axis=axis)
    return np.where(mad > 0, mad, x.std(axis=axis))


def compute_tare(frames: np.ndarray, layout: GloveLayout | None = None,
                 config: TareConfig | None = None,
                 calib: GloveCalibration | None = None) -> TareResult:
    """Baseline, noise and mask from raw frames (N, 24, 48) of an unloaded glove. ``calib``
    (optional) gives each taxel's expected rest level (its curve's b) for the dead test."""
    cfg = config or TareConfig()
    layout = layout or default_layout()
    raw = np.asarray(frames)
    if raw.ndim != 3 or raw.shape[1:] != (ROWS, COLS):
        raise TareError(f"tare needs raw frames of shape (N, {ROWS}, {COLS}), got {raw.shape}")
    n = raw.shape[0]
    if n < cfg.min_frames:
        raise TareError(f"tare needs at least {cfg.min_frames} frames at rest, got {n}")
    raw = (raw.astype(np.int64) & SAMPLE_MASK).astype(np.float64)
    conn = layout.connected
    taxels = raw[:, conn]                                  # (N, T') connected cells only
    if not taxels.any():
        raise TareError("all taxels read 0: is the glove powered and connected?")
    if (taxels >= ADC_MAX).all():
        raise TareError("all taxels read 4095 (saturated): check the glove's supply")

    baseline = np.median(raw, axis=0)
    spread = raw.std(axis=0)
    noise = _robust_std(raw, axis=0)
    at0 = (raw <= 0).mean(axis=0)
    at_top = (raw >= ADC_MAX).mean(axis=0)

    reasons: dict = {}
    region_map = layout.region_map
    if calib is not None:
        expected = calib.params()[1] * (ADC_MAX / V_FULL_SCALE)
    else:
        expected = np.zeros((ROWS, COLS))
        for j in range(layout.n_regions):
            in_j = region_map == j
            if in_j.any():
                expected[in_j] = np.median(baseline[in_j])
    dead = conn & (at0 >= cfg.rail_fraction) & (expected > cfg.dead_min_expected_counts)
    stuck = conn & ~dead & (at_top >= cfg.rail_fraction)
    live = conn & ~dead & ~stuck
    noisy = np.zeros_like(conn)
    frozen = np.zeros_like(conn)
    for j in range(layout.n_regions):
        in_j = (region_map == j) & live
        if not in_j.any():
            continue
        ref = float(np.median(noise[in_j]))
        limit = max(cfg.noise_factor * ref, cfg.noise_floor_counts)
        noisy |= in_j & (noise > limit)
        if ref >= cfg.flat_min_region_noise:
            frozen |= in_j & (spread == 0) & (baseline > 0)   # a taxel resting at 0 V reads 0
    stuck |= frozen
    noisy &= ~stuck
    for why, m in (("dead", dead), ("stuck", stuck), ("noisy", noisy)):
        for r, c in np.argwhere(m):
            reasons[(int(r), int(c))] = why
    mask = dead | stuck | noisy
    if mask[conn].all():
        raise TareError("every taxel is dead, stuck or noisy: no usable signal")
    return TareResult(baseline, noise, mask, reasons, n)


def record_frames(glove, seconds: float, timeout_s: float = 3.0) -> np.ndarray:
    """Collect raw frames from a started glove device for ``seconds`` -> (N, 24, 48) uint16."""
    out = []
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        try:
            fr = glove.read(timeout=timeout_s)
        except TimeoutError:
            raise TareError(f"no glove frame within {timeout_s:.0f} s") from None
        out.append(fr.raw)
    if not out:
        raise TareError("no glove frames received")
    return np.stack(out)
