"""capture demo: record ~10 s from the virtual glove and a replay camera, then show the file."""
from __future__ import annotations

import argparse

NAME = "demo"
HELP = "record ~10 s from the virtual glove + a replay camera (self-generated data), then show it"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--duration", type=float, default=10.0, help="seconds to record (default 10)")
    p.add_argument("--out", metavar="FILE.h5", help="default ./recordings/demo-<UTC>.h5")


def run(args) -> int:
    import sys
    import tempfile

    from capture.cli import CommandError
    from capture.commands import info, record, validate
    from sessions.demo_data import write_demo_sequence
    from sessions.record import RecordRequest, default_out

    if args.duration <= 0:
        raise CommandError("--duration must be > 0")
    out = args.out or default_out(prefix="demo-")
    with tempfile.TemporaryDirectory(prefix="vitam-demo-") as tmp:
        seq = write_demo_sequence(tmp)
        print(f"demo: generated a HOT-style sequence in {seq}")
        print(f"demo: recording {args.duration:g} s: virtual glove (40 Hz) + replay camera (30 fps, looped)")
        req = RecordRequest(out=out, glove="emulated", camera=f"replay:{seq}",
                            duration_s=args.duration,
                            metadata={"subject": "demo", "object": "demobox", "task": "demo",
                                      "notes": "capture demo", "command": " ".join(sys.argv[1:])},
                            glove_rate_hz=40.0, replay_rate_hz=30.0, replay_loop=True)
        rc = record.record_and_report(req, prog="capture demo")
        if rc:
            return rc
    print()
    info.show(out)
    return validate.check(out)
