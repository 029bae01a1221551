"""OakCamera against the fake depthai (tests/oak_fake.py): frames, configuration, sequence gaps,
queue overwrites, device loss and reconnect, device selection, metadata."""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import pytest

from drivers.camera import DepthFrame
from drivers.device import DeviceLost, DeviceNotFound, DeviceState
from drivers.oak import OakCamera, OakConfig
from drivers.pointcloud import prepare_points

sys.path.insert(0, str(Path(__file__).parent))
from helpers.oak_fake import (DIST_COLOR, EXPOSURE_NS, K_COLOR_NATIVE, K_NATIVE,  # noqa: E402
                              CameraBoardSocket, DepthAlign, FakeHardware, MedianFilter,
                              PresetMode, World, make_fake_dai)

DEV = "1844301011B546F500"


@pytest.fixture
def rig():
    hw = FakeHardware(DEV)
    dai = make_fake_dai(World(hw))
    cams = []

    def make(config=None, device_id=None):
        cam = OakCamera(device_id=device_id, config=config or OakConfig(), dai=dai)
        cams.append(cam)
        return cam

    yield hw, dai, make
    for c in cams:
        c.close()


def wait_for(pred, timeout=5.0):
    end = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > end:
            raise AssertionError("condition not reached")
        time.sleep(0.01)


def test_frames_carry_depth_intrinsics_timestamps_and_sequence(rig):
    hw, dai, make = rig
    cam = make().start()
    hw.wait_streaming()
    before = time.monotonic_ns()
    hw.emit(3)
    frames = [cam.read(5.0) for _ in range(3)]
    after = time.monotonic_ns()
    assert all(isinstance(f, DepthFrame) for f in frames)
    assert [f.seq for f in frames] == [0, 1, 2]
    f = frames[0]
    assert f.depth.dtype == np.uint16 and f.depth.shape == (400, 640)
    assert f.intrinsics == K_NATIVE.scaled(640, 400) and cam.intrinsics_source == "frame"
    # fake: exposure ends 2 ms before emit and lasts 4 ms; the device clock is 1 s behind
    assert before - 5_000_000 <= f.t_host_ns <= after
    assert f.t_host_ns - f.t_device_ns == pytest.approx(1e9, abs=2e3)
    assert f.color is None
    assert cam.state is DeviceState.STREAMING and cam.counters.frames == 3
    pts = prepare_points(f.depth, f.intrinsics)       # the frame feeds point preparation
    assert pts.shape == (1024, 3)


def test_pipeline_is_configured_from_oak_config(rig):
    hw, dai, make = rig
    cfg = OakConfig(width=1280, height=800, fps=15, preset="HIGH_DETAIL", lr_check=False,
                    subpixel=False, extended_disparity=False, confidence_threshold=200,
                    median="off", speckle_filter=False, spatial_filter=False,
                    temporal_filter=True, min_depth_mm=300, max_depth_mm=900,
                    device_queue_size=2)
    make(cfg).start()
    hw.wait_streaming()
    p = hw.pipeline
    st = p.stereo.settings
    assert st == {"preset": PresetMode.HIGH_DETAIL, "size": (1280, 800), "lr_check": False,
                  "subpixel": False, "extended": False, "align": DepthAlign.RECTIFIED_RIGHT}
    ic = p.stereo.initialConfig
    assert ic.confidence == 200 and ic.median is MedianFilter.MEDIAN_OFF
    pp = ic.postProcessing
    assert (pp.speckleFilter.enable, pp.spatialFilter.enable, pp.temporalFilter.enable) == (
        False, False, True)
    assert (pp.thresholdFilter.minRange, pp.thresholdFilter.maxRange) == (300, 900)
    assert ("Camera.build", CameraBoardSocket.CAM_B, 15.0) in p.log
    assert [(q.max, q.blocking) for q, _ in p.queues] == [(2, False)]
    # depthai's own reconnection off, strict loss handling on: the driver reconnects
    assert p.device.max_reconnects == 0 and p.stop_on_loss is True


def test_defaults_suit_close_range_hand_work(rig):
    hw, dai, make = rig
    make().start()
    hw.wait_streaming()
    st = hw.pipeline.stereo.settings
    assert st["extended"] and st["subpixel"] and st["lr_check"]
    thr = hw.pipeline.stereo.initialConfig.postProcessing.thresholdFilter
    assert thr.minRange <= 200 and thr.maxRange >= 1200
    assert hw.pipeline.stereo.initialConfig.confidence == 55   # preset value kept


