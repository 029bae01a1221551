"""The session file format: constants, dataset names, version rules (docs/session-format.md).

One HDF5 file per recording. Everything a reader needs to interpret the data years later is in
the file: format version, software version, start time (UTC), device descriptions, driver
settings, glove calibration snapshot, subject/object/task/notes and an event log.

Version rule: ``FORMAT_VERSION = "MAJOR.MINOR"``. Readers refuse a file whose major differs
from ``FORMAT_MAJOR`` (one clear message) and read every minor of their major (new minors only
add datasets/attributes; readers ignore what they do not know).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from drivers.errors import SessionFormatError  # noqa: F401  (re-exported from drivers.errors)
from drivers.fileio import HDF5_MAGIC, SNIFF_BYTES, known_format  # noqa: F401  (F.HDF5_MAGIC)

FORMAT_NAME = "vitam-session"
FORMAT_MAJOR = 1
FORMAT_MINOR = 2      # 1.1: camera extrinsics (root attributes extrinsics, extrinsics_source)
# 1.2: /summary (the final summary, written without reopening the file), glove/t_receive_ns,
#      colour frames (camera/color*), the glove decoder's counters in the summary, stall events

LIBVER = ("v110", "v110")
"""HDF5 library version bounds for every file this software writes or modifies: the 1.10 file
format (superblock v3, what SWMR needs and the oldest that has it), readable by HDF5 1.10+ tools.
HDF5 2.0's ``libver="latest"`` would use newer object formats that 1.10/1.12/1.14 tools refuse."""
FORMAT_VERSION = f"{FORMAT_MAJOR}.{FORMAT_MINOR}"

PARTIAL_SUFFIX = ".partial"
"""A recording in progress (or interrupted) lives at ``<final>.partial``; a clean stop renames
it to the final name. ``capture validate --repair`` turns a ``.partial`` into the final file."""

# ---- /state: one int8, the last thing a clean close writes -------------------------------------
STATE = "state"
STATE_RECORDING = 0     # open for writing, or interrupted (crash, kill, disk full)
STATE_CLOSED = 1        # finalised by a clean stop
STATE_REPAIRED = 2      # rebuilt by `capture validate --repair` from an interrupted file

# ---- groups / datasets ----------------------------------------------------------------------
GLOVE = "glove"
G_RAW = "glove/raw"              # (T, 24, 48) uint16 ADC counts
G_T = "glove/t_host_ns"          # (T,) int64 host monotonic ns (commit marker: written last)
G_SEQ = "glove/seq"              # (T,) int64 device sequence numbers
G_FORCE = "glove/force"          # optional (T, 24, 48) float64: force as imported (HOT)
G_TRECV = "glove/t_receive_ns"   # 1.2, optional (T,) int64 raw host receive time (-1: unknown)

CAMERA = "camera"
C_DEPTH = "camera/depth"         # (T, H, W) uint16 millimetres (kind "depth")
C_POINTS = "camera/points"       # (sum N, 3) float, concatenated points (kind "points")
C_POINTS_END = "camera/points_end"   # (T,) int64 end offset of frame i's points in C_POINTS
C_T = "camera/t_host_ns"         # (T,) int64 host monotonic ns (commit marker: written last)
C_TDEV = "camera/t_device_ns"    # (T,) int64 device clock ns
C_SEQ = "camera/seq"             # (T,) int64 device sequence numbers
# 1.2, optional: colour frames, one per camera frame (an empty entry when a frame has none),
# compressed images (JPEG/PNG, attribute color_codec) concatenated like the point clouds.
C_COLOR = "camera/color"         # (sum bytes,) uint8 encoded images
C_COLOR_END = "camera/color_end" # (T,) int64 end offset of frame i's image in C_COLOR
C_COLOR_T = "camera/color_t_host_ns"     # (T,) int64 host ns of the colour image (-1: none)
C_COLOR_TDEV = "camera/color_t_device_ns"  # (T,) int64 device ns of the colour image (-1: none)

