"""Validate a session file, and repair (finish) an interrupted one.

``validate(path)`` opens the file the way every reader does (SWMR read, which also works on a
file whose writer was killed), checks format and version, per-stream dataset lengths, timestamp
order, point offsets, the calibration snapshot and the event log, and (unless ``quick``) reads
every frame once so that a damaged chunk is found. ``Report.sound`` is True only for a finalised
file without problems.

``repair(path)`` finishes an interrupted recording: an HDF5 file killed while in SWMR write mode
keeps a "being written" flag that plain opens refuse, and h5py cannot clear it in place, so repair
copies every object (raw chunks, attributes; no recompression) into a fresh file
``<out>.repair-tmp``, trims each stream to its complete frames (``complete_counts``: the
commit-marker rule of writer.py, minus rows that were allocated but never reached the disk),
marks it ``repaired`` with an event, fsyncs and verifies the copy (counts, last frames, and a full
``validate``: it must be sound), renames it to the final name and only then deletes the
``.partial``; a copy that is not sound is still written (for use) and the ``.partial`` kept. A file that another
process still holds open (a live recording) is refused unless ``force``.
"""
from __future__ import annotations

import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from drivers.errors import first_line
from drivers.fileio import HDF5_MAGIC

from . import format as F
from .reader import CAMERA_FRAME_DATASETS, GLOVE_FRAME_DATASETS, Session, stream_counts
from .writer import fsync_path, utc_iso

LIVE_WINDOW_S = 3.0


@dataclass
class Report:
    path: str
    sound: bool = False
    state: str = "unknown"
    counts: dict = field(default_factory=dict)        # consistent (recoverable) frames per stream
    lengths: dict = field(default_factory=dict)       # stored length of each per-frame dataset
    problems: list = field(default_factory=list)      # make the file unsound
    warnings: list = field(default_factory=list)      # worth knowing (drops, gaps)
    live: bool = False
    repairable: bool = False

    def to_dict(self) -> dict:
        return asdict(self)


def resolve(path: str | Path) -> Path:
    """``path``, or its ``.partial`` when only that exists (an interrupted recording)."""
    p = Path(path)
    if not p.exists():
        pp = F.partial_path(p)
        if pp.exists():
            return pp
    return p


