"""SessionWriter: the only object that touches a session file while it is written.

Used from exactly one thread (the recorder's writer thread, or an importer). Layout and
attributes are created up front; then, for a live recording, the file switches to HDF5 SWMR
mode (single writer, multiple readers): from then on only appends to the resizable chunked
datasets happen, so readers (`capture info`, the GUI) can open the file while it grows, and a
killed process leaves a file whose content up to the last flush is intact.

Write order inside a batch: payload datasets first, ``t_host_ns`` last. A reader's frame count
is the minimum length over a stream's per-frame datasets, so a batch cut by a crash or a full
disk is simply not counted (``t_host_ns`` is the commit marker).

Compression happens here (gzip for glove counts, lzf for depth by default), never on an
acquisition thread.
"""
from __future__ import annotations

import datetime as _dt
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from drivers.errors import first_line

from . import format as F


@dataclass
class WriterConfig:
    """Storage settings (stored in the file's config attribute)."""

    glove_compression: str = "gzip"    # gzip | lzf | none
    glove_level: int = 4
    depth_compression: str = "lzf"     # lzf | gzip | none (lzf: ~5x cheaper CPU than gzip-1)
    depth_level: int = 1
    points_compression: str = "lzf"
    glove_chunk: int = 64              # frames per glove chunk
    swmr: bool = True                  # live recordings: readable while written


def _filters(kind: str, level: int, shuffle: bool = True) -> dict:
    if kind == "none" or not kind:
        return {}
    if kind == "gzip":
        return {"compression": "gzip", "compression_opts": int(level), "shuffle": shuffle}
    if kind == "lzf":
        return {"compression": "lzf", "shuffle": shuffle}
    raise ValueError(f"unknown compression {kind!r} (gzip, lzf or none)")


def utc_iso(ns: int | None = None) -> str:
    t = (time.time_ns() if ns is None else ns) / 1e9
    return _dt.datetime.fromtimestamp(t, _dt.timezone.utc).isoformat(timespec="milliseconds")


