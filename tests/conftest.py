"""Shared fixtures. Tests that need ../shared skip with a clear reason when it is absent."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
os.environ.setdefault("DEPTHAI_TELEMETRY", "0")

from helpers import HOT_SAMPLE_SEQ, SHARED


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    if not SHARED.is_dir():
        pytest.skip(f"reference material not found at {SHARED} (set VITAM_SHARED)")
    return SHARED


@pytest.fixture(scope="session")
def hot_sample_seq() -> Path:
    """The 16-frame HOT sample sequence directory (DepthNNN) from ../shared."""
    if not HOT_SAMPLE_SEQ.is_dir():
        pytest.skip(f"HOT sample not found at {HOT_SAMPLE_SEQ}")
    return HOT_SAMPLE_SEQ


@pytest.fixture
def virtual_glove():
    """A running virtual glove (40 Hz, press pattern); yields it, path in ``.path``."""
    from drivers.virtual_glove import VirtualGlove

    g = VirtualGlove(rate_hz=40.0)
    g.start()
    try:
        yield g
    finally:
        g.stop()


@pytest.fixture
def window(qtbot, tmp_path):
    """The app's main window (no OpenGL), shown offscreen, sessions in ``tmp_path``."""
    from capture.gui.app import make_app
    from capture.gui.main_window import MainWindow

    make_app()
    w = MainWindow(sessions_dir=tmp_path, use_gl=False)
    qtbot.addWidget(w)
    w.show()
    yield w
    w.close()


@pytest.fixture(scope="session")
def tiny_box_sim(tmp_path_factory):
    """Two 2-frame simulated box grasps (80 x 56 depth, 500 occupancy samples, seed 3) in the
    HOT layout with train/val/test lists: the network tests' data (read-only)."""
    from recon.sim.generate import SimConfig, generate

    out = tmp_path_factory.mktemp("tiny_box_sim")
    generate(out, SimConfig(categories=("box",), sequences=2, frames=2, seed=3, width=80,
                            height=56, occupancy_points=500, protocol="full"), workers=1)
    return out

