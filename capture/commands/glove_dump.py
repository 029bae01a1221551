"""capture glove-dump: decode a raw byte capture of a glove stream (a file, a pipe or a port)."""
from __future__ import annotations

import argparse

from capture.args import integer, number
from drivers.fileio import HDF5_MAGIC, known_format
from drivers.glove_spec import DEFAULT_BAUD, FRAME_BYTES

NAME = "glove-dump"
HELP = "decode a raw byte capture of a glove stream (counts frames, errors, byte order)"
DESCRIPTION = """Decode raw bytes as received from the glove's serial port: a file (for example
'cat /dev/ttyUSB0 > capture.bin'), a pipe, or the serial port itself with --seconds S. Prints the
number of frames, the firmware byte order, checksum errors and skipped bytes; --npy writes the
raw ADC counts as an (N, 24, 48) uint16 array. The input is read in bounded chunks, so captures of
any size (and endless streams, with --seconds or --max-bytes) decode in bounded memory. Exits
non-zero when a non-empty input holds no glove frame."""

CHUNK = 1 << 20
"""Bytes read and decoded per step (the decoder keeps at most about one frame between steps)."""
STREAM_GIVE_UP_BYTES = 16 << 20
"""A stream (pipe, device) that has produced this many bytes without a single glove frame is not
a glove stream: stop instead of reading it forever (/dev/zero, /dev/urandom)."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", help="raw byte capture of a glove stream: a file, a pipe, or a "
                                "serial port / socket:// URL (with --seconds)")
    p.add_argument("--json", action="store_true", help="emit one JSON object instead of text")
    p.add_argument("--npy", metavar="OUT.npy", help="write the raw counts as (N, 24, 48) uint16")
    p.add_argument("--seconds", type=number(min=0, min_open=True, max=86400, unit="s"),
                   metavar="S", help="read a serial port (or any stream) for S seconds")
    p.add_argument("--max-bytes", type=integer(min=1), metavar="N",
                   help="stop after N bytes")
    p.add_argument("--baud", type=integer(min=1, max=20_000_000), default=DEFAULT_BAUD,
                   help=f"baud rate of a serial port (default {DEFAULT_BAUD})")


def foreign_format(data: bytes) -> str | None:
    """Name of a well-known file format ``data`` starts with (drivers.fileio), or None."""
    what = known_format(data)
    if what and data.startswith(HDF5_MAGIC):
        what += " (a session? try 'capture info')"
    return what


# ---- sources: each yields chunks of bytes until the end, the deadline or the byte limit --------
def _is_url(path: str) -> bool:
    return "://" in path


def _file_chunks(f, limit: int | None):
    """Chunks of an open binary file object (a regular file or a non-tty stream)."""
    left = limit
    while left is None or left > 0:
        n = CHUNK if left is None else min(CHUNK, left)
        data = f.read(n)
        if not data:
            return
        if left is not None:
            left -= len(data)
        yield data


def _timed_chunks(fd: int, seconds: float | None, limit: int | None):
    """Chunks of a non-tty stream, waiting at most until the deadline (select on the fd)."""
    import os
    import select
    import time

    deadline = None if seconds is None else time.monotonic() + seconds
    left = limit
    while left is None or left > 0:
        if deadline is not None:
            wait = deadline - time.monotonic()
            if wait <= 0:
                return
            ready, _, _ = select.select([fd], [], [], wait)
            if not ready:
                return
        data = os.read(fd, CHUNK if left is None else min(CHUNK, left))
        if not data:
            return
        if left is not None:
            left -= len(data)
        yield data


def _serial_chunks(ser, seconds: float, limit: int | None):
    """Chunks of an open pyserial port (0.2 s read timeout) until the deadline or the limit."""
    import time

    deadline = time.monotonic() + seconds
    left = limit
    while left is None or left > 0:
        wait = deadline - time.monotonic()
        if wait <= 0:
            return
        want = max(1, min(ser.in_waiting or 1, CHUNK))
        if left is not None:
            want = min(want, left)
        data = ser.read(want)
        if data:
            if left is not None:
                left -= len(data)
            yield data


def _open_serial(path: str, baud: int):
    """A pyserial port (or socket:// URL) opened without resetting the board: DTR/RTS are
    deasserted before the port opens; a local port is opened exclusively."""
    import serial  # pyserial

    from capture.cli import CommandError

    try:
        ser = serial.serial_for_url(path, baudrate=baud, timeout=0.2, do_not_open=True)
        try:
            ser.dtr = False
            ser.rts = False
        except (AttributeError, ValueError, serial.SerialException):
            pass
        if isinstance(ser, serial.Serial) and not _is_url(path):
            try:
                ser.exclusive = True
            except (AttributeError, ValueError, serial.SerialException):
                pass
        ser.open()
        return ser
    except (serial.SerialException, ValueError, OSError) as e:
        from drivers.errors import first_line
        if "lock" in str(e).lower():
            raise CommandError(f"{path} is busy: another program (a recording, glove-monitor?) "
                               "has it open") from None
        raise CommandError(f"cannot open {path}: {first_line(e)}") from None


class _Spool:
    """Decoded frames spooled to an anonymous temporary file (bounded memory), written out as
    one .npy at the end."""

    def __init__(self) -> None:
        import tempfile
        self.f = tempfile.TemporaryFile()
        self.n = 0

    def add(self, raw) -> None:
        import numpy as np
        self.f.write(np.ascontiguousarray(raw, dtype="<u2").tobytes())
        self.n += raw.shape[0]

    def save(self, out: str) -> tuple:
        import numpy as np

        from drivers.glove_spec import COLS, ROWS

        from drivers.fileio import atomic_write

        shape = (self.n, ROWS, COLS)
        self.f.flush()
        self.f.seek(0)
        frame_bytes = ROWS * COLS * 2
        per = max(1, CHUNK // frame_bytes)

        def write(f) -> None:
            np.lib.format.write_array_header_1_0(
                f, {"descr": np.lib.format.dtype_to_descr(np.dtype("<u2")),
                    "fortran_order": False, "shape": shape})
            while True:
                block = self.f.read(per * frame_bytes)
                if not block:
                    break
                f.write(block)

        atomic_write(out, write)     # a failed write leaves no half .npy behind
        return shape

    def close(self) -> None:
        self.f.close()


def run(args) -> int:
    import os
    import stat

    from capture import jsonout
    from capture.cli import CommandError
    from drivers.fileio import replace_refusal
    from drivers.glove_codec import GloveDecoder

    path = args.file
    seconds, limit = args.seconds, args.max_bytes
    if args.npy:        # before reading (a port read for minutes must not end in "cannot write")
        out_dir = os.path.dirname(os.path.abspath(args.npy))
        if os.path.isdir(args.npy):
            raise CommandError(f"--npy {args.npy} is a directory; name a file (OUT.npy)")
        if not os.path.isdir(out_dir):
            raise CommandError(f"--npy {args.npy}: no such directory {out_dir}")
        if not os.access(out_dir, os.W_OK):
            raise CommandError(f"--npy {args.npy}: directory {out_dir} is not writable")
        why = replace_refusal(args.npy, inputs=(path,))
        if why:
            raise CommandError(f"--npy {why}")
    ser = f = fd = None
    kind = "file"
    if _is_url(path):
        if seconds is None:
            raise CommandError(f"{path} is a stream: give --seconds S to read it for S seconds")
        ser, kind = _open_serial(path, args.baud), "port"
    else:
        if not os.path.exists(path):
            raise CommandError(f"{path}: no such file")
        if os.path.isdir(path):
            raise CommandError(f"{path} is a directory, not a byte capture")
        try:
            st_mode = os.stat(path).st_mode
        except OSError as e:
            raise CommandError(f"cannot read {path}: {e.strerror or e}") from None
        if stat.S_ISREG(st_mode):
            try:
                f = open(path, "rb")
            except OSError as e:
                raise CommandError(f"cannot read {path}: {e.strerror or e}") from None
        else:
            # a device or a pipe: a tty is a serial port (pyserial), anything else a byte stream
            try:
                fd = os.open(path, os.O_RDONLY | os.O_NOCTTY | os.O_NONBLOCK)
            except OSError as e:
                raise CommandError(f"cannot read {path}: {e.strerror or e}") from None
            if os.isatty(fd):
                os.close(fd)
                fd = None
                if seconds is None:
                    raise CommandError(f"{path} is a serial port: give --seconds S to read it "
                                       "for S seconds")
                ser, kind = _open_serial(path, args.baud), "port"
            else:
                os.set_blocking(fd, True)
                kind = "stream"

    if ser is not None:
        chunks = _serial_chunks(ser, seconds, limit)
    elif fd is not None:
        chunks = _timed_chunks(fd, seconds, limit)
    else:
        chunks = _file_chunks(f, limit)

    dec = GloveDecoder()
    spool = _Spool() if args.npy else None
    total = 0
    head = b""
    interrupted = gave_up = False
    try:
        try:
            for data in chunks:
                if total == 0 and kind != "port":
                    head = bytes(data[:64])
                    foreign = foreign_format(head)
                    if foreign:
                        raise CommandError(f"{path} is {foreign}, not a raw glove byte capture")
                total += len(data)
                batch = dec.feed(data)
                if spool is not None and len(batch):
                    spool.add(batch.raw)
                if (kind == "stream" and limit is None and dec.stats.frames == 0
                        and total >= STREAM_GIVE_UP_BYTES):
                    gave_up = True
                    break
        except KeyboardInterrupt:
            interrupted = True
        except OSError as e:
            raise CommandError(f"cannot read {path}: {e.strerror or e}") from None
        batch = dec.flush()
        if spool is not None and len(batch):
            spool.add(batch.raw)
    finally:
        for closer in (getattr(ser, "close", None), getattr(f, "close", None)):
            if closer is not None:
                try:
                    closer()
                except Exception:
                    pass
        if fd is not None:
            os.close(fd)

    try:
        if total == 0:
            if kind == "port":
                raise CommandError(f"{path}: no bytes received in {seconds:g} s")
            raise CommandError(f"{path} is empty")
        st = dec.stats
        orders = [o for o, n in st.frames_by_order.items() if n]
        byte_order = orders[0] if len(orders) == 1 else ("mixed" if orders else None)
        shape = None
        if spool is not None and st.frames:
            try:
                shape = spool.save(args.npy)
            except OSError as e:
                raise CommandError(f"cannot write {args.npy}: {e.strerror or e}") from None
    finally:
        if spool is not None:
            spool.close()
    if args.json:
        print(jsonout.dumps({"frames": st.frames, "byte_order": byte_order,
                             "checksum_errors": st.checksum_errors,
                             "bytes_skipped": st.bytes_skipped, "bytes": total}))
    else:
        print(f"{path}: {total} bytes" + (" (interrupted)" if interrupted else ""))
        print(f"  frames          {st.frames}")
        print(f"  byte order      {byte_order or '-'}")
        print(f"  checksum errors {st.checksum_errors}")
        print(f"  bytes skipped   {st.bytes_skipped} ({100.0 * st.bytes_skipped / total:.1f} %)")
        if shape is not None:
            print(f"  wrote {shape} uint16 to {args.npy}")
    if st.frames == 0:
        more = f" in the first {total} bytes" if gave_up else f" in {total} bytes"
        raise CommandError(f"{path}: no glove frame found{more}: this does not look like a "
                           f"ViTaM glove stream ({FRAME_BYTES}-byte frames starting FF FF)")
    return 130 if interrupted else 0
