"""Real MANO as a backend of the same interface, from the user's own model files.

MANO's weights are licence-restricted: they are never shipped or downloaded. Point
``$VITAM_MANO_DIR`` (or ``load("mano", mano_dir=...)``) at the folder holding the official
``MANO_RIGHT.pkl`` / ``MANO_LEFT.pkl`` (or ``.npz`` files with the same keys).

The .pkl files are Python-2 pickles holding chumpy objects; they are read with a restricted
unpickler that only admits numpy / scipy.sparse reconstruction and maps every chumpy object to
its plain array (chumpy is not needed and no arbitrary code can run). ``smplx`` is not needed.

Conversion to the model's conventions (docs/hand-model.md):
- wrist at the origin for every beta: J_0(beta) is subtracted from vertices and joints;
- the wrist hole of MANO's mesh is closed with a fan around one extra vertex (skinned like its
  rim) so the mesh is watertight: V = 779, faces 1538 + rim; faces are re-wound outward if the
  file's winding is inward (signed volume < 0);
- fingertips = smplx's tip vertices (744, 320, 443, 554, 671), carried rigidly by their
  parent joint (ignores pose correctives at the tip, < 1 mm);
- flat_hand_mean: the pose is used as given (``hands_mean`` is not added);
- the glove taxels are bound to the nearest rest triangle like the built-in model;
- the left model keeps MANO's native left frame (the right frame mirrored in x: fingers along
  +x, palm -y, thumb +z); the right-hand layout is mirrored in x to bind its taxels.
"""
from __future__ import annotations

import io
import pickle
from pathlib import Path

import numpy as np

from drivers.glove_layout import default_layout

from ..geometry import mesh_volume
from . import MANOUnavailable
from .build import REGION_LABEL_MAX_MM, closest_on_mesh
from .limits import limit_frames
from .skeleton import N_JOINTS, TIP_VERTEX_IDS_MANO, fit_skeleton

REQUIRED = ("v_template", "shapedirs", "posedirs", "J_regressor", "weights", "f")


class _ChumpyStub:
    """Stands in for any chumpy class while unpickling; keeps its state for ``_to_array``."""

    def __init__(self, *a, **k):
        self._state = None

    def __setstate__(self, state):
        self._state = state


def _stub_class(name: str):
    return type(name, (_ChumpyStub,), {})


class _RestrictedUnpickler(pickle.Unpickler):
    _NUMPY = {("numpy", "ndarray"), ("numpy", "dtype"), ("numpy.core.multiarray", "_reconstruct"),
              ("numpy._core.multiarray", "_reconstruct"), ("numpy.core.multiarray", "scalar"),
              ("numpy._core.multiarray", "scalar"), ("numpy.core.numeric", "_frombuffer"),
              ("numpy._core.numeric", "_frombuffer")}

    def find_class(self, module: str, name: str):
        if module.startswith("chumpy"):
            return _stub_class(name)
        if (module, name) in self._NUMPY:
            import importlib
            return getattr(importlib.import_module(module), name)
        if module in ("copy_reg", "copyreg") and name == "_reconstructor":
            import copyreg
            return copyreg._reconstructor
        if module in ("__builtin__", "builtins") and name in ("object", "set", "frozenset"):
            import builtins
            return getattr(builtins, name)
        if module == "_codecs" and name == "encode":    # bytes in protocol-2 pickles (py3)
            import _codecs
            return _codecs.encode
        if module.startswith("scipy.sparse") and name in ("csc_matrix", "csr_matrix",
                                                          "coo_matrix"):
            import scipy.sparse
            return getattr(scipy.sparse, name)
        raise pickle.UnpicklingError(f"MANO file: refusing to load {module}.{name}")


def _to_array(obj) -> np.ndarray:
    if isinstance(obj, _ChumpyStub):
        st = obj._state
        if isinstance(st, dict):
            if "x" in st:
                return _to_array(st["x"])
            for v in st.values():
                if isinstance(v, np.ndarray):
                    return v
        raise ValueError("MANO file: a chumpy object without an array value")
    if hasattr(obj, "toarray"):
        return np.asarray(obj.toarray())
    return np.asarray(obj)


def read_mano_file(path: str | Path) -> dict[str, np.ndarray]:
    """The arrays of one MANO model file (.pkl official format, or .npz with the same keys)."""
    p = Path(path)
    try:
        if p.suffix == ".npz":
            with np.load(p, allow_pickle=False) as z:
                d = {k: z[k] for k in z.files}
        else:
            data = p.read_bytes()
            raw = _RestrictedUnpickler(io.BytesIO(data), encoding="latin1").load()
            if not isinstance(raw, dict):
                raise ValueError("MANO file does not hold a dict")
            d = {}
            for k, v in raw.items():
                if k in ("bs_style", "bs_type"):
                    continue
                try:
                    d[k] = _to_array(v)
                except ValueError:
                    pass
    except (OSError, pickle.UnpicklingError, EOFError, ValueError) as e:
        raise ValueError(f"cannot read MANO model {p}: {e}") from None
    missing = [k for k in REQUIRED if k not in d]
    if missing:
        raise ValueError(f"MANO model {p} lacks {', '.join(missing)}")
    return d


