"""The one table of source specs (drivers.sources, sessions.sources): every scheme -> config ->
device class, clear errors for unknown specs, and the help text and app lists read from it."""
from __future__ import annotations

import dataclasses

import pytest

from drivers import sources as dsrc
from drivers.device import DeviceNotFound, StreamDevice
from drivers.glove import EmulatedGlove, GloveConfig, GloveDevice
from drivers.oak import OakCamera, OakConfig
from drivers.replay import (HotReplayCamera, HotReplayGlove, ReplayCameraConfig,
                            ReplayGloveConfig, SyntheticCamera, SyntheticCameraConfig)
from drivers.sources import SOURCES as DRIVER_SOURCES, SourceKind, SourceRegistry
from helpers import run_capture
from sessions import sources as ssrc
from sessions.replay import ReplayCamera, ReplayGlove
from sessions.sources import SOURCES

ROUND_TRIP = [
    # spec, role, config class, config fields the spec sets, device class
    ("emulated", "glove", GloveConfig, {"port": "emulated"}, EmulatedGlove),
    ("/dev/ttyUSB0", "glove", GloveConfig, {"port": "/dev/ttyUSB0"}, GloveDevice),
    ("COM3", "glove", GloveConfig, {"port": "COM3"}, GloveDevice),
    ("socket://127.0.0.1:8888", "glove", GloveConfig, {"port": "socket://127.0.0.1:8888"},
     GloveDevice),
    ("loop://", "glove", GloveConfig, {"port": "loop://"}, GloveDevice),
    ("oak", "camera", OakConfig, {"device_id": None}, OakCamera),
    ("oak:18443010C1A2B3C4D5", "camera", OakConfig, {"device_id": "18443010C1A2B3C4D5"},
     OakCamera),
    ("synthetic", "camera", SyntheticCameraConfig, {"fps": 30.0}, SyntheticCamera),
    ("synthetic:15", "camera", SyntheticCameraConfig, {"fps": 15.0}, SyntheticCamera),
    ("replay:{tmp}", "camera", ReplayCameraConfig, {"source": "{tmp}"}, ReplayCamera),
    ("replay:{tmp}", "glove", ReplayGloveConfig, {"source": "{tmp}"}, ReplayGlove),
]


@pytest.mark.parametrize("spec,role,cfg_cls,want,dev_cls", ROUND_TRIP,
                         ids=[f"{r}-{s}" for s, r, *_ in ROUND_TRIP])
def test_every_scheme_gives_its_config_and_device(tmp_path, spec, role, cfg_cls, want, dev_cls):
    spec = spec.format(tmp=tmp_path)
    want = {k: (v.format(tmp=tmp_path) if isinstance(v, str) else v) for k, v in want.items()}
    cfg = SOURCES.config(spec, role)
    assert type(cfg) is cfg_cls
    assert {k: getattr(cfg, k) for k in want} == want
    dev = SOURCES.open(spec, role)
    assert type(dev) is dev_cls and isinstance(dev, StreamDevice)
    assert dev.config == cfg
    assert str(dev)                       # every device names itself


def test_none_is_no_device():
    for role in ("glove", "camera"):
        assert SOURCES.config("none", role) is None and SOURCES.open("none", role) is None
    assert ssrc.open_camera(None) is None and ssrc.open_camera("") is None
    with pytest.raises(ValueError, match="no glove"):
        ssrc.open_glove("none")


def test_settings_fill_the_config_and_extras_go_to_the_device(tmp_path):
    cfg = SOURCES.config("oak:ABC", "camera", fps=15, width=1280, height=800)
    assert (cfg.device_id, cfg.fps, cfg.width) == ("ABC", 15, 1280)
    assert SOURCES.config("synthetic:15", "camera", fps=99).fps == 15     # the spec wins
    assert SOURCES.config("synthetic", "camera", fps=12).fps == 12
    cam = ssrc.open_camera(f"replay:{tmp_path}", rate_hz=50, loop=True)
    assert (cam.config.rate_hz, cam.config.loop) == (50, True)
    g = ssrc.open_glove("/dev/ttyUSB0", baudrate=115200, reconnect=True)
    assert (g.config.baudrate, g.config.reconnect) == (115200, True)
    # a replay glove has no serial link: the link settings every glove caller passes are ignored
    rg = ssrc.open_glove(f"replay:{tmp_path}", baudrate=921600, reconnect=True,
                         emulator_config=None, force_scale=2.0)
    assert isinstance(rg, ReplayGlove) and rg.force_scale == 2.0
    with pytest.raises(ValueError, match="fps"):
        SOURCES.open("synthetic:0", "camera")
    with pytest.raises(TypeError, match="frobnicate"):
        SOURCES.open("synthetic", "camera", frobnicate=1)


@pytest.mark.parametrize("spec,role,msg", [
    ("webcam", "camera", "unknown camera 'webcam'"),
    ("synthetic:fast", "camera", "bad synthetic camera rate 'fast'"),
    ("replay:", "camera", "replay needs a path"),
    ("emulated", "camera", "'emulated' is a glove source, not a camera"),
    ("oak", "glove", "'oak' is a camera source, not a glove"),
    ("synthetic:30", "glove", "not a glove"),
    ("nonsense://x", "glove", "unknown glove 'nonsense://x'"),
])
def test_unknown_or_misplaced_specs_are_one_line_errors(spec, role, msg):
    with pytest.raises(ValueError) as e:
        SOURCES.open(spec, role)
    text = str(e.value)
    assert msg in text and "\n" not in text, text
    if "needs" not in msg and "bad" not in msg:
        assert SOURCES.help(role) in text        # says what would have worked


