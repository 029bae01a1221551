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
