"""Baseline drift tracking for the glove's stretchable taxel array.

Strained on a deformable object the array's zero-load reading drifts slowly. ``DriftTracker``
keeps a per-taxel baseline (raw counts) that follows the readings with an exponential moving
average (time constant ``time_constant_s``) *only while the taxel's region is unloaded*: every
live taxel of the region within ``unloaded_counts`` of its baseline for at least ``hold_s``.
A press moves readings by far more than that and freezes the region's baseline until release;
slow drift stays inside the band and is followed. Drift that accumulated during a long press can
leave the released region just outside the band: a region that stays within
``reacquire_counts`` for ``reacquire_s`` is taken as unloaded again (so a very light press held
that long is absorbed into the baseline - the price of recovering). The baseline is used as the calibration's
tare, so forces are computed from the drift-corrected zero.

Drift tracking is enabled per session by storing a ``DriftConfig`` in the glove calibration's
``drift`` field (``GloveCalibration.drift``; format 1.1), read with ``DriftConfig.from_calibration``.
"""
from __future__ import annotations

import copy
import math
from dataclasses import asdict, dataclass, fields

import numpy as np

from drivers.errors import CalibrationError
from drivers.glove_convert import GloveCalibration, raw_to_voltage, voltage_to_force
from drivers.glove_layout import GloveLayout, default_layout
from drivers.glove_spec import SAMPLE_MASK


@dataclass
class DriftConfig:
    enabled: bool = True
    time_constant_s: float = 5.0     # EMA time constant while unloaded (s)
    unloaded_counts: float = 12.0    # region unloaded: all its live taxels within this of baseline
    hold_s: float = 0.5              # ... for at least this long before the baseline moves
    max_shift_counts: float = 400.0  # the baseline never moves further than this from the tare
    reacquire_counts: float = 60.0   # a region steadily within this of its baseline ...
    reacquire_s: float = 3.0         # ... for this long counts as unloaded again (drift that
                                     # built up during a long press exceeds the unloaded band)

    def __post_init__(self) -> None:
        if not (self.time_constant_s > 0 and self.unloaded_counts > 0 and self.hold_s >= 0
                and self.max_shift_counts >= 0):
            raise CalibrationError("drift: need time_constant_s > 0, unloaded_counts > 0, "
                                   "hold_s >= 0, max_shift_counts >= 0")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "DriftConfig":
        known = {f.name for f in fields(cls)}
        try:
            return cls(**{k: v for k, v in d.items() if k in known})
        except TypeError as e:
            raise CalibrationError(f"bad drift settings: {e}") from None

    @classmethod
    def from_calibration(cls, calib: GloveCalibration) -> "DriftConfig | None":
        """The calibration's drift settings, or None when drift tracking is off."""
        if not calib.drift:
            return None
        cfg = cls.from_dict(calib.drift)
        return cfg if cfg.enabled else None


def enable_drift(calib: GloveCalibration, config: DriftConfig | None = None) -> GloveCalibration:
    """Turn drift tracking on in ``calib`` (in place) and return it."""
    calib.drift = (config or DriftConfig()).to_dict()
    return calib


