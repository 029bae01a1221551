"""Live tactile view: the 24 x 48 array as a heatmap, the 22 regions on a 2-D hand outline
coloured by their means M_j, and a small time plot of total force.

Colour scale (fixed, never auto-scaled, so two frames or two sessions compare by eye; also in
docs/gui.md): the "inferno" map from black (low) through red to yellow (high), linear between
the limits of ``SCALES`` for the chosen quantity:

- raw:     0 .. 4095 ADC counts (the 12-bit range),
- voltage: 0 .. 5.02 V (the ADC full scale, 2.51 V x 2),
- force:   0 .. F_max calibration force units, F_max picked from ``FORCE_RANGES`` (default 20);
           values above the limit draw in the top colour.

Cells without a taxel are drawn dark grey; taxels masked by the calibration (dead, stuck or
noisy) are drawn mid grey with a red cross, on the heatmap and on the hand. The conversion to
voltage/force and the region means are the drivers' (GloveCalibration, GloveLayout); this
module only maps values to colours.
"""
from __future__ import annotations

from collections import deque

import numpy as np
import pyqtgraph as pg
from PySide6 import QtCore, QtGui, QtWidgets

from drivers.glove_convert import GloveCalibration, default_calibration
from drivers.glove_layout import GloveLayout, default_layout
from drivers.glove_spec import ADC_MAX, COLS, ROWS, V_FULL_SCALE
from .plot_items import SteppedYRange, set_image

FORCE_RANGES = (10.0, 20.0, 50.0, 200.0, 1000.0)
DEFAULT_FORCE_MAX = 20.0
"""The default top of the force scale: a real glove's strongest taxel in a grasp is ~12 N (the
real HOT sample's 0.012 HOT units; the virtual glove's press peaks there too), which then
draws orange-yellow, and the weak contacts still show."""
SCALES = {  # quantity -> (low, high, unit)
    "raw": (0.0, float(ADC_MAX), "counts"),
    "voltage": (0.0, float(V_FULL_SCALE), "V"),
    "force": (0.0, DEFAULT_FORCE_MAX, "force units"),
}
COLORMAP = "inferno"
NO_TAXEL_RGBA = (38, 40, 46, 255)
MASKED_RGBA = (120, 120, 120, 255)
HISTORY_S = 10.0


def colormap_lut(name: str = COLORMAP, n: int = 256) -> np.ndarray:
    """(n, 4) uint8 RGBA lookup table of a pyqtgraph colour map."""
    lut = pg.colormap.get(name).getLookupTable(0.0, 1.0, n, alpha=True, mode="byte")
    return np.asarray(lut, dtype=np.uint8)


def to_colors(values: np.ndarray, low: float, high: float, lut: np.ndarray) -> np.ndarray:
    """Values -> RGBA (..., 4) uint8 through ``lut``, linear between low and high (clipped)."""
    u = (np.asarray(values, dtype=np.float64) - low) / max(high - low, 1e-12)
    idx = np.clip(np.nan_to_num(u) * (len(lut) - 1), 0, len(lut) - 1).astype(np.intp)
    return lut[idx]


def _rounded_hull(points: np.ndarray, radius: float, n_circle: int = 12) -> np.ndarray:
    """Convex hull (closed polygon, (K, 2)) of ``points`` (M, 2) grown by ``radius``."""
    from scipy.spatial import ConvexHull

    ang = np.linspace(0, 2 * np.pi, n_circle, endpoint=False)
    ring = radius * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    pts = (points[:, None, :] + ring[None, :, :]).reshape(-1, 2)
    hull = ConvexHull(pts)
    return pts[hull.vertices]


def _polygon_item(poly: np.ndarray, pen, brush) -> QtWidgets.QGraphicsPolygonItem:
    qpoly = QtGui.QPolygonF([QtCore.QPointF(float(x), float(y)) for x, y in poly])
    item = QtWidgets.QGraphicsPolygonItem(qpoly)
    item.setPen(pen)
    item.setBrush(brush)
    return item