def test_queue_overwrite_shows_as_a_sequence_gap_and_a_drop_event(rig):
    hw, dai, make = rig
    cam = make(OakConfig(device_queue_size=4)).start()
    hw.wait_streaming()
    hw.emit(1)
    assert cam.read(5.0).seq == 0
    hw.emit(10)                      # the host "fell behind": the 4-slot queue keeps 7..10
    got = []
    wait_for(lambda: got.extend(f.seq for f in cam.read_available()) or 10 in got)
    assert got == [7, 8, 9, 10]
    assert cam.counters.gaps == 6 and cam.counters.gap_events == 1
    drops = [e for e in cam.events if e[1] == "drop"]
    assert len(drops) == 1 and "0->7" in drops[0][2] and "6 frame" in drops[0][2]
    assert sum(q.overwritten for q, _ in hw.pipeline.queues) == 6


def test_device_side_sequence_gaps_are_counted(rig):
    hw, dai, make = rig
    cam = make().start()
    hw.wait_streaming()
    hw.emit(2)
    hw.emit(1, skip=3)
    hw.emit(1, skip=1)
    seqs = [cam.read(5.0).seq for _ in range(4)]
    assert seqs == [0, 1, 5, 7]
    assert cam.counters.gaps == 4 and cam.counters.gap_events == 2
    assert cam.counters.dropped == 0


def test_slow_consumer_drops_are_counted_separately(rig):
    hw, dai, make = rig
    cam = make(OakConfig(queue_size=2, device_queue_size=8)).start()
    hw.wait_streaming()
    hw.emit(5)
    wait_for(lambda: cam.counters.frames == 5)
    assert [f.seq for f in cam.read_available()] == [3, 4]
    assert cam.counters.dropped == 3 and cam.counters.gaps == 0


def test_calibration_intrinsics_when_frames_have_no_transformation(rig):
    hw, dai, make = rig
    hw.frame_intrinsics = False
    cam = make().start()
    hw.wait_streaming()
    hw.emit(1)
    f = cam.read(5.0)
    assert cam.intrinsics_source == "calibration"
    assert f.intrinsics == K_NATIVE.scaled(640, 400)


def test_align_to_color_links_input_align_to_and_colour_stream(rig):
    hw, dai, make = rig
    cam = make(OakConfig(align_to_color=True, color=True, color_width=1280,
                         color_height=720)).start()
    hw.wait_streaming()
    p = hw.pipeline
    st = p.stereo.settings
    # depthai 3: the colour output is linked to StereoDepth.inputAlignTo (no setDepthAlign)
    assert p.stereo.inputAlignTo.linked is not None and p.stereo.inputAlignTo.linked.kind == "color"
    assert "align" not in st and st["output_size"] == (1280, 720)
    hw.emit(2)
    cam.read(5.0)
    f1 = cam.read(5.0)
    assert f1.depth.shape == (720, 1280)                   # pixel for pixel with the colour
    assert f1.color is not None and f1.color.shape == (720, 1280, 3)
    assert int(f1.color[0, 0, 0]) == f1.seq % 256          # the colour frame of the same instant
    assert f1.intrinsics == K_COLOR_NATIVE.scaled(1280, 720)   # depth in the colour view
    assert len(p.queues) == 2


def test_align_without_colour_stream_still_links_but_sends_no_colour(rig):
    hw, dai, make = rig
    cam = make(OakConfig(align_to_color=True)).start()
    hw.wait_streaming()
    assert hw.pipeline.stereo.inputAlignTo.linked is not None
    hw.emit(1)
    f = cam.read(5.0)
    assert f.color is None and f.color_intrinsics is None
    assert [k for _, k in hw.pipeline.queues] == ["depth"]


def test_colour_frames_carry_their_own_intrinsics_and_distortion(rig):
    hw, dai, make = rig
    cam = make(OakConfig(color=True, color_width=1280, color_height=800)).start()
    hw.wait_streaming()
    hw.emit(2)
    f = [cam.read(5.0) for _ in range(2)][-1]
    assert f.color.shape == (800, 1280, 3)
    assert f.color_intrinsics == K_COLOR_NATIVE.scaled(1280, 800)
    # not the depth intrinsics rescaled
    assert f.color_intrinsics != f.intrinsics.scaled(1280, 800)
    assert np.allclose(f.color_distortion, DIST_COLOR)
    assert cam.describe()["color_intrinsics"]["fx"] == pytest.approx(K_COLOR_NATIVE.fx)


def test_colour_intrinsics_fall_back_to_the_colour_calibration(rig):
    hw, dai, make = rig
    hw.frame_intrinsics = False
    cam = make(OakConfig(color=True)).start()
    hw.wait_streaming()
    hw.emit(2)
    f = [cam.read(5.0) for _ in range(2)][-1]
    assert f.color_intrinsics == K_COLOR_NATIVE.scaled(640, 400)
    assert np.allclose(f.color_distortion, DIST_COLOR)


