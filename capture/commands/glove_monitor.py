"""capture glove-monitor: live text view of a glove stream."""
from __future__ import annotations

import argparse

NAME = "glove-monitor"
HELP = "live view of a glove: frame rate, errors, drops and the most loaded regions"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from capture.args import integer, number
    from drivers.sources import SOURCES

    p.add_argument("port", metavar="GLOVE",
                   help=f"glove source: {SOURCES.help('glove', exclude=('none',))} "
                        f"(e.g. /dev/ttyUSB0, socket://HOST:PORT)")
    p.add_argument("--seconds", type=number(min=0, min_open=True, unit="s"), metavar="S",
                   help="stop after S seconds")
    p.add_argument("--baud", type=integer(min=1), default=921600)
    p.add_argument("--calib", metavar="FILE", help="calibration file (default: the built-in table)")
    p.add_argument("--top", type=integer(min=1, max=100), default=3,
                   help="number of regions to show (default 3)")
    p.add_argument("--stall-timeout", type=number(min=0, max=3600, unit="s"), default=2.0,
                   metavar="S", help="no frame for S seconds is a stall (default 2; 0: off)")
    p.add_argument("--reset-board", action="store_true",
                   help="assert DTR and RTS on open (reboots boards with an auto-reset "
                        "circuit; by default both stay deasserted)")
    p.add_argument("--shared", action="store_true",
                   help="do not lock the port (by default a second program gets 'port busy')")


def run(args) -> int:
    from capture.cli import CommandError
    from capture.commands._live import monitor
    from drivers.glove_convert import GloveCalibration, default_calibration
    from drivers.glove_layout import default_layout

    if args.seconds is not None and args.seconds <= 0:
        raise CommandError("--seconds must be > 0")
    calib = GloveCalibration.load(args.calib) if args.calib else default_calibration()
    from sessions.sources import open_glove

    layout = default_layout()
    glove = open_glove(args.port, baudrate=args.baud, stall_timeout_s=args.stall_timeout,
                       dtr=args.reset_board, rts=args.reset_board, exclusive=not args.shared)

    def describe(c, fr) -> str:
        top = ""
        if fr is not None:
            m = layout.region_means(calib.force(fr.raw), calib.mask)
            order = m.argsort()[::-1][: args.top]
            top = "  ".join(f"{layout.region_names[j]}={m[j]:.3g}" for j in order)
        stalled = "  STALLED" if getattr(glove, "stalled", False) else ""
        return (f"crc-err {getattr(c, 'checksum_errors', 0)}  skipped "
                f"{getattr(c, 'bytes_skipped', 0)} B  lost {getattr(c, 'frames_lost', 0)}"
                f"  dropped {c.dropped}  stalls {getattr(c, 'stalls', 0)}{stalled}"
                f"  order {glove.byte_order or '-'}  | {top}")

    monitor(glove, args.seconds, describe)
    if glove.counters.frames == 0:
        raise CommandError(f"no glove frames received from {glove}")
    return 0
