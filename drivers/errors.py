"""The project's exception types and the one-line message helper.

Lowest in the stack (``drivers`` <- ``calib`` <- ``sessions`` <- ``recon`` <- ``capture``) so that
every package can raise and catch the same types without importing a package above it. Each
message is one clear line for the user; front ends print ``first_line(e)``.
"""
from __future__ import annotations


def first_line(e: BaseException) -> str:
    """The first non-empty line of an exception's message, or its type's name when it has none."""
    s = str(e).strip()
    return s.splitlines()[0] if s else type(e).__name__


class CalibrationError(ValueError):
    """A calibration table or file that cannot be used."""


class LayoutError(ValueError):
    """A layout file that is not a valid glove layout."""


class HotFormatError(ValueError):
    """A directory or file that is not HOT-style data."""


class SessionFormatError(ValueError):
    """A file that is not a (readable) session; the message is one line for the user."""


class DeviceError(RuntimeError):
    """Base class of device errors; the message is one clear line for the user."""


class DeviceNotFound(DeviceError):
    """The requested device does not exist or cannot be opened."""


class DeviceLost(DeviceError):
    """The device stopped delivering (unplugged, read error)."""


class EndOfStream(DeviceError):
    """A finite source has delivered all its frames."""


class PortBusy(DeviceNotFound):
    """The serial port is held open (exclusively) by another program."""
