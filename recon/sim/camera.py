"""Virtual depth cameras (``oak`` stereo, ``photoneo`` structured light): ray casting, depth
noise, holes, flying pixels, dropouts, back-projection.

Frames: world = the simulator's world frame (metres; the object's rest centroid at the origin,
+z up). Camera frame as in drivers.camera.Intrinsics: x right, y down, z forward (metres).
``T_cw`` (4x4) maps world -> camera: p_c = R p_w + t.

Noise model (``CameraConfig``; presets ``camera_preset("oak" | "photoneo")``): disparity noise
sigma_d px, quantised to the sub-pixel step q (oak), gives depth noise sigma_z = z^2 sigma_d /
(f B), i.e. growing with z^2 (0.7 mm at 0.3 m for oak), plus a constant sigma_z0 (photoneo,
0.65 mm: the real HOT sample's object points lie 0.5 mm (median) off its GT mesh). Flying pixels
(oak) at depth jumps between two seen surfaces; occlusion shadows (both: the second camera or
the projector, B along +x, cannot see the point). Missing pixels also: where the surface is seen at a grazing
angle (|cos| below ``grazing_cos``, always dropped below half of it, with a linear ramp of
drop probability between), at depth discontinuities (a neighbour pixel > ``edge_jump`` m
further or nearer: stereo matching fails at occlusion edges; dropped with ``edge_drop``), and
i.i.d. speckle with ``speckle``. Only the hand and object are in the scene, so the back-projected
cloud is the unsegmented hand + object, as in HOT.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drivers.camera import Intrinsics


@dataclass(frozen=True)
class CameraConfig:
    """A depth camera model (``CAMERAS`` holds the presets; lengths in metres, pixels px).

    Stereo (``oak``): disparity d = f B / z with Gaussian disparity noise ``sigma_disparity_px``
    quantised to ``quantisation_px`` (sub-pixel steps), so the depth error grows with z^2;
    ``shadow``: pixels the second camera (B to the right) cannot see are holes (occlusion
    shadows at object boundaries and around thin fingers); ``flying``: the fraction of pixels at
    a depth jump between two surfaces that get a depth between them (flying pixels).
    Structured light (``photoneo``): a small depth noise ``sigma_z0_m`` plus the same z^2 term
    with a long baseline, projector shadows, no flying pixels. Both: drop-outs at grazing
    angles, at depth jumps (``edge_drop``) and i.i.d. (``speckle``).
    """

    width: int = 640
    height: int = 400
    fx: float = 440.0            # focal length (px) at an image fx_width px wide
    fx_width: int = 640          # OAK-D stereo pair at 640x400 (HFOV ~72 deg)
    baseline_m: float = 0.075
    sigma_disparity_px: float = 0.25
    grazing_cos: float = 0.26    # ~75 deg from the surface normal
    edge_jump: float = 0.01
    edge_drop: float = 0.6
    speckle: float = 0.01
    distance_m: tuple[float, float] = (0.25, 0.38)
    elevation_deg: tuple[float, float] = (5.0, 60.0)
    model: str = "oak"
    quantisation_px: float = 0.0     # disparity step (px); 0 = continuous
    sigma_z0_m: float = 0.0          # depth noise independent of z (m)
    flying: float = 0.0              # fraction of two-surface edge pixels that fly
    shadow: bool = False             # holes where the second camera/projector cannot see

    def __post_init__(self) -> None:
        if self.model not in CAMERAS_NAMES:
            raise ValueError(f"--camera must be one of {', '.join(CAMERAS_NAMES)}, got "
                             f"{self.model!r}")
        for k in ("sigma_disparity_px", "quantisation_px", "sigma_z0_m", "flying", "speckle",
                  "edge_drop"):
            if not getattr(self, k) >= 0:
                raise ValueError(f"camera {k} must be >= 0")


CAMERAS_NAMES = ("oak", "photoneo")


def camera_preset(name: str, width: int | None = None, height: int | None = None) -> CameraConfig:
    """The ``oak`` or ``photoneo`` model at its default resolution or at width x height (the
    field of view stays: the focal length scales with the width)."""
    if name not in CAMERAS_NAMES:
        raise ValueError(f"--camera must be one of {', '.join(CAMERAS_NAMES)}, got {name!r}")
    if name == "oak":
        # OAK-D (Pro) stereo at 640x400: 7.5 cm baseline, 1/8 px sub-pixel disparity (3
        # fractional bits), ~0.25 px matching noise; flying pixels and occlusion holes
        base = CameraConfig(model="oak", width=640, height=400, fx=440.0, baseline_m=0.075,
                            sigma_disparity_px=0.25, quantisation_px=0.125, flying=0.3,
                            shadow=True, edge_drop=0.5, speckle=0.02)
    else:
        # Photoneo PhoXi M (HOT's scanner) at 1032x772: structured light; 0.65 mm depth noise, as
        # the real sample's object points (median 0.5 mm off the GT mesh); projector shadows
        base = CameraConfig(model="photoneo", width=1032, height=772, fx=1150.0, fx_width=1032,
                            baseline_m=0.35, sigma_disparity_px=0.1, sigma_z0_m=6.5e-4,
                            quantisation_px=0.0, flying=0.0, shadow=True, edge_drop=0.2,
                            speckle=0.002, grazing_cos=0.17, distance_m=(0.45, 0.65))
    if width is None:
        return base
    from dataclasses import replace

    h = height if height is not None else base.height
    return replace(base, width=width, height=h)


@dataclass(frozen=True)
class VirtualCamera:
    intrinsics: Intrinsics
    T_cw: np.ndarray             # (4, 4) world -> camera, metres
    config: CameraConfig

    @property
    def T_wc(self) -> np.ndarray:
        """(4, 4) camera -> world."""
        R, t = self.T_cw[:3, :3], self.T_cw[:3, 3]
        out = np.eye(4)
        out[:3, :3] = R.T
        out[:3, 3] = -R.T @ t
        return out


def look_at(eye: np.ndarray, target: np.ndarray, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """World -> camera (4, 4) for a camera at ``eye`` looking at ``target`` (y down in image)."""
    z = target - eye
    z = z / np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-6:
        x = np.cross(z, [1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])          # rows: camera axes in world
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = -R @ eye
    return T


def random_camera(rng: np.random.Generator, target: np.ndarray, cfg: CameraConfig = CameraConfig(),
                  avoid_dir: np.ndarray | None = None) -> VirtualCamera:
    """A camera at a random viewpoint around ``target`` (world, m), with small intrinsic jitter.

    ``avoid_dir``: unit world direction the camera should not look from (e.g. behind the back of
    the hand, where the object is hidden): azimuths within 60 deg of it are re-drawn.
    """
    for _ in range(20):
        az = rng.uniform(0, 2 * np.pi)
        el = np.radians(rng.uniform(*cfg.elevation_deg))
        d = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        if avoid_dir is None or d @ avoid_dir < 0.5:
            break
    eye = target + rng.uniform(*cfg.distance_m) * d
    f = cfg.fx * cfg.width / cfg.fx_width * rng.uniform(0.98, 1.02)
    intr = Intrinsics(cfg.width, cfg.height, f, f, cfg.width / 2 + rng.normal(0, 2),
                      cfg.height / 2 + rng.normal(0, 2))
    return VirtualCamera(intr, look_at(eye, target), cfg)


def render_points(cam: VirtualCamera, meshes: list[tuple[np.ndarray, np.ndarray]],
                  rng: np.random.Generator, noise: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Ray-cast ``meshes`` [(V, 3) world m, (F, 3)] and back-project the noisy depth.

    Returns (points (N, 3) world metres, depth (H, W) float32 metres, 0 = missing).
    """
    import open3d as o3d

    K = cam.intrinsics
    H, W = K.height, K.width
    scene = o3d.t.geometry.RaycastingScene()
    for v, f in meshes:
        scene.add_triangles(o3d.core.Tensor(np.asarray(v, np.float32)),
                            o3d.core.Tensor(np.asarray(f, np.uint32)))
    dirs_c, dirs_w, rays = _rays(cam)
    T_wc = cam.T_wc
    # only the window of the meshes' projection: no ray outside it can hit (most of a 640 x 400
    # image misses, and casting and filtering all of it was most of the frame's memory
    # traffic); a hit's 4-neighbours lie inside it (one pixel of margin), so every per-pixel
    # step below gives what it gives on the whole image
    rows, cols = _ray_window(cam, [v for v, _ in meshes])
    dirs_c, dirs_w = dirs_c[rows, cols], dirs_w[rows, cols]
    win = rays.reshape(H, W, 6)[rows, cols]
    h, w = win.shape[:2]
    hit = scene.cast_rays(o3d.core.Tensor(np.ascontiguousarray(win.reshape(-1, 6))))
    z = hit["t_hit"].numpy().reshape(h, w).astype(np.float64)   # depth, since dir_c.z = 1
    valid = np.isfinite(z)
    z = np.where(valid, z, 0.0)
    if noise:
        # noise and dropouts are drawn for the hit pixels only (in row-major order)
        cfg = cam.config
        idx = np.flatnonzero(valid)
        nrm = hit["primitive_normals"].numpy().reshape(-1, 3)[idx]
        d_hit = dirs_w.reshape(-1, 3)[idx]
        cosang = np.abs((nrm * d_hit).sum(-1)) / np.linalg.norm(d_hit, axis=-1)
        p_drop = np.clip((cfg.grazing_cos - cosang) / max(0.5 * cfg.grazing_cos, 1e-12), 0.0, 1.0)
        zf = np.where(valid, z, 1e3)   # missing = far (finite: no inf - inf)
        zp = np.pad(zf, 1, mode="edge")
        jump = np.zeros((h, w), bool)
        for dy, dx in ((0, 1), (1, 0), (0, -1), (-1, 0)):
            nb = zp[1 + dy:1 + dy + h, 1 + dx:1 + dx + w]
            jump |= np.abs(nb - zf) > cfg.edge_jump
        u = rng.random((len(idx), 3))
        drop = (u[:, 0] < p_drop) | (jump.reshape(-1)[idx] & (u[:, 1] < cfg.edge_drop)) \
            | (u[:, 2] < cfg.speckle)
        zi = z.reshape(-1)[idx]
        n_d = rng.normal(size=len(idx))
        fB = K.fx * cfg.baseline_m
        if cfg.quantisation_px > 0:
            # stereo: noisy disparity quantised to the sub-pixel step, back to depth
            disp = fB / zi + n_d * cfg.sigma_disparity_px
            disp = np.maximum(np.round(disp / cfg.quantisation_px), 1.0) * cfg.quantisation_px
            zi_new = fB / disp
        else:
            zi_new = zi + n_d * zi ** 2 * cfg.sigma_disparity_px / fB
        if cfg.sigma_z0_m > 0:
            zi_new = zi_new + cfg.sigma_z0_m * rng.normal(size=len(idx))
        if cfg.flying > 0:
            # flying pixels: at a jump between two seen surfaces, a depth in between
            zn = _jump_neighbour(zf, valid, cfg.edge_jump).reshape(-1)[idx]
            fly = np.isfinite(zn) & (rng.random(len(idx)) < cfg.flying)
            t = rng.random(len(idx))
            zi_new = np.where(fly, zi_new + t * (np.nan_to_num(zn) - zi_new), zi_new)
            drop &= ~fly
        if cfg.shadow:
            drop |= _shadowed(scene, cam, dirs_c.reshape(-1, 3)[idx] * zi[:, None], o3d)
        zi = zi_new
        z = z.reshape(-1)
        z[idx] = zi
        z = z.reshape(h, w)
        v = valid.reshape(-1)
        v[idx[drop]] = False
        valid = v.reshape(h, w)
    z = np.where(valid, z, 0.0)
    pc = dirs_c[valid] * z[valid, None]
    pw = pc @ T_wc[:3, :3].T + T_wc[:3, 3]
    depth = np.zeros((H, W), np.float32)
    depth[rows, cols] = z
    return pw, depth


