"""Synthetic glove signals for the virtual glove: load patterns -> raw ADC frames.

A pattern is a function of time (seconds) returning a per-taxel load u in [0, 1] over the 456
connected taxels; ``load_to_raw`` turns it into ADC counts through the inverse calibration: the
taxel's force is u * ``PEAK_FORCE`` (calibration force units, N), so u = 0 reads the zero-force
voltage b and u = 1 the strongest taxel of a real recording, whatever the block's curve.
"""
from __future__ import annotations

import math
from typing import Callable

import numpy as np

from .glove_convert import GloveCalibration, voltage_to_raw
from .glove_layout import GloveLayout
from .glove_spec import V_FULL_SCALE
from .hot import FORCE_UNITS_PER_HOT

Pattern = Callable[[float], np.ndarray]

PEAK_FORCE = 0.012 * FORCE_UNITS_PER_HOT
"""Force (calibration units, N) of load u = 1: the strongest taxel of the real HOT sample,
0.012 HOT units = 12 N. A load defined as a fraction of each block's voltage span instead (as
before) gave 0.004 N on some blocks and 270 N on others, since the blocks' curves differ
by orders of magnitude; every taxel's curve reaches 12 N below its saturation and the ADC's
full scale (the default calibration's lowest is 18 N)."""

STAMP_CELLS = ((23, 46), (23, 47))
"""Unconnected cells where the virtual glove writes the frame index (low, high 12 bits), so a
reader can prove that no frame was lost or reordered. Never connected on a real glove."""


def _smooth_step(x: np.ndarray | float) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def press_pattern(layout: GloveLayout, period_s: float = 4.0) -> Pattern:
    """A synthetic grasp: fingers close one after another (thumb, index, middle, ring, little),
    then the palm is loaded; hold; release. Distal segments load first and hardest."""
    names = layout.region_names
    onset = np.zeros(len(names))
    gain = np.ones(len(names))
    order = ["thumb", "index", "middle", "ring", "little"]
    for j, n in enumerate(names):
        for f, finger in enumerate(order):
            if n.startswith(finger):
                seg = int(n[-1])
                onset[j] = 0.05 + 0.06 * f + 0.02 * (3 - seg)
                gain[j] = 0.55 + 0.15 * seg
        if n.startswith("palm"):
            onset[j] = 0.40
            gain[j] = 0.6
    # Within a region the load peaks at its centre.
    pos = layout.positions
    centre = layout.region_centres()[layout.region]
    falloff = np.exp(-np.sum((pos - centre) ** 2, axis=1) / (2 * 0.008 ** 2))
    falloff = 0.5 + 0.5 * falloff

    def pattern(t: float) -> np.ndarray:
        phase = (t / period_s) % 1.0
        rise = _smooth_step((phase - onset) / 0.15)
        fall = 1.0 - _smooth_step((phase - 0.8) / 0.15)
        u_region = gain * rise * fall
        return np.clip(u_region[layout.region] * falloff, 0.0, 1.0)

    return pattern


def wave_pattern(layout: GloveLayout, speed_m_s: float = 0.1) -> Pattern:
    """A load wave travelling from the wrist to the fingertips along -x."""
    x = -layout.positions[:, 0]

    def pattern(t: float) -> np.ndarray:
        return 0.5 + 0.5 * np.sin(2 * math.pi * (x / 0.08 - t * speed_m_s / 0.08))

    return pattern


def load_to_raw(u: np.ndarray, layout: GloveLayout, calib: GloveCalibration,
                rng: np.random.Generator | None = None, noise_counts: float = 1.5,
                peak_force: float = PEAK_FORCE) -> np.ndarray:
    """Per-taxel load (T,) in [0, 1] -> (24, 48) uint16 raw frame; unconnected cells read 0.

    The taxel's force is u * ``peak_force`` (calibration force units, N); the raw counts are
    those that ``calib.force`` decodes back to it (tare included), plus Gaussian sensor noise of
    ``noise_counts`` counts (std) before ADC quantisation."""
    force = layout.scatter(np.clip(np.asarray(u, np.float64), 0.0, 1.0) * peak_force)
    raw_t = layout.gather(calib.voltage_from_force(force)) * (4095 / V_FULL_SCALE)
    if rng is not None and noise_counts > 0:
        raw_t = raw_t + rng.normal(0.0, noise_counts, raw_t.shape)
    return layout.scatter(voltage_to_raw(raw_t * (V_FULL_SCALE / 4095)))


def stamp(frame: np.ndarray, index: int) -> np.ndarray:
    """Write ``index`` into the STAMP_CELLS of a raw frame (in place) and return it."""
    (r0, c0), (r1, c1) = STAMP_CELLS
    frame[r0, c0] = index & 0xFFF
    frame[r1, c1] = (index >> 12) & 0xFFF
    return frame


def read_stamp(raw: np.ndarray) -> np.ndarray:
    """Frame indices written by ``stamp`` from raw frames (..., 24, 48)."""
    (r0, c0), (r1, c1) = STAMP_CELLS
    raw = np.asarray(raw).astype(np.int64)
    return raw[..., r0, c0] | (raw[..., r1, c1] << 12)
