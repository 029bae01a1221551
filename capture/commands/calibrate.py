"""capture calibrate: taxel tare, force curves, camera extrinsics, glove <-> camera time offset.

Wiring only: each subcommand turns its options into a job config and calls the procedure the
GUI calls too (calib.tare_job / calib.force_job / calib.extrinsics_job through sessions.calibrate,
which also reads and writes session files; docs/calibration-format.md). Every file is written
atomically: a failed calibration leaves no file behind.
"""
from __future__ import annotations

import argparse

from capture.args import integer, number

NAME = "calibrate"
HELP = "calibrate: taxel tare, force curves, camera extrinsics, glove-camera time offset"
DESCRIPTION = """Calibrations, each written as a versioned file (docs/calibration-format.md):

  capture calibrate tare --glove PORT|emulated [--seconds S] [--out FILE] [--calib BASE] [--drift]
  capture calibrate tare --from REC.npz|S.h5 [--start S] [--seconds S] [...]
  capture calibrate force --glove PORT|emulated --loads 0.1,0.5,2,8,25 [--region NAME[,...]] [--mode block|taxel]
  capture calibrate force --from-files REC.npz [...] [--region NAME]
  capture calibrate extrinsics --camera oak|replay:PATH|synthetic [--board SPEC] [--method auto|board|plane]
  capture calibrate extrinsics --image IMG.png --intrinsics fx,fy,cx,cy [--board SPEC]
  capture calibrate extrinsics ... --write S.h5     (also store it in a finished session)
  capture calibrate extrinsics --from-file E.json --write S.h5   (store an existing file)
  capture calibrate sync S.h5 [--write] [--out FILE]

With --glove emulated a virtual calibration bench stands in for the glove: it applies each
requested load itself, and each step still waits for Enter (yes '' | capture calibrate ... runs
it unattended)."""