def validate(path: str | Path, quick: bool = False) -> Report:
    p = resolve(path)
    rep = Report(str(p))
    try:
        s = Session(p)
    except F.SessionFormatError as e:
        sb = superblock_info(p)
        if sb and sb["flags"] & 1 and sb["eof"] > sb["size"]:
            return _validate_failed_write(p, rep, sb)
        rep.problems.append(str(e))
        return rep
    with s:
        f = s.f
        rep.state = s.state
        for name in GLOVE_FRAME_DATASETS + CAMERA_FRAME_DATASETS + (F.C_POINTS, F.C_COLOR,
                                                                    F.EVENTS):
            if name in f:
                rep.lengths[name] = int(f[name].shape[0])
        try:
            rep.counts = stream_counts(f)
            unwritten = {}
            if rep.state == "recording":
                # Not finalised: rows can be allocated (datasets resized) but not written.
                complete = complete_counts(f)
                unwritten = {k: rep.counts[k] - complete[k] for k in complete
                             if rep.counts.get(k, 0) > complete[k]}
                rep.counts = complete
        except Exception as e:
            rep.problems.append(f"cannot count frames: {first_line(e)}")
            return rep
        newest = 0
        for name, st in (("glove", s.glove), ("camera", s.camera)):
            if st is None:
                continue
            n = rep.counts.get(name, 0)
            try:
                _check_stream(rep, name, st, quick, n)
                if n:
                    newest = max(newest, int(st.t_host_ns[n - 1]))
            except Exception as e:   # a damaged chunk, a truncated file
                rep.problems.append(f"{name}: unreadable data ({first_line(e)})")
        if s.glove is not None:
            try:
                s.glove.calibration
            except Exception as e:
                rep.problems.append(f"glove: bad calibration snapshot ({first_line(e)})")
        try:
            s.extrinsics                    # format 1.1: a stored document must load
        except Exception as e:
            rep.problems.append(f"camera extrinsics: {first_line(e)}")
        try:
            evs = s.events
            for kind in ("drop", "gap", "lost", "stall", "disk_full", "error"):
                n = sum(1 for e in evs if e.kind == kind)
                if n:
                    rep.warnings.append(f"{n} '{kind}' event(s)")
        except Exception as e:
            rep.problems.append(f"event log unreadable ({first_line(e)})")
        if rep.state == "recording":
            rep.live = is_live(p, newest)
            what = ("being recorded now (another process has it open)" if rep.live else
                    "interrupted recording (not finalised)")
            rep.problems.append(
                f"{what}: {rep.counts.get('glove', 0)} glove + {rep.counts.get('camera', 0)} "
                f"camera frames recoverable" + ("" if rep.live else
                                                f"; run 'capture validate --repair {p}'"))
            rep.repairable = not rep.live
            if not rep.live:
                for name, k in unwritten.items():
                    rep.warnings.append(
                        f"{name}: {k} frame(s) allocated but never written (the disk filled or "
                        f"the recorder died mid-write); repair drops them")
        elif rep.state not in ("closed", "repaired"):
            rep.problems.append(f"unknown state flag {rep.state}")
        else:
            # A finalised file has equal lengths in each stream.
            for stream, names in (("glove", GLOVE_FRAME_DATASETS),
                                  ("camera", CAMERA_FRAME_DATASETS)):
                ls = {rep.lengths[n] for n in names if n in rep.lengths}
                if len(ls) > 1:
                    rep.problems.append(f"{stream}: datasets of unequal length {sorted(ls)}")
            if p.name.endswith(F.PARTIAL_SUFFIX) and not rep.problems:
                # Closed, but the rename to the final name did not happen (a stop that failed
                # after the close, or a 1.1 recorder whose final reopen was refused).
                rep.problems.append(f"finished but not renamed (still {p.name}): run "
                                    f"'capture validate --repair {p}'")
                rep.repairable = True
    rep.sound = not rep.problems
    return rep


def is_live(path: Path, newest_ns: int = 0) -> bool:
    """Is a recorder still writing ``path``? On Linux: does another process hold it open
    (/proc/*/fd). Elsewhere: is its newest frame younger than LIVE_WINDOW_S."""
    proc = Path("/proc")
    if (proc / "self" / "fd").is_dir():
        try:
            target = os.path.realpath(path)
        except OSError:
            return False
        me = str(os.getpid())
        for d in proc.iterdir():
            if not d.name.isdigit() or d.name == me:
                continue
            try:
                for fd in (d / "fd").iterdir():
                    try:
                        if os.readlink(fd) == target:
                            return True
                    except OSError:
                        continue
            except OSError:
                continue
        return False
    return bool(newest_ns) and 0 <= time.monotonic_ns() - newest_ns < LIVE_WINDOW_S * 1e9


