"""Helpers the tests import (``from helpers import ...``); fixtures live in conftest.py.

Submodules: ``tap_session`` (a synthetic session with glove/camera taps), ``force_opt_toys``
(toy hands and objects for the optimiser), ``oak_fake`` (a fake depthai at the hardware layer).
"""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
SHARED = Path(os.environ.get("VITAM_SHARED", REPO.parent / "shared"))
HOT_SAMPLE_SEQ = SHARED / "hot_sample" / "000" / "bottle05" / "Sequence001" / "Depth013"

CAPTURE = [sys.executable, "-m", "capture"]


def run_capture(*args, timeout: float = 60, **kw):
    """Run the real `capture` CLI in a subprocess; returns CompletedProcess (text)."""
    return subprocess.run(CAPTURE + [str(a) for a in args], capture_output=True, text=True,
                          timeout=timeout, cwd=kw.pop("cwd", REPO), **kw)


def assert_one_line_error(proc) -> None:
    """A failed command: non-zero exit, a short message on stderr, no traceback."""
    assert proc.returncode != 0, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr and "Traceback" not in proc.stdout
    lines = [l for l in proc.stderr.splitlines() if l.strip()]
    assert 1 <= len(lines) <= 2, proc.stderr
