"""Camera -> world (table) extrinsics, from a calibration board image (ChArUco or checkerboard,
OpenCV) or from a RANSAC plane fit of the table in the point cloud (Open3D).

Frames (metres): camera x right, y down, z forward (drivers.camera). World: z up (out of the
table, towards the camera), table plane z = 0.
- board methods: the board lies on the table; world = the board frame turned 180 deg about its
  x axis (OpenCV's board frame has z into the board), so world x runs along the board's first
  axis, y against its second. Origin: OpenCV's board origin - the board's outer corner for
  ChArUco, the first inner corner for a checkerboard.
- table-plane method: a plane fixes only the height and tilt; by convention the origin is where
  the camera's optical axis meets the table (the foot of the camera's perpendicular when the
  axis is nearly parallel to it) and world x is the camera's x axis projected onto the table.
Heavy libraries (cv2, open3d) are imported inside the functions.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from drivers.camera import DepthFrame, PointFrame
from drivers.errors import CalibrationError, EndOfStream
from drivers.pointcloud import depth_to_points

from .files import Extrinsics


class ExtrinsicsError(CalibrationError):
    """No board found, no table plane, or an unusable capture."""


# ---- boards ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class BoardSpec:
    """kind 'charuco': squares_x x squares_y squares of ``square_m`` with ArUco markers of
    ``marker_m`` from ``dictionary``; kind 'checkerboard': squares_x x squares_y *inner*
    corners, ``square_m`` apart."""

    kind: str = "charuco"
    squares_x: int = 5
    squares_y: int = 7
    square_m: float = 0.04
    marker_m: float = 0.03
    dictionary: str = "DICT_5X5_100"

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def parse(cls, text: str) -> "BoardSpec":
        """'charuco:5x7:0.04:0.03[:DICT_5X5_100]' or 'checkerboard:9x6:0.025'."""
        parts = text.split(":")
        try:
            kind = parts[0]
            sx, sy = (int(v) for v in parts[1].lower().split("x"))
            if kind == "charuco":
                spec = cls("charuco", sx, sy, float(parts[2]), float(parts[3]),
                           parts[4] if len(parts) > 4 else "DICT_5X5_100")
            elif kind == "checkerboard":
                spec = cls("checkerboard", sx, sy, float(parts[2]), 0.0, "")
            else:
                raise ValueError(kind)
        except (IndexError, ValueError):
            raise ExtrinsicsError(f"bad board {text!r}: use charuco:SXxSY:SQUARE_M:MARKER_M[:DICT] "
                                  "or checkerboard:NXxNY:SQUARE_M") from None
        spec.validate()
        return spec

    def validate(self) -> None:
        if self.squares_x < 2 or self.squares_y < 2 or not self.square_m > 0:
            raise ExtrinsicsError("board: need at least 2x2 squares and a square size > 0")
        if self.kind == "charuco":
            if not 0 < self.marker_m < self.square_m:
                raise ExtrinsicsError("board: marker size must be > 0 and below the square size")
            import cv2

            if not hasattr(cv2.aruco, self.dictionary):
                raise ExtrinsicsError(f"board: unknown ArUco dictionary {self.dictionary!r}")

    def charuco(self):
        import cv2

        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard((self.squares_x, self.squares_y), self.square_m,
                                      self.marker_m, d)

    def render(self, px_per_m: float, margin_px: int = 0) -> np.ndarray:
        """Board image (grey uint8), ``px_per_m`` pixels per metre (for printing and tests)."""
        if self.kind == "charuco":
            w = int(round(self.squares_x * self.square_m * px_per_m))
            h = int(round(self.squares_y * self.square_m * px_per_m))
            return self.charuco().generateImage((w + 2 * margin_px, h + 2 * margin_px),
                                                marginSize=margin_px)
        n = (self.squares_x + 1, self.squares_y + 1)
        sq = int(round(self.square_m * px_per_m))
        img = np.full((n[1] * sq + 2 * margin_px, n[0] * sq + 2 * margin_px), 255, np.uint8)
        for j in range(n[1]):
            for i in range(n[0]):
                if (i + j) % 2 == 0:
                    y0, x0 = margin_px + j * sq, margin_px + i * sq
                    img[y0:y0 + sq, x0:x0 + sq] = 0
        return img


_FLIP = np.diag([1.0, -1.0, -1.0, 1.0])
"""World from OpenCV board frame: 180 deg about x, so z points out of the table."""


def _as_gray(image: np.ndarray) -> np.ndarray:
    import cv2

    img = np.asarray(image)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    if img.dtype != np.uint8:
        img = cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    return img


def detect_board(image: np.ndarray, board: BoardSpec) -> tuple[np.ndarray, np.ndarray]:
    """Board corners in an image -> (object points (N, 3) board frame m, image points (N, 2) px).
    Raises ExtrinsicsError when no board (or too few corners) is found."""
    import cv2

    gray = _as_gray(image)
    if board.kind == "charuco":
        cb = board.charuco()
        det = cv2.aruco.CharucoDetector(cb)
        corners, ids, _, marker_ids = det.detectBoard(gray)
        if corners is None or ids is None or len(ids) < 6:
            n = 0 if ids is None else len(ids)
            nm = 0 if marker_ids is None else len(marker_ids)
            raise ExtrinsicsError(f"no ChArUco board found ({nm} markers, {n} corners; need 6 "
                                  "corners): check the board spec and that it is in view")
        obj, img = cb.matchImagePoints(corners, ids)
        obj, img = obj.reshape(-1, 3), img.reshape(-1, 2)
        if cb.checkCharucoCornersCollinear(ids):
            raise ExtrinsicsError("the ChArUco corners found are collinear: show more of the board")
        return obj.astype(np.float64), img.astype(np.float64)
    size = (board.squares_x, board.squares_y)
    ok, corners = cv2.findChessboardCorners(gray, size, cv2.CALIB_CB_ADAPTIVE_THRESH
                                            | cv2.CALIB_CB_NORMALIZE_IMAGE)
    if not ok:
        raise ExtrinsicsError(f"no {size[0]}x{size[1]} checkerboard found in the image")
    corners = cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1),
                               (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4))
    gx, gy = np.meshgrid(np.arange(size[0]), np.arange(size[1]))
    obj = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], 1) * board.square_m
    return obj, corners.reshape(-1, 2).astype(np.float64)


def board_extrinsics(image: np.ndarray, board: BoardSpec, K: np.ndarray,
                     dist: np.ndarray | None = None, source: str = "") -> Extrinsics:
    """camera -> world from one image of a board lying on the table. K: 3x3 intrinsics (px)."""
    import cv2

    obj, img = detect_board(image, board)
    K = np.asarray(K, dtype=np.float64)
    dist = np.zeros(5) if dist is None else np.asarray(dist, dtype=np.float64)
    ok, rvec, tvec = cv2.solvePnP(obj, img, K, dist, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        ok, rvec, tvec = cv2.solvePnP(obj, img, K, dist, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        raise ExtrinsicsError("board pose could not be solved (solvePnP failed)")
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, dist, rvec, tvec)
    proj, _ = cv2.projectPoints(obj, rvec, tvec, K, dist)
    err = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img) ** 2, axis=1))))
    R, _ = cv2.Rodrigues(rvec)
    T_cam_board = np.eye(4)
    T_cam_board[:3, :3], T_cam_board[:3, 3] = R, tvec.ravel()
    T_world_cam = _FLIP @ np.linalg.inv(T_cam_board)
    T_world_cam[3] = [0, 0, 0, 1]
    T_world_cam[:3, :3] = _orthonormal(T_world_cam[:3, :3])
    return Extrinsics(T_world_cam, board.kind,
                      {"reprojection_px": err, "corners": int(len(obj))},
                      {"K": K.tolist(), "dist": dist.tolist()}, board.to_dict(), source=source)


def _orthonormal(R: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(R)
    Rn = u @ vt
    if np.linalg.det(Rn) < 0:
        u[:, -1] *= -1
        Rn = u @ vt
    return Rn


# ---- table plane --------------------------------------------------------------------------------
def fit_plane_ransac(points: np.ndarray, distance_threshold: float = 0.005,
                     iterations: int = 500, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Largest plane in a cloud (N, 3) m -> (unit normal n, offset d with n.p + d = 0, inlier
    mask). Open3D RANSAC, then a least-squares refit on the inliers."""
    import open3d as o3d

    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(axis=1)]
    if len(pts) < 100:
        raise ExtrinsicsError(f"table-plane fit needs at least 100 points, got {len(pts)}")
    o3d.utility.random.seed(seed)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    model, idx = pc.segment_plane(distance_threshold=distance_threshold, ransac_n=3,
                                  num_iterations=iterations)
    inl = np.zeros(len(pts), dtype=bool)
    inl[np.asarray(idx, dtype=np.int64)] = True
    if inl.sum() < max(100, 0.2 * len(pts)):
        raise ExtrinsicsError(f"no table plane found: the best plane holds {int(inl.sum())} of "
                              f"{len(pts)} points (< 20 %)")
    P = pts[inl]
    c = P.mean(axis=0)
    _, _, vt = np.linalg.svd(P - c, full_matrices=False)
    n = vt[-1]
    if np.dot(n, model[:3]) < 0:
        n = -n
    # Refit inliers against the refined plane once (RANSAC's band is crude).
    d = -float(n @ c)
    inl2 = np.zeros_like(inl)
    dist_all = np.abs(pts @ n + d)
    inl2[dist_all < distance_threshold] = True
    P = pts[inl2]
    c = P.mean(axis=0)
    _, _, vt = np.linalg.svd(P - c, full_matrices=False)
    n = vt[-1] if np.dot(vt[-1], n) > 0 else -vt[-1]
    return np.r_[n, -float(n @ c)], inl2


