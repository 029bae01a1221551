"""capture validate: check a session file; --repair finishes an interrupted one."""
from __future__ import annotations

import argparse

NAME = "validate"
HELP = "check a session file (exit 0 only if sound); --repair finishes an interrupted recording"
DESCRIPTION = """Check a session file: format and version, dataset lengths, timestamp order,
point offsets, calibration snapshot, event log, and every frame is read once (unless --quick).
Exit status 0 only if the file is sound.

An interrupted recording (killed process, power loss, full disk) stays as OUT.h5.partial;
'capture validate OUT.h5' finds it and reports how many frames can be recovered, and
'capture validate --repair OUT.h5' writes the finished OUT.h5 with every recoverable frame."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("session", help="session file (.h5, or its .partial)")
    p.add_argument("--json", action="store_true", help="one JSON object instead of text")
    p.add_argument("--repair", action="store_true", help="finish an interrupted recording")
    p.add_argument("--out", metavar="FILE", help="with --repair: where to write the finished file")
    p.add_argument("--quick", action="store_true", help="skip reading every frame")
    p.add_argument("--force", action="store_true",
                   help="with --repair: repair even if the file looks like it is being recorded")


def run(args) -> int:
    from capture.cli import CommandError

    if args.out and not args.repair:
        raise CommandError("--out only makes sense with --repair")
    return check(args.session, as_json=args.json, repair=args.repair, out=args.out,
                 quick=args.quick, force=args.force)


def check(session, as_json: bool = False, repair: bool = False, out=None, quick: bool = False,
          force: bool = False) -> int:
    """Print the validation report (text, or one JSON object), repairing first if asked.
    Returns 0 only when the file is sound; a file that is not a session is a one-line
    CommandError in text mode."""
    from capture import jsonout
    from capture.cli import CommandError
    from sessions.format import SessionFormatError
    from sessions.info import check_session

    try:
        res = check_session(session, quick=quick, repair_it=repair, out=out, force=force)
    except SessionFormatError as e:
        raise CommandError(str(e)) from None
    rep = res.report
    if rep.state == "unknown" and not as_json:   # not a session at all: one line
        raise CommandError(rep.problems[0] if rep.problems else f"{session}: cannot validate")
    if as_json:
        d = rep.to_dict()
        if res.repaired:
            d["repaired_to"] = str(res.repaired)
        print(jsonout.dumps(d))
        return 0 if rep.sound else 1
    for line in text_lines(rep, res.repaired):
        print(line)
    return 0 if rep.sound else 1


def text_lines(rep, repaired=None) -> list[str]:
    """The text report of a ``sessions.validate.Report`` (and the repaired file, if any)."""
    out = [f"repaired -> {repaired}"] if repaired else []
    verdict = "sound" if rep.sound else "NOT sound"
    counts = ", ".join(f"{k} {v} frames" for k, v in rep.counts.items())
    out.append(f"{rep.path}: {verdict} ({rep.state}{'; ' + counts if counts else ''})")
    out += [f"  problem: {pr}" for pr in rep.problems]
    out += [f"  note: {w}" for w in rep.warnings]
    return out
