"""capture camera-preview: live text view of a depth camera (rate, sequence gaps, drops)."""
from __future__ import annotations

import argparse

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
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    from drivers.sources import SOURCES

    p.add_argument("--camera", default="oak", metavar="SPEC",
                   help=f"camera source: {SOURCES.help('camera', exclude=('none',))} "
                        f"(default oak: the first OAK found; see 'capture devices')")
    p.add_argument("--seconds", type=float, metavar="S", help="stop after S seconds")
    p.add_argument("--resolution", default="640x400", metavar="WxH",
                   help="OAK depth resolution (default 640x400)")
    p.add_argument("--fps", type=float, default=30.0, help="OAK frame rate (default 30)")
    p.add_argument("--preset", default="DEFAULT",
                   help="OAK stereo preset: DEFAULT, FAST_DENSITY, HIGH_DETAIL, ... "
                        "(default DEFAULT)")
    p.add_argument("--points", type=int, default=1024, metavar="N",
                   help="points per prepared cloud (default 1024; 0 skips preparation)")


def _parse_resolution(text: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"--resolution must look like 640x400, got {text!r}") from None
    return w, h


def _open(args):
    from capture.cli import CommandError
    from sessions.sources import SOURCES

    spec = args.camera.strip()
    settings = {}
    if SOURCES.kind_for(spec, "camera").name == "oak":
        w, h = _parse_resolution(args.resolution)
        settings = dict(width=w, height=h, fps=args.fps, preset=args.preset, reconnect=False)
    cam = SOURCES.open(spec, "camera", **settings)
    if cam is None:
        raise CommandError("--camera none: nothing to preview")
    return cam


def run(args) -> int:
    import time

    import numpy as np

    from capture.cli import CommandError
    from capture.commands._live import monitor

    if args.seconds is not None and args.seconds <= 0:
        raise CommandError("--seconds must be > 0")
    if args.points < 0:
        raise CommandError("--points must be >= 0")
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
