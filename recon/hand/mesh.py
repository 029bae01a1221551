"""Procedural skin of the built-in hand: an implicit surface polygonised into a closed mesh.

The skin is the zero level set of a smooth implicit function (mm, negative inside):
- fingers: per segment a tapered elliptical capsule along the fitted finger axis (half-width a,
  half-thickness b; ellipsoidal end caps), segments of one finger joined by a small smooth union;
- palm: a rounded slab whose palmar face is a smooth height field y = P(x, z) fitted through the
  palm taxels (thin-plate RBF, shifted 0.8 mm into the hand so taxels sit just outside), whose
  dorsal face is y = D and whose outline is the rounded convex hull of the palm taxels, the
  finger bases and the wrist;
- fingers and palm are blended with a polynomial smooth minimum.
It is polygonised with surface nets on a regular grid (watertight by construction away from
ambiguous cells, which the smooth, well separated geometry avoids), Taubin-smoothed, and the
vertices are projected back onto the level set.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry import is_closed_manifold
from .skeleton import TAXEL_OFFSET_MM, FingerFit, RestSkeleton

_PALM_ROUND_MM = 7.0
_PALM_MARGIN_MM = 3.5       # outline margin beyond the palm taxels (on top of the rounding)
_BLEND_PALM_MM = 5.0        # smooth-union width palm <-> fingers
_BLEND_SEG_MM = 2.0         # smooth-union width between segments of one finger
_WRIST_X_MM = 16.0          # the skin ends this far proximal of the wrist joint (closed cap)


def smin(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Polynomial smooth minimum (Inigo Quilez), width k (same units as a, b)."""
    h = np.clip(0.5 + 0.5 * (b - a) / k, 0.0, 1.0)
    return b * (1 - h) + a * h - k * h * (1 - h)


def _segment_sdf(p: np.ndarray, A: np.ndarray, B: np.ndarray, rA: np.ndarray, rB: np.ndarray,
                 normal: np.ndarray) -> np.ndarray:
    """Approximate signed distance (mm) to a tapered elliptical capsule from A to B.

    r = (half-width, half-thickness); the thickness axis is ``normal`` (orthogonalised)."""
    d = B - A
    L = np.linalg.norm(d)
    e1 = d / L
    e3 = normal - (normal @ e1) * e1
    e3 /= np.linalg.norm(e3)
    e2 = np.cross(e3, e1)
    q = p - A
    u, v, w = q @ e1, q @ e2, q @ e3
    t = np.clip(u / L, 0.0, 1.0)
    a = rA[0] + t * (rB[0] - rA[0])
    b = rA[1] + t * (rB[1] - rA[1])
    c = np.minimum(a, b)
    du = u - t * L
    g = np.stack([du / c, v / a, w / b], -1)
    rho = np.linalg.norm(g, axis=-1)
    grad = np.linalg.norm(np.stack([du / c ** 2, v / a ** 2, w / b ** 2], -1), axis=-1)
    sd = (rho - 1.0) * rho / np.maximum(grad, 1e-9)
    return np.maximum(sd, -c)


def _finger_sdf(p: np.ndarray, f: FingerFit) -> np.ndarray:
    out = None
    for k in range(3):
        s = _segment_sdf(p, f.chain[k], f.chain[k + 1], f.radii[k], f.radii[k + 1], f.normal)
        out = s if out is None else smin(out, s, _BLEND_SEG_MM)
    return out


