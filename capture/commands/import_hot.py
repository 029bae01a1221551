"""capture import-hot: HOT-style sequences -> session files."""
from __future__ import annotations

import argparse

from capture.args import number
from drivers.errors import first_line

NAME = "import-hot"
HELP = "import a HOT-style sequence (or all under a directory) into session file(s)"
DESCRIPTION = """Import a HOT-style sequence directory (ROOT/<class>/<object>/SequenceNNN/DepthNNN)
into a session file: point clouds as the camera stream, the force arrays as the glove stream
(kept exactly; raw counts via the inverse calibration), and all ground truth (object mesh,
occupancy samples, MANO pose, hand vertices, pc_ply). 'capture export S.h5 --hot DIR' gives it
back bit-exact. With --all, every sequence under DIR is imported into the directory --out."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dir", help="a DepthNNN sequence directory (or, with --all, any root)")
    p.add_argument("--out", required=True, metavar="S.h5|DIR",
                   help="output session file (with --all: output directory)")
    p.add_argument("--all", action="store_true", help="import every sequence under DIR")
    p.add_argument("--fps", type=number(min=0, min_open=True, max=10000, unit="Hz"), default=30.0,
                   help="frame rate to stamp (default 30)")
    p.add_argument("--calib", metavar="FILE", help="calibration for the raw counts (default built-in)")


def run(args) -> int:
    import os
    from pathlib import Path

    from tqdm import tqdm

    from capture.cli import CommandError
    from drivers.glove_convert import GloveCalibration, default_calibration
    from drivers.hot import HotFormatError, HotSequence, find_sequences
    from sessions.hot_io import default_name, import_hot

    src = Path(args.dir)
    if not src.exists():
        raise CommandError(f"{src}: no such directory")
    if not src.is_dir():
        raise CommandError(f"{src} is not a directory")
    calib = GloveCalibration.load(args.calib) if args.calib else default_calibration()
    try:
        if args.all:
            seqs = find_sequences(src)
            if not seqs:
                raise CommandError(f"no HOT sequence (DepthNNN/FrameNNN/pointcloud.npz) under {src}")
            outs = [(q, Path(args.out) / f"{default_name(q)}.h5") for q in seqs]
            if Path(args.out).exists() and not Path(args.out).is_dir():
                raise CommandError(f"--out {args.out} must be a directory with --all")
        else:
            try:
                HotSequence(src)
                seqs = [src]
            except HotFormatError:
                seqs = find_sequences(src)
                if len(seqs) != 1:
                    raise CommandError(
                        f"{src} is not a sequence directory (DepthNNN with FrameNNN/pointcloud.npz)"
                        + (f"; it holds {len(seqs)} sequences: use --all" if seqs else ""))
            if not args.out.endswith(".h5"):
                raise CommandError(f"--out {args.out}: a session file name must end in .h5")
            outs = [(seqs[0], Path(args.out))]
        for _, o in outs:
            if o.exists():
                raise CommandError(f"{o} already exists (refusing to overwrite)")
        total = sum(len(HotSequence(q)) for q, _ in outs)
        with tqdm(total=total, unit="frame", desc="import", disable=None) as bar:
            for q, o in outs:
                bar.set_postfix_str(default_name(q))
                import_hot(q, o, fps=args.fps, calibration=calib, progress=bar.update)
    except HotFormatError as e:
        raise CommandError(first_line(e)) from None
    for q, o in outs:
        print(f"{q} -> {o} ({os.path.getsize(o) / 1e6:.1f} MB)")
    return 0