def test_timestamps_are_at_the_middle_of_the_exposure(rig):
    from drivers.depthai_adapter import td_to_ns

    hw, dai, make = rig
    cam = make().start()
    hw.wait_streaming()
    hw.emit(1)
    f = cam.read(5.0)
    end_host, end_dev = hw.last_stamps           # what the plain getTimestamp() returns
    half = EXPOSURE_NS // 2
    assert f.t_host_ns == td_to_ns(end_host) - half
    assert f.t_device_ns == td_to_ns(end_dev) - half
    assert "MIDDLE" in cam.describe()["timestamps"]


def test_every_filter_setting_reaches_the_pipeline(rig):
    hw, dai, make = rig
    cfg = OakConfig(speckle_range=30, spatial_alpha=0.25, spatial_delta=8,
                    spatial_hole_filling_radius=5, spatial_iterations=3, temporal_filter=True,
                    temporal_alpha=0.6, temporal_persistency="VALID_8_OUT_OF_8",
                    decimation_factor=2)
    make(cfg).start()
    hw.wait_streaming()
    pp = hw.pipeline.stereo.initialConfig.postProcessing
    assert pp.speckleFilter.speckleRange == 30
    assert (pp.spatialFilter.alpha, pp.spatialFilter.delta, pp.spatialFilter.holeFillingRadius,
            pp.spatialFilter.numIterations) == (0.25, 8, 5, 3)
    assert pp.temporalFilter.enable and pp.temporalFilter.alpha == 0.6
    assert pp.temporalFilter.persistencyMode.name == "VALID_8_OUT_OF_8"
    assert pp.decimationFilter.decimationFactor == 2


def test_unset_filter_parameters_keep_the_preset_values(rig):
    hw, dai, make = rig
    make().start()
    hw.wait_streaming()
    pp = hw.pipeline.stereo.initialConfig.postProcessing
    assert pp.speckleFilter.speckleRange == 50 and pp.spatialFilter.alpha == 0.5
    assert pp.decimationFilter.decimationFactor == 1 and hw.ir == {}


def test_ir_projector_and_flood_on_a_pro_model(rig):
    hw, dai, make = rig
    cam = make(OakConfig(ir_dot_intensity=0.7, ir_flood_intensity=0.2)).start()
    hw.wait_streaming()
    assert hw.ir == {"dot": 0.7, "flood": 0.2}
    assert cam.describe()["ir"]["dot"] == 0.7


def test_ir_on_a_model_without_emitters_is_reported_not_fatal():
    hw = FakeHardware(DEV, product="OAK-D-LITE")
    dai = make_fake_dai(World(hw))
    cam = OakCamera(OakConfig(ir_dot_intensity=0.5), dai=dai).start()
    try:
        hw.wait_streaming()
        assert hw.ir == {}
        assert "no IR driver" in cam.describe()["ir"]["dot"]
    finally:
        cam.close()


def test_device_loss_without_reconnect_is_lost_and_read_raises(rig):
    hw, dai, make = rig
    cam = make(OakConfig(reconnect=False)).start()
    hw.wait_streaming()
    hw.emit(1)
    cam.read(5.0)
    hw.unplug()
    wait_for(lambda: cam.state is DeviceState.LOST)
    with pytest.raises(DeviceLost, match="lost"):
        cam.read(1.0)
    assert any(e[1] == "lost" for e in cam.events)


def test_stalled_stream_counts_as_lost(rig):
    hw, dai, make = rig
    cam = make(OakConfig(reconnect=False, stall_timeout_s=0.3)).start()
    hw.wait_streaming()
    wait_for(lambda: cam.state is DeviceState.LOST)
    assert cam.counters.stalls == 1
    with pytest.raises(DeviceLost, match="no depth frame"):
        cam.read(1.0)


def test_device_loss_with_reconnect_retries_and_resumes(rig):
    hw, dai, make = rig
    cam = make(OakConfig(reconnect=True, reconnect_interval_s=0.05)).start()
    hw.wait_streaming()
    hw.emit(3)
    assert [cam.read(5.0).seq for _ in range(3)] == [0, 1, 2]
    first_pipeline = hw.pipeline
    hw.unplug()
    wait_for(lambda: cam.state is DeviceState.RECONNECTING)
    time.sleep(0.2)                      # several failed attempts while unplugged
    assert cam.state is DeviceState.RECONNECTING
    hw.plug()
    wait_for(lambda: hw.pipeline is not first_pipeline and hw.streaming)
    wait_for(lambda: cam.state is DeviceState.STREAMING)
    hw.emit(2)                           # the device restarts its numbering at 0
    assert [cam.read(5.0).seq for _ in range(2)] == [3, 4]   # ours stays monotonic
    assert cam.counters.reconnects == 1 and cam.counters.gaps == 0
    kinds = [e[1] for e in cam.events]
    assert kinds.index("lost") < kinds.index("reconnect")
    assert cam.device_id == DEV


