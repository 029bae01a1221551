"""What the Reconstruction view draws for one frame, and how: a ``Scene`` (point cloud, meshes,
taxels, all in the camera frame, metres) and a ``SceneView`` widget that draws it in 3-D
(OpenGL, pyqtgraph.opengl) or, without an OpenGL context (Qt's offscreen platform, remote
shells), as a rasterised front view (camera x right, y down) with the meshes shaded.

The 2-D fallback draws meshes too (the live 3-D view's fallback draws points only) because
the reconstruction is the point of this view, and its screenshots are taken offscreen.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pyqtgraph as pg
from PySide6 import QtCore, QtGui, QtWidgets

from .cloud_view import depth_colors, gl_available, make_gl_view, subsample

MESH_COLORS = {   # RGBA 0..1
    "hand": (0.95, 0.72, 0.58, 1.0),          # refined hand: skin
    "hand_net": (0.60, 0.85, 0.50, 1.0),      # before refinement (the network's): green
    "hand_before": (0.55, 0.85, 0.45, 0.55),  # ... overlaid on the refined one: translucent
    "object": (0.40, 0.68, 1.00, 0.6),        # object: translucent blue (the grasp shows through)
}
CONTACT_RGBA = (1.0, 0.15, 0.85, 1.0)         # taxels in contact: magenta, drawn larger
RASTER_PX = 360                               # 2-D fallback image, pixels per side
MAX_SCENE_POINTS = 12000
LIGHT = np.array([0.35, -0.55, -0.75])        # camera frame: from above-left, towards the camera
LIGHT = LIGHT / np.linalg.norm(LIGHT)


def make_shared_gl_view():
    """A GL view like ``cloud_view.make_gl_view`` whose context shares resources with Qt's
    global share context (``AA_ShareOpenGLContexts``, set by `capture gui` before the app
    starts). pyqtgraph caches compiled shader programs per item class, not per context: two GL
    views with unshared contexts draw with each other's program ids and fail ("invalid
    value"), so every GL view of the app must be in one share group."""
    return make_gl_view(QtGui.QOpenGLContext.globalShareContext())


@dataclass
class Scene:
    """One frame to draw, camera frame, metres.

    points: (N, 3) input cloud or None; meshes: {name: (vertices (V, 3), faces (F, 3))} with
    names from ``MESH_COLORS``; taxels: (T, 3) taxel positions on the hand or None, ``forces``
    (T,) newtons (colour) and ``contact`` (T,) bool (highlighted) beside them."""

    points: np.ndarray | None = None
    meshes: dict = field(default_factory=dict)
    taxels: np.ndarray | None = None
    forces: np.ndarray | None = None
    contact: np.ndarray | None = None
    key: object = None
    force_max: float = 1.0
    """Top of the taxel colour scale (the forces' units): fixed per session, so that frames
    compare by eye."""


def taxel_colors(forces: np.ndarray | None, contact: np.ndarray | None, n: int,
                 force_max: float = 1.0) -> np.ndarray:
    """(n, 4) float RGBA: force on the inferno map (0..``force_max``, grey without forces),
    contacts in ``CONTACT_RGBA``."""
    if forces is None:
        rgba = np.tile(np.array([[0.6, 0.6, 0.65, 1.0]], np.float32), (n, 1))
    else:
        lut = np.asarray(pg.colormap.get("inferno").getLookupTable(0.0, 1.0, 256, alpha=True,
                                                                   mode="float"), np.float32)
        u = np.clip(np.nan_to_num(np.asarray(forces, float)) / max(force_max, 1e-12), 0, 1)
        # The map's black end vanishes on the dark background: start at dark purple.
        rgba = lut[(40 + u * 215).astype(np.intp)]
    if contact is not None:
        rgba[np.asarray(contact, bool)] = CONTACT_RGBA
    return rgba


