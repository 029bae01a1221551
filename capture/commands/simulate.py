"""capture simulate: generate synthetic HOT-style grasp sequences (HOT-sim, docs/simulator.md)."""
from __future__ import annotations

import argparse

from capture.args import integer, number

NAME = "simulate"
HELP = "generate synthetic HOT-style grasp sequences (depth, tactile, ground truth)"
DESCRIPTION = """\
Generate synthetic grasp sequences in the HOT layout (docs/hot-format.md): a virtual depth
camera's point cloud, the 24x48 tactile array (HOT units and raw ADC counts) and ground truth
(hand pose/joints/vertices, deformed object mesh, occupancy samples, contact labels, camera).
Deterministic for a given --seed, whatever --workers.

examples:
  capture simulate --out data/hot-sim --sequences 100 --frames 60 --workers 2
  capture simulate --out /tmp/t --categories sponge,plasticine --sequences 4 --frames 50
  capture simulate --out /tmp/fast --sequences 20 --no-depth --occupancy-points 0
  capture simulate --out /tmp/oracle --sequences 4 --sensor ideal --grasp simple
  capture simulate --out /tmp/hot-like --sequences 6 --camera photoneo
"""


def _categories(text: str) -> tuple[str, ...]:
    return tuple(c.strip() for c in text.split(",") if c.strip())


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True,
                   help="output root directory (HOT layout); must be new or empty")
    p.add_argument("--categories", type=_categories,
                   default=("bottle", "box", "sphere", "sponge", "plasticine", "toy"),
                   help="comma-separated object categories (default: all six: "
                        "bottle,box,sphere,sponge,plasticine,toy)")
    p.add_argument("--sequences", type=integer(min=1), default=6, help="number of sequences (default 6)")
    p.add_argument("--frames", type=integer(min=1), default=60, help="frames per sequence (default 60)")
    p.add_argument("--seed", type=integer(min=0), default=0, help="random seed (default 0)")
    p.add_argument("--workers", type=integer(min=1), default=1, help="worker processes (default 1)")
    p.add_argument("--views", type=integer(min=1), default=1, help="camera views (DepthNNN) per sequence")
    p.add_argument("--grasp", default="rich",
                   help="grasp model: 'rich' (per-joint synergies and noise, fingers touching "
                        "with tips, pads or proximal phalanges, fingers that take no part; "
                        "default) or 'simple' (every finger flexes until contact)")
    p.add_argument("--hand-shape", type=number(min=0), default=0.0, metavar="S",
                   help="hand shape variation per sequence, S x the population std of size and "
                        "finger length (default 0: the mean hand, which HOT's 'mano' rows assume;"
                        " the shape is stored as 'betas')")
    p.add_argument("--camera", default="oak",
                   help="depth camera model: 'oak' (stereo: depth error growing with z^2 from "
                        "the disparity quantisation, flying pixels at edges, occlusion holes, "
                        "dropout; default) or 'photoneo' (structured light as in HOT: sub-mm "
                        "noise, projector shadows)")
    p.add_argument("--resolution", default=None,
                   help="depth image WIDTHxHEIGHT, 16 to 4096 each (default: the camera's, "
                        "oak 640x400, photoneo 1032x772)")
    p.add_argument("--occupancy-points", type=integer(min=0), default=100000,
                   help="occupancy samples per frame (default 100000 as HOT; 0 = none)")
    p.add_argument("--no-depth", action="store_true",
                   help="skip depth rendering (empty point clouds; faster, for GT-only use)")
    p.add_argument("--sessions", metavar="DIR",
                   help="also write one session file per sequence into DIR (sessions/hot_io)")
    p.add_argument("--fps", type=number(min=0, min_open=True, unit="Hz"), default=30.0,
                   help="frame rate given to the sessions' timestamps (default 30)")
    p.add_argument("--protocol", choices=("hot", "full"), default="hot",
                   help="phase layout: 'hot' = the HOT dataset's (short approach, grasp, squeeze, "
                        "hold; no release; default), 'full' = also a long approach and a release")
    p.add_argument("--sensor", default="realistic",
                   help="tactile sensor model: 'realistic' (glove misregistration, crosstalk, "
                        "noise floor, faults, saturation, hysteresis, drift, lag, read through "
                        "the calibration; fitted to the real HOT sample; default) or 'ideal' "
                        "(the original near-oracle, for tests); docs/simulator.md")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _check_writable_dir(path, option: str) -> None:
    """A CommandError naming ``option`` unless ``path`` is (or can be made) a directory a file
    can be written in. Directories made for the check are removed again (the run makes them)."""
    import os
    import tempfile
    from pathlib import Path

    from capture.cli import CommandError

    path = Path(path)
    new = [p for p in (path, *path.parents) if not p.exists()]
    try:
        path.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=path, prefix=".write-test-")
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise CommandError(f"{option} {path} is not a writable directory "
                           f"({e.strerror or e})") from None
    finally:
        for d in new:                  # deepest first
            try:
                d.rmdir()
            except OSError:
                pass


