"""The OAK's settings on every command that opens a camera (issue 14): the --oak-* flags come
from OakConfig's metadata, reach the (fake) pipeline, are stored in the session, and bad values
are one-line errors; the numeric options of record / camera-preview / calibrate / gui are
checked numbers (finite, bounded)."""
from __future__ import annotations

import argparse
import sys
import threading
from dataclasses import fields
from pathlib import Path

import pytest

from capture.cli import main
from drivers import depthai_adapter as da
from drivers.oak import (OakConfig, add_oak_arguments, flag_name, oak_config_overrides,
                         oak_settings_fields)
from helpers import assert_one_line_error, run_capture

sys.path.insert(0, str(Path(__file__).parent))
from helpers.oak_fake import FakeHardware, World, make_fake_dai  # noqa: E402

DEV = "18443010C1A2B3C4D5"


# ---- one definition: the flags are generated from the dataclass ---------------------------------
def test_every_user_setting_has_a_flag_and_overrides_map_back():
    p = argparse.ArgumentParser()
    add_oak_arguments(p)
    opts = {s for a in p._actions for s in a.option_strings}
    for f in oak_settings_fields():
        assert f"--oak-{flag_name(f)}" in opts, f.name
        if f.metadata["kind"] == "bool":
            assert f"--no-oak-{flag_name(f)}" in opts
    assert "--oak-resolution" in opts and "--oak-color-resolution" in opts
    assert oak_config_overrides(p.parse_args([])) == {}          # nothing given, nothing set
    args = p.parse_args(["--oak-resolution", "1280x800", "--no-oak-subpixel", "--oak-fps", "15",
                         "--oak-confidence", "200", "--oak-median", "off", "--oak-ir-dot", "0.5",
                         "--oak-color", "--oak-color-resolution", "1280x720",
                         "--oak-temporal-persistency", "VALID_8_OUT_OF_8"])
    got = oak_config_overrides(args)
    assert got == {"width": 1280, "height": 800, "subpixel": False, "fps": 15.0,
                   "confidence_threshold": 200, "median": "off", "ir_dot_intensity": 0.5,
                   "color": True, "color_width": 1280, "color_height": 720,
                   "temporal_persistency": "VALID_8_OUT_OF_8"}
    OakConfig(**got)                                             # a valid config


def test_internal_fields_have_no_flag():
    names = {f.name for f in oak_settings_fields()}
    for internal in ("device_id", "queue_size", "reconnect", "stall_timeout_s"):
        assert internal not in names and internal in {f.name for f in fields(OakConfig)}


# ---- the settings reach the pipeline from each command ------------------------------------------
@pytest.fixture
def fake_oak(monkeypatch):
    hw = FakeHardware(DEV)
    fake = make_fake_dai(World(hw))
    monkeypatch.setattr(da, "load_depthai", lambda: fake)
    return hw


def _produce(hw, stop):
    def run():
        hw.wait_streaming(20)
        while not stop.is_set() and hw.streaming:
            try:
                hw.emit(1)
            except RuntimeError:
                break
            stop.wait(0.03)
    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t


SETTINGS = ["--oak-resolution", "1280x720", "--oak-fps", "15", "--no-oak-subpixel",
            "--no-oak-extended-disparity", "--oak-confidence", "210", "--oak-median", "5x5",
            "--no-oak-speckle", "--oak-spatial-alpha", "0.3", "--oak-temporal",
            "--oak-decimation", "2", "--oak-min-depth", "250", "--oak-max-depth", "1000",
            "--oak-ir-dot", "0.6", "--oak-ir-flood", "0.1", "--oak-color",
            "--oak-color-resolution", "1280x720"]


def _assert_pipeline_has_the_settings(hw):
    p = hw.pipeline
    st = p.stereo.settings
    assert st["size"] == (1280, 720) and st["subpixel"] is False and st["extended"] is False
    assert ("Camera.build", p.stereo.pipeline.log[0][1], 15.0) in p.log
    ic = p.stereo.initialConfig
    assert ic.confidence == 210 and ic.median.name == "KERNEL_5x5"
    pp = ic.postProcessing
    assert not pp.speckleFilter.enable and pp.temporalFilter.enable
    assert pp.spatialFilter.alpha == 0.3 and pp.decimationFilter.decimationFactor == 2
    assert (pp.thresholdFilter.minRange, pp.thresholdFilter.maxRange) == (250, 1000)
    assert hw.ir == {"dot": 0.6, "flood": 0.1}
    assert p.color_size == (1280, 720) and [k for _, k in p.queues] == ["depth", "color"]


def test_camera_preview_settings_reach_the_pipeline(fake_oak, capsys):
    hw, stop = fake_oak, threading.Event()
    seen = {}

    def watch():
        hw.wait_streaming(20)
        seen["pipeline"] = hw.pipeline
    t = _produce(hw, stop)
    w = threading.Thread(target=watch, daemon=True)
    w.start()
    try:
        rc = main(["camera-preview", "--camera", f"oak:{DEV}", "--seconds", "1", "--points", "0",
                   *SETTINGS])
    finally:
        stop.set()
        t.join(5)
        w.join(5)
    assert rc == 0, capsys.readouterr()
    hw.pipeline = seen["pipeline"]
    _assert_pipeline_has_the_settings(hw)