# calib.extrinsics_job.DEFAULT_BOARD, written out: importing calib here would slow every
# `capture --help` (tests/test_calib_jobs.py checks that the two agree)
DEFAULT_BOARD = "charuco:5x7:0.04:0.03:DICT_5X5_100"


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="what", metavar="WHAT")

    t = sub.add_parser("tare", help="zero-load baseline and dead/stuck/noisy taxel mask",
                       description="Record the glove at rest (no contact, hand still), or read "
                                   "rest frames from a recording, and write a calibration with "
                                   "its per-taxel baseline and taxel mask.")
    _glove_args(t, required=False)
    t.add_argument("--from", dest="recording", metavar="FILE",
                   help="tare from a recording instead of a glove: a frames file (.npz from "
                        "--save-frames or 'force --save-recording': its rest steps) or a "
                        "session (.h5: its glove frames from --start for --seconds)")
    # finite and >= 0 here; 0 is refused by the tare job itself (one line, same as the app)
    t.add_argument("--seconds", type=number(min=0, unit="s"), default=3.0, metavar="S",
                   help="seconds at rest to record or to read from a session (default 3)")
    t.add_argument("--start", type=number(min=0, unit="s"), default=0.0, metavar="S",
                   help="with --from S.h5: where the rest starts, seconds from the session's "
                        "first glove frame (default 0)")
    t.add_argument("--out", default="calibration.json", metavar="FILE",
                   help="calibration file to write (default calibration.json)")
    t.add_argument("--save-frames", metavar="FILE.npz", help="also keep the rest frames")
    t.add_argument("--drift", action="store_true",
                   help="enable drift tracking (calib.drift) in the written calibration: sessions "
                        "recorded with it track each region's baseline while it is unloaded")

    f = sub.add_parser("force", help="fit force curves (A, b, k, d) from known loads",
                       description="Fit the force curve of the loaded region's blocks (or taxels) "
                                   "from recordings of known loads, prompting for each load.")
    _glove_args(f, required=False)
    f.add_argument("--loads", metavar="L1,L2,...",
                   help="loads to apply, in order (N, e.g. 0.1,0.5,2,8,25); a rest step comes first")
    f.add_argument("--region", metavar="NAME[,NAME...]",
                   help="region(s) the loads are placed on (e.g. index_finger3; default: all 22, "
                        "one after another)")
    f.add_argument("--from-files", nargs="+", metavar="REC.npz",
                   help="fit recorded load steps instead of prompting (files from --save-recording)")
    f.add_argument("--mode", choices=("block", "taxel"), default="block",
                   help="one curve per block of the table (default) or per taxel")
    f.add_argument("--seconds", type=number(min=0, min_open=True, unit="s"), default=2.0,
                   metavar="S", help="seconds per step (default 2)")
    f.add_argument("--settle", type=number(min=0, unit="s"), default=0.3, metavar="S",
                   help="seconds to wait after Enter before recording (default 0.3)")
    f.add_argument("--out", default="calibration.json", metavar="FILE",
                   help="calibration file to write (default calibration.json)")
    f.add_argument("--save-recording", metavar="REC.npz", help="keep the recorded steps (for --from-files)")
    f.add_argument("--skip-failed", action="store_true",
                   help="keep the base parameters of a block/taxel whose fit is refused "
                        "(default: refuse the whole calibration)")
    f.add_argument("--drift", action="store_true", help="enable drift tracking in the written calibration")

    e = sub.add_parser("extrinsics", help="camera -> world (table) transform",
                       description="Camera -> world transform from a ChArUco/checkerboard on the "
                                   "table (colour image) or from a table-plane fit (depth).")
    from drivers.sources import SOURCES

    e.add_argument("--camera", metavar="SPEC",
                   help=f"camera source: {SOURCES.help('camera', exclude=('none',))}")
    e.add_argument("--image", metavar="IMG", help="a board image file instead of a camera")
    e.add_argument("--intrinsics", metavar="fx,fy,cx,cy", help="intrinsics for --image (pixels)")
    e.add_argument("--points", metavar="FILE", help="a point cloud (.npy (N,3) m, camera frame) "
                                                     "instead of a camera")
    e.add_argument("--board", default=DEFAULT_BOARD, metavar="SPEC",
                   help=f"board spec (default {DEFAULT_BOARD}; or checkerboard:9x6:0.025)")
    e.add_argument("--method", choices=("auto", "board", "plane"), default="auto",
                   help="auto: board when a colour image is available, else table plane")
    e.add_argument("--frames", type=integer(min=1), default=5,
                   help="camera frames to use (default 5)")
    e.add_argument("--plane-threshold", type=number(min=0, min_open=True, unit="m"),
                   default=0.005, metavar="M",
                   help="RANSAC inlier distance for the table plane (default 0.005 m)")
    e.add_argument("--from-file", metavar="FILE",
                   help="an existing extrinsics file to store with --write (no calibration run)")
    e.add_argument("--out", metavar="FILE",
                   help="extrinsics file to write (default extrinsics.json; not written with "
                        "--from-file)")
    e.add_argument("--write", "--session", dest="write", metavar="S.h5",
                   help="also store the extrinsics in this finished session file (replacing any "
                        "stored before); refused for a recording in progress (.partial)")
    from drivers.oak import add_oak_arguments

    add_oak_arguments(e)     # --method board with an OAK turns its colour stream on itself

    s = sub.add_parser("sync", help="glove <-> camera time offset from tap/press events",
                       description="Estimate the glove -> camera time offset (and drift) of a "
                                   "session from taps on the table seen by both streams.")
    s.add_argument("session", help="session file (.h5)")
    s.add_argument("--write", action="store_true", help="store the offset in the session")
    s.add_argument("--out", metavar="FILE", help="also write a time-offset file")
    s.add_argument("--extrinsics", metavar="FILE",
                   help="extrinsics file (default: the session's stored extrinsics, else fit the "
                        "table plane of the first camera frame)")
    s.add_argument("--max-lag", type=number(min=0, min_open=True, max=3600, unit="s"),
                   default=1.0, metavar="S", help="largest offset searched (default 1 s)")
    s.add_argument("--contact-mm", type=number(min=0, min_open=True, unit="mm"), default=5.0,
                   help="hand-to-table distance that counts as contact (default 5 mm)")


def _glove_args(p, required: bool = True) -> None:
    from drivers.sources import SOURCES

    p.add_argument("--glove", required=required, metavar="PORT",
                   help=f"glove source: {SOURCES.help('glove', exclude=('none',))}; 'emulated' "
                        f"is the virtual calibration bench here")
    p.add_argument("--baud", type=integer(min=1), default=921600,
                   help="glove baud rate (default 921600)")
    p.add_argument("--calib", metavar="BASE", help="calibration to start from (default: built-in table)")


