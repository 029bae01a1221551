"""Every device is built from one config dataclass, validated in __post_init__ with one-line
messages; the config is what the session stores; str() names the device; the StreamDevice
hooks are abstract."""
from __future__ import annotations

import dataclasses

import pytest

from drivers.device import StreamDevice, make_config
from drivers.glove import EmulatedGlove, GloveConfig, GloveDevice
from drivers.oak import OakCamera, OakConfig
from drivers.replay import (HotReplayCamera, HotReplayGlove, ReplayCameraConfig,
                            ReplayGloveConfig, SyntheticCamera, SyntheticCameraConfig)
from drivers.virtual_glove import VirtualGloveConfig
from sessions.replay import ReplayCamera, ReplayGlove

BAD = [
    (GloveConfig, {"port": ""}, "glove port"),
    (GloveConfig, {"port": "/dev/ttyUSB0", "baudrate": 0}, "baudrate"),
    (GloveConfig, {"port": "/dev/ttyUSB0", "baudrate": 9600.5}, "baudrate"),
    (GloveConfig, {"port": "/dev/ttyUSB0", "queue_size": 0}, "queue_size"),
    (GloveConfig, {"port": "/dev/ttyUSB0", "reconnect_interval_s": 0}, "reconnect_interval_s"),
    (GloveConfig, {"port": "/dev/ttyUSB0", "read_timeout_s": -1}, "read_timeout_s"),
    (GloveConfig, {"port": "/dev/ttyUSB0", "emulator": VirtualGloveConfig()}, "emulated"),
    (GloveConfig, {"port": "/dev/ttyUSB0", "reconnect_interval_s": float("nan")}, "reconnect_interval_s"),
    (GloveConfig, {"port": "/dev/ttyUSB0", "read_timeout_s": float("inf")}, "read_timeout_s"),
    (GloveConfig, {"port": "/dev/ttyUSB0", "stall_timeout_s": float("nan")}, "stall_timeout_s"),
    (GloveConfig, {"port": "/dev/ttyUSB0", "stall_timeout_s": -1}, "stall_timeout_s"),
    (GloveConfig, {"port": "/dev/ttyUSB0", "stall_reconnect_s": float("inf")}, "stall_reconnect_s"),
    (GloveConfig, {"port": "/dev/ttyUSB0", "dtr": "yes"}, "dtr"),
    (GloveConfig, {"port": "/dev/ttyUSB0", "exclusive": 1}, "exclusive"),
    (VirtualGloveConfig, {"corrupt_fraction": 1.5}, "corrupt_fraction"),
    (VirtualGloveConfig, {"corrupt_fraction": float("nan")}, "corrupt_fraction"),
    (VirtualGloveConfig, {"boot_s": -1}, "boot_s"),
    (VirtualGloveConfig, {"rate_hz": 0}, "rate"),
    (VirtualGloveConfig, {"byte_order": "middle"}, "byte_order"),
    (VirtualGloveConfig, {"pattern": "zigzag"}, "zigzag"),
    (VirtualGloveConfig, {"pattern": "hot:"}, "hot:DIR"),
    (VirtualGloveConfig, {"faults": ("noise", "gremlins")}, "gremlins"),
    (VirtualGloveConfig, {"fault_rate": 1.5}, "fault_rate"),
    (VirtualGloveConfig, {"duration_s": -1}, "duration"),
    (VirtualGloveConfig, {"frames": -3}, "frames"),
    (VirtualGloveConfig, {"baudrate": -1}, "baudrate"),
    (VirtualGloveConfig, {"hot_force_scale": 0}, "hot_force_scale"),
    (OakConfig, {"width": 1000, "height": 500}, "resolution"),
    (OakConfig, {"fps": 0}, "fps"),
    (OakConfig, {"device_id": ""}, "device_id"),
    (OakConfig, {"color_width": 0}, "colour"),
    (OakConfig, {"stall_timeout_s": 0}, "stall_timeout_s"),
    (OakConfig, {"reconnect_interval_s": -1}, "reconnect_interval_s"),
    (ReplayCameraConfig, {"source": ""}, "source path"),
    (ReplayCameraConfig, {"source": "x", "rate_hz": 0}, "replay rate"),
    (ReplayCameraConfig, {"source": "x", "queue_size": 0}, "queue_size"),
    (ReplayGloveConfig, {"source": "x", "force_scale": 0}, "force_scale"),
    (ReplayGloveConfig, {"source": "x", "rate_hz": -5}, "replay rate"),
    (SyntheticCameraConfig, {"fps": 0}, "fps"),
    (SyntheticCameraConfig, {"width": 0}, "width"),
    (SyntheticCameraConfig, {"cycle": 0}, "cycle"),
    (SyntheticCameraConfig, {"frames": -1}, "frames"),
]


@pytest.mark.parametrize("cls,kw,msg", BAD, ids=[f"{c.__name__}-{m}" for c, _, m in BAD])
def test_configs_reject_bad_values_with_one_line(cls, kw, msg):
    with pytest.raises(ValueError) as e:
        cls(**kw)
    text = str(e.value)
    assert msg in text and "\n" not in text, text


def test_replace_validates_again():
    cfg = SyntheticCameraConfig(fps=15)
    with pytest.raises(ValueError, match="fps"):
        dataclasses.replace(cfg, fps=-1)
    with pytest.raises(ValueError, match="fps"):
        make_config(SyntheticCameraConfig, cfg, {"fps": -1})
    with pytest.raises(TypeError, match="no setting colour"):
        make_config(SyntheticCameraConfig, cfg, {"colour": 1})
    assert make_config(SyntheticCameraConfig, cfg, {}) is cfg


