"""Source specs, as the command line and the app spell them: the one table of device kinds.

A *spec* is the string a user types for a device: ``emulated``, ``/dev/ttyUSB0``,
``socket://HOST:PORT``, ``oak``, ``oak:ID``, ``replay:PATH``, ``synthetic:30``, ``none``. Each
``SourceKind`` says which specs it takes, for which role (``glove`` or ``camera``), how a spec
becomes the device's config dataclass, and which factory builds the device from that config.
The CLI's help text, the app's device lists and ``capture devices`` are all read from the table,
so a new device kind is one ``SourceKind`` entry in ``KINDS`` below.

``SOURCES`` here builds the drivers' own devices. Replaying a recorded session (``replay:``
with a ``.h5`` file) needs the session reader, one layer up: ``sessions.sources.SOURCES`` is
this table with the session-aware replay factories, and is what front ends use. Here,
``replay:PATH`` serves HOT sequence directories only.
"""
from __future__ import annotations

import importlib.util
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Callable, Mapping

from .device import DeviceNotFound, StreamDevice
from .glove import EMULATED, EmulatedGlove, GloveConfig, GloveDevice
from .oak import OakCamera, OakConfig
from .replay import (HotReplayCamera, HotReplayGlove, ReplayCameraConfig, ReplayGloveConfig,
                     SyntheticCamera, SyntheticCameraConfig)

ROLES = ("glove", "camera")

Factory = Callable[..., StreamDevice]


@dataclass(frozen=True)
class SourceKind:
    """One kind of source in the table.

    name: the kind's word (``oak``); syntax: how a spec of this kind is written, for help text
    (``oak[:ID]``); help: one phrase saying what it is; configs: role -> the config dataclass
    the device takes (roles this kind serves); factories: role -> ``factory(config, **extras)``
    returning a device, not yet opened (no factory for a kind with no device: ``none``);
    match: does a spec belong to this kind; fields: spec -> the config fields it sets;
    precheck: run on the config before the factory (e.g. the replay source must exist);
    choices: (role, label, spec) entries the app offers without a scan;
    discover: () -> attached devices as dicts (no device opened); choice: found dict -> (label,
    spec) for the app's lists.
    """

    name: str
    syntax: str
    help: str
    configs: Mapping[str, type | None]
    match: Callable[[str], bool]
    fields: Callable[[str], dict]
    factories: Mapping[str, Factory] = field(default_factory=dict)
    precheck: Callable[[Any], None] | None = None
    choices: tuple[tuple[str, str, str], ...] = ()
    discover: Callable[[], list[dict]] | None = None
    choice: Callable[[dict], tuple[str, str]] | None = None
    catch_all: bool = False

    @property
    def roles(self) -> tuple[str, ...]:
        return tuple(r for r in ROLES if r in self.configs)


