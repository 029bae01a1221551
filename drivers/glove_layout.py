"""The glove's 22-region taxel layout: which cells of the 24x48 array are connected, the hand
region of each, and each taxel's position on the flat (zero-pose) right hand.

Positions are metres in the flat-hand frame: wrist joint at the origin, fingers along -x, palm
facing -y, thumb towards +z (the hand model's rest frame). File format: docs/glove-layout.md.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from pathlib import Path

import numpy as np

from .glove_spec import COLS, ROWS

from .errors import LayoutError  # noqa: F401  (re-exported from drivers.errors)

LAYOUT_FORMAT = "vitam-glove-layout"
LAYOUT_MAJOR = 1

REGION_NAMES: tuple[str, ...] = (
    "thumb1", "thumb2",
    "index_finger1", "index_finger2", "index_finger3",
    "middle_finger1", "middle_finger2", "middle_finger3",
    "ring_finger1", "ring_finger2", "ring_finger3",
    "little_finger1", "little_finger2", "little_finger3",
    "palm_thumb", "palm_index", "palm_middle", "palm_ring", "palm_little",
    "palm_wrist1", "palm_wrist2", "palm_wrist3",
)
"""The 22 regions of the ViTaM-D paper, in the order used for M_j and K_j everywhere."""
N_REGIONS = len(REGION_NAMES)


@dataclass(frozen=True)
class GloveLayout:
    """Connected taxels of the glove.

    cells: (T, 2) int (row, col); region: (T,) int index into ``region_names``;
    positions: (T, 3) float64 metres on the flat right hand.
    """

    region_names: tuple[str, ...]
    cells: np.ndarray
    region: np.ndarray
    positions: np.ndarray

    @property
    def n_taxels(self) -> int:
        return int(self.cells.shape[0])

    @property
    def n_regions(self) -> int:
        return len(self.region_names)

    @property
    def flat_index(self) -> np.ndarray:
        """(T,) index of each taxel in the row-major 1152-vector."""
        return self.cells[:, 0] * COLS + self.cells[:, 1]

    @property
    def region_map(self) -> np.ndarray:
        """(24, 48) int: region index of each cell, -1 where no taxel is connected."""
        m = np.full((ROWS, COLS), -1, dtype=np.int16)
        m[self.cells[:, 0], self.cells[:, 1]] = self.region
        return m

    @property
    def connected(self) -> np.ndarray:
        """(24, 48) bool: cells that carry a taxel."""
        return self.region_map >= 0

    def gather(self, arrays: np.ndarray) -> np.ndarray:
        """(..., 24, 48) -> (..., T) values of the connected taxels, in layout order."""
        a = np.asarray(arrays)
        return a.reshape(a.shape[:-2] + (ROWS * COLS,))[..., self.flat_index]

    def scatter(self, values: np.ndarray, fill: float = 0.0) -> np.ndarray:
        """(..., T) -> (..., 24, 48) array with the taxel values in their cells, ``fill`` elsewhere."""
        v = np.asarray(values)
        out = np.full(v.shape[:-1] + (ROWS * COLS,), fill, dtype=v.dtype)
        out[..., self.flat_index] = v
        return out.reshape(v.shape[:-1] + (ROWS, COLS))

    def region_means(self, arrays: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        """Per-region mean M_j of (..., 24, 48) values -> (..., 22).

        ``mask`` (24, 48) bool marks taxels to ignore (dead/stuck); a region whose taxels are all
        masked gets 0.
        """
        vals = self.gather(np.asarray(arrays, dtype=np.float64))
        w = np.ones(self.n_taxels)
        if mask is not None:
            w = (~self.gather(np.asarray(mask, dtype=bool))).astype(np.float64)
        onehot = np.zeros((self.n_taxels, self.n_regions))
        onehot[np.arange(self.n_taxels), self.region] = w
        counts = onehot.sum(0)
        sums = vals @ onehot
        return np.divide(sums, counts, out=np.zeros_like(sums), where=counts > 0)

    def region_taxels(self, name: str) -> np.ndarray:
        """Indices (into the T taxels) of one region's taxels."""
        return np.flatnonzero(self.region == self.region_names.index(name))

    def region_centres(self) -> np.ndarray:
        """(22, 3) mean flat-hand position of each region's taxels (metres)."""
        out = np.zeros((self.n_regions, 3))
        np.add.at(out, self.region, self.positions)
        return out / np.bincount(self.region, minlength=self.n_regions)[:, None]

    # ---- file I/O -------------------------------------------------------------------------
    def to_json(self) -> dict:
        regions = []
        for j, name in enumerate(self.region_names):
            idx = self.region == j
            regions.append({"name": name, "cells": self.cells[idx].tolist(),
                            "positions": np.round(self.positions[idx], 6).tolist()})
        return {"format": LAYOUT_FORMAT, "version": f"{LAYOUT_MAJOR}.0", "units": "m",
                "rows": ROWS, "cols": COLS, "regions": regions}

    @classmethod
    def from_json(cls, doc: dict) -> "GloveLayout":
        if not isinstance(doc, dict) or doc.get("format") != LAYOUT_FORMAT:
            raise LayoutError("not a glove layout file (missing format 'vitam-glove-layout')")
        major = int(str(doc.get("version", "0")).split(".")[0])
        if major != LAYOUT_MAJOR:
            raise LayoutError(f"glove layout version {doc.get('version')} is not supported "
                              f"(this software reads {LAYOUT_MAJOR}.x)")
        names, cells, region, pos = [], [], [], []
        try:
            for j, reg in enumerate(doc["regions"]):
                names.append(str(reg["name"]))
                c = np.asarray(reg["cells"], dtype=np.int64).reshape(-1, 2)
                p = np.asarray(reg["positions"], dtype=np.float64).reshape(-1, 3)
                if c.shape[0] != p.shape[0]:
                    raise LayoutError(f"region {reg['name']}: {len(c)} cells but {len(p)} positions")
                cells.append(c); pos.append(p); region.append(np.full(len(c), j))
        except (KeyError, TypeError, ValueError) as e:
            if isinstance(e, LayoutError):
                raise
            raise LayoutError(f"malformed glove layout: {e}") from None
        cells_a = np.concatenate(cells)
        if (cells_a < 0).any() or (cells_a[:, 0] >= ROWS).any() or (cells_a[:, 1] >= COLS).any():
            raise LayoutError("glove layout has cells outside the 24x48 array")
        if len({tuple(c) for c in cells_a.tolist()}) != len(cells_a):
            raise LayoutError("glove layout lists a cell twice")
        return cls(tuple(names), cells_a, np.concatenate(region), np.concatenate(pos))

    @classmethod
    def load(cls, path: str | Path) -> "GloveLayout":
        try:
            doc = json.loads(Path(path).read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise LayoutError(f"cannot read glove layout {path}: {e}") from None
        return cls.from_json(doc)

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_json(), indent=1) + "\n")


@lru_cache(maxsize=1)
def default_layout() -> GloveLayout:
    """The layout shipped with the package (drivers/data/glove_layout.json)."""
    doc = json.loads(resources.files("drivers").joinpath("data/glove_layout.json").read_text())
    return GloveLayout.from_json(doc)
