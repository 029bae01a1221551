"""Session files: format, recorder, reader, sync pairing, validation/repair, HOT import/export.

Public API (docs/session-format.md):
    RecordRequest, record_session, Recording  - recording as one procedure (CLI, app, demo)
    Recorder, RecorderConfig, RecorderStatus  - record devices into a session file
    Session, open_session, Pair, Event        - lazy reader, synchronised pairs
    set_time_offset                           - store the glove->camera time offset
    set_extrinsics                            - store the camera->world extrinsics (format 1.1)
    validate, repair                          - check / finish an interrupted file
    session_info, check_session               - the reports `capture info` / `validate` print
    SessionFormatError, FORMAT_VERSION
"""
from __future__ import annotations

from .edit import set_extrinsics
from .format import FORMAT_VERSION, SessionFormatError
from .reader import Event, Pair, Session, open_session, set_time_offset
from .info import check_session, session_info
from .record import RecordRequest, Recording, record_session
from .recorder import Recorder, RecorderConfig, RecorderStatus
from .validate import repair, validate  # binds the functions over the submodule's name
from .writer import SessionWriter, WriterConfig


__all__ = ["FORMAT_VERSION", "SessionFormatError", "Event", "Pair", "Session", "open_session",
           "set_time_offset", "set_extrinsics", "Recorder", "RecorderConfig", "RecorderStatus", "SessionWriter",
           "WriterConfig", "validate", "repair", "RecordRequest", "Recording", "record_session",
           "session_info", "check_session"]