def test_missing_replay_source(tmp_path):
    with pytest.raises(DeviceNotFound, match="does not exist"):
        ssrc.open_camera(f"replay:{tmp_path / 'nothing.h5'}")
    with pytest.raises(DeviceNotFound, match="does not exist"):
        ssrc.open_glove(f"replay:{tmp_path / 'nothing'}")


def test_drivers_table_serves_hot_and_sessions_table_adds_session_files(tmp_path):
    from sessions import Recorder, RecorderConfig

    assert [k.name for k in DRIVER_SOURCES.kinds] == [k.name for k in SOURCES.kinds]
    assert type(dsrc.open_camera(f"replay:{tmp_path}")) is HotReplayCamera
    assert type(dsrc.open_glove(f"replay:{tmp_path}")) is HotReplayGlove
    out = tmp_path / "s.h5"
    rec = Recorder(out, camera=SyntheticCamera(fps=50, width=40, height=30, cycle=2, frames=4),
                   config=RecorderConfig()).start()
    assert rec.wait(20) and rec.error is None
    with pytest.raises(DeviceNotFound, match="sessions.replay"):
        dsrc.open_camera(f"replay:{out}").open()
    cam = ssrc.open_camera(f"replay:{out}", rate_hz=200)
    with cam:
        cam.start()
        assert cam.read(timeout=5).depth.shape == (30, 40)
        assert cam.describe()["source_type"] == "session"


def test_help_text_comes_from_the_table():
    assert dsrc.CAMERA_SPECS == "none | oak[:ID] | replay:PATH | synthetic[:FPS]"
    assert dsrc.CAMERA_SPECS == " | ".join(k.syntax for k in SOURCES.kinds
                                           if "camera" in k.configs)
    assert "emulated" in dsrc.GLOVE_SPECS and "PORT" in dsrc.GLOVE_SPECS
    lines = SOURCES.help_lines("camera").splitlines()
    assert len(lines) == len(SOURCES.for_role("camera"))
    assert any(l.split()[0] == "oak[:ID]" and "OAK" in l for l in lines)
    r = run_capture("camera-preview", "--help")
    assert r.returncode == 0
    flat = " ".join(r.stdout.split())
    assert SOURCES.help("camera", exclude=("none",)) in flat
    r = run_capture("glove-monitor", "--help")
    assert SOURCES.help("glove", exclude=("none",)) in " ".join(r.stdout.split())


class ToyCamera(SyntheticCamera):
    def __str__(self) -> str:
        return f"toy({self.fps:g} fps)"


def test_a_new_kind_is_one_entry():
    toy = SourceKind(name="toy", syntax="toy[:FPS]", help="a toy camera",
                     configs={"camera": SyntheticCameraConfig},
                     match=lambda s: s == "toy" or s.startswith("toy:"),
                     fields=lambda s: {"fps": float(s[4:])} if s.startswith("toy:") else {},
                     factories={"camera": ToyCamera},
                     choices=(("camera", "toy camera", "toy:5"),))
    reg = SourceRegistry(SOURCES.kinds + (toy,))
    assert reg.help("camera").endswith("| toy[:FPS]")
    assert ("toy camera", "toy:5") in reg.choices("camera")
    cam = reg.open("toy:5", "camera")
    assert isinstance(cam, ToyCamera) and str(cam) == "toy(5 fps)"
    with pytest.raises(ValueError, match="duplicate"):
        SourceRegistry(SOURCES.kinds + (toy, toy))
    swapped = reg.with_factories("toy", camera=SyntheticCamera)
    assert type(swapped.open("toy", "camera")) is SyntheticCamera
    assert type(reg.open("toy", "camera")) is ToyCamera          # the original is unchanged


def test_discovery_goes_through_the_table(monkeypatch):
    fake = [{"device": "/dev/ttyFAKE0", "description": "ViTaM glove", "vid": "10c4",
             "pid": "ea60"}]
    monkeypatch.setattr(GloveDevice, "discover", staticmethod(lambda: fake))
    reg = SourceRegistry(dataclasses.replace(k, discover=GloveDevice.discover)
                         if k.name == "serial" else k for k in SOURCES.kinds)
    assert reg.discover("glove") == [("/dev/ttyFAKE0  ViTaM glove", "/dev/ttyFAKE0")]

    def broken():
        raise RuntimeError("usb stack on fire")
    reg = SourceRegistry(dataclasses.replace(k, discover=broken) if k.name == "oak" else k
                         for k in SOURCES.kinds)
    assert reg.discover("camera") == []          # a failing scan adds nothing, raises nothing


def test_the_app_lists_come_from_the_table(qtbot):
    from capture.gui.devices_panel import DeviceHub, DevicesPanel

    hub = DeviceHub()
    panel = DevicesPanel(hub)
    qtbot.addWidget(panel)
    try:
        cams = [(panel.camera_box.itemText(i), panel.camera_box.itemData(i))
                for i in range(panel.camera_box.count())]
        assert cams == SOURCES.choices("camera")
        gloves = [(panel.glove_box.itemText(i), panel.glove_box.itemData(i))
                  for i in range(panel.glove_box.count())]
        assert gloves[:len(SOURCES.choices("glove"))] == SOURCES.choices("glove")
        assert SOURCES.help("camera") in panel.camera_box.toolTip()
        panel.set_glove_spec("emulated")
        assert panel.glove_spec() == "emulated"
    finally:
        panel.shutdown()
        hub.close()