def test_record_settings_reach_the_pipeline_and_the_session(fake_oak, tmp_path, capsys):
    from sessions.reader import open_session

    hw, stop = fake_oak, threading.Event()
    out = tmp_path / "oak.h5"
    t = _produce(hw, stop)
    try:
        rc = main(["record", "--camera", f"oak:{DEV}", "--duration", "1.5", "--out", str(out),
                   "--quiet", *SETTINGS])
    finally:
        stop.set()
        t.join(5)
    assert rc == 0, capsys.readouterr()
    _assert_pipeline_has_the_settings(hw)
    with open_session(out) as s:
        cam = s.config["camera"]
    assert cam["device_id"] == DEV
    for k, v in {"width": 1280, "height": 720, "fps": 15.0, "subpixel": False,
                 "confidence_threshold": 210, "median": "5x5", "speckle_filter": False,
                 "spatial_alpha": 0.3, "temporal_filter": True, "decimation_factor": 2,
                 "ir_dot_intensity": 0.6, "color": True}.items():
        assert cam[k] == v, k
    assert OakConfig.from_dict(cam).color_width == 1280


# ---- bad settings: one clear line, in a real subprocess ------------------------------------------
@pytest.mark.parametrize("cmd,args,msg", [
    (["camera-preview"], ["--oak-fps", "nan"], "--oak-fps"),
    (["camera-preview"], ["--fps", "0"], "--fps"),
    (["camera-preview"], ["--oak-confidence", "300"], "--oak-confidence"),
    (["camera-preview"], ["--oak-median", "9x9"], "--oak-median"),
    (["camera-preview"], ["--oak-ir-dot", "2"], "--oak-ir-dot"),
    (["camera-preview"], ["--oak-resolution", "1000x500"], "not supported"),
    (["camera-preview"], ["--oak-color-resolution", "big"], "--oak-color-resolution"),
    (["camera-preview"], ["--oak-min-depth", "900", "--oak-max-depth", "800"], "min_depth_mm"),
    (["camera-preview", "--camera", "synthetic"], ["--oak-ir-dot", "0.5"], "not an OAK"),
    (["record", "--glove", "emulated", "--camera", "synthetic", "--duration", "1"],
     ["--oak-fps", "15"], "not an OAK"),
    (["record", "--camera", "oak"], ["--oak-spatial-alpha", "1.5"], "--oak-spatial-alpha"),
    (["calibrate", "extrinsics", "--camera", "oak"], ["--oak-decimation", "9"], "--oak-decimation"),
    (["calibrate", "extrinsics", "--camera", "synthetic"], ["--oak-color"], "not an OAK"),
    (["gui"], ["--oak-temporal-alpha", "-1"], "--oak-temporal-alpha"),
])
def test_bad_oak_settings_are_one_line_errors(tmp_path, cmd, args, msg):
    r = run_capture(*cmd, *args, cwd=tmp_path)
    assert_one_line_error(r)
    assert msg in r.stderr, r.stderr


# ---- every numeric option of the four commands is a checked number -------------------------------
@pytest.mark.parametrize("cmd,opt,value", [
    (["record", "--glove", "emulated"], "--duration", "nan"),
    (["record", "--glove", "emulated"], "--duration", "inf"),
    (["record", "--glove", "emulated"], "--duration", "0"),
    (["record", "--glove", "emulated"], "--glove-rate", "nan"),
    (["record", "--glove", "emulated"], "--glove-rate", "inf"),
    (["record", "--glove", "emulated"], "--disk-reserve", "nan"),
    (["record", "--glove", "emulated"], "--disk-reserve", "-1"),
    (["record", "--glove", "emulated"], "--baud", "0"),
    (["record", "--glove", "emulated"], "--baud", "9600.5"),
    (["record", "--camera", "replay:x"], "--replay-rate", "nan"),
    (["camera-preview"], "--seconds", "nan"),
    (["camera-preview"], "--points", "-1"),
    (["camera-preview"], "--points", "1.5"),
    (["calibrate", "tare", "--glove", "emulated"], "--seconds", "inf"),
    (["calibrate", "tare", "--glove", "emulated"], "--start", "nan"),
    (["calibrate", "tare", "--glove", "emulated"], "--baud", "0"),
    (["calibrate", "force", "--glove", "emulated"], "--settle", "nan"),
    (["calibrate", "force", "--glove", "emulated"], "--seconds", "0"),
    (["calibrate", "extrinsics", "--camera", "synthetic"], "--frames", "0"),
    (["calibrate", "extrinsics", "--camera", "synthetic"], "--plane-threshold", "nan"),
    (["calibrate", "sync", "x.h5"], "--max-lag", "inf"),
    (["calibrate", "sync", "x.h5"], "--contact-mm", "nan"),
    (["gui"], "--after", "nan"),
    (["gui"], "--fps", "inf"),
    (["gui"], "--fps", "5"),
])
def test_numeric_options_refuse_bad_numbers(tmp_path, cmd, opt, value):
    r = run_capture(*cmd, opt, value, cwd=tmp_path)
    assert r.returncode == 2, r.stdout + r.stderr        # a usage error, at parse time
    assert_one_line_error(r)
    assert opt in r.stderr and "expected" in r.stderr, r.stderr
    assert not list(tmp_path.iterdir())                   # nothing was recorded or written