def plane_extrinsics(points: np.ndarray, distance_threshold: float = 0.005,
                     source: str = "") -> Extrinsics:
    """camera -> world from the table plane in a camera-frame point cloud (N, 3) m."""
    plane, inl = fit_plane_ransac(points, distance_threshold)
    n, d = plane[:3], plane[3]
    if d < 0:                     # orient the normal towards the camera (the origin)
        n, d = -n, -d
    if d < 1e-3:
        raise ExtrinsicsError("the fitted plane passes through the camera: not a table")
    z = n
    axis = np.array([0.0, 0.0, 1.0])
    if abs(z @ axis) > 0.2:       # optical axis meets the table
        origin = axis * (-d / (z @ axis))
    else:
        origin = -d * z
    x = np.array([1.0, 0.0, 0.0]) - z * z[0]
    if np.linalg.norm(x) < 1e-6:
        x = np.array([0.0, 1.0, 0.0]) - z * z[1]
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])        # rows: world axes in camera coordinates
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, -R @ origin
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(axis=1)]
    rms = float(np.sqrt(np.mean((pts[inl] @ n + d) ** 2)))
    return Extrinsics(T, "table-plane",
                      {"plane_rms_m": rms, "inliers": int(inl.sum()), "points": int(len(pts)),
                       "camera_height_m": float(d)}, source=source,
                      meta={"plane_camera": [float(v) for v in np.r_[n, d]]})