class SessionWriter:
    """Create a session file and append to it. Not thread-safe by design: one owner thread.

    camera_kind: None (no camera), "depth" (needs depth_shape (H, W) and intrinsics) or
    "points" (points_dtype, float32 for live data, the source dtype for imports).
    glove_receive_times: store each glove frame's raw receive time (``glove/t_receive_ns``).
    color: record colour frames beside the depth (format 1.2): ``{"codec": "jpeg"|"png",
    "quality": 90, "intrinsics": dict|None, "distortion": list|None}``.
    """

    def __init__(self, path: str | Path, *, glove: bool = True, glove_force: bool = False,
                 camera_kind: str | None = None, depth_shape: tuple[int, int] | None = None,
                 intrinsics: dict | None = None, points_dtype="float32",
                 points_frame: str = "camera", attrs: dict | None = None,
                 glove_attrs: dict | None = None, camera_attrs: dict | None = None,
                 config: WriterConfig | None = None, overwrite: bool = False,
                 glove_receive_times: bool = False, color: dict | None = None) -> None:
        import h5py

        self.cfg = config or WriterConfig()
        self.path = Path(path)
        self.counts = {"glove": 0, "camera": 0, "events": 0}
        self._points_total = 0
        self.bytes_written = 0
        self.camera_kind = camera_kind
        self._closed = False
        self._ds: dict = {}      # open dataset handles, kept for the file's lifetime
        self.color = dict(color) if color else None
        if self.color is not None:
            self.color.setdefault("codec", "jpeg")
            self.color.setdefault("quality", 90)
            if self.color["codec"] not in ("jpeg", "png"):
                raise ValueError(f"unknown colour codec {self.color['codec']!r} (jpeg or png)")
            if camera_kind != "depth":
                raise ValueError("colour frames are recorded with a depth camera only")
        self._color_total = 0
        mode = "w" if overwrite else "x"
        try:
            self.f = h5py.File(self.path, mode, libver=F.LIBVER)
        except FileExistsError:
            raise FileExistsError(f"{self.path} already exists (refusing to overwrite a recording)") from None
        except OSError as e:
            if self.path.exists() and not overwrite:
                raise FileExistsError(f"{self.path} already exists (refusing to overwrite a recording)") from None
            raise OSError(f"cannot create {self.path}: {_os_reason(e)}") from None
        try:
            self._create_layout(glove, glove_force, camera_kind, depth_shape, intrinsics,
                                points_dtype, points_frame, attrs or {}, glove_attrs or {},
                                camera_attrs or {}, glove_receive_times)
            if self.cfg.swmr:
                self.f.swmr_mode = True
            self.f.flush()
        except BaseException:
            try:
                self.f.close()
            finally:
                self.path.unlink(missing_ok=True)
            raise

    # ---- layout -----------------------------------------------------------------------------
    def _create_layout(self, glove, glove_force, camera_kind, depth_shape, intrinsics,
                       points_dtype, points_frame, attrs, glove_attrs, camera_attrs,
                       glove_receive_times) -> None:
        f, cfg = self.f, self.cfg
        now = time.time_ns()
        root = {F.A_FORMAT: F.FORMAT_NAME, F.A_VERSION: F.FORMAT_VERSION,
                F.A_SOFTWARE: F.software_version(), F.A_CREATED: utc_iso(now),
                F.A_T0_HOST: time.monotonic_ns(), F.A_T0_UTC: now, F.A_SOURCE: "live",
                F.A_META: "{}", F.A_DEVICES: "{}", F.A_CONFIG: "{}",
                F.A_OFFSET: 0, F.A_DRIFT: 0.0, F.A_OFFSET_SOURCE: "",
                F.A_FINAL: "{}"}
        root.update(attrs)
        for k, v in root.items():
            f.attrs[k] = v
        # The state flag and the final summary are datasets/attrs that exist from the start:
        # SWMR forbids creating objects later.
        f.create_dataset(F.STATE, data=np.array([F.STATE_RECORDING], dtype=np.int8))
        f.create_dataset(F.SUMMARY, shape=(0,), maxshape=(None,), dtype=np.uint8, chunks=(4096,))
        f.create_dataset(F.EVENTS, shape=(0,), maxshape=(None,), dtype=F.EVENT_DTYPE,
                         chunks=(256,))
        ts = dict(shape=(0,), maxshape=(None,), dtype=np.int64, chunks=(4096,))
        if glove:
            g = f.create_group(F.GLOVE)
            for k, v in glove_attrs.items():
                g.attrs[k] = v
            c = max(1, int(cfg.glove_chunk))
            f.create_dataset(F.G_RAW, shape=(0, 24, 48), maxshape=(None, 24, 48), dtype=np.uint16,
                             chunks=(c, 24, 48), **_filters(cfg.glove_compression, cfg.glove_level))
            if glove_force:
                f.create_dataset(F.G_FORCE, shape=(0, 24, 48), maxshape=(None, 24, 48),
                                 dtype=np.float64, chunks=(c, 24, 48),
                                 **_filters("gzip", 4))
            f.create_dataset(F.G_SEQ, **ts)
            if glove_receive_times:
                f.create_dataset(F.G_TRECV, **ts)
            f.create_dataset(F.G_T, **ts)
        if camera_kind is not None:
            cg = f.create_group(F.CAMERA)
            cg.attrs[F.C_KIND] = camera_kind
            for k, v in camera_attrs.items():
                cg.attrs[k] = v
            if camera_kind == "depth":
                if depth_shape is None:
                    raise ValueError("a depth camera needs depth_shape")
                h, w = (int(x) for x in depth_shape)
                cg.attrs[F.C_INTRINSICS] = F.json_attr(intrinsics or {})
                cg.attrs["depth_unit"] = "mm"
                f.create_dataset(F.C_DEPTH, shape=(0, h, w), maxshape=(None, h, w),
                                 dtype=np.uint16, chunks=(1, h, w),
                                 **_filters(cfg.depth_compression, cfg.depth_level))
                if self.color is not None:
                    cg.attrs[F.C_COLOR_CODEC] = self.color["codec"]
                    cg.attrs[F.C_COLOR_INTRINSICS] = F.json_attr(self.color.get("intrinsics"))
                    cg.attrs[F.C_COLOR_DISTORTION] = F.json_attr(self.color.get("distortion"))
                    # already compressed images: no HDF5 filter
                    f.create_dataset(F.C_COLOR, shape=(0,), maxshape=(None,), dtype=np.uint8,
                                     chunks=(1 << 18,))
                    f.create_dataset(F.C_COLOR_END, **ts)
                    f.create_dataset(F.C_COLOR_T, **ts)
                    f.create_dataset(F.C_COLOR_TDEV, **ts)
            elif camera_kind == "points":
                cg.attrs["points_frame"] = points_frame
                f.create_dataset(F.C_POINTS, shape=(0, 3), maxshape=(None, 3),
                                 dtype=np.dtype(points_dtype), chunks=(32768, 3),
                                 **_filters(cfg.points_compression, 1, shuffle=True))
                f.create_dataset(F.C_POINTS_END, **ts)
            else:
                raise ValueError(f"camera_kind must be 'depth' or 'points', not {camera_kind!r}")
            f.create_dataset(F.C_SEQ, **ts)
            f.create_dataset(F.C_TDEV, **ts)
            f.create_dataset(F.C_T, **ts)

    # ---- appends ----------------------------------------------------------------------------
    @staticmethod
    def _append(ds, data) -> None:
        n = ds.shape[0]
        k = len(data)
        if k == 0:
            return
        ds.resize(n + k, axis=0)
        ds[n:n + k] = data

    def _d(self, name: str):
        ds = self._ds.get(name)
        if ds is None:
            ds = self._ds[name] = self.f[name]
        return ds

    def append_glove(self, raw: np.ndarray, t_host_ns: Sequence[int], seq: Sequence[int],
                     force: np.ndarray | None = None,
                     t_receive_ns: Sequence[int | None] | None = None) -> None:
        """t_receive_ns: raw receive times (None entries: unknown, stored as -1); stored when the
        file has ``glove/t_receive_ns`` (-1 for the whole batch when not given)."""
        raw = np.asarray(raw, dtype=np.uint16).reshape(-1, 24, 48)
        if not len(raw):
            return
        self._append(self._d(F.G_RAW), raw)
        if force is not None:
            self._append(self._d(F.G_FORCE), np.asarray(force, dtype=np.float64).reshape(-1, 24, 48))
        self._append(self._d(F.G_SEQ), np.asarray(seq, dtype=np.int64))
        if F.G_TRECV in self.f:
            tr = [-1] * len(raw) if t_receive_ns is None else \
                [-1 if x is None else int(x) for x in t_receive_ns]
            self._append(self._d(F.G_TRECV), np.asarray(tr, dtype=np.int64))
        self._append(self._d(F.G_T), np.asarray(t_host_ns, dtype=np.int64))   # commit marker last
        self.counts["glove"] += len(raw)
        self.bytes_written += raw.nbytes + 16 * len(raw)

    def append_depth(self, depth: np.ndarray, t_host_ns, t_device_ns, seq,
                     color: Sequence | None = None, color_t_host_ns=None,
                     color_t_device_ns=None) -> None:
        """color: per frame a (H', W', 3) uint8 BGR image or None (stored when the file records
        colour; encoded here, on the writer thread); its host/device times default to the
        frame's."""
        depth = np.asarray(depth, dtype=np.uint16)
        if depth.ndim == 2:
            depth = depth[None]
        if not len(depth):
            return
        self._append(self._d(F.C_DEPTH), depth)
        if self.color is not None:
            k = len(depth)
            imgs = list(color) if color is not None else [None] * k
            th = np.asarray(t_host_ns, dtype=np.int64).reshape(-1)
            td = np.asarray(t_device_ns, dtype=np.int64).reshape(-1)
            cth = th.copy() if color_t_host_ns is None else np.array(
                [th[i] if x is None else int(x) for i, x in enumerate(color_t_host_ns)], np.int64)
            ctd = td.copy() if color_t_device_ns is None else np.array(
                [td[i] if x is None else int(x) for i, x in enumerate(color_t_device_ns)], np.int64)
            blobs = [b"" if im is None else encode_color(im, self.color["codec"],
                                                         self.color["quality"]) for im in imgs]
            for i, im in enumerate(imgs):
                if im is None:
                    cth[i] = ctd[i] = -1
            ends = self._color_total + np.cumsum([len(b) for b in blobs], dtype=np.int64)
            data = np.frombuffer(b"".join(blobs), dtype=np.uint8)
            if len(data):
                self._append(self._d(F.C_COLOR), data)
            self._color_total = int(ends[-1])
            self._append(self._d(F.C_COLOR_END), ends)
            self._append(self._d(F.C_COLOR_T), cth)
            self._append(self._d(F.C_COLOR_TDEV), ctd)
            self.bytes_written += len(data)
        self._append_camera_times(t_host_ns, t_device_ns, seq)
        self.bytes_written += depth.nbytes

    def append_points(self, clouds: Sequence[np.ndarray], t_host_ns, t_device_ns, seq) -> None:
        if not len(clouds):
            return
        ds = self._d(F.C_POINTS)
        arrs = [np.asarray(c, dtype=ds.dtype).reshape(-1, 3) for c in clouds]
        ends = self._points_total + np.cumsum([len(a) for a in arrs], dtype=np.int64)
        self._append(ds, np.concatenate(arrs) if len(arrs) > 1 else arrs[0])
        self._points_total = int(ends[-1])
        self._append(self._d(F.C_POINTS_END), ends)
        self._append_camera_times(t_host_ns, t_device_ns, seq)
        self.bytes_written += sum(a.nbytes for a in arrs)

    def _append_camera_times(self, t_host_ns, t_device_ns, seq) -> None:
        self._append(self._d(F.C_SEQ), np.asarray(seq, dtype=np.int64).reshape(-1))
        self._append(self._d(F.C_TDEV), np.asarray(t_device_ns, dtype=np.int64).reshape(-1))
        t = np.asarray(t_host_ns, dtype=np.int64).reshape(-1)
        self._append(self._d(F.C_T), t)      # commit marker last
        self.counts["camera"] += len(t)

    def add_events(self, events: Sequence[tuple[int, str, str]]) -> None:
        if not events:
            return
        arr = np.zeros(len(events), dtype=F.EVENT_DTYPE)
        for i, (t, kind, detail) in enumerate(events):
            arr[i] = (int(t), str(kind).encode()[:16],
                      str(detail).encode("utf-8", "replace")[:240])
        self._append(self._d(F.EVENTS), arr)
        self.counts["events"] += len(arr)

    def flush(self) -> None:
        self.f.flush()

    # ---- close ---------------------------------------------------------------------------------
    def close(self, final: dict | None = None, devices: dict | None = None,
              final_name: str | Path | None = None, state: int = F.STATE_CLOSED) -> Path:
        """Finalise: write the summary into /summary (created before SWMR, so this works with
        readers holding the file open: the file is never reopened), set the state flag, close,
        fsync the file, then rename to ``final_name`` (atomic on one filesystem) and fsync the
        folder. Returns the final path."""
        if self._closed:
            return self.path
        if final is not None or devices is not None:
            F.write_summary(self.f, final, devices)
            self.f.flush()                      # the summary before the state flag
        self.f[F.STATE][0] = state
        self.f.flush()
        self._ds.clear()
        self.f.close()
        self._closed = True
        fsync_path(self.path)                   # the data on disk before the name says "done"
        out = self.path
        if final_name is not None and Path(final_name) != self.path:
            out = Path(final_name)
            if out.exists():
                raise FileExistsError(f"{out} appeared while recording; the session is kept at "
                                      f"{self.path}")
            os.replace(self.path, out)
            fsync_path(out.parent)
        self.path = out
        return out

    def abort(self) -> None:
        """Give up on the file after a write failure (disk full, I/O error) WITHOUT closing it.

        After a failed write the HDF5 library's cache is in an unknown state; closing would
        retry the failed writes (and h5py may crash in teardown). Leaving the file exactly as a
        killed process would (everything up to the last flush intact, SWMR ordering) is the
        state ``capture validate --repair`` is built and tested for. The handle is parked in
        ``_ABANDONED`` so garbage collection never closes it; a process that aborted a writer
        should leave with os._exit() (the CLI does).
        """
        if self._closed:
            return
        self._closed = True
        _ABANDONED.append((self.f, self._ds))