# ---- helpers -------------------------------------------------------------------------------------
def _prompt(text: str) -> None:
    """The operator's answer on stdin: Enter goes on, q (or a closed stdin) aborts."""
    import sys

    from capture.cli import CommandError

    print(text + ", press Enter (q to abort) ", end="", flush=True)
    line = sys.stdin.readline()
    if not line:
        print()
        raise CommandError("aborted: no answer on stdin; nothing written")
    if line.strip().lower() in ("q", "quit", "abort"):
        raise CommandError("aborted by the operator; nothing written")


def run(args) -> int:
    from capture.cli import CommandError

    what = getattr(args, "what", None)
    if what is None:
        raise CommandError("say what to calibrate: tare, force, extrinsics or sync "
                           "(capture calibrate --help)")
    return {"tare": _tare, "force": _force, "extrinsics": _extrinsics, "sync": _sync}[what](args)


# ---- tare ------------------------------------------------------------------------------------------
def _tare(args) -> int:
    from calib.tare_job import TareJob
    from sessions.calibrate import run_tare

    job = TareJob(glove=args.glove, recording=args.recording, seconds=args.seconds,
                  start_s=args.start, baud=args.baud, base=args.calib, drift=args.drift,
                  out=args.out, save_frames=args.save_frames)
    outcome = run_tare(job)
    print("\n".join(outcome.report()))
    print(f"wrote {args.out}")
    return 0


# ---- force -----------------------------------------------------------------------------------------
def _parse_loads(text: str | None) -> tuple[float, ...]:
    from capture.cli import CommandError

    if not text:
        return ()
    try:
        loads = tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise CommandError(f"bad --loads {text!r}: use numbers separated by commas (0.1,0.5,2,8,25)") from None
    if not loads:
        raise CommandError("--loads is empty")
    return loads


def _force(args) -> int:
    from calib.force_job import ForceJob, run_force

    regions = tuple(r.strip() for r in args.region.split(",") if r.strip()) if args.region else ()
    job = ForceJob(glove=args.glove, loads=_parse_loads(args.loads), regions=regions,
                   from_files=tuple(args.from_files or ()), mode=args.mode, seconds=args.seconds,
                   settle_s=args.settle, baud=args.baud, base=args.calib, out=args.out,
                   save_recording=args.save_recording, skip_failed=args.skip_failed,
                   drift=args.drift)
    res = run_force(job, ask=_prompt, notify=print)
    print(res.report())
    print(f"wrote {args.out}")
    return 0


# ---- extrinsics ------------------------------------------------------------------------------------
def _extrinsics(args) -> int:
    import numpy as np

    from calib.extrinsics_job import ExtrinsicsJob
    from drivers.oak import oak_config_overrides, oak_settings_for
    from sessions.calibrate import run_extrinsics

    out = args.out if (args.out or args.from_file) else "extrinsics.json"
    overrides = oak_config_overrides(args)
    if overrides and not args.camera:
        raise ValueError(f"OAK settings ({', '.join(sorted(overrides))}) need --camera oak")
    job = ExtrinsicsJob(camera=args.camera, image=args.image, intrinsics=args.intrinsics,
                        points=args.points, from_file=args.from_file, board=args.board,
                        method=args.method, frames=args.frames,
                        plane_threshold_m=args.plane_threshold, out=out, write=args.write,
                        camera_settings=oak_settings_for(args.camera, overrides))
    ext = run_extrinsics(job)
    if job.from_file:
        print(f"extrinsics by {ext.method} from {job.from_file} (created {ext.created or '-'})")
    else:
        res = ", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}"
                        for k, v in ext.residual.items())
        print(f"extrinsics by {ext.method}: {res}")
        print("T_world_camera =\n" + np.array2string(ext.T_world_camera, precision=4,
                                                      suppress_small=True))
        print(f"wrote {job.out}")
    if job.write:
        print(f"stored in {job.write}")
    return 0


# ---- sync -------------------------------------------------------------------------------------------
def _sync(args) -> int:
    from sessions.calibrate import SyncJob, run_time_sync

    job = SyncJob(args.session, write=args.write, out=args.out, extrinsics=args.extrinsics,
                  max_lag_s=args.max_lag, contact_m=args.contact_mm / 1000.0)
    outcome = run_time_sync(job)
    print(outcome.report())
    if args.out:
        print(f"wrote {args.out}")
    if args.write:
        print(f"stored in {args.session}")
    return 0