class SourceRegistry:
    """Spec strings -> configs -> devices, over an ordered table of SourceKinds (the first kind
    whose ``match`` accepts a spec takes it)."""

    def __init__(self, kinds) -> None:
        self.kinds: tuple[SourceKind, ...] = tuple(kinds)
        names = [k.name for k in self.kinds]
        if len(set(names)) != len(names):
            raise ValueError(f"duplicate source kinds in {names}")

    def __getitem__(self, name: str) -> SourceKind:
        for k in self.kinds:
            if k.name == name:
                return k
        raise KeyError(name)

    # ---- parsing ----------------------------------------------------------------------------
    def kind_for(self, spec: str | None, role: str) -> SourceKind:
        """The kind that takes ``spec`` for ``role``; ValueError (one line) if none does."""
        if role not in ROLES:
            raise ValueError(f"unknown device role {role!r} (one of {', '.join(ROLES)})")
        s = _clean(spec)
        for k in self.kinds:
            if not k.catch_all and k.match(s):
                if role not in k.configs:
                    raise ValueError(f"{s!r} is a {' / '.join(k.roles)} source, not a {role} "
                                     f"(use {self.help(role)})")
                return k
        for k in self.kinds:
            if k.catch_all and role in k.configs and k.match(s):
                return k
        raise ValueError(f"unknown {role} {s!r} (use {self.help(role)})")

    def config(self, spec: str | None, role: str, **settings):
        """The config dataclass ``spec`` stands for (None for ``none``); ``settings`` fill in
        the config's other fields (the spec's own values win). Bad values: ValueError."""
        return self._split(spec, role, settings)[1]

    def open(self, spec: str | None, role: str, **settings) -> StreamDevice | None:
        """A device for ``spec`` (not yet opened), or None for ``none``. ``settings``: config
        fields, or keywords for the device class (e.g. ``dai``, ``calibration``). ValueError for
        a spec or setting that is wrong, DeviceNotFound for a source that does not exist."""
        kind, cfg, extras = self._split(spec, role, settings)
        if cfg is None:
            return None
        return self.build(kind, role, cfg, **extras)

    def build(self, kind: SourceKind | str, role: str, config, **extras) -> StreamDevice:
        """The device of ``kind`` for an existing config."""
        k = self[kind] if isinstance(kind, str) else kind
        factory = k.factories.get(role)
        if factory is None:
            raise ValueError(f"no {role} device for source kind {k.name!r}")
        if k.precheck is not None:
            k.precheck(config)
        return factory(config, **extras)

    def _split(self, spec, role, settings):
        kind = self.kind_for(spec, role)
        cls = kind.configs[role]
        if cls is None:
            return kind, None, {}
        names = {f.name for f in fields(cls)}
        values = {k: v for k, v in settings.items() if k in names}
        values.update(kind.fields(_clean(spec)))
        extras = {k: v for k, v in settings.items() if k not in names}
        return kind, cls(**values), extras

    # ---- what front ends show -----------------------------------------------------------------
    def for_role(self, role: str, exclude: tuple[str, ...] = ()) -> list[SourceKind]:
        return [k for k in self.kinds if role in k.configs and k.name not in exclude]

    def help(self, role: str, exclude: tuple[str, ...] = ()) -> str:
        """``none | oak[:ID] | replay:PATH | synthetic[:FPS]``: the specs ``role`` accepts."""
        return " | ".join(k.syntax for k in self.for_role(role, exclude))

    def help_lines(self, role: str, exclude: tuple[str, ...] = ()) -> str:
        """One ``syntax  what it is`` line per kind, for a command's description."""
        kinds = self.for_role(role, exclude)
        w = max(len(k.syntax) for k in kinds)
        return "\n".join(f"  {k.syntax.ljust(w)}  {k.help}" for k in kinds)

    def choices(self, role: str) -> list[tuple[str, str]]:
        """(label, spec) entries the app lists without scanning for hardware."""
        return [(label, spec) for k in self.kinds for r, label, spec in k.choices if r == role]

    def discover(self, role: str) -> list[tuple[str, str]]:
        """(label, spec) of the attached devices of ``role``; a kind whose scan fails adds
        nothing (a broken camera stack must not hide the gloves)."""
        out = []
        for k in self.for_role(role):
            if k.discover is None or k.choice is None:
                continue
            try:
                out.extend(k.choice(d) for d in k.discover())
            except Exception:
                continue
        return out

    def with_factories(self, name: str, **factories: Factory) -> "SourceRegistry":
        """This table with kind ``name`` built by other factories (role -> factory), e.g. a
        layer above the drivers serving more of the same spec."""
        k = self[name]
        new = replace(k, factories={**k.factories, **factories})
        return SourceRegistry(new if x is k else x for x in self.kinds)


def _clean(spec: str | None) -> str:
    return (spec or "none").strip() or "none"


# ---- the kinds --------------------------------------------------------------------------------
def _prefixed(word: str) -> Callable[[str], bool]:
    return lambda s: s == word or s.startswith(word + ":")


def _oak_fields(spec: str) -> dict:
    dev_id = spec.partition(":")[2].strip()
    return {"device_id": dev_id or None}      # "oak:" is the first device, like "oak"


def _replay_fields(spec: str) -> dict:
    path = spec.partition(":")[2]
    if not path.strip():
        raise ValueError("replay needs a path: replay:PATH (a session file or a HOT sequence "
                         "directory)")
    return {"source": path}


def _replay_exists(cfg) -> None:
    if not Path(cfg.source).exists():
        raise DeviceNotFound(f"replay source {cfg.source} does not exist")


def _synthetic_fields(spec: str) -> dict:
    fps = spec.partition(":")[2].strip()
    if not fps:
        return {}
    try:
        return {"fps": float(fps)}
    except ValueError:
        raise ValueError(f"bad synthetic camera rate {fps!r} (synthetic:FPS, e.g. "
                         f"synthetic:30)") from None


def _is_serial(spec: str) -> bool:
    """A device path or a pyserial URL whose scheme pyserial has a handler for."""
    if "://" not in spec:
        return spec != "none"
    scheme = spec.split("://", 1)[0].lower()
    if not scheme.isidentifier():
        return False
    try:
        import serial
        return any(importlib.util.find_spec(f"{pkg}.protocol_{scheme}") is not None
                   for pkg in serial.protocol_handler_packages)
    except (ImportError, ValueError):
        return False


# Settings of a live glove link that callers pass whatever the spec (``--baud``, reconnect, the
# virtual glove's settings): a glove kind without a link takes and ignores them.
GLOVE_LINK_SETTINGS = ("baudrate", "reconnect", "reconnect_interval_s", "read_timeout_s",
                       "exclusive", "dtr", "rts", "stall_timeout_s", "stall_reconnect_s",
                       "emulator_config")


