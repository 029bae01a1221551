"""capture replay: re-emit a session (or HOT sequence) through the replay drivers."""
from __future__ import annotations

import argparse

from capture.args import number

NAME = "replay"
HELP = "re-emit a session's glove and camera streams through the replay drivers"
DESCRIPTION = """Play a session file (or a HOT sequence directory) back in real time through the
replay drivers (the same device interface as the real glove and camera) and print the rates.
--glove-out streams the glove part as the real glove's wire format onto a pseudo-terminal, so
any glove reader (capture glove-monitor /dev/pts/N, another recorder) can consume it."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("source", help="session file (.h5) or HOT sequence directory")
    p.add_argument("--speed", type=number(min=0, min_open=True, max=1000), default=1.0,
                   help="playback speed factor (default 1)")
    p.add_argument("--loop", action="store_true", help="loop until Ctrl-C / --seconds")
    p.add_argument("--seconds", type=number(min=0, min_open=True, unit="s"),
                   help="stop after S seconds")
    p.add_argument("--glove-out", action="store_true",
                   help="also write the glove stream (wire format) to a pseudo-terminal")
    p.add_argument("--byte-order", choices=("little", "big"), default="little",
                   help="byte order of --glove-out frames (default little)")
    p.add_argument("--quiet", action="store_true", help="only the final summary")


def run(args) -> int:
    import os
    import sys
    import time
    from pathlib import Path

    from capture.cli import CommandError
    from drivers.device import DeviceError, DeviceNotFound, DeviceState
    from sessions.sources import SOURCES

    src = Path(args.source)
    if not src.exists():
        raise CommandError(f"{src}: no such file or directory")
    rates = {}
    if src.is_file():
        from sessions.format import SessionFormatError
        from sessions.reader import Session

        try:
            with Session(src) as s:
                for name, st in (("glove", s.glove), ("camera", s.camera)):
                    if st is not None and len(st) >= 2:
                        t = st.t_host_ns
                        dur = (int(t[-1]) - int(t[0])) / 1e9
                        rates[name] = (len(st) - 1) / dur if dur > 0 else 30.0
                    elif st is not None and len(st):
                        rates[name] = 30.0
        except SessionFormatError as e:
            raise CommandError(str(e)) from None
        if not rates:
            raise CommandError(f"{src} holds no frames to replay")
    else:
        rates = {"glove": 30.0, "camera": 30.0}   # HOT: one force array per point cloud
    devs = {}
    for name in ("glove", "camera"):
        if name in rates:
            devs[name] = SOURCES.open(f"replay:{src}", name, rate_hz=rates[name] * args.speed,
                                      loop=args.loop)
    master = slave = None
    if args.glove_out and "glove" in devs:
        import tty

        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        print(f"glove stream on {os.ttyname(slave)}", flush=True)
    from drivers.glove_codec import encode_frame

    served = {n: 0 for n in devs}
    t0 = time.monotonic()
    last = t0
    try:
        for d in devs.values():
            d.start()
        while True:
            time.sleep(0.05)
            for name, d in devs.items():
                for fr in d.read_available():
                    served[name] += 1
                    if master is not None and name == "glove":
                        try:
                            os.write(master, encode_frame(fr.raw, args.byte_order))
                        except BlockingIOError:
                            pass   # nobody reading: drop, as a UART would
            now = time.monotonic()
            if not args.quiet and now - last >= 1.0:
                last = now
                parts = [f"{n} {served[n] / (now - t0):5.1f}/s {served[n]} fr" for n in devs]
                print(f"replay {now - t0:6.1f} s | " + " | ".join(parts), flush=True)
            if args.seconds is not None and now - t0 >= args.seconds:
                break
            if all(d.state is DeviceState.FINISHED and not d._queue for d in devs.values()):
                break
            for d in devs.values():
                if d.state is DeviceState.LOST:
                    raise DeviceError(str(d.error))
    except KeyboardInterrupt:
        pass
    except DeviceNotFound as e:
        raise CommandError(str(e)) from None
    finally:
        for d in devs.values():
            d.close()
        for fd in (master, slave):
            if fd is not None:
                os.close(fd)
    dur = time.monotonic() - t0
    print(f"replayed {src}: " + ", ".join(f"{n} {served[n]} frames" for n in devs)
          + f" in {dur:.1f} s", file=sys.stdout)
    return 0
