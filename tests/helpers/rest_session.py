"""A synthetic glove-at-rest recording for the tare tests (CLI and GUI): a real HDF5 session."""
from __future__ import annotations

import numpy as np


def rest_frames(n: int, seed: int = 0, dead_region: str | None = None,
                noise_counts: float = 1.5) -> np.ndarray:
    """(n, 24, 48) uint16 raw counts of an unloaded glove: every taxel at its curve's rest level
    (the default calibration's b) plus ADC noise, unconnected cells 0. ``dead_region``: every
    taxel of that region reads 0 (a broken connector) - dead only by the calibration's rest
    levels, since the region's own median rest level is then 0 too."""
    from drivers.glove_convert import default_calibration
    from drivers.glove_layout import default_layout

    rng = np.random.default_rng(seed)
    lay = default_layout()
    rest = default_calibration().raw_from_force(np.zeros((24, 48))).astype(np.float64)
    raw = rest[None] + rng.normal(0.0, noise_counts, (n, 24, 48))
    raw = np.clip(np.rint(raw), 0, 4095)
    raw[:, ~lay.connected] = 0
    if dead_region is not None:
        cells = lay.cells[lay.region_taxels(dead_region)]
        raw[:, cells[:, 0], cells[:, 1]] = 0
    return raw.astype(np.uint16)


def write_rest_session(path, seconds: float = 4.0, rate_hz: float = 40.0, seed: int = 0,
                       dead_region: str | None = None):
    """A glove-only session of ``rest_frames`` at ``rate_hz`` for ``seconds``; returns ``path``."""
    from sessions.writer import SessionWriter, WriterConfig

    n = int(round(seconds * rate_hz))
    t0 = 10_000_000_000
    w = SessionWriter(path, config=WriterConfig(swmr=False))
    w.append_glove(rest_frames(n, seed, dead_region),
                   t0 + np.rint(np.arange(n) / rate_hz * 1e9).astype(np.int64), np.arange(n))
    w.close(final={})
    return path
