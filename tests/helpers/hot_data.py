"""Small self-made HOT-style data for tests (docs/hot-format.md)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from drivers.hot import write_frame


def make_hot_sequence(root: Path, n: int = 5, seed: int = 0) -> Path:
    """A small HOT-style sequence with every kind of key: per-frame arrays, arrays identical in
    all frames (pc_ply, faces), a key missing in one frame, a frame without points.npz and a
    None placeholder."""
    rng = np.random.default_rng(seed)
    seq = root / "007" / "mug03" / "Sequence002" / "Depth004"
    ply = rng.normal(size=(500, 3)).astype(np.float32)
    faces = rng.integers(0, 300, (200, 3)).astype(np.int32)
    for i in range(n):
        force = np.zeros((24, 48))
        force[rng.integers(0, 24, 30), rng.integers(0, 48, 30)] = rng.random(30) * 0.012
        pc = {"points": rng.normal(size=(int(rng.integers(800, 1200)), 3)), "force": force,
              "pc_ply": ply}
        pts = None
        if i != 2:
            pts = {"points": rng.uniform(-0.55, 0.55, (1000, 3)).astype(np.float32),
                   "occupancies": -rng.random(1000).astype(np.float32),
                   "points_obj": rng.normal(size=(300, 3)).astype(np.float32), "faces": faces,
                   "pc_hand": rng.normal(size=(778, 3)), "mano": rng.normal(size=(17, 3)),
                   "contact": rng.normal(size=1000)}
            pts["wrist_rot"] = pts["mano"][0].copy()
            if i == 3:
                del pts["pc_hand"]
        write_frame(seq / f"Frame{i + 1:03d}", pc, pts)
    # a None placeholder as in the reference data (pickled object: must stay unread)
    z = dict(np.load(seq / "Frame001" / "pointcloud.npz"))
    np.savez(seq / "Frame001" / "pointcloud.npz", **z, normals=np.array(None, dtype=object))
    (seq.parent.parent.parent / "train.lst").write_text("mug03-Sequence002-Depth004")
    (seq.parent.parent.parent / "val.lst").write_text("")
    (seq.parent.parent.parent / "test.lst").write_text("")
    return seq
