"""What a recording stores about itself: root attributes, the calibration snapshot, the camera
layout taken from its first frame, and the opening events.

Pure assembly: nothing here touches a device's stream or the file; the writer loop passes the
results to ``SessionWriter``. The keys and texts are the session format's
(docs/session-format.md) and do not change.
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass, is_dataclass

import numpy as np

from drivers.camera import DepthFrame
from drivers.glove_convert import default_calibration

from . import format as F
from .record_types import RecorderConfig


@dataclass(frozen=True)
class CameraLayout:
    """The camera dataset layout, from the camera's first frame (kind None: no camera frame,
    the camera is not recorded). shape: (height, width) px for depth; intrinsics as a dict."""

    kind: str | None = None           # depth | points | None
    shape: tuple[int, int] | None = None
    intrinsics: dict | None = None
    points_frame: str = "camera"
    color: dict | None = None         # colour recorded (the first frame has one): SessionWriter's

    @classmethod
    def of(cls, first_frame) -> "CameraLayout":
        if first_frame is None:
            return cls()
        if isinstance(first_frame, DepthFrame):
            return cls("depth", tuple(first_frame.depth.shape[:2]),
                       first_frame.intrinsics.to_dict(), color=color_layout(first_frame))
        return cls("points", points_frame=str(getattr(first_frame, "frame", "camera")))


def color_layout(frame) -> dict | None:
    """The colour settings for SessionWriter from a depth frame that carries ``color`` (its own
    intrinsics and distortion when the driver gives them), or None (no colour)."""
    if getattr(frame, "color", None) is None:
        return None
    ci = getattr(frame, "color_intrinsics", None)
    cd = getattr(frame, "color_distortion", None)
    return {"codec": "jpeg", "quality": 90,
            "intrinsics": None if ci is None else ci.to_dict(),
            "distortion": None if cd is None else [float(x) for x in np.ravel(cd)]}


def describe(dev) -> dict:
    """A device's ``describe()``, or its kind and the error when describing fails."""
    try:
        return dict(dev.describe())
    except Exception as e:
        return {"kind": getattr(dev, "kind", "?"), "describe_error": str(e)}


def _asdict(x):
    if x is None:
        return None
    if is_dataclass(x):
        return asdict(x)
    return dict(x) if isinstance(x, dict) else repr(x)


def config_doc(cfg: RecorderConfig, device_configs: dict, devices: dict) -> dict:
    """The ``config`` attribute: the recorder's settings, the configs the caller passed, and the
    config dataclass of any recorded device the caller did not name."""
    config = {"recorder": asdict(cfg), **{k: _asdict(v) for k, v in device_configs.items()}}
    for name, dev in devices.items():
        if name not in config and is_dataclass(getattr(dev, "config", None)):
            config[name] = asdict(dev.config)
    return config


def root_attrs(metadata: dict, devices: dict, cfg: RecorderConfig, device_configs: dict,
               extrinsics: dict | None, extrinsics_source: str) -> dict:
    """Root attributes written when the file is created (``t0_host_ns``: now, monotonic ns)."""
    attrs = {F.A_META: F.json_attr(metadata),
             F.A_DEVICES: F.json_attr({n: describe(d) for n, d in devices.items()}),
             F.A_CONFIG: F.json_attr(config_doc(cfg, device_configs, devices)),
             F.A_T0_HOST: time.monotonic_ns()}
    if extrinsics is not None:
        attrs[F.A_EXTRINSICS] = F.json_attr(extrinsics)
        attrs[F.A_EXTRINSICS_SOURCE] = extrinsics_source or "recorder"
    return attrs


def glove_attrs(calibration) -> dict:
    """The glove group's attributes: the calibration snapshot (default: the built-in table)."""
    if calibration is None:
        calibration = default_calibration()
    return {F.G_CALIB: calibration.dumps()}


def opening_events(names, attrs: dict, extrinsics: dict | None, camera: CameraLayout,
                   cfg: RecorderConfig) -> list[tuple[int, str, str]]:
    """The first events of the log: start, stored extrinsics, a camera that sent nothing."""
    evs = [(time.monotonic_ns(), "start", f"recording started ({', '.join(names)})")]
    if extrinsics is not None:
        evs.append((time.monotonic_ns(), "note",
                    f"extrinsics stored: {extrinsics.get('method')} "
                    f"({attrs[F.A_EXTRINSICS_SOURCE]})"))
    if "camera" in names and camera.kind is None:
        evs.append((time.monotonic_ns(), "error",
                    f"camera delivered no frame within {cfg.first_frame_timeout_s:g} s:"
                    f" camera not recorded"))
    return evs
