"""Raw ADC count -> voltage -> force for the ViTaM glove, and the inverse, with a block
calibration table. Pure, vectorised functions; never NaN or inf.

- voltage V = (raw & 0x0FFF) / 4095 * 2.51 * 2 (volts).
- force per taxel with that taxel's block parameters (A, b, k, d):
  F = (1/k) * (-ln((A - V) / (A - b)))^(1/d); inverse V = A - (A - b) * exp(-(k F)^d).
- Defined range b <= V < A. Below b: F = 0. At or above A the ratio (A - V)/(A - b) is clamped
  to RATIO_FLOOR, which caps F at the block's ``f_max`` (documented in docs/calibration-format.md).
- Force units are the calibration's own (the glove's authors do not document them).

A calibration file (docs/calibration-format.md) holds the block table plus optional per-taxel
tare (zero-load baseline, raw counts), a dead-taxel mask, optional per-taxel curve parameters
(overriding the block table where set; format 1.1) and drift-tracker settings (format 1.1); tare,
mask and per-taxel parameters are honoured here, drift by ``calib.drift``.
"""
from __future__ import annotations

import csv
import io
import json
from dataclasses import dataclass, field
from functools import lru_cache
from importlib import resources
from pathlib import Path

import numpy as np

from .glove_spec import ADC_MAX, COLS, ROWS, SAMPLE_MASK, V_FULL_SCALE

from .errors import CalibrationError  # noqa: F401  (re-exported from drivers.errors)
from .fileio import atomic_write_text  # (calib.files still imports it from here)

CALIB_FORMAT = "vitam-glove-calibration"
CALIB_MAJOR = 1
CALIB_MINOR = 1
"""Highest minor version written; 1.0 files (no taxel_params, no drift) stay byte-compatible."""
RATIO_FLOOR = 1e-4
"""Smallest (A - V)/(A - b) used in the force curve: V at or above A - 1e-4 (A - b) saturates."""
CSV_COLUMNS = ("start_x", "end_x", "start_y", "end_y", "A", "b", "k", "d")


def check_format_header(doc, fmt: str, major: int, what: str) -> None:
    """Refuse a JSON document that is not ``fmt`` or whose major version is not ``major``.

    ``what`` names the file in messages ("a glove calibration", "an extrinsics", ...)."""
    if not isinstance(doc, dict) or doc.get("format") != fmt:
        raise CalibrationError(f"not {what} file (missing format '{fmt}')")
    try:
        got = int(str(doc.get("version", "0")).split(".")[0])
    except ValueError:
        raise CalibrationError(f"bad {what} version {doc.get('version')!r}") from None
    if got != major:
        raise CalibrationError(f"{what} format version {doc.get('version')} is not supported "
                               f"(this software reads {major}.x)")


def raw_to_voltage(raw: np.ndarray) -> np.ndarray:
    """ADC counts (any int array) -> volts (float64)."""
    return (np.asarray(raw).astype(np.int64) & SAMPLE_MASK) * (V_FULL_SCALE / ADC_MAX)


def voltage_to_raw(volts: np.ndarray) -> np.ndarray:
    """Volts -> nearest ADC count (uint16, clipped to 0..4095)."""
    r = np.rint(np.asarray(volts, dtype=np.float64) * (ADC_MAX / V_FULL_SCALE))
    return np.clip(np.nan_to_num(r, nan=0.0), 0, ADC_MAX).astype(np.uint16)


def voltage_to_force(v: np.ndarray, A, b, k, d) -> np.ndarray:
    """Force from voltage with the curve parameters (scalars or arrays broadcast against v).

    0 for V <= b; saturates (ratio clamped to RATIO_FLOOR) for V near or above A.
    """
    v = np.asarray(v, dtype=np.float64)
    A, b, k, d = (np.asarray(x, dtype=np.float64) for x in (A, b, k, d))
    span = np.maximum(A - b, 1e-12)
    ratio = np.clip((A - v) / span, RATIO_FLOOR, 1.0)
    f = (-np.log(ratio)) ** (1.0 / d) / k
    return np.where(v > b, f, 0.0)


