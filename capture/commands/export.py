"""capture export: session -> HOT layout or Open3D RGBD dataset."""
from __future__ import annotations

import argparse

from drivers.errors import first_line

NAME = "export"
HELP = "export a session to the HOT layout (--hot DIR) or Open3D's RGBD dataset layout (--open3d DIR)"
DESCRIPTION = """--hot DIR: write the session as a HOT-style sequence under DIR
(<class>/<object>/SequenceNNN/DepthNNN/FrameNNN/{pointcloud,points}.npz and split lists). Imported
sequences come back bit-exact; live recordings are written per synchronised pair (points from the
depth image in camera-frame metres, force from the calibration).
--open3d DIR: depth sessions as depth/NNNNNN.png (16-bit mm), color/ (grey placeholders),
camera_intrinsic.json and config.json for Open3D's reconstruction system."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("session", help="session file (.h5)")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--hot", metavar="DIR", help="HOT dataset root to write into")
    g.add_argument("--open3d", metavar="DIR", help="Open3D RGBD dataset directory to create")
    p.add_argument("--max-skew-ms", type=float, default=50.0,
                   help="pairing tolerance for live recordings (default 50 ms)")


def run(args) -> int:
    from tqdm import tqdm

    from capture.cli import CommandError
    from sessions.format import SessionFormatError
    from sessions.hot_io import export_hot, export_open3d
    from sessions.reader import Session

    try:
        with Session(args.session) as s:
            n = len(s.camera) if s.camera is not None else 0
            state = s.state
    except SessionFormatError as e:
        raise CommandError(first_line(e)) from None
    if state == "recording":
        raise CommandError(f"{args.session} is not finalised (live or interrupted); "
                           f"run 'capture validate --repair' first")
    if args.max_skew_ms <= 0:
        raise CommandError("--max-skew-ms must be > 0")
    try:
        with tqdm(total=n, unit="frame", desc="export", disable=None) as bar:
            if args.hot:
                out = export_hot(args.session, args.hot, max_skew_ms=args.max_skew_ms,
                                 progress=bar.update)
            else:
                out = export_open3d(args.session, args.open3d, progress=bar.update)
    except SessionFormatError as e:
        raise CommandError(first_line(e)) from None
    print(f"wrote {out}")
    return 0