def _serial_glove(cfg: GloveConfig, emulator_config=None, **extras) -> GloveDevice:
    return GloveDevice(cfg, **extras)


def replay_glove_factory(cls: type) -> Factory:
    """A factory for a replay glove class that drops GLOVE_LINK_SETTINGS."""
    def factory(cfg: ReplayGloveConfig, **extras):
        return cls(cfg, **{k: v for k, v in extras.items() if k not in GLOVE_LINK_SETTINGS})
    return factory


def _oak_discover() -> list[dict]:
    return OakCamera.discover()


def _oak_choice(d: dict) -> tuple[str, str]:
    ident = d.get("device_id") or d.get("id") or d.get("mxid") or d.get("serial") or ""
    name = d.get("name") or d.get("product") or "OAK"
    return f"{name} {ident}".strip(), (f"oak:{ident}" if ident else "oak")


def _serial_choice(p: dict) -> tuple[str, str]:
    """A found port for the app's lists; its stable ``/dev/serial/by-id/`` name when it has
    one (the same adapter keeps it whatever ``ttyUSBn`` it enumerates as)."""
    spec = p.get("by_id") or p["device"]
    return f"{p['device']}  {p.get('description') or ''}".strip(), spec


KINDS: tuple[SourceKind, ...] = (
    SourceKind(
        name="none", syntax="none", help="no device",
        configs={"glove": None, "camera": None}, match=lambda s: s == "none",
        fields=lambda s: {}, choices=(("camera", "none", "none"),)),
    SourceKind(
        name="emulated", syntax=EMULATED,
        help="the virtual glove on a pseudo-terminal, started by the command itself",
        configs={"glove": GloveConfig}, match=lambda s: s == EMULATED,
        fields=lambda s: {"port": EMULATED}, factories={"glove": EmulatedGlove},
        choices=(("glove", "virtual glove (emulated)", EMULATED),)),
    SourceKind(
        name="oak", syntax="oak[:ID]",
        help="a Luxonis OAK depth camera: the first found, or the one with that id "
             "(see 'capture devices')",
        configs={"camera": OakConfig}, match=_prefixed("oak"), fields=_oak_fields,
        factories={"camera": OakCamera}, choices=(("camera", "OAK (first attached)", "oak"),),
        discover=_oak_discover, choice=_oak_choice),
    SourceKind(
        name="replay", syntax="replay:PATH",
        help="replay a recorded session (.h5) or a HOT sequence directory",
        configs={"glove": ReplayGloveConfig, "camera": ReplayCameraConfig},
        match=lambda s: s.startswith("replay:"), fields=_replay_fields,
        factories={"glove": replay_glove_factory(HotReplayGlove), "camera": HotReplayCamera},
        precheck=_replay_exists),
    SourceKind(
        name="synthetic", syntax="synthetic[:FPS]",
        help="a procedural depth scene (640x400) at FPS frames/s, default 30",
        configs={"camera": SyntheticCameraConfig}, match=_prefixed("synthetic"),
        fields=_synthetic_fields, factories={"camera": SyntheticCamera},
        choices=(("camera", "synthetic depth (demo, 30 fps)", "synthetic:30"),)),
    SourceKind(
        name="serial", syntax="PORT | URL",
        help="a glove on a serial port (/dev/ttyUSB0, COM3) or a pyserial URL "
             "(socket://HOST:PORT for the WiFi bridge)",
        configs={"glove": GloveConfig}, match=_is_serial, fields=lambda s: {"port": s},
        factories={"glove": _serial_glove}, discover=GloveDevice.discover,
        choice=_serial_choice, catch_all=True),
)

SOURCES = SourceRegistry(KINDS)

CAMERA_SPECS = SOURCES.help("camera")
GLOVE_SPECS = SOURCES.help("glove")


def open_camera(spec: str | None, **kw):
    """A camera device (not yet opened) for ``spec``, or None for 'none'.

    Extra keywords are config fields or device keywords (e.g. rate_hz / loop for replay).
    Raises ValueError for a spec it does not understand, DeviceNotFound for a missing replay
    source. Session files need ``sessions.sources.open_camera``."""
    return SOURCES.open(spec, "camera", **kw)


def open_glove(spec: str, **kw) -> StreamDevice:
    """A glove device (not yet opened) for a port path, a pyserial URL, ``emulated`` (keyword
    ``emulator_config`` configures the virtual glove) or ``replay:PATH``. ValueError for
    ``none`` or a spec it does not understand."""
    return _require(SOURCES.open(spec, "glove", **kw), spec)


def _require(dev, spec):
    if dev is None:
        raise ValueError(f"no glove given ({spec!r})")
    return dev
