"""Wire codec of the ViTaM glove: frame encoder and a streaming, resynchronising decoder.

Frame (2310 bytes): start flag 0xFFFF, length word 0x0900, 1152 sample words (row-major 24x48,
low 12 bits = ADC count), checksum word = XOR of all preceding words. Words are little- or
big-endian depending on the firmware build; the decoder detects the order per frame from the
length field. See docs/glove-protocol.md.

The decoder is vectorised: candidate start positions are found with numpy on the whole buffer,
and every candidate's checksum is checked in O(1) from prefix XORs of the buffer read as 16-bit
words (XOR commutes with byte swapping, so one little-endian view checks both byte orders).
The only Python loop runs over candidate frames, never over bytes.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .glove_spec import (
    BYTE_ORDERS,
    COLS,
    FRAME_BYTES,
    N_TAXELS,
    PAYLOAD_BYTES,
    ROWS,
    SAMPLE_MASK,
    START_FLAG,
)

_WORDS_PER_FRAME = FRAME_BYTES // 2          # 1155
_LEN_LO, _LEN_HI = PAYLOAD_BYTES & 0xFF, PAYLOAD_BYTES >> 8   # 0x00, 0x09
_LE, _BE = np.dtype("<u2"), np.dtype(">u2")
_HEADER_LE = bytes([0xFF, 0xFF, _LEN_LO, _LEN_HI])
_HEADER_BE = bytes([0xFF, 0xFF, _LEN_HI, _LEN_LO])


def _empty_batch() -> "DecodedBatch":
    return DecodedBatch(np.empty((0, ROWS, COLS), np.uint16), np.empty(0, np.int64), [])


def _find_headers(data: bytes) -> np.ndarray:
    """Sorted offsets of every start flag + length field (either byte order) in ``data``.

    bytes.find scans in C; the Python loop runs once per header found, i.e. per frame."""
    out = []
    for hdr in (_HEADER_LE, _HEADER_BE):
        i = data.find(hdr)
        while i >= 0:
            out.append(i)
            i = data.find(hdr, i + 1)
    out.sort()
    return np.asarray(out, dtype=np.int64)


def _checksums_ok(a: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """For candidate frames at ``starts`` (all complete in ``a``), does the checksum hold?

    XOR commutes with byte swapping, so one little-endian reading checks both byte orders. Few
    candidates: XOR each frame's words; many: prefix XORs of the buffer (O(1) per candidate)."""
    ok = np.zeros(starts.shape[0], dtype=bool)
    if starts.size <= 8:
        for k, p in enumerate(starts.tolist()):
            w = a[p:p + FRAME_BYTES].view("<u2") if p % 2 == 0 else \
                np.frombuffer(a[p:p + FRAME_BYTES].tobytes(), "<u2")
            ok[k] = np.bitwise_xor.reduce(w[:-1]) == w[-1]
        return ok
    n = a.shape[0]
    for parity in (0, 1):
        sel = np.flatnonzero((starts & 1) == parity)
        if sel.size == 0:
            continue
        m = (n - parity) // 2
        w = a[parity:parity + 2 * m].view("<u2")
        px = np.bitwise_xor.accumulate(w)
        i = (starts[sel] - parity) // 2
        before = np.where(i > 0, px[np.maximum(i - 1, 0)], 0)
        ok[sel] = (px[i + _WORDS_PER_FRAME - 2] ^ before) == w[i + _WORDS_PER_FRAME - 1]
    return ok


def _dtype(byte_order: str) -> np.dtype:
    if byte_order not in BYTE_ORDERS:
        raise ValueError(f"byte_order must be 'little' or 'big', not {byte_order!r}")
    return np.dtype("<u2" if byte_order == "little" else ">u2")


