"""capture.gui.plot_items: view-rate updates that leave the plot's geometry alone unless it
changes (real pyqtgraph items, offscreen)."""
from __future__ import annotations

import numpy as np
import pytest

pg = pytest.importorskip("pyqtgraph")


def test_nice_ceil_steps():
    from capture.gui.plot_items import nice_ceil

    assert [nice_ceil(x) for x in (0.7, 1.0, 1.01, 3.0, 7.0, 0.0123, 420.0)] == \
        [1.0, 1.0, 2.0, 5.0, 10.0, 0.02, 500.0]
    assert nice_ceil(0.0) == 1.0 and nice_ceil(float("nan")) == 1.0


class _CountingImage(pg.ImageItem):
    def __init__(self):
        super().__init__(axisOrder="row-major")
        self.rects = 0

    def setRect(self, *a):
        self.rects += 1
        super().setRect(*a)


def test_set_image_places_once_per_rect_and_shape(qtbot):
    from capture.gui.plot_items import set_image

    w = pg.PlotWidget()
    qtbot.addWidget(w)
    item = _CountingImage()
    w.addItem(item)
    img = np.zeros((24, 48, 4), np.uint8)
    for _ in range(5):
        set_image(item, img, (0, 0, 48, 24))
    assert item.rects == 1
    assert item.mapRectToParent(item.boundingRect()).width() == pytest.approx(48)
    set_image(item, np.zeros((12, 48, 4), np.uint8), (0, 0, 48, 24))   # new shape: re-placed
    set_image(item, np.zeros((12, 48, 4), np.uint8), (0, 0, 96, 24))   # new rect: re-placed
    assert item.rects == 3
    assert item.mapRectToParent(item.boundingRect()).width() == pytest.approx(96)


def test_stepped_y_range_changes_only_on_a_new_step(qtbot):
    from capture.gui.plot_items import SteppedYRange

    w = pg.PlotWidget()
    qtbot.addWidget(w)
    calls = []
    orig = w.getPlotItem().setYRange
    w.getPlotItem().setYRange = lambda *a, **k: (calls.append(a), orig(*a, **k))
    r = SteppedYRange(w.getPlotItem())
    for hi in (0.6, 0.8, 0.9, 1.0):            # one step: [0, 1]
        r.update(np.array([0.0, hi]))
    assert r.range == (0.0, 1.0) and len(calls) == 1
    r.update(np.array([0.1, 1.7]))
    assert r.range == (0.0, 2.0) and len(calls) == 2
    r.update(np.array([-0.3, 1.7]))
    assert r.range == (-0.5, 2.0)
    lo, hi = w.getPlotItem().getViewBox().viewRange()[1]
    assert lo < -0.49 and hi > 1.99