_ABANDONED: list = []


def encode_color(img: np.ndarray, codec: str = "jpeg", quality: int = 90) -> bytes:
    """A (H, W, 3) uint8 BGR image compressed with OpenCV (``jpeg`` or lossless ``png``)."""
    import cv2

    img = np.ascontiguousarray(img, dtype=np.uint8)
    if codec == "jpeg":
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    else:
        ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:
        raise ValueError(f"cannot encode a colour image of shape {img.shape} as {codec}")
    return buf.tobytes()


def free_bytes(path: str | Path) -> int:
    """Bytes that can still be written to ``path``: free space of its filesystem, capped by
    the process's file size limit (RLIMIT_FSIZE) minus the file's size."""
    p = Path(path)
    try:
        st = os.statvfs(p.parent if not p.exists() else p)
        room = st.f_bavail * st.f_frsize
    except OSError:
        room = 1 << 62
    try:
        import resource

        lim = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
        if lim != resource.RLIM_INFINITY:
            size = p.stat().st_size if p.exists() else 0
            room = min(room, lim - size)
    except (ImportError, OSError, ValueError):
        pass
    return int(room)


def fsync_path(d: Path) -> None:
    """fsync a file or directory by path (best effort: some filesystems refuse it)."""
    try:
        fd = os.open(d, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError:
        pass


def _os_reason(e: BaseException) -> str:
    s = str(e)
    if "errno = 13" in s or "Permission denied" in s or "ermission" in s:
        return "permission denied"
    if "errno = 2" in s or "No such file" in s:
        return "no such directory"
    if "errno = 28" in s or "No space" in s:
        return "no space left on device"
    return first_line(e)


def is_disk_full(e: BaseException) -> bool:
    """True for errors that mean the disk (or the file size limit) is full."""
    import errno

    if isinstance(e, OSError) and e.errno in (errno.ENOSPC, errno.EFBIG, errno.EDQUOT):
        return True
    s = str(e)
    return any(x in s for x in ("No space left", "File too large", "errno = 28", "errno = 27",
                                "Disk quota"))