def encode_frames(raw: np.ndarray, byte_order: str = "little") -> bytes:
    """Encode raw counts, shape (24, 48) or (N, 24, 48), as glove wire frames.

    Values are masked to 12 bits. Returns the concatenated frames (N * 2310 bytes).
    """
    raw = np.asarray(raw)
    if raw.shape[-2:] != (ROWS, COLS):
        raise ValueError(f"raw must end in shape ({ROWS}, {COLS}), got {raw.shape}")
    samples = (raw.reshape(-1, N_TAXELS).astype(np.uint16) & SAMPLE_MASK)
    n = samples.shape[0]
    words = np.empty((n, _WORDS_PER_FRAME), dtype=np.uint16)
    words[:, 0] = START_FLAG
    words[:, 1] = PAYLOAD_BYTES
    words[:, 2:-1] = samples
    words[:, -1] = np.bitwise_xor.reduce(words[:, :-1], axis=1)
    return words.astype(_dtype(byte_order)).tobytes()


def encode_frame(raw: np.ndarray, byte_order: str = "little") -> bytes:
    """Encode one (24, 48) frame of raw counts (2310 bytes)."""
    raw = np.asarray(raw)
    if raw.shape != (ROWS, COLS):
        raise ValueError(f"raw must have shape ({ROWS}, {COLS}), got {raw.shape}")
    return encode_frames(raw[None], byte_order)


@dataclass
class DecoderStats:
    """Running counters of a decoder (cumulative since creation)."""

    frames: int = 0
    checksum_errors: int = 0
    """Complete candidate frames (start flag + valid length field) whose checksum failed."""
    bytes_skipped: int = 0
    """Bytes discarded that were not part of an accepted frame."""
    bytes_in: int = 0
    frames_by_order: dict = field(default_factory=lambda: {"little": 0, "big": 0})


@dataclass
class DecodedBatch:
    """Frames decoded from one ``feed`` call.

    raw: (K, 24, 48) uint16 ADC counts; end_offsets: (K,) absolute stream offset (bytes since
    the decoder was created) one past each frame's last byte; byte_orders: per-frame order.
    """

    raw: np.ndarray
    end_offsets: np.ndarray
    byte_orders: list

    def __len__(self) -> int:
        return self.raw.shape[0]


