"""Live 3-D view: the current point cloud (subsampled for drawing), an optional workspace box
and, when a session holds reconstruction results, the hand and object meshes.

With an OpenGL context (a desktop, or Xvfb) this is a pyqtgraph.opengl GLViewWidget; where no
context can be made (Qt's offscreen platform, a remote shell) it falls back to a 2-D projection
(camera x right, y down, coloured by depth), so the app and its screenshots work everywhere.
Coordinates: metres, camera frame (x right, y down, z forward) unless the frame says otherwise.
"""
from __future__ import annotations

import numpy as np
import pyqtgraph as pg
from PySide6 import QtCore, QtGui, QtWidgets

from .plot_items import set_image

MAX_DRAW_POINTS = 20000
DEFAULT_WORKSPACE = ((-0.3, -0.3, 0.2), (0.3, 0.3, 1.2))   # (min xyz, max xyz) metres, camera frame
DEPTH_RANGE_M = (0.2, 1.2)
RASTER_SIZE = (360, 360)          # 2-D fallback image, pixels (w, h)

_GL_OK: bool | None = None


def gl_available() -> bool:
    """True when an OpenGL context can be created on this Qt platform (tested once)."""
    global _GL_OK
    if _GL_OK is None:
        try:
            import OpenGL.GL  # noqa: F401  (pyqtgraph.opengl needs PyOpenGL)
            import pyqtgraph.opengl  # noqa: F401

            ctx = QtGui.QOpenGLContext()
            ok = ctx.create()
            if ok:
                surf = QtGui.QOffscreenSurface()
                surf.create()
                ok = ctx.makeCurrent(surf)
                ctx.doneCurrent()
            _GL_OK = bool(ok)
        except Exception:
            _GL_OK = False
    return _GL_OK


GL_IN_WINDOW = True
"""Draw the 3-D view in a QOpenGLWindow embedded with createWindowContainer rather than a
QOpenGLWidget. A QOpenGLWidget makes Qt composite the *whole* main window through OpenGL on
every repaint of any widget, which costs ~70 ms a frame with software GL (Mesa llvmpipe, Xvfb,
remote desktops) and held the views at ~10 Hz; a separate GL window leaves the other views on
the raster backing store (30 Hz there). ``QWidget.grab()`` does not see native child windows,
so screenshots paint ``grab_gl()`` over the container (MainWindow.grab_window)."""


def make_gl_view(share=None):
    """A pyqtgraph GL view: a QOpenGLWindow (see GL_IN_WINDOW) or the stock GLViewWidget.
    ``share``: a QOpenGLContext whose share group the window's context joins (None: its own)."""
    import pyqtgraph.opengl as gl

    if not GL_IN_WINDOW:
        return gl.GLViewWidget()
    from PySide6 import QtOpenGL
    from pyqtgraph.opengl.GLViewWidget import GLViewMixin

    class GLViewWindow(GLViewMixin, QtOpenGL.QOpenGLWindow):
        key_handler = None   # callable(key) -> bool: the main window's shortcuts (see below)

        def devicePixelRatioF(self) -> float:   # QWindow spells it devicePixelRatio()
            return float(self.devicePixelRatio())

        def keyPressEvent(self, ev) -> None:
            # A focused native child window receives keys instead of the main window, whose
            # shortcuts (space = record) would then not fire: hand them over.
            if self.key_handler is not None and not ev.isAutoRepeat() and self.key_handler(ev.key()):
                return
            super().keyPressEvent(ev)

    return GLViewWindow() if share is None else GLViewWindow(share)


def frame_points(frame) -> np.ndarray:
    """(N, 3) float32 points of a DepthFrame or PointFrame (metres, the frame's own frame).

    Depth images go through drivers.pointcloud.depth_to_points (the same back-projection as the
    recorder and the reconstruction input) with a pixel budget, which is plenty for a preview."""
    if frame is None:
        return np.zeros((0, 3), np.float32)
    pts = getattr(frame, "points", None)
    if pts is not None:
        return np.asarray(pts, dtype=np.float32).reshape(-1, 3)
    depth = np.asarray(frame.depth)
    intr = frame.intrinsics
    try:
        from drivers.pointcloud import depth_to_points
    except ImportError:  # camera package missing: plain pinhole back-projection of a strided image
        step = max(1, int(np.ceil(np.sqrt(depth.size / MAX_DRAW_POINTS))))
        d = depth[::step, ::step]
        intr = intr.scaled(d.shape[1], d.shape[0])
        v, u = np.nonzero(d)
        z = d[v, u].astype(np.float32) * 1e-3
        return np.stack([(u - intr.cx) / intr.fx * z, (v - intr.cy) / intr.fy * z, z],
                        axis=1).astype(np.float32)
    return np.asarray(depth_to_points(depth, intr, max_pixels=MAX_DRAW_POINTS),
                      dtype=np.float32).reshape(-1, 3)


