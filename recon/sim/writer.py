"""Write simulated frames in the HOT layout (docs/hot-format.md, docs/simulator.md).

``ROOT/<class id>/<object>/SequenceNNN/DepthNNN/FrameNNN/{pointcloud.npz, points.npz}``, the
real data's keys with the real data's shapes and dtypes (None placeholders included), plus
extra keys that carry the simulator's ground truth (listed in ``EXTRA_POINTCLOUD_KEYS`` /
``EXTRA_POINTS_KEYS``; readers of the real data ignore them). Differences to the real data:
``pc_hand`` has the built-in hand's 2608 vertices, not
MANO's 778; ``contact`` carries true labels instead of noise; object meshes have no duplicated
seam vertices.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from drivers.glove_layout import default_layout
from drivers.hot import write_frame, write_splits

INCOMPLETE = "SIMULATION_INCOMPLETE.txt"
"""Marker file in the root of a dataset ``recon.sim.generate.generate`` is still writing, or
was interrupted while writing (removed after the split files): readers refuse a root that
holds it (``check_complete``)."""

EXTRA_POINTCLOUD_KEYS = {
    "force_raw": "(24,48) uint16 raw ADC counts through the inverse default calibration "
                 "(calibration force = HOT units x 1e3) with ADC noise; realistic sensor: "
                 "`force` is read back from it (recon.sim.sensor.from_raw), ideal: made from "
                 "`force`",
    "force_gt": "(24,48) float64 noise-free HOT normalised pressure at the skin patch each "
                "taxel really sits on (before the sensor model)",
    "camera_K": "(3,3) float64 pinhole intrinsics, pixels",
    "camera_size": "(2,) int32 image width, height",
    "camera_T_cw": "(4,4) float64 world -> camera extrinsics, metres (world = the frame of "
                   "pc_ply and of mano row 0)",
    "norm": "(4,) float64 normalisation c (3, m) and s (m): p_n = (p_m - c) / s",
}
EXTRA_POINTS_KEYS = {
    "contact_hand": "(V,) float64 1 = hand vertex in contact (inside the object or within "
                    "3 mm of its surface, metrics.CONTACT_THRESH_M), else 0",
    "joints": "(21,3) float64 GT hand keypoints (MANO order, 16 joints + 5 tips), n.u.",
    "taxels": "(456,3) float64 GT taxel positions (layout order), n.u.",
    "region_force": "(22,) float64 per-region mean of `force` (M_j), HOT units",
    "pose": "(48,) float64 hand-model pose in the world frame (global rotation first)",
    "trans": "(3,) float64 hand-model translation, metres, world",
    "betas": "(10,) float64 hand-model shape (built-in: beta0 size, beta1 finger length; 0 = "
             "the mean hand, as `mano` assumes)",
    "obj_translation": "(3,) float64 rigid translation of the object (lift), metres",
    "penetration": "() float64 max depth of GT hand vertices inside the object, metres",
}


def frame_dir(root: Path, class_id: str, obj_name: str, seq: int, view: int, frame: int) -> Path:
    return Path(root) / class_id / obj_name / f"Sequence{seq:03d}" / f"Depth{view:03d}" / f"Frame{frame:03d}"


def write_hot_frame(path: Path, *, points_n: np.ndarray, force: np.ndarray, pc_ply: np.ndarray,
                    occ_points: np.ndarray, occupancies: np.ndarray, obj_vertices_n: np.ndarray,
                    faces: np.ndarray, hand_vertices_n: np.ndarray, mano_rows: np.ndarray,
                    contact: np.ndarray, extra_pc: dict, extra_pts: dict) -> None:
    """One HOT frame directory with exactly the reference dtypes (see docs/hot-format.md)."""
    pointcloud = {
        "points": np.asarray(points_n, np.float64),
        "normals": None, "loc": None, "scale": None,
        "pc_ply": np.asarray(pc_ply, np.float32),
        "force": np.asarray(force, np.float64),
    }
    pointcloud.update(extra_pc)
    mano = np.asarray(mano_rows, np.float64)
    points = {
        "points": np.asarray(occ_points, np.float32),
        "occupancies": np.asarray(occupancies, np.float32),
        "points_obj": np.asarray(obj_vertices_n, np.float32),
        "faces": np.asarray(faces, np.int32),
        "loc": None, "scale": None,
        "pc_hand": np.asarray(hand_vertices_n, np.float64),
        "mano": mano,
        "wrist_rot": mano[0].copy(),
        "contact": np.asarray(contact, np.float64),
        "tac_verts": None,
    }
    points.update(extra_pts)
    write_frame(path, pointcloud, points)


def force_cells(taxel_values: np.ndarray) -> np.ndarray:
    """(456,) taxel values -> (24, 48) array (zeros outside the layout cells)."""
    return default_layout().scatter(np.asarray(taxel_values, np.float64))


def write_sequence_meta(seq_dir: Path, meta: dict) -> None:
    Path(seq_dir).mkdir(parents=True, exist_ok=True)
    (Path(seq_dir) / "sim.json").write_text(json.dumps(meta, indent=1, default=_jsonable))


def _jsonable(x):
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if hasattr(x, "__dict__"):
        return {k: v for k, v in vars(x).items() if not k.startswith("_")}
    return str(x)


def write_split_files(root: Path, entries: dict[str, list[tuple[str, str]]]) -> None:
    """entries: class id -> [(split, 'object-SequenceNNN-DepthNNN'), ...]."""
    for cid, items in entries.items():
        splits: dict[str, list[str]] = {"train": [], "val": [], "test": []}
        for split, name in sorted(items, key=lambda x: x[1]):
            splits[split].append(name)
        write_splits(Path(root) / cid, splits)


def read_sim_meta(seq_dir: str | Path) -> dict:
    """The ``sim.json`` of the simulated sequence a ``DepthNNN`` directory belongs to ({} for
    data that is not simulated, or a file that cannot be read)."""
    meta = Path(seq_dir).parent / "sim.json"
    try:
        return json.loads(meta.read_text())
    except (OSError, ValueError):
        return {}


def check_complete(root: str | Path, option: str = "") -> None:
    """HotFormatError when ``root`` (a HOT root or a directory in one) is a simulation that never
    finished: its root holds the ``INCOMPLETE`` marker file (an interrupted or failed ``capture
    simulate``). ``option`` names the command-line option in the message."""
    p = Path(root).resolve()
    for d in (p, *p.parents[:4]):          # a DepthNNN directory is 4 levels below its root
        if (d / INCOMPLETE).is_file():
            from drivers.errors import HotFormatError

            raise HotFormatError(f"{option + ' ' if option else ''}{root} is part of an incomplete"
                                 f" simulation (an interrupted or failed 'capture simulate' left "
                                 f"{d / INCOMPLETE}): remove {d} and simulate again")
