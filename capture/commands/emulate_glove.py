"""capture emulate-glove: a virtual glove on a pseudo-terminal."""
from __future__ import annotations

import argparse

NAME = "emulate-glove"
HELP = "run a virtual glove on a pseudo-terminal (prints its device path first)"
DESCRIPTION = """Open a pseudo-terminal pair and stream glove frames into it, exactly as a USB
glove would. The first line on stdout is the path of the device end (e.g. /dev/pts/5); open it
with any glove command ('capture glove-monitor /dev/pts/5'). Stops on Ctrl-C/SIGTERM or after
--duration seconds. Every frame carries its index in two unconnected cells (23,46)/(23,47)."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    from capture.args import integer, number

    p.add_argument("--rate", type=number(min=0, min_open=True, max=100_000, unit="Hz"),
                   default=40.0, metavar="HZ",
                   help="frame rate (default 40; capped by the baud budget)")
    p.add_argument("--byte-order", choices=("little", "big"), default="little")
    p.add_argument("--pattern", default="press", metavar="press|wave|hot:DIR",
                   help="signal: synthetic grasp (press), travelling wave, or replay a HOT "
                        "sequence's force arrays (hot:DIR)")
    p.add_argument("--faults", default="", metavar="LIST",
                   help="comma list of noise,bitflip,truncate,text to inject")
    p.add_argument("--fault-rate", type=number(min=0, max=1), default=0.05,
                   help="probability per frame of an injected fault (default 0.05)")
    p.add_argument("--corrupt-fraction", type=number(min=0, max=1), default=0.0, metavar="F",
                   help="fraction of frames sent with one corrupted byte: each is exactly one "
                        "frame lost on the wire (default 0)")
    p.add_argument("--duration", type=number(min=0, min_open=True, unit="s"), metavar="S",
                   help="stop after S seconds")
    p.add_argument("--baud", type=integer(min=0), default=921600,
                   help="emulated line rate for pacing (0 = unlimited; default 921600)")
    p.add_argument("--seed", type=integer(min=0), default=0)


def run(args) -> int:
    import signal
    import sys
    import threading

    from capture.cli import CommandError
    from drivers.virtual_glove import VirtualGlove, VirtualGloveConfig, parse_faults

    if args.rate <= 0:
        raise CommandError("--rate must be > 0")
    if args.duration is not None and args.duration <= 0:
        raise CommandError("--duration must be > 0")
    if not 0 <= args.fault_rate <= 1:
        raise CommandError("--fault-rate must be between 0 and 1")
    try:
        faults = parse_faults(args.faults)
        cfg = VirtualGloveConfig(rate_hz=args.rate, byte_order=args.byte_order,
                                 pattern=args.pattern, faults=faults, fault_rate=args.fault_rate,
                                 duration_s=args.duration, baudrate=args.baud, seed=args.seed,
                                 corrupt_fraction=args.corrupt_fraction)
        glove = VirtualGlove(cfg)
    except ValueError as e:
        raise CommandError(str(e)) from None
    stop = threading.Event()

    def on_signal(signum, frame):
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    path = glove.start()
    print(path, flush=True)
    try:
        while not stop.is_set() and not glove.done.is_set():
            stop.wait(0.1)
    finally:
        glove.stop()
    st = glove.stats
    print(f"virtual glove: sent {st.frames_sent} frames ({st.bytes_sent} bytes, "
          f"{st.faulty_frames + st.frames_corrupted} corrupted on purpose, "
          f"{st.bytes_dropped} bytes unread)",
          file=sys.stderr)
    return 0