def _check_stream(rep: Report, name: str, st, quick: bool, n: int) -> None:
    """Checks on the first ``n`` frames (at most all the reader counts)."""
    n = min(int(n), len(st))
    t = st.t_host_ns[:n]
    if n >= 2:
        back = int(np.sum(np.diff(t) < 0))
        if back:
            rep.problems.append(f"{name}: {back} host timestamps go backwards")
        seq = st.seq[:n]
        dup = int(np.sum(np.diff(seq) <= 0))
        if dup:   # a device re-opened after a loss may count from 0 again
            rep.warnings.append(f"{name}: sequence numbers restart {dup} time(s) (reconnects?)")
        missing = int(np.sum(np.maximum(np.diff(seq) - 1, 0)))
        if missing:
            rep.warnings.append(f"{name}: {missing} frames missing by sequence number (drops)")
    if name == "camera" and st.kind == "points" and n:
        ends = st._f[F.C_POINTS_END][:n]
        if np.any(np.diff(ends) < 0) or ends[0] < 0:
            rep.problems.append("camera: point offsets not increasing")
    if quick or not n:
        return
    # Read everything once, in blocks (decompression errors surface here).
    if name == "glove":
        for a in range(0, n, 2048):
            st.raw(slice(a, min(n, a + 2048)))
    elif st.kind == "depth":
        for a in range(0, n, 64):
            st.depth(slice(a, min(n, a + 64)))
    else:
        total = int(st._f[F.C_POINTS_END][n - 1])
        ds = st._f[F.C_POINTS]
        for a in range(0, total, 1 << 20):
            ds[a:min(total, a + (1 << 20))]


def repair(path: str | Path, out: str | Path | None = None, force: bool = False) -> Path:
    """Finish an interrupted session; returns the finished file's path.

    ``X.h5.partial`` -> ``X.h5`` (refused if ``X.h5`` exists). Any other interrupted file is
    replaced by its repaired copy. A finalised file is returned unchanged.
    """
    import h5py

    src_path = resolve(path)
    rep = validate(src_path, quick=True)
    if rep.state in ("closed", "repaired") and rep.sound:
        return src_path
    if rep.state in ("closed", "repaired") and rep.repairable:
        return _finish_closed(src_path, Path(out) if out is not None else F.final_path(src_path))
    if rep.state != "recording":
        raise F.SessionFormatError(f"{src_path} cannot be repaired: "
                                   f"{rep.problems[0] if rep.problems else 'unknown state'}")
    if rep.live and not force:
        raise F.SessionFormatError(f"{src_path} is being recorded right now; stop the "
                                   f"recorder first")
    dest = Path(out) if out is not None else F.final_path(src_path)
    if dest != src_path and dest.exists():
        raise FileExistsError(f"{dest} already exists; give another output with --out")
    tmp = dest.with_name(dest.name + ".repair-tmp")
    tmp.unlink(missing_ok=True)
    fixed = None
    open_path = src_path
    sb = superblock_info(src_path)
    if sb and sb["flags"] & 1 and sb["eof"] > sb["size"]:
        # A write failed and the file is shorter than HDF5 expects: work on a fixed copy.
        fixed = _fixed_copy(src_path, sb)
        open_path = fixed
    try:
        with Session(open_path) as s:
            src = s.f
            counts = complete_counts(src)
            with h5py.File(tmp, "x", libver=F.LIBVER) as dst:
                for k, v in src.attrs.items():
                    dst.attrs[k] = v
                for name in src:
                    src.copy(src[name], dst, name=name)
                _trim(dst, counts)
                dst[F.STATE][0] = F.STATE_REPAIRED
                ev = dst[F.EVENTS]
                n = ev.shape[0]
                ev.resize(n + 1, axis=0)
                detail = (f"repaired from {src_path.name}: {counts['glove']} glove, "
                          f"{counts['camera']} camera frames kept")
                ev[n] = (time.monotonic_ns(), b"repaired", detail.encode()[:240])
                final = F.read_summary(src)["final"] or {}
                final.update({"clean": False, "repaired_utc": _utc(), "frames": counts,
                              "repaired_from": str(src_path.name)})
                dst.attrs[F.A_FINAL] = F.json_attr(final)
                if F.SUMMARY in dst:
                    F.write_summary(dst, final, None)
            last = _fingerprint(s, counts)
        fsync_path(tmp)             # on disk before the original may go
        with Session(tmp) as chk:   # verify before touching the original
            if stream_counts(chk.f) != counts or _fingerprint(chk) != last:
                raise F.SessionFormatError(f"repair of {src_path} failed verification; the "
                                           f"original is kept")
        chk_rep = validate(tmp)     # every frame read once: is the copy sound?
        os.replace(tmp, dest)
        fsync_path(dest.parent)
        if not chk_rep.sound:       # a usable copy, and the original kept for another try
            why = chk_rep.problems[0] if chk_rep.problems else "not sound"
            raise F.SessionFormatError(f"repaired -> {dest}, but it is not sound ({why}); the "
                                       f"original {src_path} is kept too")
        if dest != src_path:
            src_path.unlink()
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    finally:
        if fixed is not None:
            fixed.unlink(missing_ok=True)
    return dest


