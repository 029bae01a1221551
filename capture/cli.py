"""`capture`: the command-line entry point.

Subcommands live in ``capture/commands/<name>.py``; each module defines ``NAME``, ``HELP``,
``add_arguments(parser)`` and ``run(args) -> int`` and is found automatically. Command modules
import only argparse at top level, so ``capture --help`` and light commands such as
``glove-dump`` never pull in torch or Qt.
"""
from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys

from drivers.errors import first_line

from . import commands as _commands_pkg

EPILOG = """\
examples:
  capture emulate-glove --rate 40            virtual glove on a pseudo-terminal
  capture glove-monitor emulated --seconds 5 live rate, errors and busiest regions
  capture record --glove emulated --camera replay:DIR --duration 10
  capture info recordings/SESSION.h5
Run 'capture COMMAND --help' for the options of one command.
"""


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
    parser = argparse.ArgumentParser(
        prog="capture",
        description="Record and reconstruct visual-tactile hand-object interaction "
                    "(ViTaM glove + depth camera, ViTaM-D reconstruction).",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"capture {ver}")
    parser.add_argument("--debug", action="store_true",
                        help="show a full traceback on errors (for bug reports)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for mod in sorted(_command_modules(), key=lambda m: m.NAME):
        p = sub.add_parser(mod.NAME, help=mod.HELP, description=getattr(mod, "DESCRIPTION", mod.HELP),
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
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
