"""capture calibrate: taxel tare, force curves, camera extrinsics, glove <-> camera time offset.

Wiring only; the maths is in calib/ (docs/calibration-format.md). Every file is written
atomically: a failed calibration leaves no file behind.
"""
from __future__ import annotations

import argparse
from drivers.errors import first_line

NAME = "calibrate"
HELP = "calibrate: taxel tare, force curves, camera extrinsics, glove-camera time offset"
DESCRIPTION = """Calibrations, each written as a versioned file (docs/calibration-format.md):

  capture calibrate tare --glove PORT|emulated [--seconds S] [--out FILE] [--calib BASE] [--drift]
  capture calibrate force --glove PORT|emulated --loads 0.5,1,2,5 [--region NAME[,...]] [--mode block|taxel]
  capture calibrate force --from-files REC.npz [...] [--region NAME]
  capture calibrate extrinsics --camera oak|replay:PATH|synthetic [--board SPEC] [--method auto|board|plane]
  capture calibrate extrinsics --image IMG.png --intrinsics fx,fy,cx,cy [--board SPEC]
  capture calibrate extrinsics ... --write S.h5     (also store it in a finished session)
  capture calibrate extrinsics --from-file E.json --write S.h5   (store an existing file)
  capture calibrate sync S.h5 [--write] [--out FILE]

With --glove emulated a virtual calibration bench stands in for the glove and the operator:
it applies each requested load itself."""