SUMMARY = "summary"
"""1.2: (n,) uint8, the UTF-8 JSON ``{"final": ..., "devices": ...}`` written at the stop. It is
created empty before SWMR starts and filled by the writer before it closes, so finishing never
reopens the file (a reader holding it open would make that fail). Empty: not finalised. Readers
prefer it to the root attributes ``final``/``devices`` (which hold the summary in 1.0/1.1)."""

EVENTS = "events"
EVENT_DTYPE = np.dtype([("t_ns", "<i8"), ("kind", "S16"), ("detail", "S240")])
EVENT_KINDS = ("start", "stop", "gap", "drop", "lost", "reconnect", "marker", "end",
               "disk_full", "error", "note", "repaired", "imported", "stall")

HOT = "hot"                      # ground truth of an imported HOT sequence (see hot_io.py)
HOT_FILES = ("pointcloud", "points")
"""The HOT per-frame files whose extra arrays live under ``/hot/<file>/<key>/``
(docs/hot-format.md): each key group holds ``data`` (blocks concatenated on axis 0),
``block_end`` (B,) end row of each block and ``frame_block`` (T,) block of each frame (-1:
absent); attribute ``scalar`` marks 0-d arrays."""

# ---- root attributes ------------------------------------------------------------------------
A_FORMAT = "format"
A_VERSION = "format_version"
A_SOFTWARE = "software_version"
A_CREATED = "created_utc"        # ISO 8601 UTC of file creation
A_T0_HOST = "t0_host_ns"         # host monotonic ns at the start ...
A_T0_UTC = "t0_utc_ns"           # ... and the UTC ns at the same instant (maps host time to UTC)
A_META = "metadata"              # JSON: subject, object, task, notes, ...
A_DEVICES = "devices"            # JSON: {"glove": describe(), "camera": describe()}
A_CONFIG = "config"              # JSON: driver and recorder settings (dataclasses, verbatim)
A_SOURCE = "source"              # "live" | "hot-import" | ...
A_OFFSET = "time_offset_ns"      # glove_time + offset = camera time (see reader.py)
A_DRIFT = "drift_ppm"            # glove clock drift vs camera clock, parts per million
A_OFFSET_SOURCE = "time_offset_source"
A_FINAL = "final"                # JSON written at clean close: stop time, counts, drops
A_EXTRINSICS = "extrinsics"      # 1.1, optional: JSON vitam-extrinsics document (camera -> world)
A_EXTRINSICS_SOURCE = "extrinsics_source"   # 1.1, optional: who stored it (command, file)
G_CALIB = "calibration"          # attribute of /glove: GloveCalibration JSON snapshot
C_INTRINSICS = "intrinsics"      # attribute of /camera: Intrinsics JSON (depth sessions)
C_KIND = "kind"                  # attribute of /camera: "depth" | "points"
C_COLOR_CODEC = "color_codec"    # 1.2, attribute of /camera: "jpeg" | "png" (colour recorded)
C_COLOR_INTRINSICS = "color_intrinsics"   # 1.2, attribute of /camera: Intrinsics JSON of colour
C_COLOR_DISTORTION = "color_distortion"   # 1.2, attribute of /camera: JSON list (OpenCV order)


def read_summary(f) -> dict:
    """``{"final": ..., "devices": ...}`` of an open session file: the /summary dataset when it
    holds one (1.2), else the root attributes (1.0/1.1, and 1.2 files before the stop)."""
    if SUMMARY in f:
        ds = f[SUMMARY]
        try:
            ds.refresh()
        except Exception:
            pass
        if ds.shape[0]:
            try:
                d = json.loads(bytes(ds[:]).decode("utf-8", "replace"))
                if isinstance(d, dict):
                    return {"final": d.get("final") or {}, "devices": d.get("devices") or {}}
            except (json.JSONDecodeError, ValueError):
                pass
    return {"final": load_json_attr(f.attrs, A_FINAL, {}) or {},
            "devices": load_json_attr(f.attrs, A_DEVICES, {}) or {}}