def _ray_window(cam: VirtualCamera, vertices: list[np.ndarray]) -> tuple[slice, slice]:
    """The pixel rows and columns whose rays can hit a triangle of these vertices (world, m):
    their projection's bounding box with a pixel of margin (a triangle in front of the camera
    projects inside its vertices' box); the whole image when a vertex is not in front."""
    K = cam.intrinsics
    H, W = K.height, K.width
    v = np.concatenate([np.asarray(x, np.float64).reshape(-1, 3) for x in vertices])
    v = v @ cam.T_cw[:3, :3].T + cam.T_cw[:3, 3]
    if len(v) == 0 or not np.all(v[:, 2] > 1e-6):
        return slice(0, H), slice(0, W)
    u = K.fx * v[:, 0] / v[:, 2] + K.cx       # pixel (r, c) has its ray through c + 0.5, r + 0.5
    w = K.fy * v[:, 1] / v[:, 2] + K.cy
    c0 = int(np.clip(np.floor(u.min() - 0.5) - 1, 0, W))
    c1 = int(np.clip(np.ceil(u.max() - 0.5) + 2, c0, W))
    r0 = int(np.clip(np.floor(w.min() - 0.5) - 1, 0, H))
    r1 = int(np.clip(np.ceil(w.max() - 0.5) + 2, r0, H))
    return slice(r0, r1), slice(c0, c1)