def test_selecting_by_id_and_not_found_lists_what_was_found(rig):
    hw, dai, make = rig
    with pytest.raises(DeviceNotFound) as ei:
        make(device_id="NOPE").open()
    msg = str(ei.value)
    assert "NOPE" in msg and DEV in msg and "\n" not in msg
    cam = make(device_id=DEV).open()
    assert cam.state is DeviceState.OPEN and cam.device_id == DEV
    cam.close()
    cam2 = make(device_id=hw.name).open()     # an IP / USB path name works too
    assert cam2.device_id == DEV


def test_no_device_at_all():
    dai = make_fake_dai(World())
    with pytest.raises(DeviceNotFound, match="no OAK device found"):
        OakCamera(dai=dai).open()
    assert OakCamera.discover(dai=dai) == []


def test_describe_has_serial_product_version_intrinsics_extrinsics(rig):
    hw, dai, make = rig
    cam = make(OakConfig(fps=20)).start()
    hw.wait_streaming()
    hw.emit(1)
    cam.read(5.0)
    d = cam.describe()
    assert d["serial"] == DEV and d["product_name"] == "OAK-D-PRO"
    assert d["depthai_version"] == "3.12.0"
    assert d["config"]["fps"] == 20 and OakConfig.from_dict(d["config"]) == cam.config
    assert d["frame_intrinsics"]["fx"] == pytest.approx(400.0)
    cal = d["calibration"]
    assert cal["depth_intrinsics"]["socket"] == "CAM_C"
    assert np.allclose(cal["depth_intrinsics"]["K"], K_NATIVE.scaled(640, 400).matrix)
    assert cal["extrinsics_cm"]["CAM_B->CAM_C"][0][3] == -7.5 and cal["baseline_cm"] == 7.5
    assert d["clock_offset_ns"] == 0
    import json
    json.dumps(d)                         # metadata must be JSON-serialisable


@pytest.mark.parametrize("kw,msg", [
    ({"width": 1000, "height": 500}, "resolution"), ({"fps": 0}, "fps"),
    ({"preset": "TURBO"}, "preset"), ({"median": "9x9"}, "median"),
    ({"confidence_threshold": 300}, "confidence"),
    ({"min_depth_mm": 900, "max_depth_mm": 800}, "min_depth_mm"),
    ({"fps": float("nan")}, "fps"), ({"spatial_alpha": 1.5}, "spatial_alpha"),
    ({"decimation_factor": 0}, "decimation_factor"), ({"ir_dot_intensity": -0.1}, "ir_dot"),
    ({"temporal_persistency": "SOMETIMES"}, "temporal_persistency"),
    ({"subpixel": "yes"}, "subpixel"), ({"speckle_range": 2.5}, "speckle_range"),
    ({"align_to_color": True, "color_width": 650}, "multiple of 16")])
def test_config_validation(kw, msg):
    with pytest.raises(ValueError, match=msg):
        OakConfig(**kw)


def test_camera_spec_parsing():
    """``oak`` / ``oak:ID`` are parsed by the source table (drivers.sources), nowhere else."""
    from drivers.sources import SOURCES

    assert SOURCES.config("oak", "camera").device_id is None
    assert SOURCES.config("oak:ABC", "camera").device_id == "ABC"
    assert SOURCES.config("oak:", "camera").device_id is None       # the first device, as 'oak'
    cam = SOURCES.open("oak:ABC", "camera", fps=15, reconnect=False)
    assert isinstance(cam, OakCamera) and cam.config == OakConfig(device_id="ABC", fps=15,
                                                                  reconnect=False)
    with pytest.raises(ValueError, match="resolution"):
        SOURCES.open("oak", "camera", width=1000, height=500)


@pytest.mark.hardware
def test_real_oak_streams_depth():
    found = OakCamera.discover()
    if not found:
        pytest.skip("no OAK device attached")
    with OakCamera(device_id=found[0]["id"], config=OakConfig(reconnect=False)) as cam:
        cam.start()
        frames = [cam.read(10.0) for _ in range(10)]
    assert all(f.depth.dtype == np.uint16 for f in frames)
    assert all(b.seq > a.seq for a, b in zip(frames, frames[1:]))
    assert abs(frames[-1].t_host_ns - time.monotonic_ns()) < 2e9
    d = cam.describe()
    assert d["serial"] and d["calibration"]
