"""Camera extrinsics as one procedure: a camera, a board image or a point cloud -> the
camera -> world transform (``calib.extrinsics``), written as an extrinsics file.

Storing the result in a session (``--write S.h5``) and storing an existing file
(``from_file``) are session writes: ``sessions.calibrate.run_extrinsics`` does those and calls
``run_extrinsics`` here for the rest.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Literal, Sequence

import numpy as np

from drivers import sources as _sources
from drivers.errors import first_line

from .devices import open_camera
from .extrinsics import (BoardSpec, ExtrinsicsError, board_extrinsics, capture_extrinsics,
                         plane_extrinsics)
from .files import Extrinsics
from .jobs import check_positive, check_writable

DEFAULT_BOARD = "charuco:5x7:0.04:0.03:DICT_5X5_100"
POINTS_SUFFIXES = (".npy", ".npz")
EXTRINSICS_SUFFIXES = (".json",)


def parse_intrinsics(value: str | Sequence[float]) -> np.ndarray:
    """'fx,fy,cx,cy' (pixels) or four numbers -> the 3x3 camera matrix K."""
    try:
        parts = value.split(",") if isinstance(value, str) else list(value)
        fx, fy, cx, cy = (float(v) for v in parts)
    except (TypeError, ValueError):
        raise ExtrinsicsError(f"bad --intrinsics {value!r}: use fx,fy,cx,cy") from None
    return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])


@dataclass
class ExtrinsicsJob:
    """Where the extrinsics come from and where they go.

    Exactly one input: camera (a camera spec: oak[:ID] | replay:PATH | synthetic; ``frames``
    frames are read), image (a board image, with ``intrinsics`` fx,fy,cx,cy in pixels), points
    (.npy/.npz (N, 3) metres, camera frame: table-plane fit) or from_file (an existing
    extrinsics file, to store in ``write``). method: 'board' (``board`` spec), 'plane' (RANSAC
    inlier distance ``plane_threshold_m``) or 'auto' (board when a colour image comes).
    out: extrinsics file to write; write: a finished session to store them in.
    camera_settings: config fields for the camera (``drivers.oak.OakConfig`` fields for an OAK:
    the ``--oak-*`` options); with ``method='board'`` an OAK streams colour unless they say
    ``color=False`` (the board is found in the colour image, with the colour camera's own
    intrinsics and distortion)."""

    camera: str | None = None
    image: str | None = None
    intrinsics: str | Sequence[float] | None = None
    points: str | None = None
    from_file: str | None = None
    board: BoardSpec | str = DEFAULT_BOARD
    method: Literal["auto", "board", "plane"] = "auto"
    frames: int = 5
    plane_threshold_m: float = 0.005
    out: str | None = None
    write: str | None = None
    camera_settings: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.camera_settings = dict(self.camera_settings or {})
        if self.camera_settings:
            if not self.camera:
                raise ExtrinsicsError("camera settings need a camera (--camera SPEC)")
            from drivers.oak import oak_settings_for

            try:
                oak_settings_for(self.camera, self.camera_settings)
            except ValueError as e:
                raise ExtrinsicsError(str(e)) from None
        given = [x for x in (self.camera, self.image, self.points, self.from_file) if x]
        if len(given) != 1:
            raise ExtrinsicsError("give exactly one of --camera SPEC, --image FILE, --points FILE "
                                  "or --from-file FILE")
        if self.method not in ("auto", "board", "plane"):
            raise ExtrinsicsError(f"--method must be auto, board or plane, not {self.method!r}")
        if self.from_file:
            if not self.write:
                raise ExtrinsicsError("--from-file stores an existing extrinsics file: "
                                      "give --write S.h5")
            if self.out:
                raise ExtrinsicsError("--from-file writes no extrinsics file: drop --out")
            return
        if self.out is not None:
            check_writable(self.out, inputs=(self.image, self.points, self.write))
        if isinstance(self.board, str) and (self.method != "plane" or self.image):
            self.board = BoardSpec.parse(self.board)
        if self.image:
            if self.intrinsics is None:
                raise ExtrinsicsError("--image needs --intrinsics fx,fy,cx,cy")
            parse_intrinsics(self.intrinsics)
        if self.camera and int(self.frames) < 1:
            raise ExtrinsicsError("--frames must be >= 1")
        self.frames = int(self.frames)
        self.plane_threshold_m = check_positive(self.plane_threshold_m, "--plane-threshold")

    @classmethod
    def for_input(cls, text: str, **kw) -> "ExtrinsicsJob":
        """A job for one input named by a single string (the GUI's field): an existing file is
        points (.npy/.npz), an extrinsics file to store (.json) or a board image (any other
        file); anything else is a camera spec."""
        text = (text or "").strip()
        if not text:
            raise ExtrinsicsError("give a camera spec (oak, replay:PATH, synthetic) or a file")
        if os.path.isfile(text):
            suffix = os.path.splitext(text)[1].lower()
            key = ("points" if suffix in POINTS_SUFFIXES else
                   "from_file" if suffix in EXTRINSICS_SUFFIXES else "image")
        else:
            key = "camera"
        return cls(**{key: text}, **kw)

    def camera_config(self) -> dict:
        """The settings the camera is opened with: ``camera_settings``, plus colour on for an
        OAK when the board method needs a colour image."""
        from drivers.oak import is_oak_spec

        settings = dict(self.camera_settings)
        if self.method == "board" and is_oak_spec(self.camera):
            settings.setdefault("color", True)
        return settings

    @property
    def source(self) -> str:
        """The input, recorded as the extrinsics' ``source``."""
        return os.fspath(self.camera or self.image or self.points or self.from_file)


_NPY_MAGIC, _ZIP_MAGIC = b"\x93NUMPY", b"PK"     # .npz: a zip (local header or empty)


def _read_points(path: str) -> np.ndarray:
    """An (N, 3) point cloud from a .npy or .npz file (the array ``points``, else the first), or
    one clear ExtrinsicsError: never numpy's pickle message, never a traceback."""
    from drivers.fileio import known_format

    what = f"point cloud {path}"
    if not os.path.exists(path):
        raise ExtrinsicsError(f"cannot read {what}: no such file")
    if os.path.isdir(path):
        raise ExtrinsicsError(f"cannot read {what}: it is a directory")
    try:
        with open(path, "rb") as f:
            head = f.read(64)
    except OSError as e:
        raise ExtrinsicsError(f"cannot read {what}: {e.strerror or first_line(e)}") from None
    if not head.startswith((_NPY_MAGIC, _ZIP_MAGIC)):
        kind = known_format(head) if head else "empty"
        raise ExtrinsicsError(f"{path} is {kind or 'not a NumPy file'}: expected an (N, 3) "
                              "array of points in a .npy or .npz file")
    loaded = None
    try:
        loaded = np.load(path, allow_pickle=False)
        pts = _points_array(loaded, path)
    except ExtrinsicsError:
        raise
    except ValueError as e:
        if "pickle" in str(e):
            raise ExtrinsicsError(f"{path} holds Python objects (pickled data), not an (N, 3) "
                                  "array of numbers: refusing to load it") from None
        raise ExtrinsicsError(f"cannot read {what}: damaged or not a NumPy array "
                              f"({first_line(e)})") from None
    except Exception as e:   # zipfile.BadZipFile, EOFError, OSError from a truncated file
        raise ExtrinsicsError(f"cannot read {what}: damaged or not a NumPy array "
                              f"({first_line(e)})") from None
    finally:
        if hasattr(loaded, "close"):     # an NpzFile holds the file open
            loaded.close()
    return pts


def _points_array(loaded, path: str) -> np.ndarray:
    if hasattr(loaded, "files"):
        if not loaded.files:
            raise ExtrinsicsError(f"{path} holds no arrays: expected an (N, 3) array of points")
        name = "points" if "points" in loaded.files else loaded.files[0]
        try:
            pts = loaded[name]
        except ValueError as e:
            if "pickle" in str(e):
                raise ExtrinsicsError(f"{path}: array {name!r} holds Python objects (pickled "
                                      "data), not numbers: refusing to load it") from None
            raise
    else:
        pts = loaded
    if pts.dtype.kind not in "biuf":
        raise ExtrinsicsError(f"{path}: expected an (N, 3) array of numbers, got dtype "
                              f"{pts.dtype}")
    pts = np.asarray(pts, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ExtrinsicsError(f"{path}: expected an (N, 3) array of points, got shape "
                              f"{pts.shape}")
    if pts.shape[0] == 0:
        raise ExtrinsicsError(f"{path}: the point cloud is empty")
    return pts


class _opencv_quiet:
    """``with _opencv_quiet():`` silences OpenCV's own log (the ``[ WARN:0@...]`` lines its
    decoders print on stderr for a missing or damaged image) and restores the level after; the
    caller reports the failure in one line itself."""

    def __enter__(self):
        import cv2.utils.logging as cvlog

        self._log = cvlog
        self._old = cvlog.getLogLevel()
        cvlog.setLogLevel(cvlog.LOG_LEVEL_SILENT)
        return self

    def __exit__(self, *exc) -> None:
        self._log.setLogLevel(self._old)


def _read_image(path: str) -> np.ndarray:
    """A board image as grayscale, or one clear ExtrinsicsError (OpenCV's log silenced)."""
    import cv2

    if not os.path.exists(path):
        raise ExtrinsicsError(f"cannot read image {path}: no such file")
    if os.path.isdir(path):
        raise ExtrinsicsError(f"cannot read image {path}: it is a directory")
    if not os.access(path, os.R_OK):
        raise ExtrinsicsError(f"cannot read image {path}: permission denied")
    with _opencv_quiet():
        img = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise ExtrinsicsError(f"cannot read image {path}: not an image OpenCV can decode "
                              "(damaged, or an unsupported format)")
    return img


def run_extrinsics(job: ExtrinsicsJob, camera_opener=None) -> Extrinsics:
    """Estimate the extrinsics of a camera / image / points job and write ``job.out``.

    ``camera_opener(spec, **kw)`` builds the camera from its spec (default: the drivers' table;
    ``sessions.calibrate`` passes the session-aware one)."""
    if job.from_file:
        raise ExtrinsicsError("--from-file stores a file in a session: "
                              "sessions.calibrate.run_extrinsics does that")
    board = job.board if isinstance(job.board, BoardSpec) else None
    if job.image:
        img = _read_image(job.image)
        ext = board_extrinsics(img, board, parse_intrinsics(job.intrinsics), source=job.source)
    elif job.points:
        ext = plane_extrinsics(_read_points(job.points), job.plane_threshold_m, source=job.source)
    else:
        base = _sources.open_camera if camera_opener is None else camera_opener
        settings = job.camera_config()

        def opener(spec, **kw):
            return base(spec, **kw, **settings)

        cam = open_camera(job.camera, job.frames, opener=opener)
        if cam is None:
            raise ExtrinsicsError("--camera none: nothing to calibrate")
        ext = capture_extrinsics(cam, method=job.method, board=board, frames=job.frames,
                                 plane_threshold=job.plane_threshold_m, source=job.source)
    if job.out:
        ext.save(job.out)
    return ext
