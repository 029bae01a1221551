"""Bring back a device that was lost and cannot reconnect by itself.

Devices that can reconnect do so in their own reader thread (``StreamDevice._reconnect``: the
glove with ``GloveConfig.reconnect``, the OAK camera with ``OakConfig.reconnect``); while they
retry, ``read()`` only times out and this module is never used for them. A device raises
``DeviceLost`` to the recorder only when it has no reconnect of its own or has it switched off:
the replay and synthetic drivers (``drivers/replay.py``), and a glove or OAK camera built with
``reconnect=False``. For those the recorder closes, re-opens and restarts the device itself.
"""
from __future__ import annotations

import threading
from typing import Callable

EmitEvent = Callable[..., None]   # emit(kind, detail, t_ns=None)


def reopen_until_back(device, name: str, stop: threading.Event, interval_s: float,
                      emit: EmitEvent) -> bool:
    """Retry close/open/start every ``interval_s`` seconds until the device streams again
    (True, with a ``reconnect`` event) or ``stop`` is set (False). Failed attempts are noted as
    events (the first, then every tenth) so the log shows the device was still gone."""
    tries = 0
    while not stop.wait(interval_s):
        tries += 1
        try:
            _quiet(device.close)
            device.open()
            device.start()
        except Exception as e:   # device still gone: keep trying while recording
            if tries == 1 or tries % 10 == 0:
                emit("note", f"{name}: reconnect attempt {tries} failed: {e}")
            continue
        emit("reconnect", f"{name}: reconnected after {tries} attempt(s)")
        return True
    return False


def _quiet(fn) -> None:
    try:
        fn()
    except Exception:
        pass
