"""`capture`: the command-line entry point.

Subcommands live in ``capture/commands/<name>.py``; each module defines ``NAME``, ``HELP``,
``add_arguments(parser)`` and ``run(args) -> int`` and is found automatically. Command modules
import only argparse at top level, so ``capture --help`` and light commands such as
``glove-dump`` never pull in torch or Qt.
"""
from __future__ import annotations

import argparse
import importlib
import logging
import pkgutil
import sys

from drivers.errors import first_line

from . import commands as _commands_pkg
from .args import OneLineParser

EPILOG = """\
examples:
  capture emulate-glove --rate 40            virtual glove on a pseudo-terminal
  capture glove-monitor emulated --seconds 5 live rate, errors and busiest regions
  capture record --glove emulated --camera replay:DIR --duration 10
  capture info recordings/SESSION.h5
Run 'capture COMMAND --help' for the options of one command.
-v / --log-level INFO shows device lifecycle lines (open, lost, reconnect, drops) on stderr.
"""

LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR")
LOG_FORMAT = "capture: %(levelname)s %(name)s: %(message)s"


class CommandError(Exception):
    """A failure to report as one line (exit code ``code``)."""

    def __init__(self, message: str, code: int = 1) -> None:
        super().__init__(message)
        self.code = code


def _command_modules():
    mods = []
    for info in sorted(pkgutil.iter_modules(_commands_pkg.__path__), key=lambda i: i.name):
        if info.name.startswith("_"):
            continue
        mod = importlib.import_module(f"{_commands_pkg.__name__}.{info.name}")
        if hasattr(mod, "NAME") and hasattr(mod, "run"):
            mods.append(mod)
    return mods


def build_parser() -> argparse.ArgumentParser:
    from importlib.metadata import PackageNotFoundError, version

    try:
        ver = version("vitam-capture")
    except PackageNotFoundError:
        ver = "unknown"
    parser = OneLineParser(
        prog="capture",
        description="Record and reconstruct visual-tactile hand-object interaction "
                    "(ViTaM glove + depth camera, ViTaM-D reconstruction).",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"capture {ver}")
    parser.add_argument("--debug", action="store_true",
                        help="show a full traceback on errors (for bug reports)")
    parser.add_argument("-v", "--verbose", action="count", default=0,
                        help="log device lifecycle events to stderr (-v: INFO, -vv: DEBUG)")
    parser.add_argument("--log-level", type=str.upper, choices=LOG_LEVELS, metavar="LEVEL",
                        help=f"log level on stderr, one of {', '.join(LOG_LEVELS)} (default "
                             f"WARNING; overrides -v)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for mod in sorted(_command_modules(), key=lambda m: m.NAME):
        p = sub.add_parser(mod.NAME, help=mod.HELP, description=getattr(mod, "DESCRIPTION", mod.HELP),
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


class _OneLineFormatter(logging.Formatter):
    """One line per record: a message's own line breaks are folded (tracebacks are not
    logged; --debug shows them)."""

    def format(self, record: logging.LogRecord) -> str:
        return " | ".join(l for l in super().format(record).splitlines() if l.strip())


class _StderrHandler(logging.StreamHandler):
    """Writes to whatever ``sys.stderr`` is at the time of the record (a test or a GUI may
    have replaced it since the handler was made)."""

    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, value) -> None:
        pass


def configure_logging(verbose: int = 0, level: str | None = None) -> int:
    """Log to stderr, one line per record: WARNING by default, INFO with -v, DEBUG with -vv,
    or ``level``. Returns the level set. Replaces a handler set by an earlier call."""
    lvl = getattr(logging, level) if level else (
        logging.WARNING if verbose <= 0 else logging.INFO if verbose == 1 else logging.DEBUG)
    root = logging.getLogger()
    for h in list(root.handlers):
        if getattr(h, "_capture_cli", False):
            root.removeHandler(h)
    handler = _StderrHandler()
    handler.setFormatter(_OneLineFormatter(LOG_FORMAT))
    handler._capture_cli = True
    root.addHandler(handler)
    root.setLevel(lvl)
    return lvl


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    configure_logging(args.verbose, args.log_level)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    try:
        return int(args._run(args) or 0)
    except KeyboardInterrupt:
        print("capture: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0
    except CommandError as e:
        print(f"capture {args.command}: error: {e}", file=sys.stderr)
        return e.code
    except Exception as e:  # one clear line, never a traceback (unless --debug)
        if args.debug:
            raise
        from capture.interrupts import interrupted

        if interrupted(e):   # Ctrl-C inside a C extension's import comes out as ImportError
            print("capture: interrupted", file=sys.stderr)
            return 130
        msg = first_line(e)
        known = _is_user_error(e)
        prefix = "error" if known else f"internal error ({type(e).__name__})"
        print(f"capture {args.command}: {prefix}: {msg}", file=sys.stderr)
        if not known:
            print("  (run with --debug for the traceback and report it)", file=sys.stderr)
        return 1


def _is_user_error(e: Exception) -> bool:
    """Errors whose message is meant for the user (bad input, missing device, bad file)."""
    if isinstance(e, (OSError, ValueError, LookupError, TimeoutError)):
        return True
    from drivers.device import DeviceError

    return isinstance(e, DeviceError)


if __name__ == "__main__":
    # Run the package's copy of this module: as __main__ it would define a second CommandError.
    from capture.cli import main as _main

    sys.exit(_main())