def test_devices_take_their_config_or_its_fields_as_keywords(tmp_path):
    cfg = GloveConfig(port="loop://", baudrate=115200, queue_size=16)
    assert GloveDevice(cfg).config is cfg
    assert GloveDevice("loop://", baudrate=115200, queue_size=16).config == cfg
    assert GloveDevice(cfg, queue_size=32).config.queue_size == 32

    emu = EmulatedGlove(emulator_config=VirtualGloveConfig(rate_hz=100, baudrate=0))
    assert emu.config.port == "emulated" and emu.config.emulator.rate_hz == 100
    assert emu.emulator.config is emu.config.emulator
    assert GloveConfig().emulator == VirtualGloveConfig()        # filled in for 'emulated'
    with pytest.raises(ValueError, match="emulated"):
        EmulatedGlove(GloveConfig(port="loop://"))

    oak = OakCamera(OakConfig(fps=15), device_id="ABC")
    assert oak.config.fps == 15 and oak.config.device_id == "ABC" and oak.device_id == "ABC"
    assert OakCamera(device_id="ABC").config == OakConfig(device_id="ABC")
    assert OakCamera(fps=15, device_id="ABC").config == OakConfig(fps=15, device_id="ABC")
    with pytest.raises(TypeError, match="no setting fpz"):
        OakCamera(fpz=15)

    rc = ReplayCameraConfig(source=str(tmp_path), rate_hz=50, loop=True)
    for cls in (HotReplayCamera, ReplayCamera):
        cam = cls(rc)
        assert cam.config is rc and cam.rate_hz == 50 and cam.loop
        assert cls(tmp_path, rate_hz=50, loop=True).config == rc      # a Path is kept as str
    rg = ReplayGloveConfig(source=str(tmp_path), force_scale=2.0)
    for cls in (HotReplayGlove, ReplayGlove):
        assert cls(rg).force_scale == 2.0 and cls(rg).config is rg

    sc = SyntheticCameraConfig(fps=20, width=80, height=50, cycle=2)
    cam = SyntheticCamera(sc)
    assert cam.config is sc and cam.fps == 20 and cam.intrinsics.width == 80
    assert SyntheticCamera(fps=20, width=80, height=50, cycle=2).config == sc


def test_str_names_each_device(tmp_path):
    assert str(GloveDevice("/dev/ttyUSB0")) == "glove(/dev/ttyUSB0)"
    assert str(GloveDevice("socket://192.168.4.1:8888")) == "glove(socket://192.168.4.1:8888)"
    emu = EmulatedGlove(emulator_config=VirtualGloveConfig(rate_hz=100, baudrate=0))
    assert str(emu) == "glove(emulated)"
    with emu:
        assert str(emu) == f"glove(emulated {emu.emulator.path})"
    assert str(OakCamera(device_id="18443010C1A2B3C4D5")) == "oak(18443010C1A2B3C4D5)"
    assert str(OakCamera()) == "oak(first found)"
    assert str(ReplayCamera(tmp_path / "s.h5")) == f"replay({tmp_path / 's.h5'})"
    assert str(HotReplayGlove(tmp_path)) == f"replay({tmp_path})"
    assert str(SyntheticCamera(fps=30)) == "synthetic(30 fps)"
    assert str(SyntheticCamera(fps=12.5)) == "synthetic(12.5 fps)"
    # messages use it
    dev = GloveDevice("loop://")
    with pytest.raises(Exception, match=r"glove\(loop://\) is not streaming"):
        dev.open().read(timeout=0.1)
    dev.close()


HOOKS = ("_open", "_close", "_run", "__str__")


@pytest.mark.parametrize("missing", HOOKS)
def test_a_device_missing_a_hook_cannot_be_instantiated(missing):
    body = {"_open": lambda self: None, "_close": lambda self: None,
            "_run": lambda self: None, "__str__": lambda self: "toy()"}
    del body[missing]
    cls = type("Toy", (StreamDevice,), body)
    with pytest.raises(TypeError, match=missing):
        cls()
    full = type("Toy", (StreamDevice,), {**body, missing: lambda self: "toy()"})
    assert str(full()) == "toy()"


def test_session_stores_the_device_configs_verbatim(tmp_path):
    from sessions import Recorder, RecorderConfig, Session

    cam_cfg = SyntheticCameraConfig(fps=50, width=40, height=30, cycle=2, frames=8)
    glove = EmulatedGlove(emulator_config=VirtualGloveConfig(rate_hz=100, baudrate=0, frames=20))
    out = tmp_path / "cfg.h5"
    rec = Recorder(out, glove, SyntheticCamera(cam_cfg),
                   config=RecorderConfig(duration_s=1.0)).start()
    assert rec.wait(20) and rec.error is None
    with Session(out) as s:
        assert s.config["camera"] == dataclasses.asdict(cam_cfg)
        g = s.config["glove"]
        assert g["port"] == "emulated" and g["emulator"]["rate_hz"] == 100
        assert {k: v for k, v in g.items() if k != "emulator"} == {
            k: v for k, v in dataclasses.asdict(glove.config).items() if k != "emulator"}
        assert s.devices["glove"]["emulated"] and s.devices["camera"]["synthetic"]