def fit_bounds(scene: Scene, pad: float = 0.15, min_size: float = 0.12) -> tuple[float, float, float, float]:
    """(x0, y0, x1, y1) camera-frame metres framing ``scene``: a square around the cloud
    (2-98 % of its points) and the hand, ``pad`` of their size added on each side. The object
    mesh frames the view only when there is nothing else (a poor prediction can fill the
    network's whole grid)."""
    parts = [np.asarray(v, float).reshape(-1, 3) for name, (v, _) in scene.meshes.items()
             if name != "object" and len(v)]
    if scene.points is not None and len(scene.points):
        p = np.asarray(scene.points, float).reshape(-1, 3)
        p = p[np.isfinite(p).all(1)]
        if len(p):
            parts.append(np.percentile(p, [2, 98], axis=0))
    if not parts and "object" in scene.meshes and len(scene.meshes["object"][0]):
        parts.append(np.asarray(scene.meshes["object"][0], float).reshape(-1, 3))
    if not parts:
        return (-0.3, -0.3, 0.3, 0.3)
    p = np.concatenate(parts)
    lo, hi = p.min(0), p.max(0)
    c = (lo[:2] + hi[:2]) / 2
    half = max(float(np.max(hi[:2] - lo[:2])) * (0.5 + pad), min_size / 2)
    return (c[0] - half, c[1] - half, c[0] + half, c[1] + half)