def _jump_neighbour(zf: np.ndarray, valid: np.ndarray, jump: float) -> np.ndarray:
    """(H, W) depth of the 4-neighbour across the largest depth jump (> ``jump`` m) to another
    seen surface, NaN where there is none."""
    H, W = zf.shape
    zp = np.pad(zf, 1, mode="edge")
    vp = np.pad(valid, 1, mode="constant")
    best = np.full((H, W), np.nan)
    size = np.zeros((H, W))
    for dy, dx in ((0, 1), (1, 0), (0, -1), (-1, 0)):
        nb = zp[1 + dy:1 + dy + H, 1 + dx:1 + dx + W]
        ok = vp[1 + dy:1 + dy + H, 1 + dx:1 + dx + W] & valid
        d = np.abs(nb - zf)
        take = ok & (d > jump) & (d > size)
        best = np.where(take, nb, best)
        size = np.where(take, d, size)
    return best


def _shadowed(scene, cam: VirtualCamera, p_cam: np.ndarray, o3d) -> np.ndarray:
    """(N,) True where the camera-frame points ``p_cam`` (m) are hidden from the second
    viewpoint (the stereo pair's other camera, or the projector) ``baseline_m`` along +x:
    the occlusion shadows of stereo and structured light."""
    T_wc = cam.T_wc
    pw = p_cam @ T_wc[:3, :3].T + T_wc[:3, 3]
    eye2 = T_wc[:3, :3] @ np.array([cam.config.baseline_m, 0.0, 0.0]) + T_wc[:3, 3]
    d = pw - eye2
    dist = np.linalg.norm(d, axis=1)
    rays = np.concatenate([np.broadcast_to(eye2, d.shape), d / dist[:, None]], 1)
    t = scene.cast_rays(o3d.core.Tensor(rays.astype(np.float32)))["t_hit"].numpy()
    return t < dist - 1e-3 * np.maximum(dist, 0.1)     # something nearer on the way