def force_to_voltage(f: np.ndarray, A, b, k, d) -> np.ndarray:
    """Inverse curve: voltage for a force (negative forces count as 0; saturates below A)."""
    f = np.maximum(np.asarray(f, dtype=np.float64), 0.0)
    A, b, k, d = (np.asarray(x, dtype=np.float64) for x in (A, b, k, d))
    ratio = np.maximum(np.exp(-((k * f) ** d)), RATIO_FLOOR)
    return A - (A - b) * ratio


@dataclass(frozen=True)
class Block:
    """One rectangular block of taxels sharing curve parameters. rows/cols are [start, end)."""

    name: str
    rows: tuple[int, int]
    cols: tuple[int, int]
    A: float
    b: float
    k: float
    d: float

    def validate(self) -> None:
        r0, r1 = self.rows
        c0, c1 = self.cols
        if not (0 <= r0 < r1 <= ROWS and 0 <= c0 < c1 <= COLS):
            raise CalibrationError(f"block {self.name}: rows {self.rows} cols {self.cols} "
                                   f"outside the {ROWS}x{COLS} array")
        vals = np.array([self.A, self.b, self.k, self.d])
        if not np.isfinite(vals).all():
            raise CalibrationError(f"block {self.name}: non-finite parameter")
        if not (self.A > self.b and self.k > 0 and self.d > 0):
            raise CalibrationError(f"block {self.name}: need A > b, k > 0, d > 0 "
                                   f"(A={self.A}, b={self.b}, k={self.k}, d={self.d})")


@lru_cache(maxsize=16)
def _block_index(layout: tuple) -> np.ndarray:
    """``GloveCalibration.block_index`` for blocks ((r0, r1), (c0, c1)), ...: the nearest block
    of each cell (Chebyshev distance in cells, ties to the first listed)."""
    rr, cc = np.mgrid[0:ROWS, 0:COLS]
    best = np.full((ROWS, COLS), np.inf)
    idx = np.zeros((ROWS, COLS), dtype=np.int64)
    for i, ((r0, r1), (c0, c1)) in enumerate(layout):
        dr = np.maximum(np.maximum(r0 - rr, rr - (r1 - 1)), 0)
        dc = np.maximum(np.maximum(c0 - cc, cc - (c1 - 1)), 0)
        dist = np.maximum(dr, dc).astype(float)
        better = dist < best
        idx[better] = i
        best[better] = dist[better]
    idx.setflags(write=False)
    return idx


