"""capture glove-dump: decode a raw byte capture of a glove stream."""
from __future__ import annotations

import argparse

from drivers.fileio import HDF5_MAGIC, known_format

NAME = "glove-dump"
HELP = "decode a raw byte capture of a glove stream (counts frames, errors, byte order)"
DESCRIPTION = """Decode a file of raw bytes as received from the glove's serial port (for
example 'cat /dev/ttyUSB0 > capture.bin'). Prints the number of frames, the firmware byte order,
checksum errors and skipped bytes; --npy writes the raw ADC counts as an (N, 24, 48) uint16 array."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", help="raw byte capture of a glove stream")
    p.add_argument("--json", action="store_true", help="emit one JSON object instead of text")
    p.add_argument("--npy", metavar="OUT.npy", help="write the raw counts as (N, 24, 48) uint16")


def foreign_format(data: bytes) -> str | None:
    """Name of a well-known file format ``data`` starts with (drivers.fileio), or None."""
    what = known_format(data)
    if what and data.startswith(HDF5_MAGIC):
        what += " (a session? try 'capture info')"
    return what


def run(args) -> int:
    import json
    import os

    import numpy as np

    from capture.cli import CommandError
    from drivers.glove_codec import decode_bytes

    path = args.file
    if not os.path.exists(path):
        raise CommandError(f"{path}: no such file")
    if os.path.isdir(path):
        raise CommandError(f"{path} is a directory, not a byte capture")
    try:
        with open(path, "rb") as f:
            data = f.read()
    except OSError as e:
        raise CommandError(f"cannot read {path}: {e.strerror or e}") from None
    if not data:
        raise CommandError(f"{path} is empty")
    foreign = foreign_format(data)
    if foreign:
        raise CommandError(f"{path} is {foreign}, not a raw glove byte capture")
    raw, dec = decode_bytes(data)
    st = dec.stats
    orders = [o for o, n in st.frames_by_order.items() if n]
    byte_order = orders[0] if len(orders) == 1 else ("mixed" if orders else None)
    if args.npy:
        try:
            np.save(args.npy, raw)
        except OSError as e:
            raise CommandError(f"cannot write {args.npy}: {e.strerror or e}") from None
    if args.json:
        print(json.dumps({"frames": st.frames, "byte_order": byte_order,
                          "checksum_errors": st.checksum_errors,
                          "bytes_skipped": st.bytes_skipped, "bytes": len(data)}))
    else:
        print(f"{path}: {len(data)} bytes")
        print(f"  frames          {st.frames}")
        print(f"  byte order      {byte_order or '-'}")
        print(f"  checksum errors {st.checksum_errors}")
        print(f"  bytes skipped   {st.bytes_skipped} ({100.0 * st.bytes_skipped / len(data):.1f} %)")
        if st.frames == 0:
            print("  no glove frame found: this does not look like a ViTaM glove stream")
        if args.npy:
            print(f"  wrote {raw.shape} uint16 to {args.npy}")
    return 0