def _rays(cam: VirtualCamera):
    """Per-pixel ray directions (camera and world frame, z_cam = 1; (H, W, 3)) and the rays
    (H * W, 6) float32, computed once per camera (cached on the instance)."""
    cache = cam.__dict__.get("_rays")
    if cache is None:
        K = cam.intrinsics
        uu, vv = np.meshgrid(np.arange(K.width) + 0.5, np.arange(K.height) + 0.5)
        dirs_c = np.stack([(uu - K.cx) / K.fx, (vv - K.cy) / K.fy, np.ones_like(uu)], -1)
        T_wc = cam.T_wc
        dirs_w = dirs_c @ T_wc[:3, :3].T
        origin = np.broadcast_to(T_wc[:3, 3], dirs_w.shape)
        rays = np.concatenate([origin, dirs_w], -1).reshape(-1, 6).astype(np.float32)
        cache = (dirs_c, dirs_w, rays)
        object.__setattr__(cam, "_rays", cache)
    return cache


def depth_sigma(cam: VirtualCamera, z: np.ndarray) -> np.ndarray:
    """Depth noise standard deviation (m) of the noise model at depth z (m): disparity noise
    and quantisation (step q: q / sqrt(12)) through z^2 / (f B), and the constant term."""
    cfg = cam.config
    sd = np.hypot(cfg.sigma_disparity_px, cfg.quantisation_px / np.sqrt(12.0))
    return np.hypot(np.asarray(z) ** 2 * sd / (cam.intrinsics.fx * cfg.baseline_m), cfg.sigma_z0_m)
