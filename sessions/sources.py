"""The full table of source specs: ``drivers.sources`` plus what needs the sessions layer.

Front ends (``capture/commands``, ``capture/gui``) open devices here. The table itself, its
help text and its app lists are ``drivers.sources.KINDS``; this module only swaps in the
session-aware factories of ``replay:PATH`` (a session file or a HOT sequence directory,
``sessions.replay``). A device kind whose class lives in this layer is added here with
``SourceRegistry.with_factories`` (or a new ``SourceKind``).
"""
from __future__ import annotations

from drivers import sources as _drivers
from drivers.device import StreamDevice
from drivers.sources import (CAMERA_SPECS, GLOVE_SPECS, ROLES, SourceKind,  # noqa: F401
                             SourceRegistry)

from .replay import ReplayCamera, ReplayGlove

SOURCES: SourceRegistry = _drivers.SOURCES.with_factories(
    "replay", camera=ReplayCamera, glove=_drivers.replay_glove_factory(ReplayGlove))


def open_camera(spec: str | None, **kw) -> StreamDevice | None:
    """A camera device (not yet opened) for ``spec``, or None for 'none'.

    Extra keywords are config fields or device keywords (e.g. rate_hz / loop for replay).
    Raises ValueError for a spec it does not understand, DeviceNotFound for a missing replay
    source."""
    return SOURCES.open(spec, "camera", **kw)


def open_glove(spec: str, **kw) -> StreamDevice:
    """A glove device (not yet opened) for a port path, a pyserial URL, ``emulated`` (keyword
    ``emulator_config`` configures the virtual glove) or ``replay:PATH``. ValueError for
    ``none`` or a spec it does not understand."""
    dev = SOURCES.open(spec, "glove", **kw)
    if dev is None:
        raise ValueError(f"no glove given ({spec!r})")
    return dev
