"""Reader for HOT-style sequences (docs/hot-format.md).

``ROOT/<class id>/<object>/SequenceNNN/DepthNNN/FrameNNN/{pointcloud.npz, points.npz}``.
Never unpickles: arrays are loaded with ``allow_pickle=False`` and object-valued (None) keys are
treated as absent, so an .npz from a stranger cannot run code.

Frames are lazy: nothing is read until a frame's arrays are asked for.
"""
from __future__ import annotations

import re
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import HotFormatError  # noqa: F401  (re-exported from drivers.errors)

FORCE_UNITS_PER_HOT = 1.0e3
"""Glove calibration force units (N for a force calibration) per HOT normalised-pressure unit:
HOT 0.012 (the real sample's strongest taxels) -> 12 N. The one conversion between HOT data
(simulator output, real HOT, the network's and the refinement's inputs) and glove recordings:
the simulator's sensor writes counts of HOT x this, a recording's calibrated forces are divided
by it before the network sees them, and replayed HOT forces are served multiplied by it."""

POINTCLOUD_KEYS = ("points", "force", "pc_ply", "normals", "loc", "scale")
POINTS_KEYS = ("points", "occupancies", "points_obj", "faces", "pc_hand", "mano", "wrist_rot",
               "contact", "tac_verts", "loc", "scale")
_FRAME_RE = re.compile(r"^Frame(\d+)$")


def load_npz_safe(path: str | Path) -> dict[str, np.ndarray]:
    """All non-object arrays of an .npz, without unpickling. Object (None) entries are skipped."""
    out: dict[str, np.ndarray] = {}
    try:
        with np.load(path, allow_pickle=False) as z:
            for k in z.files:
                try:
                    out[k] = z[k]
                except ValueError:  # object array (None placeholder): absent by definition
                    continue
    except (OSError, zipfile.BadZipFile, EOFError) as e:
        raise HotFormatError(f"cannot read {path}: {e}") from None
    except ValueError:
        # numpy reads anything that is not a zip or .npy as a pickle, and refuses it
        raise HotFormatError(f"{path} is not an .npz archive"
                             + (" (it holds pickled data, which is never loaded)"
                                if _starts_with(path, b"\x80") else "")) from None
    return out


def _starts_with(path, magic: bytes) -> bool:
    try:
        with open(path, "rb") as f:
            return f.read(len(magic)) == magic
    except OSError:
        return False


@dataclass
class HotFrame:
    """Lazy view of one HOT frame directory."""

    path: Path
    index: int

    def pointcloud(self) -> dict[str, np.ndarray]:
        return load_npz_safe(self.path / "pointcloud.npz")

    def points(self) -> dict[str, np.ndarray]:
        p = self.path / "points.npz"
        return load_npz_safe(p) if p.exists() else {}

    def force(self) -> np.ndarray:
        f = self.pointcloud().get("force")
        if f is None or f.shape != (24, 48):
            raise HotFormatError(f"{self.path}: no (24, 48) force array")
        return np.asarray(f, dtype=np.float64)


class HotSequence:
    """One camera view of one sequence: a ``DepthNNN`` directory of ``FrameNNN`` folders."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.is_dir():
            raise HotFormatError(f"{self.path} is not a directory")
        frames = []
        for p in self.path.iterdir():
            m = _FRAME_RE.match(p.name)
            if m and p.is_dir() and (p / "pointcloud.npz").exists():
                frames.append((int(m.group(1)), p))
        if not frames:
            raise HotFormatError(f"{self.path} holds no FrameNNN/pointcloud.npz")
        frames.sort()
        self.frames = [HotFrame(p, i) for i, p in frames]

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, i: int) -> HotFrame:
        return self.frames[i]

    @property
    def name(self) -> str:
        """``object-SequenceNNN-DepthNNN`` as in the split files."""
        p = self.path
        return f"{p.parent.parent.name}-{p.parent.name}-{p.name}"

    def forces(self) -> np.ndarray:
        """(T, 24, 48) force arrays of all frames."""
        return np.stack([f.force() for f in self.frames])


def find_sequences(root: str | Path) -> list[Path]:
    """Every ``DepthNNN`` directory with frames under ``root`` (root itself may be one)."""
    root = Path(root)
    if not root.is_dir():
        raise HotFormatError(f"{root} is not a directory")
    found = sorted({p.parent.parent for p in root.rglob("Frame*/pointcloud.npz")})
    return found


def write_frame(frame_dir: str | Path, pointcloud: dict[str, np.ndarray],
                points: dict[str, np.ndarray] | None = None, compressed: bool = False) -> None:
    """Write one HOT frame directory (``pointcloud.npz`` and, if given, ``points.npz``).

    Keys listed in POINTCLOUD_KEYS / POINTS_KEYS but not given are stored as absent (not
    written), which readers treat exactly like the reference data's None placeholders.
    ``compressed``: deflate the archives (``np.savez_compressed``), as the real HOT files are;
    the arrays read back identical either way.
    """
    d = Path(frame_dir)
    d.mkdir(parents=True, exist_ok=True)
    save = np.savez_compressed if compressed else np.savez
    save(d / "pointcloud.npz", **{k: np.asarray(v) for k, v in pointcloud.items()})
    if points is not None:
        save(d / "points.npz", **{k: np.asarray(v) for k, v in points.items()})


def read_split(path: str | Path) -> list[str]:
    """The names in one split list, in file order: one per line, with or without a final
    newline, ``\\n`` or ``\\r\\n`` line ends, surrounding blanks and empty lines ignored."""
    return [x.strip() for x in Path(path).read_text().splitlines() if x.strip()]


def format_split(names: list[str]) -> str:
    """A split list's text as in the real HOT data: one name per line, no newline after the
    last (the sample's ``*.lst`` files end without one)."""
    return "\n".join(names)


def write_splits(class_dir: str | Path, splits: dict[str, list[str]]) -> None:
    """Write ``train.lst``/``val.lst``/``test.lst`` (entries ``object-SequenceNNN-DepthNNN``)."""
    d = Path(class_dir)
    d.mkdir(parents=True, exist_ok=True)
    for name in ("train", "val", "test"):
        (d / f"{name}.lst").write_text(format_split(splits.get(name, [])))