def _face_normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def raster_triangles(v2: np.ndarray, z: np.ndarray, f: np.ndarray, w: int, h: int
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixels covered by triangles: ``v2`` (V, 2) pixel coordinates, ``z`` (V,) depth, ``f``
    (F, 3). Returns flat pixel index (y * w + x), interpolated depth and face index of every
    covered pixel centre (a face covers the centres inside it; duplicates across faces are
    resolved by the caller's z-buffer). Triangles are processed in groups of equal bounding-box
    size (powers of two), vectorised over the box's pixels."""
    a, b, c = v2[f[:, 0]], v2[f[:, 1]], v2[f[:, 2]]
    lo = np.maximum(np.floor(np.minimum(np.minimum(a, b), c)), 0).astype(np.int64)
    hi = np.minimum(np.ceil(np.maximum(np.maximum(a, b), c)), [w, h]).astype(np.int64)
    ext = hi - lo
    den = (b[:, 1] - c[:, 1]) * (a[:, 0] - c[:, 0]) + (c[:, 0] - b[:, 0]) * (a[:, 1] - c[:, 1])
    keep = (ext > 0).all(1) & (np.abs(den) > 1e-12)
    bx = np.ceil(np.log2(np.maximum(ext[:, 0], 1))).astype(np.intp)
    by = np.ceil(np.log2(np.maximum(ext[:, 1], 1))).astype(np.intp)
    out_i, out_z, out_f = [], [], []
    for kx, ky in set(zip(bx[keep].tolist(), by[keep].tolist())):
        sel = np.nonzero(keep & (bx == kx) & (by == ky))[0]
        gx, gy = np.meshgrid(np.arange(1 << kx), np.arange(1 << ky))
        px = lo[sel, 0, None] + gx.ravel()[None] + 0.5
        py = lo[sel, 1, None] + gy.ravel()[None] + 0.5
        fa, fb, fc, d = a[sel], b[sel], c[sel], den[sel][:, None]
        dx, dy = px - fc[:, 0, None], py - fc[:, 1, None]
        l0 = ((fb[:, 1, None] - fc[:, 1, None]) * dx + (fc[:, 0, None] - fb[:, 0, None]) * dy) / d
        l1 = ((fc[:, 1, None] - fa[:, 1, None]) * dx + (fa[:, 0, None] - fc[:, 0, None]) * dy) / d
        l2 = 1.0 - l0 - l1
        inside = (l0 >= -1e-6) & (l1 >= -1e-6) & (l2 >= -1e-6) & (px < w) & (py < h)
        fi, gi = np.nonzero(inside)
        fs = f[sel[fi]]
        zz = l0[fi, gi] * z[fs[:, 0]] + l1[fi, gi] * z[fs[:, 1]] + l2[fi, gi] * z[fs[:, 2]]
        out_i.append(py[fi, gi].astype(np.int64) * w + px[fi, gi].astype(np.int64))
        out_z.append(zz)
        out_f.append(sel[fi])
    if not out_i:
        return np.zeros(0, np.int64), np.zeros(0), np.zeros(0, np.int64)
    return np.concatenate(out_i), np.concatenate(out_z), np.concatenate(out_f)


def _mesh_layer(v, f, name: str, x0: float, y0: float, sx: float, sy: float, w: int, h: int):
    v = np.asarray(v, np.float64).reshape(-1, 3)
    f = np.asarray(f, np.int64).reshape(-1, 3)
    if not len(f) or not len(v):
        return None
    v2 = np.stack([(v[:, 0] - x0) * sx, (v[:, 1] - y0) * sy], axis=1)
    idx, z, fi = raster_triangles(v2, v[:, 2], f, w, h)
    nrm = _face_normals(v, f)
    shade = 0.3 + 0.7 * np.abs(nrm @ LIGHT)     # two-sided: meshes need not be oriented
    base = np.asarray(MESH_COLORS.get(name, (0.8, 0.8, 0.8, 1.0)), np.float32)
    col = np.empty((len(idx), 4), np.float32)
    col[:, :3] = base[:3] * shade[fi, None]
    col[:, 3] = base[3]
    return idx, z, col


def rasterise(scene: Scene, bounds, size: int = RASTER_PX, show_points: bool = True,
              show_taxels: bool = True) -> np.ndarray:
    """The front view of ``scene`` as an (size, size, 4) uint8 RGBA image: camera x right,
    y down, nearest surface per pixel (a z-buffer by sorting); cloud coloured by depth, meshes
    flat-shaded in their colours (translucent ones blended over what lies behind), taxels as
    3 x 3 dots on top (contacts 5 x 5)."""
    x0, y0, x1, y1 = bounds
    w = h = int(size)
    sx, sy = w / (x1 - x0), h / (y1 - y0)
    img = np.zeros((h * w, 4), np.float32)
    img[:, :3] = np.array([24, 26, 32], np.float32) / 255
    img[:, 3] = 1.0
    opaque, clear = [], []
    if show_points and scene.points is not None and len(scene.points):
        p = np.asarray(scene.points, np.float64).reshape(-1, 3)
        p = subsample(p[np.isfinite(p).all(1)], MAX_SCENE_POINTS * 4)
        u = ((p[:, 0] - x0) * sx).astype(np.int64)
        v = ((p[:, 1] - y0) * sy).astype(np.int64)
        ok = (u >= 0) & (u < w) & (v >= 0) & (v < h)
        c = depth_colors(p[ok, 2]).astype(np.float32)
        c[:, :3] *= 0.8                      # the cloud a little darker than the meshes
        opaque.append((v[ok] * w + u[ok], p[ok, 2], c))
    for name, (mv, mf) in scene.meshes.items():
        layer = _mesh_layer(mv, mf, name, x0, y0, sx, sy, w, h)
        if layer is not None:
            (opaque if MESH_COLORS.get(name, (0, 0, 0, 1.0))[3] >= 0.99 else clear).append(layer)
    zbuf = np.full(h * w, np.inf)
    if opaque:
        idx = np.concatenate([o[0] for o in opaque])
        z = np.concatenate([o[1] for o in opaque])
        col = np.concatenate([o[2] for o in opaque])
        order = np.argsort(-z, kind="stable")   # far first: the nearest write wins
        img[idx[order]] = col[order]
        np.minimum.at(zbuf, idx, z)
    for idx, z, col in clear:
        order = np.argsort(-z, kind="stable")
        idx, z, col = idx[order], z[order], col[order]
        front = z <= zbuf[idx]
        lay = np.zeros((h * w, 4), np.float32)
        lay[idx[front]] = col[front]         # nearest translucent surface per pixel
        a = lay[:, 3:4]
        img[:, :3] = img[:, :3] * (1 - a) + lay[:, :3] * a
    out = (np.clip(img, 0, 1) * 255).astype(np.uint8).reshape(h, w, 4)
    if show_taxels and scene.taxels is not None and len(scene.taxels):
        t = np.asarray(scene.taxels, np.float64).reshape(-1, 3)
        col = (taxel_colors(scene.forces, scene.contact, len(t), scene.force_max) * 255).astype(np.uint8)
        con = np.zeros(len(t), bool) if scene.contact is None else np.asarray(scene.contact, bool)
        u = ((t[:, 0] - x0) * sx).astype(np.intp)
        v = ((t[:, 1] - y0) * sy).astype(np.intp)
        for sel, r in ((~con, 1), (con, 2)):      # contacts last, on top
            for du in range(-r, r + 1):
                for dv in range(-r, r + 1):
                    uu, vq = u[sel] + du, v[sel] + dv
                    ok = (uu >= 0) & (uu < w) & (vq >= 0) & (vq < h)
                    out[vq[ok], uu[ok]] = col[sel][ok]
    return out


class SceneView(QtWidgets.QWidget):
    """Draws ``Scene``s: OpenGL when available (``use_gl``), else the rasterised front view.
    ``title`` is shown above the picture (e.g. "before refinement")."""

    def __init__(self, title: str = "", use_gl: bool | None = None, parent=None) -> None:
        super().__init__(parent)
        self.use_gl = gl_available() if use_gl is None else bool(use_gl)
        self.show_points = True
        self.show_taxels = True
        self.show_object = True
        self.bounds: tuple | None = None
        self.scene: Scene | None = None
        self.frames_drawn = 0
        self.title = QtWidgets.QLabel(title)
        self.title.setStyleSheet("color:#c7cbd4; font-weight:600")
        lay = QtWidgets.QVBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        lay.addWidget(self.title)
        self._gl_items: dict[str, object] = {}
        if self.use_gl:
            self._build_gl()
            self.view_widget = self.gl if isinstance(self.gl, QtWidgets.QWidget) else \
                QtWidgets.QWidget.createWindowContainer(self.gl, self)
            self.view_widget.setMinimumSize(200, 200)
        else:
            self.plot = pg.PlotWidget()
            self.plot.setAspectLocked(True)
            self.plot.invertY(True)      # camera y points down
            self.plot.setLabel("bottom", "x (m, camera frame)")
            self.plot.setLabel("left", "y (m, camera frame)")
            for ax in ("bottom", "left"):
                self.plot.getAxis(ax).enableAutoSIPrefix(False)
            self.image = pg.ImageItem(axisOrder="row-major")
            self.plot.addItem(self.image)
            self.view_widget = self.plot
        lay.addWidget(self.view_widget, 1)
        self.setMinimumSize(240, 220)

    def _build_gl(self) -> None:
        import pyqtgraph.opengl as gl

        self.gl = make_shared_gl_view()
        self.gl.setBackgroundColor((24, 26, 32))
        # Camera frame (y down, z forward) -> GL's z-up scene: (x, y, z) -> (x, z, -y).
        self._flip = QtGui.QMatrix4x4(1, 0, 0, 0, 0, 0, 1, 0, 0, -1, 0, 0, 0, 0, 0, 1)
        self.gl.setCameraPosition(pos=pg.Vector(0, 0.5, 0), distance=0.6, elevation=12, azimuth=-90)
        self.cloud = gl.GLScatterPlotItem(pos=np.zeros((1, 3)), size=2.5, pxMode=True,
                                          glOptions="opaque")
        self.cloud.setTransform(self._flip)
        self.gl.addItem(self.cloud)
        self.taxel_items = gl.GLScatterPlotItem(pos=np.zeros((1, 3)), size=5.0, pxMode=True,
                                                glOptions="translucent")
        self.taxel_items.setTransform(self._flip)
        self.gl.addItem(self.taxel_items)

    def grab_gl(self):
        """(QImage of the GL view, its widget) for screenshots, or None without GL."""
        if not self.use_gl:
            return None
        return self.gl.grabFramebuffer(), self.view_widget

    def reset_bounds(self) -> None:
        """Frame the next scene anew (a different session was opened)."""
        self.bounds = None

    def show_scene(self, scene: Scene) -> None:
        if self.bounds is None:
            self.bounds = fit_bounds(scene)
            if self.use_gl:
                x0, y0, x1, y1 = self.bounds
                z = [np.median(np.asarray(v)[:, 2]) for v, _ in scene.meshes.values() if len(v)]
                zc = float(np.median(z)) if z else 0.5
                self.gl.setCameraPosition(pos=pg.Vector((x0 + x1) / 2, zc, -(y0 + y1) / 2),
                                          distance=1.7 * (x1 - x0))
        self.scene = scene
        if self.use_gl:
            self._draw_gl(scene)
        else:
            self._draw_2d(scene)
        self.frames_drawn += 1

    def redraw(self) -> None:
        if self.scene is not None:
            self.show_scene(self.scene)

    def _visible(self, scene: Scene) -> Scene:
        if self.show_object or "object" not in scene.meshes:
            return scene
        return Scene(scene.points, {k: m for k, m in scene.meshes.items() if k != "object"},
                     scene.taxels, scene.forces, scene.contact, scene.key, scene.force_max)

    def _draw_2d(self, scene: Scene) -> None:
        scene = self._visible(scene)
        img = rasterise(scene, self.bounds, show_points=self.show_points,
                        show_taxels=self.show_taxels)
        self.image.setImage(img, autoLevels=False)
        x0, y0, x1, y1 = self.bounds
        self.image.setRect(QtCore.QRectF(x0, y0, x1 - x0, y1 - y0))
        self.plot.setRange(xRange=(x0, x1), yRange=(y0, y1), padding=0)

    def _draw_gl(self, scene: Scene) -> None:
        import pyqtgraph.opengl as gl

        scene = self._visible(scene)
        pts = scene.points if (self.show_points and scene.points is not None) else None
        if pts is not None and len(pts):
            pts = subsample(np.asarray(pts, np.float32), MAX_SCENE_POINTS)
            self.cloud.setData(pos=pts, color=depth_colors(pts[:, 2]))
        else:
            self.cloud.setData(pos=np.zeros((1, 3)), color=(0, 0, 0, 0))
        t = scene.taxels if self.show_taxels else None
        if t is not None and len(t):
            con = np.zeros(len(t), bool) if scene.contact is None else np.asarray(scene.contact, bool)
            self.taxel_items.setData(pos=np.asarray(t, np.float32),
                                     color=taxel_colors(scene.forces, scene.contact, len(t),
                                                        scene.force_max),
                                     size=np.where(con, 9.0, 5.0))
        else:
            self.taxel_items.setData(pos=np.zeros((1, 3)), color=(0, 0, 0, 0))
        for name in list(self._gl_items):
            if name not in scene.meshes:
                self.gl.removeItem(self._gl_items.pop(name))
        for name, (v, f) in scene.meshes.items():
            md = gl.MeshData(vertexes=np.asarray(v, np.float32), faces=np.asarray(f, np.int32))
            item = self._gl_items.get(name)
            if item is None:
                color = MESH_COLORS.get(name, (0.8, 0.8, 0.8, 1.0))
                item = gl.GLMeshItem(meshdata=md, smooth=True, shader="shaded", color=color,
                                     glOptions="opaque" if color[3] >= 0.99 else "translucent")
                item.setTransform(self._flip)
                self.gl.addItem(item)
                self._gl_items[name] = item
            else:
                item.setMeshData(meshdata=md)