def _hull_halfplanes(pts2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    from scipy.spatial import ConvexHull
    h = ConvexHull(pts2)
    return h.equations[:, :2], h.equations[:, 2]  # n.x + off <= 0 inside, |n| = 1


@dataclass
class HandImplicit:
    """The built-in hand's implicit skin (mm in, mm out, negative inside)."""

    skeleton: RestSkeleton
    palm_taxels_mm: np.ndarray

    def __post_init__(self) -> None:
        from scipy.interpolate import RBFInterpolator
        sk = self.skeleton
        pt = self.palm_taxels_mm
        # palmar height field through the palm taxels, anchored at the finger bases and wrist
        anchors_xz, anchors_y = [], []
        for name in ("index", "middle", "ring", "little"):
            f = sk.fingers[name]
            base = f.chain[0] - f.normal * f.radii[0, 1]   # palmar skin under the MCP
            anchors_xz.append(base[[0, 2]]); anchors_y.append(base[1] - TAXEL_OFFSET_MM)
        xz = np.concatenate([pt[:, [0, 2]], np.array(anchors_xz)])
        yy = np.concatenate([pt[:, 1], np.array(anchors_y)])
        self._palmar = RBFInterpolator(xz, yy, kernel="thin_plate_spline", smoothing=2.0,
                                       degree=1)
        mcp = np.stack([sk.fingers[n].chain[0] for n in ("index", "middle", "ring", "little")])
        self.dorsal_y = float(np.max(mcp[:, 1] + np.array(
            [sk.fingers[n].radii[0, 1] for n in ("index", "middle", "ring", "little")]))) + 6.0
        prox = pt[pt[:, 0] > pt[:, 0].max() - 15.0]
        hull_pts = np.concatenate([
            pt[:, [0, 2]],
            mcp[:, [0, 2]],
            # the wrist is as wide as the most proximal palm taxels (narrower than the palm)
            np.array([[_WRIST_X_MM, prox[:, 2].min()], [_WRIST_X_MM, prox[:, 2].max()]]),
        ])
        self._hn, self._ho = _hull_halfplanes(hull_pts)
        self._y_lo, self._y_hi = float(pt[:, 1].min() - 4.0), float(pt[:, 1].max() + 4.0)

    def palmar_height(self, xz: np.ndarray) -> np.ndarray:
        y = self._palmar(xz) + TAXEL_OFFSET_MM
        return np.clip(y, self._y_lo, self._y_hi)

    def palm_sdf(self, p: np.ndarray) -> np.ndarray:
        xz = p[:, [0, 2]]
        d2 = (xz @ self._hn.T + self._ho).max(1) - _PALM_MARGIN_MM   # 2-D outline distance
        lo = self.palmar_height(xz)
        hi = np.full_like(lo, self.dorsal_y)
        mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
        dy = np.abs(p[:, 1] - mid) - half
        r = _PALM_ROUND_MM
        wx, wy = d2 + r, dy + r
        outside = np.sqrt(np.maximum(wx, 0) ** 2 + np.maximum(wy, 0) ** 2)
        inside = np.minimum(np.maximum(wx, wy), 0.0)
        return outside + inside - r

    def component_sdf(self, p: np.ndarray) -> np.ndarray:
        """(N, 6) distances to [palm, index, middle, little, ring, thumb] (MANO finger order)."""
        cols = [self.palm_sdf(p)]
        for name in ("index", "middle", "little", "ring", "thumb"):
            cols.append(_finger_sdf(p, self.skeleton.fingers[name]))
        return np.stack(cols, 1)

    def __call__(self, p: np.ndarray) -> np.ndarray:
        c = self.component_sdf(p)
        fingers = c[:, 1:].min(1)
        return smin(c[:, 0], fingers, _BLEND_PALM_MM)


def surface_nets(values: np.ndarray, origin: np.ndarray, h: float
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Polygonise the zero level set of a grid of values (negative inside) with surface nets.

    values: (nx, ny, nz) sampled at origin + h * (i, j, k); the outer layer must be positive.
    Returns vertices (V, 3) and outward-facing triangles (F, 3)."""
    f = values
    nx, ny, nz = f.shape
    inside = f < 0
    # one vertex per cell with a sign change: mean of the edge crossings
    corners = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    edges = [(a, b) for a in range(8) for b in range(a + 1, 8)
             if np.abs(corners[a] - corners[b]).sum() == 1]
    cshape = (nx - 1, ny - 1, nz - 1)
    cv = np.stack([f[c[0]:c[0] + nx - 1, c[1]:c[1] + ny - 1, c[2]:c[2] + nz - 1] for c in corners])
    cin = cv < 0
    active = cin.any(0) & ~cin.all(0)
    acc = np.zeros(cshape + (3,))
    cnt = np.zeros(cshape)
    for a, b in edges:
        m = cin[a] != cin[b]
        t = cv[a] / np.where(m, cv[a] - cv[b], 1.0)
        pos = corners[a] + t[..., None] * (corners[b] - corners[a])
        acc += np.where(m[..., None], pos, 0.0)
        cnt += m
    cell_idx = -np.ones(cshape, dtype=np.int64)
    act = np.argwhere(active)
    cell_idx[tuple(act.T)] = np.arange(len(act))
    verts = origin + h * (act + acc[tuple(act.T)] / cnt[tuple(act.T)][:, None])
    faces = []
    for axis in range(3):
        o1, o2 = [ax for ax in range(3) if ax != axis]
        sl_a = [slice(None)] * 3
        sl_b = [slice(None)] * 3
        sl_a[axis] = slice(0, -1)
        sl_b[axis] = slice(1, None)
        ia, ib = inside[tuple(sl_a)], inside[tuple(sl_b)]
        cross = ia != ib
        # edges on the grid border have fewer than 4 cells: the border is outside, so none cross
        idx = np.argwhere(cross)
        ok = (idx[:, o1] >= 1) & (idx[:, o1] < inside.shape[o1] - 1) & \
             (idx[:, o2] >= 1) & (idx[:, o2] < inside.shape[o2] - 1)
        idx = idx[ok]
        flip = ia[tuple(idx.T)]  # inside -> outside along +axis
        quads = []
        for d1, d2 in ((0, 0), (1, 0), (1, 1), (0, 1)):
            c = idx.copy()
            c[:, o1] -= d1
            c[:, o2] -= d2
            quads.append(cell_idx[tuple(c.T)])
        q = np.stack(quads, 1)
        # orientation: (o1, o2, axis) right-handed ordering decides the winding
        rh = (o1, o2) in ((1, 2), (2, 0), (0, 1))
        rev = flip ^ rh
        q[rev] = q[rev][:, ::-1]
        faces.append(q)
    q = np.concatenate(faces)
    # split quads along the shorter diagonal
    d02 = np.linalg.norm(verts[q[:, 0]] - verts[q[:, 2]], axis=1)
    d13 = np.linalg.norm(verts[q[:, 1]] - verts[q[:, 3]], axis=1)
    s = d02 <= d13
    t1 = np.where(s[:, None], q[:, [0, 1, 2]], q[:, [0, 1, 3]])
    t2 = np.where(s[:, None], q[:, [0, 2, 3]], q[:, [1, 2, 3]])
    return verts, np.concatenate([t1, t2]).astype(np.int64)


def _is_closed_manifold(faces: np.ndarray, n_verts: int) -> bool:
    return is_closed_manifold(faces)


def build_skin(imp: HandImplicit, h_mm: float = 3.5, smooth_iters: int = 8,
               project_iters: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Closed skin mesh (vertices mm, faces) of the implicit hand."""
    import open3d as o3d
    sk = imp.skeleton
    pts = np.concatenate([sk.joints * 1000, sk.tips * 1000, imp.palm_taxels_mm])
    lo0 = pts.min(0) - 20.0
    hi = pts.max(0) + 20.0
    hi[0] = max(hi[0], _WRIST_X_MM + 15.0)

    def f(p):
        val = imp(p)
        return np.where(p[:, 0] > _WRIST_X_MM, np.maximum(val, p[:, 0] - _WRIST_X_MM), val)

    # Surface nets can make a non-manifold edge where the surface passes a grid face
    # ambiguously; a sub-cell shift of the grid removes it (deterministic sequence of shifts).
    for shift in (0.0, 0.31, 0.57, 0.13, 0.79, 0.43):
        lo = lo0 - shift * h_mm
        n = np.ceil((hi - lo) / h_mm).astype(int) + 1
        g = np.stack(np.meshgrid(*[lo[i] + h_mm * np.arange(n[i]) for i in range(3)],
                                 indexing="ij"), -1).reshape(-1, 3)
        vals = f(g).reshape(tuple(n))
        verts, faces = surface_nets(vals, lo, h_mm)
        if _is_closed_manifold(faces, len(verts)):
            break
    else:
        raise RuntimeError("could not polygonise the hand skin into a closed manifold mesh")
    # drop unreferenced vertices (none expected) and compact
    used = np.unique(faces)
    remap = -np.ones(len(verts), dtype=np.int64)
    remap[used] = np.arange(len(used))
    verts, faces = verts[used], remap[faces]
    m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(verts),
                                  o3d.utility.Vector3iVector(faces.astype(np.int32)))
    if smooth_iters:
        m = m.filter_smooth_taubin(number_of_iterations=smooth_iters)
    v = np.asarray(m.vertices).copy()
    for _ in range(project_iters):
        d = f(v)
        gr = np.zeros_like(v)
        for i in range(3):
            e = np.zeros(3); e[i] = 0.05
            gr[:, i] = (f(v + e) - f(v - e)) / 0.1
        v = v - (d / np.maximum((gr ** 2).sum(1), 1e-9))[:, None] * gr
    return v, faces
