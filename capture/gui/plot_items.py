"""Updating pyqtgraph items at view rate without re-laying out their plots every frame.

A plot whose items' geometry or data range changes recomputes its view range and regenerates
its axes' ticks and labels; at 30 Hz that was a third of the GUI thread's busy time (sampled
while recording the demo devices). These helpers change geometry only when it really changes.
"""
from __future__ import annotations

import math

import numpy as np
from PySide6 import QtCore


def set_image(item, img: np.ndarray, rect: tuple[float, float, float, float]) -> None:
    """``item.setImage(img)`` placed at rect (x, y, width, height) in plot units; the transform
    is set only when the rect or the image's shape changes (setting it re-ranges the plot)."""
    item.setImage(img, autoLevels=False)
    key = (tuple(float(v) for v in rect), img.shape[:2])
    if getattr(item, "_placed", None) != key:
        item.setRect(QtCore.QRectF(*key[0]))
        item._placed = key


def nice_ceil(x: float) -> float:
    """The smallest of 1, 2, 5 x 10^k that is >= x (x > 0), else 1."""
    if not x > 0 or not math.isfinite(x):
        return 1.0
    e = 10.0 ** math.floor(math.log10(x))
    for m in (1.0, 2.0, 5.0, 10.0):
        if m * e >= x * (1 - 1e-12):
            return m * e
    return 10.0 * e


class SteppedYRange:
    """A plot's y range that follows its data in 1-2-5 steps: [min(0, low), nice_ceil(high)],
    set on the plot only when the step changes (instead of auto-ranging every frame)."""

    def __init__(self, plot) -> None:
        self.plot = plot
        self.range: tuple[float, float] | None = None

    def update(self, y: np.ndarray) -> None:
        if len(y) == 0:
            return
        lo_v, hi_v = float(np.min(y)), float(np.max(y))
        lo = -nice_ceil(-lo_v) if lo_v < 0 else 0.0
        hi = nice_ceil(hi_v) if hi_v > 0 else (0.0 if lo < 0 else 1.0)
        if (lo, hi) != self.range:
            self.range = (lo, hi)
            self.plot.setYRange(lo, hi, padding=0.02)