def write_summary(f, final: dict | None, devices: dict | None) -> None:
    """Fill /summary (it must exist; works under SWMR: a resize and a write of an existing
    dataset). ``None`` keeps what the file has."""
    cur = read_summary(f)
    doc = {"final": cur["final"] if final is None else final,
           "devices": cur["devices"] if devices is None else devices}
    data = np.frombuffer(json_attr(doc).encode("utf-8"), dtype=np.uint8)
    ds = f[SUMMARY]
    ds.resize(len(data), axis=0)
    ds[:] = data

def software_version() -> str:
    try:
        from importlib.metadata import version

        return version("vitam-capture")
    except Exception:
        return "unknown"


def sniff(path: str | Path, what: str = "session file") -> None:
    """Raise SessionFormatError unless ``path`` is an existing file that starts like HDF5;
    ``what`` names the kind of file expected in the messages."""
    p = Path(path)
    if not p.exists():
        raise SessionFormatError(f"{p}: no such file")
    if p.is_dir():
        raise SessionFormatError(f"{p} is a directory, not a {what}")
    try:
        with open(p, "rb") as f:
            head = f.read(max(SNIFF_BYTES, len(HDF5_MAGIC)))
    except OSError as e:
        raise SessionFormatError(f"cannot read {p}: {e.strerror or e}") from None
    if not head:
        raise SessionFormatError(f"{p} is empty (not a {what})")
    if not head.startswith(HDF5_MAGIC):
        kind = known_format(head)
        if kind:
            raise SessionFormatError(f"{p} is {kind}, not a {what}")
        raise SessionFormatError(f"{p} is not an HDF5 {what}")


def check_version(version: object, path: str | Path = "") -> tuple[int, int]:
    """(major, minor) of a file's format_version; SessionFormatError for an unknown major."""
    where = f"{path}: " if path else ""
    try:
        s = version.decode() if isinstance(version, bytes) else str(version)
        major_s, _, minor_s = s.partition(".")
        major, minor = int(major_s), int(minor_s or 0)
    except (ValueError, AttributeError):
        raise SessionFormatError(f"{where}bad session format version {version!r}") from None
    if major != FORMAT_MAJOR:
        raise SessionFormatError(
            f"{where}session format version {s} is not supported (this software reads "
            f"{FORMAT_MAJOR}.x; {'upgrade the software' if major > FORMAT_MAJOR else 'convert the file'})")
    return major, minor


def json_attr(value) -> str:
    """JSON for an attribute (numpy scalars/arrays and dataclasses made plain)."""
    return json.dumps(value, default=_json_default, sort_keys=True)


def _json_default(o):
    import dataclasses

    if dataclasses.is_dataclass(o):
        return dataclasses.asdict(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, (set, tuple)):
        return list(o)
    if isinstance(o, Path):
        return str(o)
    return repr(o)


def load_json_attr(attrs, key: str, default=None):
    v = attrs.get(key)
    if v is None:
        return default
    if isinstance(v, bytes):
        v = v.decode("utf-8", "replace")
    try:
        return json.loads(str(v))
    except json.JSONDecodeError:
        return default


def hot_key_value(group, frame: int) -> np.ndarray | None:
    """The array of one HOT key group (``/hot/<file>/<key>``, see ``HOT_FILES``) for ``frame``;
    None when the frame has none. Units and frame as in the HOT data (normalised units for
    positions, docs/hot-format.md)."""
    fb = group["frame_block"]
    if frame >= fb.shape[0]:
        return None
    b = int(fb[frame])
    if b < 0:
        return None
    ends = group["block_end"]
    start = int(ends[b - 1]) if b > 0 else 0
    a = group["data"][start:int(ends[b])]
    return a.reshape(()) if bool(group.attrs.get("scalar", False)) else a


def partial_path(final: str | Path) -> Path:
    p = Path(final)
    return p.with_name(p.name + PARTIAL_SUFFIX)


def final_path(partial: str | Path) -> Path:
    p = Path(partial)
    if p.name.endswith(PARTIAL_SUFFIX):
        return p.with_name(p.name[: -len(PARTIAL_SUFFIX)])
    return p