def run(args: argparse.Namespace) -> int:
    import os
    import sys
    from pathlib import Path

    from capture.cli import CommandError
    from capture.interrupts import interrupted, sigterm_as_interrupt

    w = h = None
    if args.resolution is not None:
        try:
            w, h = (int(x) for x in args.resolution.lower().split("x"))
        except ValueError:
            raise CommandError(f"--resolution must be WIDTHxHEIGHT, got {args.resolution!r}") \
                from None
    if args.workers < 1:
        raise CommandError("--workers must be >= 1")
    from recon.sim.generate import (INCOMPLETE, SimConfig, generate, holds_dataset,
                                    session_names, usable_cores)

    cores = len(usable_cores()) or os.cpu_count() or 1
    if args.workers > cores:
        print(f"capture simulate: note: --workers {args.workers} is more than the {cores} "
              f"cores this process may use: the run is not faster, only uses more memory",
              file=sys.stderr)
    if args.fps <= 0:
        raise CommandError("--fps must be > 0")
    out = Path(args.out)

    try:
        cfg = SimConfig(categories=args.categories, sequences=args.sequences, frames=args.frames,
                        seed=args.seed, views=args.views, depth=not args.no_depth, width=w,
                        height=h, occupancy_points=args.occupancy_points,
                        protocol=args.protocol, sensor=args.sensor, camera=args.camera,
                        grasp=args.grasp, hand_shape=args.hand_shape)
    except ValueError as e:
        raise CommandError(str(e)) from None
    # the output directories, before any simulation work: a new or empty --out (writing into
    # an old run would mix the two runs' frames and rewrite its split files), both writable
    if out.exists() and not out.is_dir():
        raise CommandError(f"--out {out} exists and is not a directory")
    if out.is_dir() and any(out.iterdir()):
        what = ("an incomplete simulated dataset (an interrupted run)"
                if (out / INCOMPLETE).exists() else
                "a simulated dataset" if holds_dataset(out) else "files")
        raise CommandError(f"--out {out} already holds {what}: choose a new --out or remove it")
    _check_writable_dir(out, "--out")
    if args.sessions:
        sessions = Path(args.sessions)
        if sessions.exists() and not sessions.is_dir():
            raise CommandError(f"--sessions {sessions} exists and is not a directory")
        taken = [n for n in session_names(cfg) if (sessions / n).exists()]
        if taken:
            raise CommandError(f"--sessions {sessions} already holds {taken[0]}"
                               f"{f' (and {len(taken) - 1} more)' if len(taken) > 1 else ''}"
                               f" of this run: choose another --sessions or remove them")
        _check_writable_dir(sessions, "--sessions")
    from concurrent.futures.process import BrokenProcessPool

    from tqdm import tqdm

    bar = tqdm(total=cfg.sequences * cfg.frames, unit="frame", disable=args.quiet,
               desc="simulate")

    def progress(r: dict) -> None:
        bar.update(r["frames"])
        bar.set_postfix_str(f"{r['object']}-Sequence{r['sequence']:03d}")

    partial = (f"{out} holds a partial dataset: remove it (or choose another --out) before "
               f"simulating again; {out / INCOMPLETE} marks it, readers refuse it")
    with sigterm_as_interrupt():
        try:
            results = generate(out, cfg, workers=args.workers, progress=progress)
        except (KeyboardInterrupt, ImportError) as e:
            if not interrupted(e):
                raise
            raise CommandError(f"interrupted; {partial}", 130) from None
        except (OSError, MemoryError, BrokenProcessPool) as e:  # disk full, out of memory, ...
            from drivers.errors import first_line

            what = ("a worker process died (out of memory?)" if isinstance(e, BrokenProcessPool)
                    else f"{type(e).__name__}: {first_line(e)}" if isinstance(e, MemoryError)
                    else f"failed: {first_line(e)}")
            raise CommandError(f"{what}; {partial}") from None
        finally:
            bar.close()
        if args.sessions:
            from recon.sim.generate import write_sessions

            try:
                paths = write_sessions(out, args.sessions, fps=args.fps)
            except KeyboardInterrupt:
                raise CommandError(f"interrupted while writing the session files: {out} is "
                                   f"complete, {args.sessions} holds some of this run's "
                                   f"session files (the last one partial)", 130) from None
            print(f"wrote {len(paths)} session files to {args.sessions}")
    n_frames = sum(r["frames"] for r in results)
    secs = sum(r["seconds"] for r in results)
    print(f"wrote {len(results)} sequences ({n_frames} frames, {cfg.views} view(s) each) to {out}"
          f" in {secs:.1f} s of worker time ({secs / max(n_frames, 1):.2f} s/frame)")
    return 0
