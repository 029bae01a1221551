"""Checked argument types for every `capture` command, and a parser whose errors are one line.

``argparse``'s ``type=float`` accepts ``nan`` and ``inf`` (``nan <= 0`` is False, so a later
"must be positive" check lets it through); every numeric option of every command uses one of the
types below instead, so a bad number is refused at parse time with the same kind of message:

    p.add_argument("--duration", type=number(min=0, min_open=True, unit="s"))
    p.add_argument("--baud", type=integer(min=1))
"""
from __future__ import annotations

import argparse
import math
from typing import Callable


def _bounds_text(min: float | None, max: float | None, min_open: bool, max_open: bool,
                 unit: str) -> str:
    u = f" {unit}" if unit else ""
    parts = []
    if min is not None:
        parts.append(f"{'>' if min_open else '>='} {min:g}{u}")
    if max is not None:
        parts.append(f"{'<' if max_open else '<='} {max:g}{u}")
    return " and ".join(parts)


def number(*, min: float | None = None, max: float | None = None, min_open: bool = False,
           max_open: bool = False, unit: str = "") -> Callable[[str], float]:
    """An argparse type: a finite float within the bounds (``min_open``: strictly greater)."""
    bounds = _bounds_text(min, max, min_open, max_open, unit)
    want = "a finite number" + (f" {bounds}" if bounds else "")

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {want}, got {text!r}") from None
        if not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"expected {want}, got {text!r}")
        if min is not None and (v < min or (min_open and v == min)):
            raise argparse.ArgumentTypeError(f"expected {want}, got {text!r}")
        if max is not None and (v > max or (max_open and v == max)):
            raise argparse.ArgumentTypeError(f"expected {want}, got {text!r}")
        return v

    parse.__name__ = "number"      # argparse names the type in some messages
    return parse


def integer(*, min: int | None = None, max: int | None = None, unit: str = "") -> Callable[[str], int]:
    """An argparse type: a whole number within the bounds (inclusive)."""
    bounds = _bounds_text(min, max, False, False, unit)
    want = "a whole number" + (f" {bounds}" if bounds else "")

    def parse(text: str) -> int:
        try:
            v = int(text, 10)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {want}, got {text!r}") from None
        if (min is not None and v < min) or (max is not None and v > max):
            raise argparse.ArgumentTypeError(f"expected {want}, got {text!r}")
        return v

    parse.__name__ = "integer"
    return parse


def add_threads_argument(p: argparse.ArgumentParser,
                         help: str = "torch threads (default: torch's own)") -> None:
    """``--threads N``: torch's thread count, 1 .. ``recon.net.config.MAX_THREADS``."""
    from recon.net.config import MAX_THREADS

    p.add_argument("--threads", type=integer(min=1, max=MAX_THREADS), default=None, help=help)


def add_turns_argument(p: argparse.ArgumentParser) -> None:
    """``--turns N``: the network's test-time turns (``recon.net.Tracker``), 1 ..
    ``recon.net.orientation.MAX_TURNS``."""
    from recon.net.orientation import MAX_TURNS

    p.add_argument("--turns", type=integer(min=1, max=MAX_TURNS), default=1, metavar="N",
                   help="read each frame N times, turned about the vertical, and average: "
                        "more accurate, about N times the network's time (default 1; "
                        "docs/network.md, 'Test-time turns')")


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are one line on stderr (exit code 2), pointing at
    ``--help`` instead of printing the whole usage block."""

    def error(self, message: str):   # noqa: D401  (argparse's API)
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


def missing_dir(path) -> str | None:
    """Why ``path`` cannot be a data directory ("X: no such directory", "X is a file, not a
    directory"), or None when it is one."""
    from pathlib import Path

    p = Path(path)
    if p.is_dir():
        return None
    return f"{path} is a file, not a directory" if p.exists() else f"{path}: no such directory"
