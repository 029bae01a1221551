"""The depthai adapter: the fake's API against the installed depthai, discovery, telemetry
environment, clocks. Uses the real depthai module but never opens a device."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import types
from datetime import timedelta
from pathlib import Path

import pytest

from drivers import depthai_adapter as da
from drivers.device import DeviceError
from drivers.oak import OakCamera

sys.path.insert(0, str(Path(__file__).parent))
from helpers.oak_fake import FAKE_API, FakeHardware, World, make_fake_dai  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def real_dai():
    try:
        return da.load_depthai()
    except DeviceError as e:
        pytest.skip(str(e))


def _resolve(root, path: str):
    obj = root
    for part in path.split("."):
        obj = getattr(obj, part)
    return obj


@pytest.mark.parametrize("path,kwargs", FAKE_API, ids=[p for p, _ in FAKE_API])
def test_every_call_the_fake_mimics_exists_in_depthai(real_dai, path, kwargs):
    obj = _resolve(real_dai, path)
    doc = getattr(obj, "__doc__", "") or ""
    for kw in kwargs:   # keyword arguments we pass by name must be in the binding's signature
        assert f"{kw}:" in doc, f"{path} has no keyword {kw!r}"


def test_fake_implements_the_same_paths():
    fake = make_fake_dai(World(FakeHardware()))
    for path, _ in FAKE_API:
        if path.startswith(("Node.", "StereoDepthConfig.PostProcessing", "CalibrationHandler",
                            "ImgTransformation", "ImgFrame.get", "MessageQueue.get",
                            "MessageQueue.try", "Device.get", "Device.read", "Device.close",
                            "DeviceInfo.", "node.", "Pipeline.", "StereoDepthConfig.set",
                            "StereoDepthConfig.post")):
            continue   # instance attributes / nested objects: exercised by the driver tests
        _resolve(fake, path)


def test_stereo_settings_apply_to_a_real_depthai_config(real_dai):
    """The one part of the pipeline set-up that runs without a device: StereoDepthConfig."""
    cfg = real_dai.StereoDepthConfig()
    s = da.StreamSettings(confidence_threshold=180, median="5x5", speckle=True, spatial=True,
                          temporal=False, min_depth_mm=200, max_depth_mm=1100)
    da.apply_stereo_config(real_dai, cfg, s)
    assert cfg.getConfidenceThreshold() == 180
    assert cfg.getMedianFilter() == real_dai.MedianFilter.KERNEL_5x5
    pp = cfg.postProcessing
    assert pp.speckleFilter.enable and pp.spatialFilter.enable and not pp.temporalFilter.enable
    assert (pp.thresholdFilter.minRange, pp.thresholdFilter.maxRange) == (200, 1100)


def test_every_filter_parameter_applies_to_a_real_depthai_config(real_dai):
    cfg = real_dai.StereoDepthConfig()
    s = da.StreamSettings(speckle_range=30, spatial_alpha=0.25, spatial_delta=8,
                          spatial_hole_filling_radius=5, spatial_iterations=3,
                          temporal_alpha=0.75, temporal_persistency="VALID_8_OUT_OF_8",
                          decimation_factor=2, median="7x7")
    da.apply_stereo_config(real_dai, cfg, s)
    pp = cfg.postProcessing
    assert pp.speckleFilter.speckleRange == 30
    assert pp.spatialFilter.alpha == pytest.approx(0.25) and pp.spatialFilter.delta == 8
    assert (pp.spatialFilter.holeFillingRadius, pp.spatialFilter.numIterations) == (5, 3)
    assert pp.temporalFilter.alpha == pytest.approx(0.75)
    assert pp.temporalFilter.persistencyMode == \
        real_dai.StereoDepthConfig.PostProcessing.TemporalFilter.PersistencyMode.VALID_8_OUT_OF_8
    assert pp.decimationFilter.decimationFactor == 2
    assert cfg.getMedianFilter() == real_dai.MedianFilter.KERNEL_7x7


def test_mid_exposure_stamps_use_the_real_binding_overload(real_dai):
    """A real ImgFrame takes CameraExposureOffset.MIDDLE (the overload the adapter calls;
    a fresh frame has no exposure time, so MIDDLE equals the plain stamp here)."""
    f = real_dai.ImgFrame()
    f.setTimestamp(timedelta(seconds=10))
    f.setTimestampDevice(timedelta(seconds=3))
    mid = da.exposure_middle(real_dai)
    assert mid is real_dai.CameraExposureOffset.MIDDLE
    assert da.frame_time_ns(f, "getTimestamp", mid) == (10 * 10**9, True)
    assert da.frame_time_ns(f, "getTimestampDevice", mid) == (3 * 10**9, True)


def test_discovery_with_no_device_returns_an_empty_list(real_dai):
    found = OakCamera.discover()
    if found:
        pytest.skip(f"an OAK device is attached: {found}")
    assert found == []


def test_discovery_reports_fields_without_opening():
    hw = FakeHardware("14442C10D13EABCE00", name="192.168.1.44")
    fake = make_fake_dai(World(hw))
    found = OakCamera.discover(dai=fake)
    assert found == [{"kind": "oak", "id": "14442C10D13EABCE00", "name": "192.168.1.44",
                      "state": "unbooted", "protocol": "usb_vsc", "platform": "myriad_x"}]
    assert hw.opens == 0 and hw.pipeline is None


def test_a_hung_discovery_times_out_instead_of_hanging():
    release = threading.Event()

    class Device:
        @staticmethod
        def getAllAvailableDevices():
            release.wait(30)
            return []

    fake = types.SimpleNamespace(Device=Device, __version__="3.12.0")
    try:
        with pytest.raises(DeviceError, match="did not finish"):
            da.list_devices(timeout_s=0.2, dai=fake)
    finally:
        release.set()


def test_a_failing_discovery_is_one_clear_error():
    class Device:
        @staticmethod
        def getAllAvailableDevices():
            raise RuntimeError("libusb: LIBUSB_ERROR_ACCESS\nmore detail")

    fake = types.SimpleNamespace(Device=Device, __version__="3.12.0")
    with pytest.raises(DeviceError, match="OAK discovery failed: libusb"):
        da.list_devices(dai=fake)


def test_telemetry_is_off_by_default_and_user_settings_win():
    code = ("import os, json; from drivers import depthai_adapter as da; da.load_depthai(); "
            "print(json.dumps({k: os.environ.get(k) for k in da.TELEMETRY_ENV}))")
    env = {k: v for k, v in os.environ.items() if not k.startswith("DEPTHAI_")}
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["DEPTHAI_TELEMETRY"] == "0"
    assert got["DEPTHAI_DISABLE_CRASHDUMP_COLLECTION"] == "1"
    assert out.stdout.count("\n") == 1      # depthai's import-time warnings are silenced
    env["DEPTHAI_LEVEL"] = "info"
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True,
                         text=True, timeout=60)
    assert json.loads(out.stdout.strip().splitlines()[-1])["DEPTHAI_LEVEL"] == "info"


def test_importing_the_driver_does_not_import_depthai():
    code = ("import sys; import drivers.oak, drivers.pointcloud, capture.commands.camera_preview;"
            " print('depthai' in sys.modules, 'torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True,
                         timeout=60)
    assert out.stdout.split() == ["False", "False"], out.stderr


def test_timedelta_conversion_is_exact():
    assert da.td_to_ns(timedelta(days=1, seconds=2, microseconds=3)) == \
        (86400 + 2) * 10**9 + 3000
    assert da.td_to_ns(timedelta(microseconds=-5)) == -5000


def test_depthai_clock_maps_onto_monotonic(real_dai):
    import time

    cm = da.ClockMap(real_dai)
    a = time.monotonic_ns()
    t = cm.to_host_ns(real_dai.Clock.now())
    b = time.monotonic_ns()
    assert a - 2_000_000 <= t <= b + 2_000_000     # same instant, within 2 ms
    if sys.platform.startswith("linux"):
        assert abs(cm.offset_ns) < 100_000         # steady_clock is CLOCK_MONOTONIC there


def test_old_depthai_is_refused(monkeypatch):
    fake = types.ModuleType("depthai")
    fake.__version__ = "2.28.0"
    monkeypatch.setitem(sys.modules, "depthai", fake)
    monkeypatch.setattr(da, "_dai_module", None)
    with pytest.raises(DeviceError, match="needs depthai 3.x"):
        da.load_depthai()
