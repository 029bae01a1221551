"""Build the built-in "vitam-hand" template from the glove layout (run once; result shipped).

    python -m recon.hand.build            # rewrites recon/hand/data/vitam_hand_right.npz

The template is a pure function of the package's glove layout and the constants in
skeleton.py / mesh.py / skinning.py; tests check that the shipped file matches a fresh build.
Everything is stored in metres, right hand, flat-hand frame.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from drivers.glove_layout import default_layout

from ..geometry import MeshQuery, project_to_triangles
from .limits import limit_frames
from .mesh import HandImplicit, build_skin
from .skeleton import FINGER_JOINTS, N_JOINTS, TIP_NAMES, fit_skeleton
from .skinning import skinning_weights

TEMPLATE_PATH = Path(__file__).resolve().parent / "data" / "vitam_hand_right.npz"
TEMPLATE_VERSION = 1

SCALE_PER_BETA0 = 0.04
"""beta[0]: overall hand size, the whole hand scales about the wrist by 1 + 0.04 * beta[0]."""
FINGER_LENGTH_PER_BETA1 = 0.04
"""beta[1]: finger length, each finger distal of its base joint (MCP; thumb: MCP) scales along
its chain by 1 + 0.04 * beta[1] (vertices follow their bones)."""
REGION_LABEL_MAX_MM = 5.0
"""A vertex takes the region of its nearest taxel when that taxel is this close, else -1."""


def closest_on_mesh(verts: np.ndarray, faces: np.ndarray, pts: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Nearest triangle id and barycentric weights (w0, w1, w2) of points on a mesh; the
    weights are recomputed in float64 by exact projection onto the chosen triangle."""
    tri = MeshQuery(verts, faces).closest(pts)["tri"]
    return tri, project_to_triangles(pts, verts[faces[tri]])


def build_template(layout=None, h_mm: float = 4.5) -> dict[str, np.ndarray]:
    """All arrays of the right-hand template (metres)."""
    lay = layout or default_layout()
    sk = fit_skeleton(lay.positions, lay.region, lay.region_names)
    palm = np.array([n.startswith("palm") for n in lay.region_names])[lay.region]
    imp = HandImplicit(sk, lay.positions[palm] * 1000.0)
    v_mm, faces = build_skin(imp, h_mm=h_mm)
    W = skinning_weights(v_mm, sk)
    v = v_mm / 1000.0
    J = sk.joints
    tips = sk.tips
    # shape directions: beta0 overall scale, beta1 finger length (see constants above)
    V = len(v)
    shapedirs = np.zeros((V, 3, 10))
    kdirs = np.zeros((N_JOINTS + 5, 3, 10))
    kp = np.concatenate([J, tips])
    shapedirs[:, :, 0] = SCALE_PER_BETA0 * v
    kdirs[:, :, 0] = SCALE_PER_BETA0 * kp
    tip_of = {t.split("_")[0]: N_JOINTS + i for i, t in enumerate(TIP_NAMES)}
    bone_disp = np.zeros((N_JOINTS, 3))      # translation of each bone under beta1 = 1
    for f, (j1, j2, j3) in FINGER_JOINTS.items():
        base = j2 if f == "thumb" else j1
        chain = [j1, j2, j3, tip_of[f]]
        for k in chain[chain.index(base) + 1:]:
            kdirs[k, :, 1] = FINGER_LENGTH_PER_BETA1 * (kp[k] - kp[base])
        for k in (j1, j2, j3):
            if k != base and chain.index(k) > chain.index(base):
                bone_disp[k] = kdirs[k, :, 1]
    shapedirs[:, :, 1] = W @ bone_disp
    # taxel binding on the rest mesh
    tax = lay.positions.astype(np.float64)
    tri, bary = closest_on_mesh(v, faces, tax)
    # region labels: nearest taxel within REGION_LABEL_MAX_MM
    from scipy.spatial import cKDTree
    d, i = cKDTree(tax).query(v)
    vreg = np.where(d * 1000 <= REGION_LABEL_MAX_MM, lay.region[i], -1).astype(np.int8)
    return {
        "version": np.array(TEMPLATE_VERSION),
        "v_template": v, "faces": faces.astype(np.int32), "weights": W,
        "joints": J, "tips": tips, "shapedirs": shapedirs, "kdirs": kdirs,
        "vertex_region": vreg, "taxel_tri": tri.astype(np.int32), "taxel_bary": bary,
        "taxel_rest": tax, "taxel_region": lay.region.astype(np.int16),
        "limit_frames": limit_frames(J, tips, sk),
    }


def main(argv: list[str] | None = None) -> int:
    t = build_template()
    TEMPLATE_PATH.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(TEMPLATE_PATH, **t)
    print(f"wrote {TEMPLATE_PATH}: {len(t['v_template'])} vertices, {len(t['faces'])} faces")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
