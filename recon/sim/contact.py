"""Hand-object contact: overlap queries, taxel pressures, and the no-interpenetration fix-up.

Units: metres, object frame (the object's rest centroid at the origin; rigid motion such as a
lift is applied afterwards to hand and object alike).

Skin tolerance: ground-truth hand vertices may lie inside the object by at most
``SKIN_TOL_M`` = 2.5 mm - the compression of the finger-pad skin, which the rigid skinned hand
mesh cannot show (the real HOT sample has up to ~4 mm). Solvers aim at <= ``SKIN_TARGET_M``
and ``resolve`` enforces the tolerance.
"""
from __future__ import annotations

import numpy as np

from .deform import Contacts, ObjectState, contact_modulus, hertz_pressure

SKIN_TOL_M = 0.0025
SKIN_TARGET_M = 0.0018
FINGER_RADIUS_M = 0.008
PALM_RADIUS_M = 0.02
SKIN_MARGIN_M = 0.0015
"""Skin conformity: taxels whose skin is within 1.5 mm of the object surface next to a contact
feel pressure too (the pulp wraps around the contact), as p(u + margin)."""
HOT_PRESSURE_REF_PA = 1.7e7
"""HOT "normalised pressure" = pressure / 17 MPa: maps the Hertz pressures of firm finger
contacts (~50-200 kPa) onto the 0 .. ~0.012 range of the real HOT data."""


class MeshQuery:
    """Open3D ray-casting queries against one closed mesh (vertices metres)."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray) -> None:
        import open3d as o3d

        self._o3d = o3d
        v32 = np.asarray(vertices, np.float32)
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d.core.Tensor(v32), o3d.core.Tensor(np.asarray(faces, np.uint32)))
        # the mesh's bounding box (float32 as the scene holds it): a point outside it is outside
        # the closed mesh, so only points inside the box need the (3-ray) occupancy query
        self._lo, self._hi = v32.min(0), v32.max(0)

    def _t(self, p):
        return self._o3d.core.Tensor(np.ascontiguousarray(p, dtype=np.float32))

    def inside(self, p: np.ndarray) -> np.ndarray:
        shape = np.shape(p)[:-1]
        p32 = np.ascontiguousarray(p, dtype=np.float32).reshape(-1, 3)
        near = np.flatnonzero(((p32 >= self._lo) & (p32 <= self._hi)).all(1))
        out = np.zeros(len(p32), bool)
        if len(near):
            out[near] = self.scene.compute_occupancy(self._t(p32[near]), nsamples=3).numpy() > 0
        return out.reshape(shape)

    def distance(self, p: np.ndarray) -> np.ndarray:
        return self.scene.compute_distance(self._t(p)).numpy().astype(np.float64)

    def closest(self, p: np.ndarray) -> np.ndarray:
        return self.scene.compute_closest_points(self._t(p))["points"].numpy().astype(np.float64)

    def depth(self, p: np.ndarray, outside: bool = False) -> np.ndarray:
        """Penetration depth (m, > 0 inside). Outside points get -distance when ``outside``,
        else -1 (cheap: distances are only computed for inside points)."""
        p = np.asarray(p, dtype=np.float64)
        flat = p.reshape(-1, 3)
        ins = self.inside(flat)
        if outside:
            d = self.distance(flat)
            out = np.where(ins, d, -d)
        else:
            out = np.full(len(flat), -1.0)
            if ins.any():
                out[ins] = self.distance(flat[ins])
        return out.reshape(p.shape[:-1])


def overlaps(q: MeshQuery, hand_vertices: np.ndarray, radii: np.ndarray) -> Contacts:
    """Hand vertices inside the mesh of ``q``: their closest surface points, depths and radii."""
    d = q.depth(hand_vertices)
    idx = np.flatnonzero(d > 0)
    if not len(idx):
        return Contacts.empty()
    return Contacts(q.closest(hand_vertices[idx]), d[idx], radii[idx])


def taxel_pressures(state: ObjectState, q_ref: MeshQuery, hand_vertices: np.ndarray,
                    anchors: np.ndarray, radii: np.ndarray, q_now: MeshQuery | None = None,
                    extra_margin: float | np.ndarray = 0.0) -> np.ndarray:
    """Contact pressure (Pa) at each taxel (T,).

    Each taxel's patch is its anchor hand vertices (T, k) at the skin under it; the patch's
    overlap u with the object's reference surface (``state.reference``) is the largest over
    its anchors (plus the skin margin), and the pressure the Hertz pressure of skin against the
    object material at u. With ``q_now`` (the deformed surface of this frame), only patches
    whose skin is within the margin (+ 0.5 mm) of the deformed surface press: a dent pulls the
    surface away from the skin around a deep contact. ``extra_margin`` (m, scalar or (T,)) adds to
    the skin margin: the glove's thickness, whose sensing layer touches before the skin does.
    """
    margin = SKIN_MARGIN_M + extra_margin
    uniq, inv = np.unique(anchors, return_inverse=True)
    inv = inv.reshape(anchors.shape)
    V = hand_vertices[uniq]
    d = q_ref.depth(V, outside=True)
    u = np.maximum(d[inv].max(1) + margin, 0.0)
    if q_ref.depth(hand_vertices).max() <= 0:
        u[:] = 0.0            # no contact anywhere: nothing to conform to
    if q_now is not None and u.any():
        dn = q_now.depth(V, outside=True)
        u[dn[inv].max(1) < -(margin + 5e-4)] = 0.0
    R = radii[anchors[:, 0]]
    return hertz_pressure(u, contact_modulus(state.obj.material), R)


def resolve(state: ObjectState, faces: np.ndarray, hand_vertices: np.ndarray,
            tol: float = SKIN_TOL_M, iters: int = 3) -> float:
    """Make GT hand vertices penetrate the deformed object by <= ``tol`` (deformable objects:
    deepen the dent under the offending vertices). Returns the final max penetration (m)."""
    pen = 0.0
    for _ in range(iters + 1):
        q = MeshQuery(state.vertices, faces)
        d = q.depth(hand_vertices)
        pen = float(max(d.max(), 0.0))
        if pen <= tol or not state.deformable:
            return pen
        bad = np.flatnonzero(d > tol * 0.9)
        from scipy.spatial import cKDTree

        tree = cKDTree(state.vertices)
        near = tree.query_ball_point(q.closest(hand_vertices[bad]), r=0.006)
        extra = np.zeros(len(state.rest))
        for b, nb in zip(bad, near):
            if nb:
                extra[nb] = np.maximum(extra[nb], d[b] - 0.6 * tol)
        state.push(np.flatnonzero(extra > 0), extra[extra > 0])
    return pen