def subsample(points: np.ndarray, n: int = MAX_DRAW_POINTS) -> np.ndarray:
    if len(points) <= n:
        return points
    idx = np.linspace(0, len(points) - 1, n).astype(np.intp)   # deterministic, no flicker
    return points[idx]


def depth_colors(z: np.ndarray, lo: float = DEPTH_RANGE_M[0], hi: float = DEPTH_RANGE_M[1]) -> np.ndarray:
    """(N, 4) float RGBA in [0, 1]: near = warm, far = cool (turbo map)."""
    cmap = pg.colormap.get("turbo")
    lut = np.asarray(cmap.getLookupTable(0.0, 1.0, 256, alpha=True, mode="float"), dtype=np.float32)
    u = np.clip((np.asarray(z) - lo) / (hi - lo), 0, 1)
    return lut[(255 - (u * 255)).astype(np.intp)]


class CloudView(QtWidgets.QWidget):
    """Point cloud (+ workspace box, + meshes). ``show_frame(frame, key, meshes)``."""

    def __init__(self, use_gl: bool | None = None, parent=None) -> None:
        super().__init__(parent)
        self.use_gl = gl_available() if use_gl is None else bool(use_gl)
        self._last_key = None
        self.frames_drawn = 0
        self.n_points = 0
        self.workspace = DEFAULT_WORKSPACE
        self.show_workspace = QtWidgets.QCheckBox("workspace box")
        self.show_workspace.setChecked(True)
        self.show_workspace.toggled.connect(self._workspace_visible)
        self.info = QtWidgets.QLabel("no camera data")
        mode = "3-D (OpenGL)" if self.use_gl else "2-D front view"
        self.mode_label = QtWidgets.QLabel(mode)
        self.mode_label.setStyleSheet("color: #9aa0aa")
        if not self.use_gl:
            self.mode_label.setToolTip("No OpenGL context on this display: the cloud is drawn as a "
                                       "front view (camera x/y), coloured by depth")
        bar = QtWidgets.QHBoxLayout()
        bar.addWidget(self.show_workspace)
        bar.addWidget(self.mode_label)
        bar.addStretch(1)
        bar.addWidget(self.info)
        lay = QtWidgets.QVBoxLayout(self)
        lay.setContentsMargins(4, 4, 4, 4)
        lay.addLayout(bar)
        self._mesh_items: dict[str, object] = {}
        if self.use_gl:
            self._build_gl()
            self.gl_widget = self.gl if isinstance(self.gl, QtWidgets.QWidget) else \
                QtWidgets.QWidget.createWindowContainer(self.gl, self)
            self.gl_widget.setMinimumSize(200, 200)
            lay.addWidget(self.gl_widget, 1)
        else:
            self._build_2d()
            lay.addWidget(self.plot, 1)
        self.setMinimumSize(320, 240)

    # ---- construction --------------------------------------------------------------------------
    def _build_gl(self) -> None:
        import pyqtgraph.opengl as gl

        self.gl = make_gl_view()
        self.gl.setBackgroundColor((24, 26, 32))
        # GL scenes are z-up; the camera frame is y-down, z-forward. Draw everything through
        # (x, y, z) -> (x, z, -y): depth runs away from the viewer, up is up.
        self._flip = QtGui.QMatrix4x4(1, 0, 0, 0, 0, 0, 1, 0, 0, -1, 0, 0, 0, 0, 0, 1)
        self.gl.setCameraPosition(pos=pg.Vector(0, 0.6, 0), distance=1.45, elevation=24, azimuth=-78)
        grid = gl.GLGridItem()
        grid.setSize(1.2, 1.2)
        grid.setSpacing(0.1, 0.1)
        grid.setColor((90, 95, 110, 110))
        grid.translate(0, 0.7, -0.3)          # the floor under the workspace (camera y = 0.3 m)
        self.gl.addItem(grid)
        self.scatter = gl.GLScatterPlotItem(pos=np.zeros((1, 3)), size=3.0, pxMode=True,
                                            glOptions="opaque")
        self.gl.addItem(self.scatter)
        self.box = gl.GLBoxItem(color=(120, 200, 255, 180))
        self._place_box()
        self.gl.addItem(self.box)
        axes = gl.GLAxisItem()               # camera origin: x red, y green (down), z blue (forward)
        axes.setSize(0.1, 0.1, 0.1)
        axes.setTransform(self._flip)
        self.gl.addItem(axes)
        self.scatter.setTransform(self._flip)

    def _place_box(self) -> None:
        (x0, y0, z0), (x1, y1, z1) = self.workspace
        self.box.setSize(x1 - x0, y1 - y0, z1 - z0)
        t = QtGui.QMatrix4x4(self._flip)
        t.translate(x0, y0, z0)
        self.box.setTransform(t)

    def _build_2d(self) -> None:
        self.plot = pg.PlotWidget()
        self.plot.setAspectLocked(True)
        self.plot.invertY(True)     # camera y points down
        self.plot.setLabel("bottom", "x (m, camera frame)")
        self.plot.setLabel("left", "y (m, camera frame)")
        for ax in ("bottom", "left"):
            self.plot.getAxis(ax).enableAutoSIPrefix(False)
        self.plot.showGrid(x=True, y=True, alpha=0.2)
        self.image2d = pg.ImageItem(axisOrder="row-major")
        self.plot.addItem(self.image2d)
        (x0, y0, _), (x1, y1, _) = self.workspace
        self.box2d = QtWidgets.QGraphicsRectItem(x0, y0, x1 - x0, y1 - y0)
        self.box2d.setPen(pg.mkPen((120, 200, 255, 180), width=1, style=QtCore.Qt.PenStyle.DashLine))
        self.plot.addItem(self.box2d)
        self.plot.setRange(xRange=(x0, x1), yRange=(y0, y1))

    def grab_gl(self):
        """(QImage of the GL view, its widget) for screenshots, or None without GL."""
        if not self.use_gl:
            return None
        return self.gl.grabFramebuffer(), self.gl_widget

    def _workspace_visible(self, on: bool) -> None:
        (self.box if self.use_gl else self.box2d).setVisible(on)

    # ---- drawing -----------------------------------------------------------------------------
    def show_frame(self, frame, key=None, meshes: dict | None = None) -> bool:
        if frame is None:
            return False
        if key is not None and key == self._last_key:
            return False
        self._last_key = key
        pts = subsample(frame_points(frame))
        if len(pts):
            ok = np.isfinite(pts).all(axis=1)
            pts = pts[ok]
        self.n_points = len(pts)
        if self.use_gl:
            if len(pts):
                self.scatter.setData(pos=pts, color=depth_colors(pts[:, 2]))
            else:
                self.scatter.setData(pos=np.zeros((1, 3)), color=(0, 0, 0, 0))
        else:
            self._set_2d(pts)
        self.set_meshes(meshes)
        kind = "points" if getattr(frame, "points", None) is not None else "depth"
        self.info.setText(f"{kind} #{getattr(frame, 'seq', '?')}  {self.n_points} points drawn")
        self.frames_drawn += 1
        return True

    def _set_2d(self, pts: np.ndarray) -> None:
        # Rasterise the front view (nearest point per pixel, coloured by depth): one image upload
        # instead of thousands of scatter spots, so the fallback keeps up at camera rate.
        (x0, y0, _), (x1, y1, _) = self.workspace
        w, h = RASTER_SIZE
        img = np.zeros((h, w, 4), np.uint8)
        img[..., :3] = (24, 26, 32)
        img[..., 3] = 255
        if len(pts):
            u = ((pts[:, 0] - x0) / (x1 - x0) * w).astype(np.intp)
            v = ((pts[:, 1] - y0) / (y1 - y0) * h).astype(np.intp)
            ok = (u >= 0) & (u < w) & (v >= 0) & (v < h)
            u, v, z = u[ok], v[ok], pts[ok, 2]
            order = np.argsort(-z)          # far first, so the nearest point wins the pixel
            u, v, z = u[order], v[order], z[order]
            img[v, u] = (depth_colors(z) * 255).astype(np.uint8)
        set_image(self.image2d, img, (x0, y0, x1 - x0, y1 - y0))

    def set_meshes(self, meshes: dict | None) -> None:
        """meshes: {"hand": (V (n,3), F (m,3)), "object": (V, F)} metres, or None to clear."""
        if not self.use_gl:
            return   # the 2-D projection draws points only
        import pyqtgraph.opengl as gl

        meshes = meshes or {}
        colors = {"hand": (0.95, 0.75, 0.6, 0.8), "object": (0.4, 0.7, 1.0, 0.6)}
        for name in list(self._mesh_items):
            if name not in meshes:
                self.gl.removeItem(self._mesh_items.pop(name))
        for name, (v, f) in meshes.items():
            md = gl.MeshData(vertexes=np.asarray(v, np.float32), faces=np.asarray(f, np.int32))
            item = self._mesh_items.get(name)
            if item is None:
                item = gl.GLMeshItem(meshdata=md, smooth=True, shader="shaded",
                                     color=colors.get(name, (0.8, 0.8, 0.8, 0.7)), glOptions="translucent")
                item.setTransform(self._flip)
                self.gl.addItem(item)
                self._mesh_items[name] = item
            else:
                item.setMeshData(meshdata=md)
