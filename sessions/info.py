"""The two reports on a session file that the command line and the demo print: what it holds
(``session_info``) and whether it is sound, repaired first if asked (``check_session``).

Both return plain data (dicts, ``validate.Report``); printing them is the front end's job.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

from drivers.errors import first_line

from .format import SessionFormatError
from .reader import Session
from .validate import Report, repair, resolve, validate


def session_info(path: str | Path, events: bool = False) -> dict:
    """``Session.summary()`` of ``path`` (or of its ``.partial`` when only that exists); with
    ``events``, the whole event log too under ``event_log`` (t_ns: host monotonic ns, kind,
    detail). A file that is not a session is a one-line SessionFormatError."""
    with Session(resolve(path)) as s:
        d = s.summary()
        if events:
            d["event_log"] = [asdict(e) for e in s.events]
    return d


@dataclass(frozen=True)
class CheckResult:
    """report: the validation of the file (of the repaired file after a repair). repaired: the
    finished file a repair wrote, or None."""

    report: Report
    repaired: Path | None = None


def check_session(path: str | Path, *, quick: bool = False, repair_it: bool = False,
                  out: str | Path | None = None, force: bool = False) -> CheckResult:
    """Validate a session; with ``repair_it``, finish an interrupted one (into ``out``, default
    its final name) and validate the result. ``force`` repairs a file that looks like it is still
    being recorded. quick: skip reading every frame. A failed repair is a one-line
    SessionFormatError."""
    if out is not None and not repair_it:
        raise ValueError("an output file only makes sense with a repair")
    rep = validate(path, quick=quick)
    if repair_it and (rep.repairable or (force and rep.state == "recording")):
        try:
            repaired = repair(rep.path, out=out, force=force)
        except (SessionFormatError, OSError) as e:
            raise SessionFormatError(f"repair failed: {first_line(e)}") from None
        return CheckResult(validate(repaired, quick=quick), Path(repaired))
    return CheckResult(rep)
