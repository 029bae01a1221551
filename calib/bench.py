"""A virtual calibration bench: the virtual glove (drivers.virtual_glove, real pty + pyserial
path) whose taxels read a load the bench applies on command, through a known "true"
calibration, with ADC noise and optional faults (a baseline offset, dead/stuck/noisy taxels).

``capture calibrate tare|force --glove emulated`` uses it: at each operator prompt the bench
applies the requested load itself, so the whole interactive flow runs without hardware and the
fit must recover the bench's true curves.
"""
from __future__ import annotations

import threading

import numpy as np

from drivers.glove import EmulatedGlove
from drivers.glove_convert import GloveCalibration, default_calibration
from drivers.glove_layout import GloveLayout, default_layout
from drivers.glove_spec import ADC_MAX, COLS, ROWS
from drivers.virtual_glove import VirtualGlove, VirtualGloveConfig


class BenchGlove(VirtualGlove):
    """VirtualGlove whose frames are ``true_calib.raw_from_force(load map)`` + noise.

    offset_counts: (24, 48) or scalar raw-count offset added at rest (what the tare removes);
    dead / stuck / noisy: lists of (row, col) forced to 0 / 4095 / extra noise."""

    def __init__(self, true_calib: GloveCalibration | None = None,
                 layout: GloveLayout | None = None, rate_hz: float = 40.0,
                 noise_counts: float = 1.5, offset_counts=0.0, dead=(), stuck=(), noisy=(),
                 noisy_counts: float = 40.0, seed: int = 0) -> None:
        self._force = np.zeros((ROWS, COLS))
        self._lock = threading.Lock()
        self.noise_counts = noise_counts
        self.offset_counts = np.broadcast_to(np.asarray(offset_counts, float), (ROWS, COLS)).copy()
        self.dead, self.stuck, self.noisy = list(dead), list(stuck), list(noisy)
        self.noisy_counts = noisy_counts
        super().__init__(VirtualGloveConfig(rate_hz=rate_hz, seed=seed),
                         layout=layout, calibration=true_calib or default_calibration())

    def _make_source(self, pattern: str):
        conn = self.layout.connected

        def source(i: int, t: float) -> np.ndarray:
            rng = np.random.default_rng([self.config.seed, i])
            with self._lock:
                f = self._force.copy()
            raw = self.calib.raw_from_force(f).astype(np.float64) + self.offset_counts
            raw += rng.normal(0.0, self.noise_counts, raw.shape)
            for r, c in self.noisy:
                raw[r, c] += rng.normal(0.0, self.noisy_counts)
            raw = np.clip(np.rint(raw), 0, ADC_MAX)
            for r, c in self.dead:
                raw[r, c] = 0
            for r, c in self.stuck:
                raw[r, c] = ADC_MAX
            raw[~conn] = 0
            return raw.astype(np.uint16)
        return source

    def set_load(self, region: str | None, load: float) -> None:
        """Apply ``load`` to every taxel of ``region`` (None or load 0: unload the glove)."""
        f = np.zeros((ROWS, COLS))
        if region is not None and load > 0:
            cells = self.layout.cells[self.layout.region_taxels(region)]
            f[cells[:, 0], cells[:, 1]] = load
        with self._lock:
            self._force = f


def open_bench_glove(**kw):
    """A GloveDevice (drivers.glove.EmulatedGlove) streaming from a BenchGlove; not opened."""
    dev = EmulatedGlove(emulator=BenchGlove(**kw))
    return dev


def bench_layout() -> GloveLayout:
    return default_layout()