def colour_camera_model(frame: DepthFrame) -> tuple[np.ndarray, np.ndarray | None]:
    """(K, distortion) of a frame's colour image: the colour camera's own when the frame has
    them, else the depth intrinsics resampled to the colour size (colour registered to depth)
    and no distortion."""
    h, w = frame.color.shape[:2]
    ci = getattr(frame, "color_intrinsics", None)
    if ci is not None:
        K = ci.matrix if (ci.width, ci.height) == (w, h) else ci.scaled(w, h).matrix
        dist = getattr(frame, "color_distortion", None)
        return K, None if dist is None else np.asarray(dist, dtype=np.float64)
    return frame.intrinsics.scaled(w, h).matrix, None


def capture_extrinsics(camera, method: str = "auto", board: BoardSpec | None = None,
                       frames: int = 5, plane_threshold: float = 0.005, source: str = "",
                       timeout_s: float = 5.0) -> Extrinsics:
    """Extrinsics from a camera device (drivers.sources.open_camera; not yet started).

    method 'board' needs colour frames (DepthFrame.color) and uses the colour camera's own
    intrinsics and distortion (``color_intrinsics`` / ``color_distortion``); a source without
    them (a replay of colour registered to the depth image) gets the depth intrinsics
    resampled to the colour size, without distortion; 'plane' fits the table in the
    depth/points of ``frames`` frames; 'auto' uses
    the board when a colour image comes, else the plane. The camera is closed afterwards."""
    if method not in ("auto", "board", "plane"):
        raise ValueError(f"method must be auto, board or plane, not {method!r}")
    got = []
    camera.start()
    try:
        while len(got) < frames:
            try:
                got.append(camera.read(timeout=timeout_s))
            except EndOfStream:
                break
            except TimeoutError:
                if got:
                    break
                raise ExtrinsicsError(f"no camera frame within {timeout_s:.0f} s") from None
    finally:
        camera.close()
    if not got:
        raise ExtrinsicsError("the camera delivered no frame")
    info = camera.describe() if hasattr(camera, "describe") else {}
    colour = [f for f in got if isinstance(f, DepthFrame) and f.color is not None]
    if method == "board" or (method == "auto" and colour):
        if not colour:
            raise ExtrinsicsError("this camera gives no colour image for a board: use --method plane")
        spec = board or BoardSpec()
        last = None
        for f in colour:
            K, dist = colour_camera_model(f)
            try:
                ext = board_extrinsics(f.color, spec, K, dist, source=source)
                ext.camera = info
                return ext
            except ExtrinsicsError as e:
                last = e
        raise last
    clouds = []
    for f in got:
        if isinstance(f, DepthFrame):
            clouds.append(np.asarray(depth_to_points(f.depth, f.intrinsics), dtype=np.float64))
        elif isinstance(f, PointFrame):
            if f.frame != "camera":
                raise ExtrinsicsError(f"the camera's points are in the {f.frame!r} frame, not the "
                                      "camera's: no camera -> world transform to estimate")
            clouds.append(np.asarray(f.points, dtype=np.float64))
    pts = np.concatenate(clouds) if clouds else np.zeros((0, 3))
    if len(pts) > 200000:
        pts = pts[np.random.default_rng(0).choice(len(pts), 200000, replace=False)]
    ext = plane_extrinsics(pts, plane_threshold, source=source)
    ext.camera = info
    ext.meta["frames"] = len(got)
    return ext


def pose_error(T_est: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    """(translation error m, rotation error deg) between two 4x4 transforms."""
    dT = np.linalg.inv(T_true) @ T_est
    ang = np.degrees(np.arccos(np.clip((np.trace(dT[:3, :3]) - 1) / 2, -1, 1)))
    return float(np.linalg.norm(T_est[:3, 3] - T_true[:3, 3])), float(ang)


def plane_error(T_est: np.ndarray, n_true: np.ndarray, d_true: float) -> tuple[float, float]:
    """Table plane implied by an extrinsics vs a camera-frame plane n.p + d = 0 (n towards the
    camera): (camera-height error m, normal angle error deg)."""
    T_cw = np.linalg.inv(T_est)
    n_est = T_cw[:3, :3] @ np.array([0.0, 0.0, 1.0])     # world z in camera coordinates
    o_est = T_cw[:3, 3]
    d_est = -float(n_est @ o_est)
    n_true = np.asarray(n_true, float) / np.linalg.norm(n_true)
    ang = np.degrees(np.arccos(np.clip(n_est @ n_true, -1, 1)))
    return abs(d_est - d_true), float(ang)