class DriftTracker:
    """Per-region slow baseline tracker. Feed frames in time order with ``update``."""

    def __init__(self, calib: GloveCalibration, layout: GloveLayout | None = None,
                 config: DriftConfig | None = None) -> None:
        self.calib = calib
        self.layout = layout or default_layout()
        self.config = config or DriftConfig.from_calibration(calib) or DriftConfig()
        self._cells = self.layout.flat_index
        self._region = self.layout.region
        live = np.ones(self.layout.n_taxels, dtype=bool)
        if calib.mask is not None:
            live = ~self.layout.gather(calib.mask)
        self._live = live
        self._tare0 = None if calib.tare is None else self.layout.gather(calib.tare).astype(float)
        self.baseline_t: np.ndarray | None = None if self._tare0 is None else self._tare0.copy()
        self._since = np.full(self.layout.n_regions, np.nan)   # time each region became unloaded
        self._near_since = np.full(self.layout.n_regions, np.nan)
        self.unloaded = np.zeros(self.layout.n_regions, dtype=bool)
        self._t_last: float | None = None
        self._params = None

    @property
    def baseline(self) -> np.ndarray:
        """(24, 48) float64 current baseline (raw counts); the initial tare outside the taxels."""
        base = np.zeros(self.layout.connected.shape) if self.calib.tare is None \
            else self.calib.tare.copy()
        if self.baseline_t is not None:
            base.reshape(-1)[self._cells] = self.baseline_t
        return base

    def update(self, raw: np.ndarray, t_s: float) -> np.ndarray:
        """Take one raw (24, 48) frame at time ``t_s`` (seconds); returns the (24, 48) baseline."""
        cfg = self.config
        x = (np.asarray(raw).astype(np.int64).reshape(-1)[self._cells] & SAMPLE_MASK).astype(float)
        if self.baseline_t is None:          # no tare: start from the first frame
            self.baseline_t = x.copy()
            self._tare0 = x.copy()
        dt = 0.0 if self._t_last is None else max(t_s - self._t_last, 0.0)
        self._t_last = t_s
        dev = np.where(self._live, np.abs(x - self.baseline_t), 0.0)
        worst = np.zeros(self.layout.n_regions)
        np.maximum.at(worst, self._region, dev)
        quiet = worst < cfg.unloaded_counts
        near = worst < cfg.reacquire_counts
        self._since = np.where(quiet, np.where(np.isnan(self._since), t_s, self._since), np.nan)
        self._near_since = np.where(near, np.where(np.isnan(self._near_since), t_s,
                                                   self._near_since), np.nan)
        self.unloaded = ((quiet & (t_s - np.nan_to_num(self._since, nan=t_s) >= cfg.hold_s))
                         | (near & (t_s - np.nan_to_num(self._near_since, nan=t_s) >= cfg.reacquire_s)))
        if dt > 0 and self.unloaded.any():
            alpha = 1.0 - math.exp(-dt / cfg.time_constant_s)
            upd = self.unloaded[self._region] & self._live
            nb = self.baseline_t + alpha * (x - self.baseline_t)
            nb = np.clip(nb, self._tare0 - cfg.max_shift_counts, self._tare0 + cfg.max_shift_counts)
            self.baseline_t = np.where(upd, nb, self.baseline_t)
        return self.baseline

    def clone(self) -> "DriftTracker":
        """An independent copy of the tracker's state (a checkpoint: feeding the copy the frames
        that follow gives exactly what the original would give). Calibration and layout are
        shared (never modified)."""
        c = copy.copy(self)
        for name in ("baseline_t", "_tare0", "_since", "_near_since", "unloaded"):
            v = getattr(self, name)
            setattr(c, name, None if v is None else v.copy())
        return c

    def calibration(self) -> GloveCalibration:
        """The calibration with the current baseline as its tare."""
        c = self.calib
        return GloveCalibration(c.blocks, self.baseline, c.mask, c.source, c.meta,
                                c.taxel_params, c.drift)

    def force(self, raw: np.ndarray, t_s: float) -> np.ndarray:
        """Update with the frame, then its drift-corrected force (24, 48); the same as
        ``self.calibration().force(raw)``, with the curve parameters cached."""
        base = self.update(raw, t_s)
        if self._params is None:
            self._params = self.calib.params()
        A, b, k, d = self._params
        v = raw_to_voltage(raw) + (b - raw_to_voltage(np.rint(base)))
        f = voltage_to_force(v, A, b, k, d)
        if self.calib.mask is not None:
            f = np.where(self.calib.mask, 0.0, f)
        return f


def track_drift(frames: np.ndarray, t_s: np.ndarray, calib: GloveCalibration,
                layout: GloveLayout | None = None,
                config: DriftConfig | None = None) -> np.ndarray:
    """Offline tracking over a recording: raw (N, 24, 48), times (N,) s -> baselines (N, 24, 48)."""
    tr = DriftTracker(calib, layout, config)
    return np.stack([tr.update(f, float(t)) for f, t in zip(frames, np.asarray(t_s, float))])


def drift_corrected_force(frames: np.ndarray, t_s: np.ndarray, calib: GloveCalibration,
                          layout: GloveLayout | None = None,
                          config: DriftConfig | None = None) -> np.ndarray:
    """Forces (N, 24, 48) of a recording with the drift tracker applied frame by frame."""
    tr = DriftTracker(calib, layout, config)
    return np.stack([tr.force(f, float(t)) for f, t in zip(frames, np.asarray(t_s, float))])