def _finish_closed(src: Path, dest: Path) -> Path:
    """A closed file left under its ``.partial`` name: fill a missing summary (a 1.1 recorder
    whose final reopen failed), fsync, rename to ``dest``. The frames are not touched."""
    import h5py

    if dest != src and dest.exists():
        raise FileExistsError(f"{dest} already exists; give another output with --out")
    with Session(src) as s:
        counts = stream_counts(s.f)
        has_final = bool(s.final)
    if not has_final:
        if is_live(src):
            raise F.SessionFormatError(f"{src} is open in another process; close it first")
        try:
            f = h5py.File(src, "r+", libver=F.LIBVER)
        except OSError as e:
            raise F.SessionFormatError(f"cannot open {src} for writing: {first_line(e)}") from None
        with f:
            final = {"clean": True, "frames": counts, "finished_utc": _utc(),
                     "finished_by": "validate --repair (the stop did not rename the file)"}
            if F.SUMMARY in f:
                F.write_summary(f, final, None)
            else:
                f.attrs[F.A_FINAL] = F.json_attr(final)
            ev = f[F.EVENTS]
            n = ev.shape[0]
            ev.resize(n + 1, axis=0)
            ev[n] = (time.monotonic_ns(), b"repaired",
                     f"finished from {src.name}: closed but not renamed".encode()[:240])
    fsync_path(src)
    if dest != src:
        os.replace(src, dest)
        fsync_path(dest.parent)
    return dest


def _trim(dst, counts: dict) -> None:
    ng, nc = counts["glove"], counts["camera"]
    for name in GLOVE_FRAME_DATASETS:
        if name in dst and dst[name].shape[0] != ng:
            dst[name].resize(ng, axis=0)
    for name in CAMERA_FRAME_DATASETS:
        if name in dst and dst[name].shape[0] != nc:
            dst[name].resize(nc, axis=0)
    for end_name, data_name in ((F.C_POINTS_END, F.C_POINTS), (F.C_COLOR_END, F.C_COLOR)):
        if data_name in dst:
            total = int(dst[end_name][nc - 1]) if nc else 0
            dst[data_name].resize(total, axis=0)


def _fingerprint(s: Session, counts: dict | None = None) -> tuple:
    """Last frame of each stream (bytes), to check a copy."""
    out = []
    ng = counts["glove"] if counts else (len(s.glove) if s.glove is not None else 0)
    nc = counts["camera"] if counts else (len(s.camera) if s.camera is not None else 0)
    if s.glove is not None and ng:
        out.append(s.f[F.G_RAW][ng - 1].tobytes())
    if s.camera is not None and nc:
        c = s.camera
        if c.kind == "depth":
            out.append(s.f[F.C_DEPTH][nc - 1].tobytes())
        else:
            ends = s.f[F.C_POINTS_END]
            a = int(ends[nc - 2]) if nc > 1 else 0
            out.append(s.f[F.C_POINTS][a:int(ends[nc - 1])].tobytes())
    return tuple(out)


# ---- files whose last write failed (disk full) -----------------------------------------------
# HDF5 may have written its superblock (with an end-of-file address for space it allocated)
# and some metadata, but not the data, before the write failed: the file is shorter than HDF5
# expects. Salvage = fix a copy the way `h5clear -s` and a sparse extension would, then keep the
# complete frames (``complete_counts``).

