"""capture record: record the glove and the depth camera into one session file."""
from __future__ import annotations

import argparse

from capture.args import integer, number

NAME = "record"
HELP = "record glove + depth camera into a session file (HDF5)"
DESCRIPTION = """Record a session: the glove stream and the depth stream with their timestamps,
device settings, calibration snapshot and an event log, into one HDF5 file
(docs/session-format.md). One live status line shows rates, drops, skew, file size and elapsed
time. Ctrl-C (or SIGTERM) stops cleanly and finalises the file. While recording, the file is
OUT.partial (readable with 'capture info'); it is renamed to OUT when finished.

examples:
  capture record --glove emulated --camera synthetic --duration 10
  capture record --glove /dev/ttyUSB0 --camera oak --subject s01 --object mug --task lift
  capture record --glove emulated --camera replay:hot/000/bottle05/Sequence001/Depth013
  capture record --glove /dev/ttyUSB0 --camera oak --calib calibration.json --extrinsics extrinsics.json
  capture record --glove /dev/ttyUSB0 --camera oak:18443010C1A2B3C4D5 --oak-color --oak-ir-dot 0.6

The --oak-* options set the OAK camera (docs/oak-camera.md); the settings in use are stored in
the session with the camera's config."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    from drivers.oak import add_oak_arguments
    from drivers.sources import SOURCES

    p.add_argument("--glove", default="none", metavar="SPEC",
                   help=f"glove source: {SOURCES.help('glove')} (default none)")
    p.add_argument("--camera", default="none", metavar="SPEC",
                   help=f"camera source: {SOURCES.help('camera')} (default none)")
    p.add_argument("--out", metavar="FILE.h5",
                   help="output file (default ./recordings/<UTC timestamp>.h5)")
    p.add_argument("--duration", type=number(min=0, min_open=True, unit="s"), metavar="S",
                   help="stop after S seconds")
    p.add_argument("--subject", default="", help="subject id")
    p.add_argument("--object", default="", help="object name")
    p.add_argument("--task", default="", help="task description")
    p.add_argument("--notes", default="", help="free-text notes")
    p.add_argument("--calib", metavar="FILE", help="glove calibration file to snapshot (default built-in; "
                                                   "one made with 'calibrate tare|force --drift' turns "
                                                   "on drift-corrected forces for this session)")
    p.add_argument("--extrinsics", metavar="FILE",
                   help="camera extrinsics file (capture calibrate extrinsics) to snapshot into the "
                        "session: camera -> world transform for world-frame points")
    p.add_argument("--baud", type=integer(min=1), default=921600,
                   help="glove baud rate (default 921600)")
    p.add_argument("--glove-rate", type=number(min=0, min_open=True, max=1000, unit="Hz"),
                   default=40.0, metavar="HZ", help="frame rate of the emulated glove (default 40)")
    p.add_argument("--replay-rate", type=number(min=0, min_open=True, max=1000, unit="fps"),
                   metavar="FPS", help="rate of a replay camera (default: its own timing / 30 fps)")
    p.add_argument("--loop", action="store_true", help="loop a replay camera")
    p.add_argument("--reset-board", action="store_true",
                   help="assert DTR/RTS when opening the glove's port (resets boards with an "
                        "auto-reset circuit; default: lines held low, no reset)")
    p.add_argument("--glove-stall-timeout", type=number(min=0, unit="s"), metavar="S",
                   help="no glove frame for S seconds is a stall: an event, then a reconnect "
                        "when it persists (default 2; 0 = off)")
    p.add_argument("--shared-port", action="store_true",
                   help="do not lock the glove's port (another program may then take frames "
                        "from the recording)")
    p.add_argument("--disk-reserve", type=number(min=0, unit="MB"), metavar="MB",
                   help="stop cleanly when less than MB are free (default: 4 MB + 2 s of data)")
    p.add_argument("--quiet", action="store_true", help="no live status line")
    add_oak_arguments(p)


def request_from_args(args):
    """The record request the command line describes (one-line ValueError on bad values)."""
    import os
    import sys

    from sessions.record import RecordRequest

    ext = args.extrinsics
    return RecordRequest(
        out=args.out, glove=args.glove, camera=args.camera,
        metadata={"subject": args.subject, "object": args.object, "task": args.task,
                  "notes": args.notes, "command": " ".join(sys.argv[1:])},
        calibration=args.calib, extrinsics=ext,
        extrinsics_source=f"capture record --extrinsics {os.path.abspath(ext)}" if ext else "",
        duration_s=args.duration,
        disk_reserve_bytes=None if args.disk_reserve is None else int(args.disk_reserve * 1e6),
        glove_baud=args.baud, glove_rate_hz=args.glove_rate, replay_rate_hz=args.replay_rate,
        replay_loop=args.loop, glove_settings=glove_settings_from_args(args),
        camera_settings=camera_settings_from_args(args))


def glove_settings_from_args(args) -> dict:
    """The glove link settings the options set ({} when none)."""
    out = {}
    if args.reset_board:
        out.update(dtr=True, rts=True)
    if args.glove_stall_timeout is not None:
        out["stall_timeout_s"] = args.glove_stall_timeout
    if args.shared_port:
        out["exclusive"] = False
    return out


def camera_settings_from_args(args) -> dict:
    """The OakConfig fields the --oak-* options set ({} when none; the request refuses them
    for a camera that is not an OAK)."""
    from drivers.oak import oak_config_overrides

    return oak_config_overrides(args)


def run(args) -> int:
    return record_and_report(request_from_args(args), quiet=args.quiet)


def record_and_report(req, quiet: bool = False, prog: str = "capture record",
                      devices=None) -> int:
    """Record ``req`` (a sessions.record.RecordRequest) with a live status line on stdout;
    Ctrl-C / SIGTERM stop cleanly. Prints the saved file's summary; a failed recording is a
    CommandError (one line), a failed write leaves the process at once with status 1."""
    import os
    import signal
    import sys
    import threading
    import time

    from capture.cli import CommandError
    from sessions.record import record_session

    stop = threading.Event()

    def on_signal(signum, frame):   # no printing here: the main loop may be mid-print
        stop.set()

    tty = sys.stdout.isatty()
    shown = {"last": 0.0, "announced": False}

    def on_start(rec) -> None:
        if not quiet:
            print(f"recording to {rec.path} (Ctrl-C stops)", flush=True)

    def on_status(st) -> None:
        if quiet:
            return
        if stop.is_set() and not shown["announced"]:
            shown["announced"] = True
            print("\nstopping: finalising the file ...", flush=True)
        now = time.monotonic()
        if now - shown["last"] >= (0.5 if tty else 1.0):
            shown["last"] = now
            line = st.line()
            if tty:
                print("\r" + line[:160].ljust(120), end="", flush=True)
            else:
                print(line, flush=True)

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        res = record_session(req, devices, on_start=on_start, on_status=on_status,
                             stop_event=stop)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        if tty and not quiet:
            print()
    if res.abandoned:
        # A write failed (disk full, I/O error): the file was left as a crash leaves it and the
        # HDF5 library must not tear down (it would retry the writes). Leave now.
        print(f"{prog}: error: {res.error}", file=sys.stderr, flush=True)
        sys.stdout.flush()
        os._exit(1)
    if res.error:
        raise CommandError(res.error)
    st = res.status
    frames = ", ".join(f"{n} {s.frames} frames ({s.dropped} dropped)" for n, s in st.streams.items())
    print(f"saved {res.path}: {frames}, {st.elapsed_s:.1f} s, {st.file_bytes / 1e6:.1f} MB")
    if res.frames == 0:
        raise CommandError("no frames were recorded (is the device sending?)")
    return 0
