"""capture camera-preview: live text view of a depth camera (rate, sequence gaps, drops)."""
from __future__ import annotations

import argparse

from capture.args import integer, number

NAME = "camera-preview"
HELP = "live view of a depth camera: frame rate, sequence gaps, drops, point-cloud preparation"
DESCRIPTION = """\
Open a depth camera and print, once a second, the frame rate, the frames missing from the
device's sequence numbers (gaps: the host fell behind and depthai overwrote its queue), the
drops from the driver queue, the valid-depth fraction and the time to prepare the N-point cloud.

examples:
  capture camera-preview                         first OAK found
  capture camera-preview --camera oak:18443010C1A2B3C4D5 --seconds 10
  capture camera-preview --resolution 1280x800 --fps 15
  capture camera-preview --oak-ir-dot 0.6 --oak-confidence 200 --no-oak-spatial
  capture camera-preview --oak-color --oak-align-to-color --oak-color-resolution 1280x720

Every --oak-* option (--resolution, --fps and --preset are short spellings of three of them)
comes from the driver's OakConfig; docs/oak-camera.md lists them with their defaults.
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    from drivers.oak import add_oak_arguments
    from drivers.sources import SOURCES

    p.add_argument("--camera", default="oak", metavar="SPEC",
                   help=f"camera source: {SOURCES.help('camera', exclude=('none',))} "
                        f"(default oak: the first OAK found; see 'capture devices')")
    p.add_argument("--seconds", type=number(min=0, min_open=True, unit="s"), metavar="S",
                   help="stop after S seconds")
    p.add_argument("--points", type=integer(min=0), default=1024, metavar="N",
                   help="points per prepared cloud (default 1024; 0 skips preparation)")
    add_oak_arguments(p, aliases=("resolution", "fps", "preset"))


def _open(args):
    from capture.cli import CommandError
    from drivers.oak import oak_config_overrides, oak_settings_for
    from sessions.sources import SOURCES

    spec = args.camera.strip()
    settings = oak_settings_for(spec, oak_config_overrides(args))
    if SOURCES.kind_for(spec, "camera").name == "oak":
        settings["reconnect"] = False
    cam = SOURCES.open(spec, "camera", **settings)
    if cam is None:
        raise CommandError("--camera none: nothing to preview")
    return cam


def run(args) -> int:
    import time

    import numpy as np

    from capture.cli import CommandError
    from capture.commands._live import monitor

    cam = _open(args)
    prep = None
    if args.points:
        import open3d  # noqa: F401  (import now: its first import takes seconds)

        from drivers.pointcloud import PointCloudConfig, prepare_points_info

        pc_cfg = PointCloudConfig(n_points=args.points)
        prep = lambda fr: prepare_points_info(fr.depth, fr.intrinsics, pc_cfg)  # noqa: E731
    def describe(c, fr) -> str:
        extra = ""
        if fr is not None:
            valid = float(np.count_nonzero(fr.depth)) / fr.depth.size
            extra = f"  valid {valid:5.1%}  {fr.depth.shape[1]}x{fr.depth.shape[0]}"
            if prep is not None:
                tp = time.perf_counter()
                res = prep(fr)
                ms = (time.perf_counter() - tp) * 1e3
                extra += f"  cloud {res.n_valid}/{len(res.points)} pts {ms:4.1f} ms"
        return (f"gaps {getattr(c, 'gaps', 0)}  dropped {c.dropped}  state {cam.state.value}"
                f"{extra}")

    monitor(cam, args.seconds, describe)
    if cam.counters.frames == 0:
        raise CommandError(f"no depth frames received from {cam}")
    return 0