def hand_coords(layout: GloveLayout) -> np.ndarray:
    """(T, 2) drawing coordinates of the taxels, millimetres: palmar view of the flat right hand,
    fingers up. Screen x = z (thumb to the right), screen y = -x (fingertips up)."""
    p = layout.positions
    return np.stack([p[:, 2], -p[:, 0]], axis=1) * 1e3


class HandRegionsView(pg.GraphicsLayoutWidget):
    """The 22 regions on a 2-D hand outline, each filled with the colour of its M_j."""

    FINGERS = ("thumb", "index", "middle", "ring", "little")

    def __init__(self, layout: GloveLayout, parent=None) -> None:
        super().__init__(parent)
        self.layout_ = layout
        self.vb = self.addViewBox(lockAspect=True, enableMouse=False)
        self.vb.invertY(False)
        xy = hand_coords(layout)
        self.xy = xy
        names = layout.region_names
        # Silhouette: one rounded hull per finger (its three segments) and one for the palm.
        outline_pen = pg.mkPen((150, 155, 165), width=1.5)
        outline_brush = pg.mkBrush(58, 62, 72)
        groups = []
        for f in self.FINGERS:
            groups.append([j for j, n in enumerate(names) if n.startswith(f)])
        groups.append([j for j, n in enumerate(names) if n.startswith("palm")])
        for g in groups:
            sel = np.isin(layout.region, g)
            if sel.any():
                poly = _rounded_hull(xy[sel], 7.0)
                self.vb.addItem(_polygon_item(poly, outline_pen, outline_brush))
        self.region_items: list[QtWidgets.QGraphicsPolygonItem] = []
        region_pen = pg.mkPen((20, 20, 24), width=1)
        for j, name in enumerate(names):
            sel = layout.region == j
            poly = _rounded_hull(xy[sel], 2.2) if sel.sum() >= 3 else xy[sel]
            item = _polygon_item(poly, region_pen, pg.mkBrush(0, 0, 0))
            item.setToolTip(name)
            self.vb.addItem(item)
            self.region_items.append(item)
        self.masked_scatter = pg.ScatterPlotItem(size=7, symbol="x", pen=pg.mkPen(None),
                                                 brush=pg.mkBrush(230, 60, 60))
        self.vb.addItem(self.masked_scatter)
        title = pg.TextItem("palmar view, right hand", color=(170, 170, 180), anchor=(0, 0))
        title.setPos(float(xy[:, 0].min()) - 12, float(xy[:, 1].min()) - 10)
        self.vb.addItem(title)
        self.vb.autoRange(padding=0.04)
        self.setMinimumSize(180, 220)

    def set_region_colors(self, rgba: np.ndarray) -> None:
        for item, c in zip(self.region_items, rgba):
            item.setBrush(QtGui.QBrush(QtGui.QColor(int(c[0]), int(c[1]), int(c[2]), int(c[3]))))

    def set_masked(self, taxel_mask: np.ndarray | None) -> None:
        """taxel_mask: (T,) bool in layout order, True = masked."""
        if taxel_mask is None or not taxel_mask.any():
            self.masked_scatter.setData([], [])
        else:
            pts = self.xy[taxel_mask]
            self.masked_scatter.setData(pts[:, 0], pts[:, 1])