DEFAULT_BOARD = "charuco:5x7:0.04:0.03:DICT_5X5_100"


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="what", metavar="WHAT")

    t = sub.add_parser("tare", help="zero-load baseline and dead/stuck/noisy taxel mask",
                       description="Record the glove at rest (no contact, hand still) and write a "
                                   "calibration with its per-taxel baseline and taxel mask.")
    _glove_args(t)
    t.add_argument("--seconds", type=float, default=3.0, metavar="S",
                   help="seconds at rest to record (default 3)")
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
                   help="loads to apply, in order (N, e.g. 0.5,1,2,5); a rest step comes first")
    f.add_argument("--region", metavar="NAME[,NAME...]",
                   help="region(s) the loads are placed on (e.g. index_finger3; default: all 22, "
                        "one after another)")
    f.add_argument("--from-files", nargs="+", metavar="REC.npz",
                   help="fit recorded load steps instead of prompting (files from --save-recording)")
    f.add_argument("--mode", choices=("block", "taxel"), default="block",
                   help="one curve per block of the table (default) or per taxel")
    f.add_argument("--seconds", type=float, default=2.0, metavar="S", help="seconds per step (default 2)")
    f.add_argument("--settle", type=float, default=0.3, metavar="S",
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
    e.add_argument("--camera", metavar="SPEC", help="oak[:ID] | replay:PATH | synthetic")
    e.add_argument("--image", metavar="IMG", help="a board image file instead of a camera")
    e.add_argument("--intrinsics", metavar="fx,fy,cx,cy", help="intrinsics for --image (pixels)")
    e.add_argument("--points", metavar="FILE", help="a point cloud (.npy (N,3) m, camera frame) "
                                                     "instead of a camera")
    e.add_argument("--board", default=DEFAULT_BOARD, metavar="SPEC",
                   help=f"board spec (default {DEFAULT_BOARD}; or checkerboard:9x6:0.025)")
    e.add_argument("--method", choices=("auto", "board", "plane"), default="auto",
                   help="auto: board when a colour image is available, else table plane")
    e.add_argument("--frames", type=int, default=5, help="camera frames to use (default 5)")
    e.add_argument("--plane-threshold", type=float, default=0.005, metavar="M",
                   help="RANSAC inlier distance for the table plane (default 0.005 m)")
    e.add_argument("--from-file", metavar="FILE",
                   help="an existing extrinsics file to store with --write (no calibration run)")
    e.add_argument("--out", metavar="FILE",
                   help="extrinsics file to write (default extrinsics.json; not written with "
                        "--from-file)")
    e.add_argument("--write", "--session", dest="write", metavar="S.h5",
                   help="also store the extrinsics in this finished session file (replacing any "
                        "stored before); refused for a recording in progress (.partial)")

    s = sub.add_parser("sync", help="glove <-> camera time offset from tap/press events",
                       description="Estimate the glove -> camera time offset (and drift) of a "
                                   "session from taps on the table seen by both streams.")
    s.add_argument("session", help="session file (.h5)")
    s.add_argument("--write", action="store_true", help="store the offset in the session")
    s.add_argument("--out", metavar="FILE", help="also write a time-offset file")
    s.add_argument("--extrinsics", metavar="FILE",
                   help="extrinsics file (default: the session's stored extrinsics, else fit the "
                        "table plane of the first camera frame)")
    s.add_argument("--max-lag", type=float, default=1.0, metavar="S",
                   help="largest offset searched (default 1 s)")
    s.add_argument("--contact-mm", type=float, default=5.0,
                   help="hand-to-table distance that counts as contact (default 5 mm)")


def _glove_args(p, required: bool = True) -> None:
    p.add_argument("--glove", required=required, metavar="PORT",
                   help="serial port, pyserial URL or 'emulated' (virtual calibration bench)")
    p.add_argument("--baud", type=int, default=921600)
    p.add_argument("--calib", metavar="BASE", help="calibration to start from (default: built-in table)")


# ---- helpers -------------------------------------------------------------------------------------
def _base_calibration(path):
    from drivers.glove_convert import GloveCalibration, default_calibration

    return GloveCalibration.load(path) if path else default_calibration()


def _check_out(path: str) -> None:
    import os

    from capture.cli import CommandError

    d = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(d):
        raise CommandError(f"cannot write {path}: directory {d} does not exist")
    if os.path.isdir(path):
        raise CommandError(f"cannot write {path}: it is a directory")


def _open_glove(port: str, baud: int):
    from drivers.glove import open_glove

    if port == "emulated":
        from calib.bench import open_bench_glove

        dev = open_bench_glove()
    else:
        dev = open_glove(port, baudrate=baud)
    dev.start()
    return dev


def _prompt(text: str) -> None:
    import sys

    from capture.cli import CommandError

    print(text + ", press Enter (q to abort) ", end="", flush=True)
    line = sys.stdin.readline()
    if not line:
        print()
        raise CommandError("aborted: no answer on stdin; nothing written")
    if line.strip().lower() in ("q", "quit", "abort"):
        raise CommandError("aborted by the operator; nothing written")


def _record(glove, seconds: float):
    from calib.tare import record_frames
    from drivers.device import DeviceError

    glove.read_available()     # only frames from now on
    if glove.error is not None:
        raise DeviceError(str(glove.error))
    return record_frames(glove, seconds)


def run(args) -> int:
    from capture.cli import CommandError

    what = getattr(args, "what", None)
    if what is None:
        raise CommandError("say what to calibrate: tare, force, extrinsics or sync "
                           "(capture calibrate --help)")
    return {"tare": _tare, "force": _force, "extrinsics": _extrinsics, "sync": _sync}[what](args)


# ---- tare ------------------------------------------------------------------------------------------
def _tare(args) -> int:
    import time

    import numpy as np

    from calib.tare import compute_tare
    from capture.cli import CommandError

    if not args.seconds > 0:
        raise CommandError("--seconds must be > 0")
    _check_out(args.out)
    base = _base_calibration(args.calib)
    glove = _open_glove(args.glove, args.baud)
    try:
        time.sleep(0.1)
        frames = _record(glove, args.seconds)
    finally:
        glove.close()
    res = compute_tare(frames, calib=base)
    calib = res.apply(base)
    calib.source = f"capture calibrate tare --glove {args.glove}"
    if args.drift:
        from calib.drift import enable_drift

        enable_drift(calib)
    if args.save_frames:
        np.savez_compressed(args.save_frames, raw=frames, load=np.array(0.0))
    calib.save(args.out)
    print(res.summary())
    for (r, c), why in sorted(res.reasons.items()):
        print(f"  masked ({r:2d}, {c:2d}) {why}")
    print(f"wrote {args.out}")
    return 0


# ---- force -----------------------------------------------------------------------------------------
def _parse_loads(text: str) -> list[float]:
    from capture.cli import CommandError

    try:
        loads = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise CommandError(f"bad --loads {text!r}: use numbers separated by commas (0.5,1,2,5)") from None
    if not loads:
        raise CommandError("--loads is empty")
    if any(not (x > 0) or x != x or x == float("inf") for x in loads):
        raise CommandError("--loads must all be finite and > 0 (the rest step is added first)")
    return loads


def _force(args) -> int:
    import time

    from calib.force_fit import LoadStep, fit_calibration, load_steps_file, save_steps_file
    from capture.cli import CommandError
    from drivers.glove_layout import default_layout

    layout = default_layout()
    regions = [r.strip() for r in args.region.split(",") if r.strip()] if args.region else []
    bad = [r for r in regions if r not in layout.region_names]
    if bad:
        raise CommandError(f"unknown region {bad[0]!r}; regions: {', '.join(layout.region_names)}")
    if args.from_files and len(regions) > 1:
        raise CommandError("--from-files takes at most one --region (the files name theirs)")
    _check_out(args.out)
    base = _base_calibration(args.calib)
    if args.from_files:
        if args.glove or args.loads:
            raise CommandError("--from-files replaces --glove/--loads; give one or the other")
        steps = []
        for path in args.from_files:
            steps.extend(load_steps_file(path))
        source = "capture calibrate force --from-files " + " ".join(args.from_files)
    else:
        if not args.glove:
            raise CommandError("give --glove PORT (or --from-files REC.npz)")
        if not args.loads:
            raise CommandError("give the loads to apply: --loads 0.5,1,2,5")
        regions = regions or list(layout.region_names)
        if not args.seconds > 0 or args.settle < 0:
            raise CommandError("--seconds must be > 0 and --settle >= 0")
        loads = _parse_loads(args.loads)
        glove = _open_glove(args.glove, args.baud)
        bench = getattr(glove, "emulator", None) if args.glove == "emulated" else None
        steps = []
        try:
            plan = [(None, 0.0, "remove every load from the glove and keep it still")] + \
                   [(reg, L, f"place {L:g} N on {reg}") for reg in regions for L in loads]
            for i, (reg, load, text) in enumerate(plan):
                _prompt(f"[{i + 1}/{len(plan)}] {text}")
                if bench is not None:
                    bench.set_load(reg, load)
                time.sleep(args.settle)
                frames = _record(glove, args.seconds)
                steps.append(LoadStep(load, frames, reg or ""))
                print(f"  recorded {len(frames)} frames at {load:g} N")
            if bench is not None:
                bench.set_load(None, 0.0)
        finally:
            glove.close()
        if args.save_recording:
            save_steps_file(args.save_recording, steps)
            print(f"kept the recording in {args.save_recording}")
        source = f"capture calibrate force --glove {args.glove} --loads {args.loads}"
    res = fit_calibration(steps, base, region=regions[0] if len(regions) == 1 else None,
                          mode=args.mode, layout=layout, skip_failed=args.skip_failed)
    res.calibration.source = source
    if args.drift:
        from calib.drift import enable_drift

        enable_drift(res.calibration)
    print(res.report())
    res.calibration.save(args.out)
    print(f"wrote {args.out}")
    return 0


# ---- extrinsics ------------------------------------------------------------------------------------
def _extrinsics(args) -> int:
    import os

    import numpy as np

    from calib.extrinsics import BoardSpec, board_extrinsics, capture_extrinsics, plane_extrinsics
    from capture.cli import CommandError

    given = [x for x in (args.camera, args.image, args.points, args.from_file) if x]
    if len(given) != 1:
        raise CommandError("give exactly one of --camera SPEC, --image FILE, --points FILE or "
                           "--from-file FILE")
    if args.write:
        _check_session_writable(args.write)   # before a camera is opened or a file written
    if args.from_file:
        return _store_extrinsics_file(args)
    if args.out is None:
        args.out = "extrinsics.json"
    _check_out(args.out)
    board = BoardSpec.parse(args.board) if args.method != "plane" else None
    if args.image:
        import cv2

        if not args.intrinsics:
            raise CommandError("--image needs --intrinsics fx,fy,cx,cy")
        try:
            fx, fy, cx, cy = (float(v) for v in args.intrinsics.split(","))
        except ValueError:
            raise CommandError(f"bad --intrinsics {args.intrinsics!r}: use fx,fy,cx,cy") from None
        img = cv2.imread(args.image, cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise CommandError(f"cannot read image {args.image} (missing or not an image)")
        K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
        ext = board_extrinsics(img, board or BoardSpec.parse(args.board), K, source=args.image)
    elif args.points:
        try:
            pts = np.load(args.points, allow_pickle=False)
        except (OSError, ValueError) as e:
            raise CommandError(f"cannot read point cloud {args.points}: {first_line(e)}") from None
        if hasattr(pts, "files"):
            pts = pts["points"] if "points" in pts.files else pts[pts.files[0]]
        pts = np.asarray(pts, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise CommandError(f"{args.points}: expected an (N, 3) array of points, got {pts.shape}")
        ext = plane_extrinsics(pts, args.plane_threshold, source=args.points)
    else:
        from drivers.sources import open_camera

        if args.frames < 1:
            raise CommandError("--frames must be >= 1")
        # the synthetic camera pre-renders a cycle of images: only as many as we read
        kw = {"cycle": args.frames} if args.camera.startswith("synthetic") else {}
        cam = open_camera(args.camera, **kw)
        if cam is None:
            raise CommandError("--camera none: nothing to calibrate")
        ext = capture_extrinsics(cam, method=args.method, board=board, frames=args.frames,
                                 plane_threshold=args.plane_threshold, source=args.camera)
    ext.save(args.out)
    res = ", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}"
                    for k, v in ext.residual.items())
    print(f"extrinsics by {ext.method}: {res}")
    print("T_world_camera =\n" + np.array2string(ext.T_world_camera, precision=4, suppress_small=True))
    print(f"wrote {args.out}")
    if args.write:
        _write_session_extrinsics(args.write, ext, f"capture calibrate extrinsics "
                                                   f"(--out {os.path.abspath(args.out)})")
    return 0


def _check_session_writable(path: str) -> None:
    """Refuse early (one line) a session that --write cannot store into; sessions.set_extrinsics
    checks again when it writes."""
    from pathlib import Path

    from capture.cli import CommandError
    from sessions.format import PARTIAL_SUFFIX, SessionFormatError
    from sessions.reader import Session

    p = Path(path)
    if p.name.endswith(PARTIAL_SUFFIX):
        raise CommandError(f"--write {p}: a recording in progress or interrupted (.partial); "
                           f"wait for it to finish or repair it ('capture validate --repair')")
    if not p.is_file():
        raise CommandError(f"--write {p}: no such session file")
    try:
        with Session(p) as s:
            state, cam = s.state, s.camera is not None
    except SessionFormatError as e:
        raise CommandError(f"--write: {e}") from None
    if state == "recording":
        raise CommandError(f"--write {p}: still being recorded or interrupted; repair it first "
                           f"('capture validate --repair')")
    if not cam:
        raise CommandError(f"--write {p}: the session has no camera stream")


def _write_session_extrinsics(path: str, ext, source: str) -> None:
    from capture.cli import CommandError
    from sessions.extrinsics import set_extrinsics
    from sessions.format import SessionFormatError

    try:
        set_extrinsics(path, ext, source=source)
    except SessionFormatError as e:
        raise CommandError(str(e)) from None
    print(f"stored in {path}")


def _store_extrinsics_file(args) -> int:
    import os

    from calib.files import CalibrationError, Extrinsics
    from capture.cli import CommandError

    if not args.write:
        raise CommandError("--from-file stores an existing extrinsics file: give --write S.h5")
    if args.out:
        raise CommandError("--from-file writes no extrinsics file: drop --out")
    try:
        ext = Extrinsics.load(args.from_file)
    except CalibrationError as e:
        raise CommandError(f"--from-file {args.from_file}: {e}") from None
    print(f"extrinsics by {ext.method} from {args.from_file} (created {ext.created or '-'})")
    _write_session_extrinsics(args.write, ext, f"capture calibrate extrinsics --from-file "
                                               f"{os.path.abspath(args.from_file)}")
    return 0


# ---- sync -------------------------------------------------------------------------------------------
def _sync(args) -> int:
    from pathlib import Path

    from calib.files import Extrinsics, TimeOffset
    from calib.time_sync import sync_session
    from capture.cli import CommandError

    if not Path(args.session).is_file():
        raise CommandError(f"{args.session}: no such session file")
    if args.out:
        _check_out(args.out)
    if not args.max_lag > 0 or not args.contact_mm > 0:
        raise CommandError("--max-lag and --contact-mm must be > 0")
    ext = Extrinsics.load(args.extrinsics) if args.extrinsics else None
    res = sync_session(args.session, write=args.write, extrinsics=ext, max_lag_s=args.max_lag,
                       contact_m=args.contact_mm / 1000.0)
    print(f"offset {1000 * res.offset_s:+.1f} ms (added to glove times), drift "
          f"{res.drift_ppm:+.1f} ppm, correlation {res.peak:.2f}, {res.n_events} glove events")
    if args.out:
        TimeOffset(res.offset_ns, res.drift_ppm, res.t_ref_ns, "xcorr",
                   {"correlation": res.peak, "events": res.n_events},
                   [list(e) for e in res.events], source=str(args.session),
                   meta={"t_ref": "first glove frame of the session"}).save(args.out)
        print(f"wrote {args.out}")
    if args.write:
        print(f"stored in {args.session}")
    return 0