@dataclass
class GloveCalibration:
    """Block calibration table plus optional tare and taxel mask.

    Taxels covered by no block take the parameters of the nearest block (Chebyshev distance in
    cells; ties to the first listed), so every cell has a defined curve.

    tare: optional (24, 48) float64 zero-load baseline in raw counts. When present, each taxel's
    voltage is shifted by (b - V_tare) before the curve, so the rest reading maps to V = b (F = 0).
    mask: optional (24, 48) bool, True = taxel ignored (dead, stuck or noisy): its force is 0.
    taxel_params: optional (4, 24, 48) float64 per-taxel (A, b, k, d); a cell whose four values
    are all finite uses them instead of its block's (NaN = use the block). Format 1.1.
    drift: optional drift-tracker settings (dict of ``calib.drift.DriftConfig`` fields), or None
    when drift tracking is off. Format 1.1.
    """

    blocks: list[Block]
    tare: np.ndarray | None = None
    mask: np.ndarray | None = None
    source: str = ""
    meta: dict = field(default_factory=dict)
    taxel_params: np.ndarray | None = None
    drift: dict | None = None

    def __post_init__(self) -> None:
        if not self.blocks:
            raise CalibrationError("calibration table has no blocks")
        for blk in self.blocks:
            blk.validate()
        if self.tare is not None:
            self.tare = np.asarray(self.tare, dtype=np.float64).reshape(ROWS, COLS)
        if self.mask is not None:
            self.mask = np.asarray(self.mask, dtype=bool).reshape(ROWS, COLS)
        if self.taxel_params is not None:
            tp = np.asarray(self.taxel_params, dtype=np.float64).reshape(4, ROWS, COLS)
            tp = np.where(np.isfinite(tp).all(axis=0), tp, np.nan)
            A, b, k, d = tp
            ok = np.isnan(A) | ((A > b) & (k > 0) & (d > 0))
            if not ok.all():
                r, c = np.argwhere(~ok)[0]
                raise CalibrationError(f"taxel ({r}, {c}): need A > b, k > 0, d > 0 "
                                       f"(A={A[r, c]}, b={b[r, c]}, k={k[r, c]}, d={d[r, c]})")
            self.taxel_params = None if np.isnan(A).all() else tp
        if self.drift is not None and not isinstance(self.drift, dict):
            raise CalibrationError("calibration 'drift' must be an object or null")

    # ---- per-taxel parameter maps -----------------------------------------------------------
    def block_index(self) -> np.ndarray:
        """(24, 48) index of the block whose parameters each cell uses."""
        # every force conversion needs it (a glove frame, a view refresh): computed once per
        # block layout, not per call (0.7 ms of a 1.1 ms conversion with 38 blocks)
        return _block_index(tuple((tuple(b.rows), tuple(b.cols)) for b in self.blocks)).copy()

    def block_params(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Per-cell (A, b, k, d) from the block table alone, each (24, 48) float64."""
        idx = self.block_index()
        table = np.array([[blk.A, blk.b, blk.k, blk.d] for blk in self.blocks])
        p = table[idx]
        return p[..., 0], p[..., 1], p[..., 2], p[..., 3]

    def params(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Per-cell (A, b, k, d), each (24, 48) float64: per-taxel parameters where set, else
        the cell's block."""
        A, b, k, d = self.block_params()
        if self.taxel_params is None:
            return A, b, k, d
        tp = self.taxel_params
        use = np.isfinite(tp[0])
        return tuple(np.where(use, tp[i], base) for i, base in enumerate((A, b, k, d)))

    def f_max(self) -> np.ndarray:
        """(24, 48) saturation force of each taxel's curve."""
        A, b, k, d = self.params()
        return voltage_to_force(A, A, b, k, d)

    # ---- conversions --------------------------------------------------------------------------
    def voltage(self, raw: np.ndarray) -> np.ndarray:
        """Raw counts (..., 24, 48) -> tare-corrected volts."""
        v = raw_to_voltage(raw)
        if self.tare is not None:
            _, b, _, _ = self.params()
            v = v + (b - raw_to_voltage(np.rint(self.tare)))
        return v

    def force(self, raw: np.ndarray) -> np.ndarray:
        """Raw counts (..., 24, 48) -> force (..., 24, 48) float64, masked taxels 0."""
        A, b, k, d = self.params()
        f = voltage_to_force(self.voltage(raw), A, b, k, d)
        if self.mask is not None:
            f = np.where(self.mask, 0.0, f)
        return f

    def voltage_from_force(self, force: np.ndarray) -> np.ndarray:
        """Force (..., 24, 48) -> the raw voltage (volts, float64, before ADC quantisation)
        that decodes back to it: inverse of ``force`` including the tare shift."""
        A, b, k, d = self.params()
        v = force_to_voltage(force, A, b, k, d)
        if self.tare is not None:
            v = v - (b - raw_to_voltage(np.rint(self.tare)))
        return v

    def raw_from_force(self, force: np.ndarray) -> np.ndarray:
        """Force (..., 24, 48) -> raw counts (uint16) that decode back to it (up to ADC
        quantisation and saturation). Inverse of ``force`` including the tare shift."""
        return voltage_to_raw(self.voltage_from_force(force))

    # ---- files ----------------------------------------------------------------------------------
    def to_json(self) -> dict:
        extended = self.taxel_params is not None or self.drift is not None
        doc = {
            "format": CALIB_FORMAT,
            "version": f"{CALIB_MAJOR}.{CALIB_MINOR if extended else 0}",
            "source": self.source,
            "blocks": [{"name": b.name, "rows": list(b.rows), "cols": list(b.cols),
                        "A": b.A, "b": b.b, "k": b.k, "d": b.d} for b in self.blocks],
            "tare": None if self.tare is None else np.round(self.tare, 3).tolist(),
            "mask": None if self.mask is None else self.mask.astype(int).tolist(),
            "meta": self.meta,
        }
        if self.taxel_params is not None:
            # JSON has no NaN: cells without their own parameters are null.
            doc["taxel_params"] = {
                name: [[None if not np.isfinite(x) else float(x) for x in row] for row in arr]
                for name, arr in zip("Abkd", self.taxel_params)}
        if self.drift is not None:
            doc["drift"] = dict(self.drift)
        return doc

    def dumps(self) -> str:
        return json.dumps(self.to_json())

    @classmethod
    def from_json(cls, doc: dict) -> "GloveCalibration":
        check_format_header(doc, CALIB_FORMAT, CALIB_MAJOR, "a glove calibration")
        try:
            blocks = [Block(str(b.get("name", i)), (int(b["rows"][0]), int(b["rows"][1])),
                            (int(b["cols"][0]), int(b["cols"][1])), float(b["A"]), float(b["b"]),
                            float(b["k"]), float(b["d"])) for i, b in enumerate(doc["blocks"])]
            tare = doc.get("tare")
            mask = doc.get("mask")
            tp = doc.get("taxel_params")
            if tp is not None:
                tp = np.array([[[np.nan if x is None else float(x) for x in row]
                                for row in tp[name]] for name in "Abkd"], dtype=np.float64)
                if tp.shape != (4, ROWS, COLS):
                    raise CalibrationError(f"taxel_params must be four {ROWS}x{COLS} arrays")
            return cls(blocks,
                       None if tare is None else np.asarray(tare, dtype=np.float64),
                       None if mask is None else np.asarray(mask, dtype=bool),
                       str(doc.get("source", "")), dict(doc.get("meta") or {}),
                       tp, doc.get("drift"))
        except (KeyError, TypeError, IndexError, ValueError) as e:
            if isinstance(e, CalibrationError):
                raise
            raise CalibrationError(f"malformed calibration file: {e}") from None

    @classmethod
    def loads(cls, text: str) -> "GloveCalibration":
        try:
            return cls.from_json(json.loads(text))
        except json.JSONDecodeError as e:
            raise CalibrationError(f"calibration is not valid JSON: {e}") from None

    @classmethod
    def from_csv(cls, text: str, names: dict | None = None, source: str = "") -> "GloveCalibration":
        """Parse the block-table CSV (columns start_x,end_x,start_y,end_y,A,b,k,d; x = row,
        y = column, end exclusive). ``names`` maps (start_x, end_x, start_y, end_y) -> name."""
        try:
            reader = csv.DictReader(io.StringIO(text))
            missing = [c for c in CSV_COLUMNS if c not in (reader.fieldnames or [])]
            if missing:
                raise CalibrationError(f"calibration CSV lacks columns: {', '.join(missing)}")
            blocks = []
            for i, r in enumerate(reader):
                key = tuple(int(r[c]) for c in CSV_COLUMNS[:4])
                name = (names or {}).get(key, f"block{i}")
                blocks.append(Block(name, key[:2], key[2:], *(float(r[c]) for c in "Abkd")))
        except (TypeError, ValueError) as e:
            if isinstance(e, CalibrationError):
                raise
            raise CalibrationError(f"malformed calibration CSV: {e}") from None
        return cls(blocks, source=source)

    def to_csv(self) -> str:
        out = io.StringIO()
        w = csv.writer(out, lineterminator="\n")
        w.writerow(CSV_COLUMNS)
        for b in self.blocks:
            w.writerow([b.rows[0], b.rows[1], b.cols[0], b.cols[1],
                        repr(b.A), repr(b.b), repr(b.k), repr(b.d)])
        return out.getvalue()

    @classmethod
    def load(cls, path: str | Path) -> "GloveCalibration":
        """Load a calibration file: our JSON format, or a block-table CSV."""
        p = Path(path)
        try:
            text = p.read_text()
        except (OSError, UnicodeDecodeError) as e:
            raise CalibrationError(f"cannot read calibration {path}: {e}") from None
        if p.suffix.lower() == ".csv" or text.lstrip().startswith("start_x"):
            return cls.from_csv(text, source=str(p))
        return cls.loads(text)

    def save(self, path: str | Path) -> None:
        """Write the calibration (JSON, or the block-table CSV for a .csv path) atomically: a
        temporary file in the same directory renamed over ``path``, so a failure never leaves a
        partial file. The CSV holds the block table only (no tare, mask or per-taxel values)."""
        p = Path(path)
        text = self.to_csv() if p.suffix.lower() == ".csv" else \
            json.dumps(self.to_json(), indent=1) + "\n"
        atomic_write_text(p, text)


@lru_cache(maxsize=1)
def _default_text() -> str:
    return resources.files("drivers").joinpath("data/calibration_default.json").read_text()


def default_calibration() -> GloveCalibration:
    """A fresh copy of the calibration shipped with the package."""
    return GloveCalibration.loads(_default_text())