def find_mano_file(mano_dir: Path, side: str) -> Path:
    names = [f"MANO_{side.upper()}.pkl", f"MANO_{side.upper()}.npz",
             f"mano/MANO_{side.upper()}.pkl", f"models/MANO_{side.upper()}.pkl"]
    for n in names:
        if (mano_dir / n).is_file():
            return mano_dir / n
    raise MANOUnavailable(f"MANO model for the {side} hand not found in {mano_dir} "
                          f"(expected {names[0]} or {names[1]})")


def _close_hole(faces: np.ndarray, n_verts: int) -> tuple[np.ndarray, np.ndarray]:
    """Boundary loops of an open mesh -> (rim vertex loops as list, new faces) using one new
    vertex per loop (index n_verts + i)."""
    d = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    fwd = {(int(a), int(b)) for a, b in d}
    boundary = [(a, b) for a, b in fwd if (b, a) not in fwd]
    nxt = {a: b for a, b in boundary}
    loops, seen = [], set()
    for a, _ in boundary:
        if a in seen:
            continue
        loop = [a]
        seen.add(a)
        while nxt[loop[-1]] != a:
            loop.append(nxt[loop[-1]])
            seen.add(loop[-1])
        loops.append(loop)
    new = []
    for i, loop in enumerate(loops):
        c = n_verts + i
        for k in range(len(loop)):
            a, b = loop[k], loop[(k + 1) % len(loop)]
            new.append((b, a, c))
    return loops, np.asarray(new, dtype=np.int64).reshape(-1, 3)


def mano_to_arrays(d: dict[str, np.ndarray], side: str = "right"
                   ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """MANO arrays -> the HandModel template (wrist at origin, closed mesh, taxel binding)."""
    v = np.asarray(d["v_template"], dtype=np.float64)
    sd = np.asarray(d["shapedirs"], dtype=np.float64)[:, :, :10]
    pd = np.asarray(d["posedirs"], dtype=np.float64)
    Jr = np.asarray(d["J_regressor"], dtype=np.float64)
    W = np.asarray(d["weights"], dtype=np.float64)
    f = np.asarray(d["f"], dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or Jr.shape != (N_JOINTS, len(v)) or W.shape != (len(v), N_JOINTS):
        raise ValueError("MANO model arrays have unexpected shapes")
    if sd.shape[2] < 10:
        sd = np.concatenate([sd, np.zeros(sd.shape[:2] + (10 - sd.shape[2],))], 2)
    loops, cap = _close_hole(f, len(v))
    rims = [np.asarray(lp) for lp in loops]
    v = np.concatenate([v] + [v[r].mean(0, keepdims=True) for r in rims])
    sd = np.concatenate([sd] + [sd[r].mean(0, keepdims=True) for r in rims])
    pd = np.concatenate([pd] + [pd[r].mean(0, keepdims=True) for r in rims])
    W = np.concatenate([W] + [W[r].mean(0, keepdims=True) for r in rims])
    Jr = np.concatenate([Jr, np.zeros((N_JOINTS, len(rims)))], 1)
    f = np.concatenate([f, cap])
    if mesh_volume(v, f) < 0:        # e.g. a mirrored (left) model with the right's winding
        f = f[:, [0, 2, 1]]
    J = Jr @ v
    Jd = np.einsum("jv,vcs->jcs", Jr, sd)
    v0, Jd0 = J[0], Jd[0]
    v = v - v0
    J = J - v0
    sd = sd - Jd0[None]
    Jd = Jd - Jd0[None]
    tip_ids = list(TIP_VERTEX_IDS_MANO)
    tips = v[tip_ids]
    kdirs = np.concatenate([Jd, sd[tip_ids]])
    lay = default_layout()
    # MANO's left model is its right model mirrored in x (native frame: fingers along +x);
    # the right-hand layout and our finger normals are mirrored the same way for it
    mir = np.array([-1.0, 1.0, 1.0]) if side == "left" else np.ones(3)
    taxels = lay.positions * mir
    tri, bary = closest_on_mesh(v, f, taxels)
    from scipy.spatial import cKDTree
    dist, idx = cKDTree(taxels).query(v)
    vreg = np.where(dist * 1000 <= REGION_LABEL_MAX_MM, lay.region[idx], -1)
    sk = fit_skeleton(lay.positions, lay.region, lay.region_names)
    for ff in sk.fingers.values():
        object.__setattr__(ff, "normal", ff.normal * mir)
    arrays = {"v_template": v, "faces": f.astype(np.int32), "weights": W, "joints": J,
              "tips": tips, "shapedirs": sd, "kdirs": kdirs, "vertex_region": vreg,
              "taxel_tri": tri, "taxel_bary": bary, "taxel_rest": taxels,
              "taxel_region": lay.region.copy(), "limit_frames": limit_frames(J, tips, sk)}
    return arrays, {"posedirs": pd}


def load_mano_arrays(mano_dir: Path, side: str = "right"):
    if side not in ("right", "left"):
        raise ValueError(f"side must be 'right' or 'left', not {side!r}")
    return mano_to_arrays(read_mano_file(find_mano_file(Path(mano_dir), side)), side)