def _lookup3(data: bytes, initval: int = 0) -> int:
    """Bob Jenkins' lookup3 hashlittle(), the checksum of HDF5 superblocks v2/v3."""
    M = 0xFFFFFFFF

    def rot(x, k):
        return ((x << k) | (x >> (32 - k))) & M

    n = len(data)
    a = b = c = (0xDEADBEEF + n + initval) & M
    i = 0
    while n > 12:
        a = (a + int.from_bytes(data[i:i + 4], "little")) & M
        b = (b + int.from_bytes(data[i + 4:i + 8], "little")) & M
        c = (c + int.from_bytes(data[i + 8:i + 12], "little")) & M
        a = (a - c) & M; a ^= rot(c, 4); c = (c + b) & M      # noqa: E702
        b = (b - a) & M; b ^= rot(a, 6); a = (a + c) & M      # noqa: E702
        c = (c - b) & M; c ^= rot(b, 8); b = (b + a) & M      # noqa: E702
        a = (a - c) & M; a ^= rot(c, 16); c = (c + b) & M     # noqa: E702
        b = (b - a) & M; b ^= rot(a, 19); a = (a + c) & M     # noqa: E702
        c = (c - b) & M; c ^= rot(b, 4); b = (b + a) & M      # noqa: E702
        n -= 12
        i += 12
    if n == 0:
        return c
    tail = data[i:i + n] + b"\0" * (12 - n)
    a = (a + int.from_bytes(tail[0:4], "little")) & M
    b = (b + int.from_bytes(tail[4:8], "little")) & M
    c = (c + int.from_bytes(tail[8:12], "little")) & M
    c ^= b; c = (c - rot(b, 14)) & M      # noqa: E702
    a ^= c; a = (a - rot(c, 11)) & M      # noqa: E702
    b ^= a; b = (b - rot(a, 25)) & M      # noqa: E702
    c ^= b; c = (c - rot(b, 16)) & M      # noqa: E702
    a ^= c; a = (a - rot(c, 4)) & M       # noqa: E702
    b ^= a; b = (b - rot(a, 14)) & M      # noqa: E702
    c ^= b; c = (c - rot(b, 24)) & M      # noqa: E702
    return c


def superblock_info(path: Path) -> dict | None:
    """Version, consistency flags, stored end-of-file and actual size of an HDF5 file with a
    v2/v3 superblock at offset 0 (what our writer makes); None for anything else."""
    try:
        with open(path, "rb") as f:
            d = f.read(48)
        size = os.path.getsize(path)
    except OSError:
        return None
    if len(d) < 48 or d[:8] != HDF5_MAGIC or d[8] not in (2, 3) or d[9] != 8:
        return None
    if _lookup3(d[:44]) != int.from_bytes(d[44:48], "little"):
        return None
    return {"version": d[8], "flags": d[11], "eof": int.from_bytes(d[28:36], "little"),
            "size": size}


def _fixed_copy(path: Path, sb: dict) -> Path:
    """A copy of ``path`` with the consistency flags cleared and extended (sparse zeros) to the
    end-of-file HDF5 recorded, so that HDF5 opens it normally. The original is not touched."""
    import shutil

    fixed = path.with_name(path.name + ".salvage-tmp")
    fixed.unlink(missing_ok=True)
    shutil.copyfile(path, fixed)
    with open(fixed, "r+b") as f:
        d = bytearray(f.read(48))
        d[11] = 0
        d[44:48] = _lookup3(bytes(d[:44])).to_bytes(4, "little")
        f.seek(0)
        f.write(d)
    os.truncate(fixed, max(sb["eof"], sb["size"]))
    return fixed


