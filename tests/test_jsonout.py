"""The CLI's --json output is strict JSON (capture/jsonout.py)."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from capture.jsonout import dumps, finite_or_none


def test_non_finite_numbers_become_null_everywhere():
    doc = {"a": float("nan"), "b": [1.5, float("inf"), (-math.inf, 2)], "c": {"d": np.float64("nan")},
           "e": np.array([1.0, np.nan]), "f": np.int64(3), "g": "nan", "h": None, "i": True}
    out = json.loads(dumps(doc), parse_constant=lambda c: pytest.fail(f"{c} in the output"))
    assert out == {"a": None, "b": [1.5, None, [None, 2]], "c": {"d": None}, "e": [1.0, None],
                   "f": 3, "g": "nan", "h": None, "i": True}
    assert finite_or_none(2.0) == 2.0 and finite_or_none("x") == "x"


def test_keyword_arguments_pass_through():
    from pathlib import Path
    assert dumps({"p": Path("/x")}, default=str) == '{"p": "/x"}'
    assert dumps({"a": 1}, indent=1) == '{\n "a": 1\n}'
