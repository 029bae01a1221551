"""The app's OAK controls (issue 14): generated from OakConfig's metadata like the --oak-* flags,
and what they are set to reaches the (fake) OAK pipeline when the camera is connected."""
from __future__ import annotations

import sys
from pathlib import Path

import pytest

import PySide6  # noqa: F401  (a declared dependency: a broken install must fail, not skip)
import pytestqt  # noqa: F401

from drivers import depthai_adapter as da
from drivers.oak import OakConfig, oak_settings_fields

sys.path.insert(0, str(Path(__file__).parent))
from helpers.oak_fake import FakeHardware, World, make_fake_dai  # noqa: E402

pytestmark = pytest.mark.gui
DEV = "18443010C1A2B3C4D5"


def test_the_form_has_one_control_per_setting_and_round_trips(qtbot):
    from capture.gui.devices_panel import OakSettingsForm

    form = OakSettingsForm()
    qtbot.addWidget(form)
    for f in oak_settings_fields():
        assert f.name in form.widgets, f.name
    assert form.values() == {}                       # defaults shown, nothing changed
    want = {"width": 1280, "height": 800, "fps": 15.0, "subpixel": False, "median": "off",
            "confidence_threshold": 200, "temporal_persistency": "VALID_2_IN_LAST_3",
            "ir_dot_intensity": 0.5, "color": True, "color_width": 1280, "color_height": 720,
            "decimation_factor": 2}
    form.set_values(want)
    assert form.values() == want
    OakConfig(**form.values())


def test_controls_set_in_the_panel_reach_the_pipeline(qtbot, monkeypatch):
    from capture.gui.devices_panel import DeviceHub, DevicesPanel

    hw = FakeHardware(DEV)
    fake = make_fake_dai(World(hw))
    monkeypatch.setattr(da, "load_depthai", lambda: fake)
    hub = DeviceHub()
    panel = DevicesPanel(hub)
    qtbot.addWidget(panel)
    dlg, form = panel.settings_dialog()
    w = form.widgets
    w["subpixel"].setChecked(False)
    w["spatial_filter"].setChecked(False)
    w["median"].setCurrentIndex(w["median"].findData("7x7"))
    w["confidence_threshold"].setValue(180)
    w["ir_flood_intensity"].setValue(0.3)
    w["width:height"].setCurrentIndex(w["width:height"].findData("1280x720"))
    assert panel.apply_camera_settings(form.values())
    panel.set_camera_spec(f"oak:{DEV}")
    panel._toggle_camera()
    qtbot.waitUntil(lambda: hub.camera is not None and hw.streaming, timeout=10000)
    try:
        p = hw.pipeline
        assert p.stereo.settings["subpixel"] is False and p.stereo.settings["size"] == (1280, 720)
        ic = p.stereo.initialConfig
        assert ic.confidence == 180 and ic.median.name == "KERNEL_7x7"
        assert not ic.postProcessing.spatialFilter.enable
        assert hw.ir == {"flood": pytest.approx(0.3)}
        assert hub.camera.config.confidence_threshold == 180    # what a recording stores
    finally:
        hub.close()
        panel.shutdown()


def test_invalid_settings_are_refused_with_a_message(qtbot):
    from capture.gui.devices_panel import DeviceHub, DevicesPanel

    hub = DeviceHub()
    panel = DevicesPanel(hub)
    qtbot.addWidget(panel)
    errors = []
    hub.error.connect(lambda title, text: errors.append(text))
    assert not panel.apply_camera_settings({"min_depth_mm": 900, "max_depth_mm": 800})
    assert errors and "min_depth_mm" in errors[0] and hub.camera_settings == {}
    panel.shutdown()


def test_the_hub_starts_from_the_command_line_settings(qtbot, tmp_path):
    from capture.gui import devices_panel
    from capture.gui.main_window import MainWindow

    w = MainWindow(sessions_dir=tmp_path, use_gl=False, oak_settings={"fps": 12.0})
    qtbot.addWidget(w)
    assert w.hub.camera_settings == {"fps": 12.0}     # what `capture gui --oak-fps 12` passes
    hub = devices_panel.DeviceHub(camera_settings={"fps": 12.0})
    assert hub.camera_settings == {"fps": 12.0}
    cam = devices_panel.open_camera_spec("oak:X", hub.camera_settings)
    assert cam.config.fps == 12.0
    assert devices_panel.open_camera_spec("synthetic", hub.camera_settings) is not None


def test_extrinsics_from_the_app_use_the_panel_oak_settings(qtbot, window):
    """An OAK that the calibration tab opens for extrinsics gets the devices panel's settings;
    other sources get none (they would be refused)."""
    window.hub.camera_settings = {"fps": 12.0}
    tab = window.calib_tab
    tab.ext_input.setText("oak:1844301011B546F500")
    job = tab.extrinsics_job()
    assert job is not None and job.camera_settings == {"fps": 12.0}
    tab.ext_input.setText("synthetic")
    job = tab.extrinsics_job()
    assert job is not None and job.camera_settings == {}