# ---- complete frames of an interrupted file ---------------------------------------------------
# The writer appends a batch by resizing each per-frame dataset and then writing its rows,
# ``t_host_ns`` last, and flushes at least every ``flush_interval_s``. Under SWMR a resize (the
# dataset's extent, metadata) reaches the file at once, while the rows sit in HDF5's chunk cache
# until the next flush; a process killed, or a flush refused by a full disk, between the two
# leaves rows that are counted by the extent but were never written: they read as the fill value
# (0), from a chunk that was never stored or from an older copy of a chunk. What the writer
# guarantees, and what tells such rows apart:
# - every row of a chunked dataset that was written lies in a stored chunk (the chunk index);
#   a stored chunk of a filtered dataset (lzf/gzip output) is never all zero bytes (a hole);
# - ``t_host_ns`` is a real host time, non-decreasing (time.monotonic_ns(): never 0; imports
#   count from 0, their ``t0_host_ns`` attribute is 0, so only a 0 after a positive time is fill);
# - ``glove/t_receive_ns`` and ``camera/color_t_host_ns`` are -1 or a real time, never 0;
# - ``points_end`` / ``color_end`` never decrease;
# - a stored colour image starts and ends with its codec's markers (JPEG SOI/EOI, PNG
#   signature/IEND);
# - glove raw chunks hold 64 frames: an older copy of the last chunk shows as all-zero rows after
#   a non-zero frame of that chunk.
# Sequence numbers and device times are not used: both may restart at 0 (reconnects, replays).
# The unwritten rows are always the tail (appends only), so a stream keeps the prefix before the
# first row that breaks a value rule, then drops tail frames whose payload is not stored.

_COLOR_MAGIC = {"jpeg": (b"\xff\xd8", b"\xff\xd9"), "png": (b"\x89PNG\r\n\x1a\n", b"IEND\xaeB`\x82")}


def _first(bad: np.ndarray) -> int:
    i = np.flatnonzero(bad)
    return int(i[0]) if len(i) else len(bad)


def _first_fill_time(t: np.ndarray, zero_start_ok: bool) -> int:
    """First row of a host-time column that holds the fill value 0 (or len(t))."""
    bad = t == 0
    if zero_start_ok and len(t):
        bad &= np.maximum.accumulate(t) > 0
    return _first(bad)


def _first_decrease(ends: np.ndarray) -> int:
    if len(ends) < 2:
        return len(ends)
    return _first(np.concatenate([[False], np.diff(ends) < 0]))


