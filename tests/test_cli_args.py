"""The checked argument types (capture/args.py) and one-line usage errors."""
from __future__ import annotations

import argparse
import math

import pytest

from capture.args import OneLineParser, integer, number
from helpers import run_capture


@pytest.mark.parametrize("text", ["nan", "NaN", "inf", "-inf", "1e999", "abc", ""])
def test_number_refuses_what_is_not_a_finite_number(text):
    with pytest.raises(argparse.ArgumentTypeError, match="finite number"):
        number()(text)


def test_number_bounds_open_and_closed():
    pos = number(min=0, min_open=True, unit="s")
    assert pos("0.5") == 0.5
    with pytest.raises(argparse.ArgumentTypeError, match=r"> 0 s, got '0'"):
        pos("0")
    nonneg = number(min=0)
    assert nonneg("0") == 0.0
    with pytest.raises(argparse.ArgumentTypeError, match=">= 0"):
        nonneg("-1e-9")
    frac = number(min=0, max=1, max_open=True)
    assert math.isclose(frac("0.999"), 0.999)
    with pytest.raises(argparse.ArgumentTypeError, match="< 1"):
        frac("1")


def test_integer_refuses_fractions_and_out_of_range():
    baud = integer(min=1)
    assert baud("921600") == 921600
    for bad in ("0", "-5", "1.5", "nan", "1e3"):
        with pytest.raises(argparse.ArgumentTypeError, match="whole number"):
            baud(bad)


def test_parser_errors_are_one_line(capsys):
    p = OneLineParser(prog="capture demo-cmd")
    p.add_argument("--rate", type=number(min=0, min_open=True))
    with pytest.raises(SystemExit) as e:
        p.parse_args(["--rate", "nan"])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["capture demo-cmd: error: argument --rate: expected a finite number > 0, "
                   "got 'nan' (see 'capture demo-cmd --help')"]


def test_the_cli_uses_the_one_line_parser_for_every_subcommand():
    proc = run_capture("calibrate", "tare", "--seconds")
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("capture calibrate tare: error:"), proc.stderr
    proc = run_capture("calibrate", "tare", "--no-such-option")
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and "--no-such-option" in lines[0], proc.stderr


def _parsers(p: argparse.ArgumentParser, name: str = "capture"):
    yield name, p
    for a in p._actions:
        if isinstance(a, argparse._SubParsersAction):
            for sub, sp in a.choices.items():
                yield from _parsers(sp, f"{name} {sub}")


def test_no_command_takes_a_bare_float_or_int():
    """argparse's float() takes nan and inf (and a later 'must be > 0' check lets nan through:
    'replay --seconds nan' replayed the whole session), so every numeric option of every
    command uses the checked types."""
    from capture.cli import build_parser
    bare = [f"{name} {'/'.join(a.option_strings) or a.dest}"
            for name, p in _parsers(build_parser()) for a in p._actions
            if a.type in (float, int)]
    assert not bare, bare


@pytest.mark.parametrize("argv", [
    ["replay", "x.h5", "--seconds", "nan"],
    ["replay", "x.h5", "--speed", "inf"],
    ["export", "x.h5", "--hot", "out", "--max-skew-ms", "nan"],
    ["import-hot", "dir", "--out", "x.h5", "--fps", "0"],
    ["demo", "--duration", "inf"],
    ["demo", "--reconstruct-frames", "-1"],
])
def test_bad_numbers_are_refused_before_anything_runs(argv, tmp_path):
    proc = run_capture(*argv, cwd=tmp_path)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and "expected a" in lines[0], proc.stderr
    assert not any(tmp_path.iterdir())          # nothing written (the demo records nothing)