class TactileView(QtWidgets.QWidget):
    """Heatmap + hand regions + total-force plot. ``show_frame(raw, key, t_s)`` redraws only
    when ``key`` differs from the last frame drawn."""

    def __init__(self, calibration: GloveCalibration | None = None,
                 layout: GloveLayout | None = None, parent=None) -> None:
        super().__init__(parent)
        self.calib = calibration or default_calibration()
        self.layout_ = layout or default_layout()
        self.lut = colormap_lut()
        self.quantity = "force"
        self.force_max = DEFAULT_FORCE_MAX
        self._last_key = None
        self._last_raw: np.ndarray | None = None
        self._last_t: float | None = None
        self.history: deque[tuple[float, float]] = deque()
        self.frames_drawn = 0
        self.region_means = np.zeros(self.layout_.n_regions)
        self.total_force = 0.0

        # controls
        self.quantity_box = QtWidgets.QComboBox()
        self.quantity_box.addItems(["force", "voltage", "raw"])
        self.quantity_box.setToolTip("Quantity shown on the heatmap and the hand")
        self.quantity_box.currentTextChanged.connect(self.set_quantity)
        self.range_box = QtWidgets.QComboBox()
        for r in FORCE_RANGES:
            self.range_box.addItem(f"0 - {r:g}", r)
        self.range_box.setCurrentIndex(FORCE_RANGES.index(DEFAULT_FORCE_MAX))
        self.range_box.setToolTip("Fixed force colour range (calibration force units)")
        self.range_box.currentIndexChanged.connect(
            lambda i: self.set_force_max(self.range_box.itemData(i)))
        self.status = QtWidgets.QLabel("no glove data")
        self.status.setObjectName("tactileStatus")
        top = QtWidgets.QHBoxLayout()
        top.addWidget(QtWidgets.QLabel("Show"))
        top.addWidget(self.quantity_box)
        top.addWidget(QtWidgets.QLabel("Force range"))
        top.addWidget(self.range_box)
        top.addStretch(1)
        top.addWidget(self.status)

        # heatmap
        self.heat = pg.GraphicsLayoutWidget()
        self.heat_plot = self.heat.addPlot()
        self.heat_plot.setAspectLocked(True)
        self.heat_plot.invertY(True)
        self.heat_plot.setMouseEnabled(False, False)
        self.heat_plot.hideButtons()
        self.heat_plot.setLabel("bottom", "column")
        self.heat_plot.setLabel("left", "row")
        self.image = pg.ImageItem(axisOrder="row-major")
        self.heat_plot.addItem(self.image)
        self.heat_plot.setRange(xRange=(0, COLS), yRange=(0, ROWS), padding=0.01)
        self.masked_cells = pg.ScatterPlotItem(size=8, symbol="x", pen=pg.mkPen(None),
                                               brush=pg.mkBrush(230, 60, 60))
        self.heat_plot.addItem(self.masked_cells)
        self.colorbar = pg.ColorBarItem(values=(0, 1), colorMap=pg.colormap.get(COLORMAP),
                                        interactive=False, width=14,
                                        colorMapMenu=False)
        self.heat.addItem(self.colorbar)
        self.heat.setMinimumSize(360, 200)

        # hand + total force
        self.hand = HandRegionsView(self.layout_)
        self.force_plot = pg.PlotWidget()
        self.force_plot.setMinimumSize(200, 160)
        self.force_plot.setTitle(f"total force, last {HISTORY_S:g} s")
        self.force_plot.setLabel("left", "total force")
        self.force_plot.setLabel("bottom", "time (s)")
        self.force_plot.showGrid(x=True, y=True, alpha=0.25)
        self.force_plot.setMouseEnabled(False, False)
        self.force_plot.hideButtons()
        self.force_curve = self.force_plot.plot(pen=pg.mkPen((255, 170, 60), width=2))
        # fixed time axis, y in 1-2-5 steps: no re-ranging and new ticks on every frame
        self.force_plot.setXRange(-HISTORY_S, 0.0, padding=0.02)
        self.force_plot.disableAutoRange()
        self.force_y = SteppedYRange(self.force_plot)

        # heatmap on top (the array is 2:1 wide), hand regions and total force side by side below
        lower = QtWidgets.QSplitter(QtCore.Qt.Orientation.Horizontal)
        lower.addWidget(self.hand)
        lower.addWidget(self.force_plot)
        lower.setStretchFactor(0, 1)
        lower.setStretchFactor(1, 1)
        split = QtWidgets.QSplitter(QtCore.Qt.Orientation.Vertical)
        split.addWidget(self.heat)
        split.addWidget(lower)
        split.setStretchFactor(0, 1)
        split.setStretchFactor(1, 1)
        lay = QtWidgets.QVBoxLayout(self)
        lay.setContentsMargins(4, 4, 4, 4)
        lay.addLayout(top)
        lay.addWidget(split, 1)
        self._update_scale()
        self.set_calibration(self.calib)

    # ---- settings ---------------------------------------------------------------------------
    def scale(self) -> tuple[float, float, str]:
        lo, hi, unit = SCALES[self.quantity]
        if self.quantity == "force":
            hi = self.force_max
        return lo, hi, unit

    def set_quantity(self, quantity: str) -> None:
        if quantity not in SCALES:
            raise ValueError(f"unknown quantity {quantity!r}")
        self.quantity = quantity
        if self.quantity_box.currentText() != quantity:
            self.quantity_box.setCurrentText(quantity)
        self.range_box.setEnabled(quantity == "force")
        self._update_scale()
        self._redraw()

    def set_force_max(self, value: float) -> None:
        self.force_max = float(value)
        self._update_scale()
        self._redraw()

    def _update_scale(self) -> None:
        lo, hi, unit = self.scale()
        self.colorbar.setLevels((lo, hi))
        self.colorbar.setLabel("right", f"{self.quantity} ({unit})")

    def set_calibration(self, calib: GloveCalibration) -> None:
        self.calib = calib
        mask = calib.mask
        if mask is not None and mask.any():
            rr, cc = np.nonzero(mask & self.layout_.connected)
            self.masked_cells.setData(cc + 0.5, rr + 0.5)
            self.hand.set_masked(self.layout_.gather(mask))
        else:
            self.masked_cells.setData([], [])
            self.hand.set_masked(None)
        self._redraw()

    # ---- drawing ----------------------------------------------------------------------------
    def clear_history(self) -> None:
        self.history.clear()
        self._last_t = None

    def show_frame(self, raw: np.ndarray | None, key=None, t_s: float = 0.0) -> bool:
        """Draw a frame (24, 48 raw counts). Returns False when ``key`` was already drawn."""
        if raw is None:
            return False
        if key is not None and key == self._last_key:
            return False
        self._last_key = key
        self._last_raw = raw
        force = self.calib.force(raw)
        self.total_force = float(self.layout_.gather(force).sum())
        if self._last_t is not None and t_s < self._last_t:
            self.history.clear()   # playback jumped back
        self._last_t = t_s
        self.history.append((t_s, self.total_force))
        while self.history and t_s - self.history[0][0] > HISTORY_S:
            self.history.popleft()
        self._redraw(force)
        self.frames_drawn += 1
        return True

    def _values(self, raw: np.ndarray, force: np.ndarray | None) -> np.ndarray:
        if self.quantity == "raw":
            return raw.astype(np.float64)
        if self.quantity == "voltage":
            return self.calib.voltage(raw)
        return force if force is not None else self.calib.force(raw)

    def _redraw(self, force: np.ndarray | None = None) -> None:
        raw = self._last_raw
        if raw is None:
            return
        vals = self._values(raw, force)
        lo, hi, unit = self.scale()
        rgba = to_colors(vals, lo, hi, self.lut)
        rgba[~self.layout_.connected] = NO_TAXEL_RGBA
        mask = self.calib.mask
        if mask is not None:
            rgba[mask & self.layout_.connected] = MASKED_RGBA
        set_image(self.image, rgba, (0, 0, COLS, ROWS))
        self.region_means = self.layout_.region_means(vals, mask)
        self.hand.set_region_colors(to_colors(self.region_means, lo, hi, self.lut))
        if self.history:
            h = np.asarray(self.history)
            self.force_curve.setData(h[:, 0] - h[-1, 0], h[:, 1])
            self.force_y.update(h[:, 1])
        peak = self.layout_.gather(vals).max()
        self.status.setText(f"peak {peak:.3g} {unit}   total force {self.total_force:.4g}")
