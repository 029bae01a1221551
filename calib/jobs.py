"""Checks shared by the calibration jobs' configs (``calib.tare_job``, ``calib.force_job``,
``calib.extrinsics_job``): output paths and the base calibration.

Messages name the CLI option a value comes from; the GUI's controls carry the same names.
"""
from __future__ import annotations

import os
from pathlib import Path

from drivers.errors import CalibrationError
from drivers.fileio import replace_refusal
from drivers.glove_convert import GloveCalibration, default_calibration


def check_writable(path: str | os.PathLike, what: str = "", inputs=()) -> None:
    """Refuse (one line) an output path whose directory is missing, that is a directory, that
    is one of the job's ``inputs`` or an existing recording or result (HDF5;
    ``drivers.fileio.replace_refusal``), before any device is opened."""
    p = os.fspath(path)
    d = os.path.dirname(os.path.abspath(p))
    label = f"{what} " if what else ""
    if not os.path.isdir(d):
        raise CalibrationError(f"cannot write {label}{p}: directory {d} does not exist")
    if os.path.isdir(p):
        raise CalibrationError(f"cannot write {label}{p}: it is a directory")
    why = replace_refusal(p, inputs)
    if why:
        raise CalibrationError(f"cannot write {label}{why}")


def resolve_base(base: GloveCalibration | str | os.PathLike | None) -> GloveCalibration:
    """The calibration a job starts from: a GloveCalibration as given, a file loaded, or the
    built-in table for None."""
    if base is None:
        return default_calibration()
    if isinstance(base, GloveCalibration):
        return base
    return GloveCalibration.load(Path(base))


def check_positive(value: float, option: str, strict: bool = True) -> float:
    """``value`` as a float, > 0 (``strict``) or >= 0; else a one-line CalibrationError."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise CalibrationError(f"{option} must be a number, got {value!r}") from None
    ok = v > 0 if strict else v >= 0
    if not ok or v != v or v == float("inf"):
        raise CalibrationError(f"{option} must be {'>' if strict else '>='} 0 and finite, got {value!r}")
    return v