def _chunk_stored(ds, row: int) -> bool:
    """Is the chunk holding ``row`` of ``ds`` in the file (and, for a filtered dataset, not an
    all-zero hole)?"""
    if ds.chunks is None:
        return True
    c0 = (int(row) // ds.chunks[0]) * ds.chunks[0]
    coord = (c0,) + (0,) * (ds.ndim - 1)
    try:
        info = ds.id.get_chunk_info_by_coord(coord)
    except Exception:          # an HDF5 without chunk queries: cannot tell, the read decides
        return True
    if info.byte_offset is None or not info.size:
        return False
    if ds.compression is not None or ds.shuffle or ds.fletcher32 or ds.scaleoffset is not None:
        try:
            raw = ds.id.read_direct_chunk(coord)[1]
        except Exception:
            return True
        if not np.frombuffer(raw, dtype=np.uint8).any():
            return False
    return True


def _rows_stored(ds, a: int, b: int) -> bool:
    """Rows a..b-1 of ``ds`` all lie in stored chunks and can be read."""
    if b <= a:
        return True
    step = ds.chunks[0] if ds.chunks is not None else max(1, b - a)
    for r in range((a // step) * step, b, step):
        if not _chunk_stored(ds, max(r, a)):
            return False
    try:
        ds[a:b]
    except Exception:
        return False
    return True


def _in_stored_chunks(f, names, i: int) -> bool:
    """Row ``i`` of each per-frame dataset ``names`` (those present) lies in a stored chunk."""
    return all(_chunk_stored(f[name], i) for name in names if name in f)


def _glove_row_ok(f, i: int) -> bool:
    if not _in_stored_chunks(f, GLOVE_FRAME_DATASETS, i):
        return False
    raw = f[F.G_RAW]
    try:
        row = raw[i]
    except Exception:
        return False
    if not row.any() and raw.chunks is not None:
        c0 = (i // raw.chunks[0]) * raw.chunks[0]
        if c0 < i and raw[c0:i].any():   # an older copy of this chunk: later rows are fill
            return False
    return True


def _camera_row_ok(f, i: int) -> bool:
    if not _in_stored_chunks(f, CAMERA_FRAME_DATASETS, i):
        return False
    if F.C_DEPTH in f and not _rows_stored(f[F.C_DEPTH], i, i + 1):
        return False
    if F.C_POINTS in f:
        ends = f[F.C_POINTS_END]
        a = int(ends[i - 1]) if i else 0
        if not _rows_stored(f[F.C_POINTS], a, int(ends[i])):
            return False
    if F.C_COLOR in f:
        ends = f[F.C_COLOR_END]
        a, b = (int(ends[i - 1]) if i else 0), int(ends[i])
        if b > a:
            data = f[F.C_COLOR]
            if not _rows_stored(data, a, b):
                return False
            codec = f[F.CAMERA].attrs.get(F.C_COLOR_CODEC, "jpeg")
            codec = codec.decode() if isinstance(codec, bytes) else str(codec)
            head, tail = _COLOR_MAGIC.get(codec, (b"", b""))
            blob_head = data[a:min(b, a + len(head))].tobytes()
            blob_tail = data[max(a, b - len(tail)):b].tobytes()
            if blob_head != head or blob_tail != tail:
                return False
    return True


def complete_counts(f) -> dict:
    """Frames per stream of an interrupted file that were completely written (see above): at
    most ``stream_counts``; rows allocated by a resize but never written are not counted."""
    counts = stream_counts(f)
    zero_start_ok = int(f.attrs.get(F.A_T0_HOST, 1)) == 0

    def back(n: int, ok) -> int:
        while n > 0 and not ok(n - 1):
            n -= 1
        return n

    ng = counts["glove"]
    if ng:
        n = _first_fill_time(f[F.G_T][:ng], zero_start_ok)
        if F.G_TRECV in f:
            n = min(n, _first(f[F.G_TRECV][:n] == 0))
        counts["glove"] = back(n, lambda i: _glove_row_ok(f, i))
    nc = counts["camera"]
    if nc:
        n = _first_fill_time(f[F.C_T][:nc], zero_start_ok)
        if F.C_COLOR_T in f:
            n = min(n, _first(f[F.C_COLOR_T][:n] == 0))
        for end_name in (F.C_POINTS_END, F.C_COLOR_END):
            if end_name in f:
                n = min(n, _first_decrease(f[end_name][:n]))
        counts["camera"] = back(n, lambda i: _camera_row_ok(f, i))
    return counts


def _validate_failed_write(p: Path, rep: Report, sb: dict) -> Report:
    rep.state = "recording"
    fixed = None
    try:
        fixed = _fixed_copy(p, sb)
        with Session(fixed) as s:
            rep.counts = complete_counts(s.f)
    except Exception as e:
        rep.problems.append(f"{p} is damaged beyond repair ({first_line(e)})")
        return rep
    finally:
        if fixed is not None:
            fixed.unlink(missing_ok=True)
    rep.live = is_live(p)
    rep.repairable = not rep.live
    rep.problems.append(
        f"interrupted by a failed write (disk full?): the file is shorter than HDF5 expects "
        f"({sb['size']} of {sb['eof']} bytes); {rep.counts.get('glove', 0)} glove + "
        f"{rep.counts.get('camera', 0)} camera frames can be salvaged; run "
        f"'capture validate --repair {p}'")
    return rep


def _utc() -> str:
    return utc_iso()