class GloveDecoder:
    """Streaming decoder: feed bytes in chunks of any size, get complete, verified frames out."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self._base = 0          # absolute stream offset of _buf[0]
        self.stats = DecoderStats()
        self.byte_order: str | None = None   # order of the most recent accepted frame

    @property
    def buffered(self) -> int:
        """Bytes held back waiting for the rest of a frame."""
        return len(self._buf)

    def feed(self, data: bytes | bytearray | memoryview) -> DecodedBatch:
        """Append ``data`` and return every frame completed by it, in stream order.

        A verified frame is held back only in the rare case that the next bytes could still
        turn out to begin a frame overlapping it (see ``_maybe_overlapped``)."""
        self.stats.bytes_in += len(data)
        self._buf += data
        return self._decode(final=False)

    def release(self) -> DecodedBatch:
        """The line went quiet: return a verified frame held back for fear of an overlapping one
        (``_maybe_overlapped``: its last byte looks like a start flag's first, which the
        checksum high byte often is), since no frame is arriving; an incomplete frame stays
        buffered for the bytes still to come (unlike ``flush``)."""
        if len(self._buf) < FRAME_BYTES:     # nothing complete can be held back
            return _empty_batch()
        return self._decode(final=True)

    def flush(self) -> DecodedBatch:
        """Declare the end of the stream: returns any frame still held back; whatever else is
        buffered counts as skipped."""
        batch = self._decode(final=True)
        self.stats.bytes_skipped += len(self._buf)
        self._base += len(self._buf)
        self._buf.clear()
        return batch

    @staticmethod
    def _maybe_overlapped(a: np.ndarray, p: int, cand: np.ndarray) -> bool:
        """Could a frame start inside the verified frame at ``p``, once more bytes arrive?

        A genuine frame never contains a start flag plus length field, so a candidate inside
        it means it is a truncated frame that verified by chance; we cannot decide while such
        a candidate is incomplete, or while the last received bytes still match a header's
        beginning inside the frame."""
        n = a.shape[0]
        end = p + FRAME_BYTES
        # candidates are sorted: only the last one inside (p, end) can still be incomplete
        j = int(np.searchsorted(cand, end)) - 1
        if j >= 0 and cand[j] > p and cand[j] + FRAME_BYTES > n:
            return True
        for q in range(max(p + 1, end - 3, n - 3), end):
            tail = a[q:n].tobytes()
            if _HEADER_LE.startswith(tail) or _HEADER_BE.startswith(tail):
                return True
        return False

    def _decode(self, final: bool) -> DecodedBatch:
        buf = self._buf
        n = len(buf)
        if n < 4:
            return _empty_batch()
        # A private copy, so the bytearray can be trimmed while numpy views are alive.
        data = bytes(buf)
        a = np.frombuffer(data, dtype=np.uint8)
        cand = _find_headers(data)
        complete = cand[cand + FRAME_BYTES <= n]
        ok = _checksums_ok(a, complete)

        accepted: list[int] = []
        cursor = 0
        held = None
        for p, good in zip(complete.tolist(), ok.tolist()):
            if p < cursor:
                # A verified candidate starting inside the frame just accepted: no genuine frame
                # contains a start flag and length field, so the earlier one is a truncated frame
                # whose checksum matched by chance (its last bytes belong to this one).
                if good:
                    accepted.pop()
                    self.stats.checksum_errors += 1
                    # the replacement may itself be overlapped by a frame still arriving
                    # (chained truncated frames): hold it back like any other
                    if not final and self._maybe_overlapped(a, p, cand):
                        held = p
                        break
                    accepted.append(p)
                    cursor = p + FRAME_BYTES
                continue
            if good:
                if not final and self._maybe_overlapped(a, p, cand):
                    held = p
                    break
                accepted.append(p)
                cursor = p + FRAME_BYTES
            else:
                self.stats.checksum_errors += 1

        # Keep from a held-back frame, else from the first incomplete candidate after the last
        # accepted frame (any later candidate is incomplete too), else the last 3 bytes, which
        # may begin a header.
        pending = cand[(cand >= cursor) & (cand + FRAME_BYTES > n)]
        if held is not None:
            keep_from = held
        else:
            keep_from = int(pending[0]) if pending.size else max(cursor, n - 3)

        if accepted:
            raw = np.empty((len(accepted), N_TAXELS), dtype=np.uint16)
            orders = []
            for k, p in enumerate(accepted):
                big = data[p + 2] == _LEN_HI
                raw[k] = np.frombuffer(data, _BE if big else _LE, N_TAXELS, p + 4)
                orders.append("big" if big else "little")
                self.stats.frames_by_order[orders[-1]] += 1
            raw &= SAMPLE_MASK
            self.byte_order = orders[-1]
            ends = np.asarray(accepted, dtype=np.int64) + (FRAME_BYTES + self._base)
            batch = DecodedBatch(raw.reshape(-1, ROWS, COLS), ends, orders)
        else:
            batch = _empty_batch()
        self.stats.frames += len(accepted)
        self.stats.bytes_skipped += keep_from - FRAME_BYTES * len(accepted)
        del buf[:keep_from]
        self._base += keep_from
        return batch


def decode_bytes(data: bytes, chunk: int = 1 << 20) -> tuple[np.ndarray, GloveDecoder]:
    """Decode a whole capture. Returns (raw (N, 24, 48) uint16, the decoder with its stats)."""
    dec = GloveDecoder()
    parts = []
    mv = memoryview(data)
    for off in range(0, len(mv), chunk):
        b = dec.feed(mv[off:off + chunk])
        if len(b):
            parts.append(b.raw)
    b = dec.flush()
    if len(b):
        parts.append(b.raw)
    raw = np.concatenate(parts) if parts else np.empty((0, ROWS, COLS), np.uint16)
    return raw, dec
