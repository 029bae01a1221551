"""Glove wire codec: round trips, resynchronisation, counters (drivers/glove_codec.py)."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from drivers.glove_codec import GloveDecoder, decode_bytes, encode_frame, encode_frames
from drivers.glove_spec import FRAME_BYTES


def _frames(n: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 4096, (n, 24, 48)).astype(np.uint16)


@pytest.mark.parametrize("order", ["little", "big"])
def test_round_trip_both_byte_orders(order):
    raw = _frames(50)
    data = encode_frames(raw, order)
    assert len(data) == 50 * FRAME_BYTES
    out, dec = decode_bytes(data)
    assert out.dtype == np.uint16
    np.testing.assert_array_equal(out, raw)
    assert dec.stats.frames == 50
    assert dec.stats.checksum_errors == 0 and dec.stats.bytes_skipped == 0
    assert dec.stats.frames_by_order[order] == 50


def test_header_bytes_identify_firmware_order():
    raw = _frames(1)[0]
    assert encode_frame(raw, "little")[:4] == b"\xff\xff\x00\x09"
    assert encode_frame(raw, "big")[:4] == b"\xff\xff\x09\x00"


def test_checksum_is_xor_of_all_words():
    raw = _frames(1, seed=3)[0]
    data = encode_frame(raw, "big")
    words = np.frombuffer(data, ">u2")
    assert np.bitwise_xor.reduce(words[:-1]) == words[-1]
    assert words[0] == 0xFFFF and words[1] == 2304


def test_samples_keep_only_low_12_bits():
    raw = np.full((24, 48), 0xF123, dtype=np.uint16)
    out, _ = decode_bytes(encode_frame(raw))
    assert (out == 0x123).all()


def test_any_chunking_gives_same_frames():
    raw = _frames(20, seed=1)
    data = b"junk" + encode_frames(raw, "big") + b"\n"
    ref, _ = decode_bytes(data)
    rng = np.random.default_rng(7)
    dec = GloveDecoder()
    got, pos = [], 0
    while pos < len(data):
        step = int(rng.integers(1, 5000))
        got.extend(dec.feed(data[pos:pos + step]).raw)
        pos += step
    np.testing.assert_array_equal(np.stack(got), ref)
    np.testing.assert_array_equal(ref, raw)
    assert dec.stats.bytes_skipped == 4   # the trailing newline is still buffered


def test_newline_after_every_frame_capture():
    """A real capture has one newline after each frame (period 2311 bytes)."""
    raw = _frames(30, seed=2)
    data = b"".join(encode_frame(r, "big") + b"\n" for r in raw)
    out, dec = decode_bytes(data, chunk=3000)
    np.testing.assert_array_equal(out, raw)
    assert dec.stats.bytes_skipped == 30
    assert dec.stats.checksum_errors == 0


def test_stream_starting_mid_frame_and_debug_text():
    raw = _frames(5, seed=4)
    full = encode_frames(raw)
    data = full[1234:FRAME_BYTES] + b"Initializing Wi-Fi\r\nConnected to server\r\n" + full[FRAME_BYTES:]
    out, dec = decode_bytes(data)
    np.testing.assert_array_equal(out, raw[1:])
    assert dec.stats.bytes_skipped == (FRAME_BYTES - 1234) + 41


def test_bit_flipped_frame_is_rejected_and_counted():
    raw = _frames(3, seed=5)
    frames = [bytearray(encode_frame(r)) for r in raw]
    frames[1][1000] ^= 0x10
    out, dec = decode_bytes(b"".join(frames))
    np.testing.assert_array_equal(out, raw[[0, 2]])
    assert dec.stats.checksum_errors == 1
    assert dec.stats.bytes_skipped == FRAME_BYTES


def test_end_offsets_locate_frames_in_stream():
    raw = _frames(3)
    data = b"xx" + encode_frames(raw)
    dec = GloveDecoder()
    batch = dec.feed(data)
    assert batch.end_offsets.tolist() == [2 + FRAME_BYTES * (i + 1) for i in range(3)]
    assert batch.byte_orders == ["little"] * 3


# ---- property test: valid frames survive any interleaving of garbage ------------------------
_segment = st.one_of(
    st.tuples(st.just("frame"), st.integers(0, 2**32 - 1), st.sampled_from(["little", "big"])),
    st.tuples(st.just("garbage"), st.binary(min_size=1, max_size=300)),
    st.tuples(st.just("text"), st.text(alphabet=st.characters(min_codepoint=32, max_codepoint=126),
                                       max_size=60)),
    st.tuples(st.just("truncated"), st.integers(0, 2**32 - 1), st.integers(1, FRAME_BYTES - 1)),
    st.tuples(st.just("bitflip"), st.integers(0, 2**32 - 1), st.integers(0, FRAME_BYTES * 8 - 1)),
)


def _feed(data: bytes, chunk: int):
    dec = GloveDecoder()
    got = []
    for off in range(0, len(data), chunk):
        got.extend(dec.feed(data[off:off + chunk]).raw)
    got.extend(dec.flush().raw)
    return got, dec


def _truncation_completed(parts, kinds) -> bool:
    """Does a truncated frame's missing tail stand right after it in the stream? Then the
    stream really holds that frame (e.g. a cut-1-byte frame whose checksum high byte is 0xFF,
    followed by any start flag), and which frame is genuine depends on what follows."""
    data = b"".join(parts)
    off = 0
    for part, kind in zip(parts, kinds):
        off += len(part)
        if kind[0] == "truncated":
            raw = np.random.default_rng(kind[1]).integers(0, 4096, (24, 48)).astype(np.uint16)
            tail = encode_frame(raw)[kind[2]:]
            if data[off:off + len(tail)] == tail:
                return True
    return False


def _parts(segments):
    """The stream's parts, one per segment, and the segments (for _truncation_completed)."""
    return [_build([seg])[0] for seg in segments], segments


def _build(segments):
    parts, expected = [], []
    for seg in segments:
        kind = seg[0]
        if kind == "frame":
            raw = np.random.default_rng(seg[1]).integers(0, 4096, (24, 48)).astype(np.uint16)
            parts.append(encode_frame(raw, seg[2]))
            expected.append(raw)
        elif kind == "garbage":
            parts.append(seg[1])
        elif kind == "text":
            parts.append(("DBG " + seg[1] + "\r\n").encode())
        elif kind == "truncated":
            raw = np.random.default_rng(seg[1]).integers(0, 4096, (24, 48)).astype(np.uint16)
            parts.append(encode_frame(raw)[: seg[2]])
        else:
            raw = np.random.default_rng(seg[1]).integers(0, 4096, (24, 48)).astype(np.uint16)
            b = bytearray(encode_frame(raw, "big"))
            b[seg[2] // 8] ^= 1 << (seg[2] % 8)
            parts.append(bytes(b))
    return b"".join(parts), expected


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(segments=st.lists(_segment, max_size=14), chunk=st.integers(1, 6000))
def test_property_intact_frames_come_out_bit_exact_in_order(segments, chunk):
    data, expected = _build(segments)
    assume(not _truncation_completed(*_parts(segments)))   # ambiguous by construction
    got, dec = _feed(data, chunk)
    assert len(got) == len(expected)
    for g, e in zip(got, expected):
        np.testing.assert_array_equal(g, e)
    assert dec.stats.frames == len(expected)
    # Byte accounting: every input byte is either in an accepted frame or counted as skipped.
    assert dec.stats.frames * FRAME_BYTES + dec.stats.bytes_skipped == len(data)


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(segments=st.lists(_segment, max_size=10), chunk=st.integers(1, 3000))
def test_property_decoding_does_not_depend_on_how_the_bytes_arrive(segments, chunk):
    """Whatever the stream holds (ambiguous truncations included), reading it in chunks of any
    size gives the same frames and the same counters as reading it at once."""
    data, _ = _build(segments)
    whole, d1 = _feed(data, max(1, len(data)))
    parts, d2 = _feed(data, chunk)
    assert len(parts) == len(whole)
    for g, e in zip(parts, whole):
        np.testing.assert_array_equal(g, e)
    assert (d1.stats.frames, d1.stats.checksum_errors, d1.stats.bytes_skipped) == \
        (d2.stats.frames, d2.stats.checksum_errors, d2.stats.bytes_skipped)


def _cut_one_short_ff(seed: int) -> tuple[np.ndarray, bytes]:
    """A frame whose checksum high byte is 0xFF: cut one byte short, any start flag completes it."""
    rng = np.random.default_rng(seed)
    while True:
        raw = rng.integers(0, 4096, (24, 48)).astype(np.uint16)
        enc = encode_frame(raw, "little")
        if enc[-1] == 0xFF:
            return raw, enc


def test_chained_truncated_frames_do_not_hide_the_intact_one_byte_by_byte():
    """Found by the property test: two cut-one-short frames (checksum high byte 0xFF) and then
    an intact frame each verify with the next one's first flag byte. Read at once, the intact
    frame wins; read byte by byte it used to be lost (the replacement was never held back)."""
    _, enc = _cut_one_short_ff(0)
    nxt = _frames(1, seed=9)[0]
    data = enc[:-1] + enc[:-1] + encode_frame(nxt, "little")
    for chunk in (1, 7, len(data)):
        got, dec = _feed(data, chunk)
        assert len(got) == 1, chunk
        np.testing.assert_array_equal(got[0], nxt)
        assert dec.stats.checksum_errors == 2
        assert dec.stats.frames * FRAME_BYTES + dec.stats.bytes_skipped == len(data)


def test_truncated_frame_whose_checksum_matches_by_chance_does_not_hide_the_next():
    """Found by the property test: a frame cut one byte short whose checksum high byte is 0xFF
    'verifies' with the next frame's first flag byte; the next (real) frame must win."""
    rng = np.random.default_rng(0)
    while True:
        raw = rng.integers(0, 4096, (24, 48)).astype(np.uint16)
        cut = encode_frame(raw, "little")
        if cut[-1] == 0xFF:
            break
    nxt = _frames(1, seed=9)[0]
    out, dec = decode_bytes(cut[:-1] + encode_frame(nxt, "little"))
    assert len(out) == 1
    np.testing.assert_array_equal(out[0], nxt)
    assert dec.stats.checksum_errors == 1
    assert dec.stats.bytes_skipped == FRAME_BYTES - 1


def test_release_returns_a_held_back_frame_and_keeps_an_incomplete_one():
    """A verified frame ending in 0xFF (a start flag's first byte) is held back until the next
    bytes; ``release`` (the line went quiet) returns it at once and keeps a frame still
    arriving buffered, which then completes."""
    raw, enc = _cut_one_short_ff(1)
    nxt = encode_frame(_frames(1, seed=4)[0], "little")
    dec = GloveDecoder()
    assert len(dec.feed(enc)) == 0 and dec.buffered == FRAME_BYTES      # held back
    got = dec.release()
    assert len(got) == 1 and dec.buffered == 0
    np.testing.assert_array_equal(got.raw[0], raw)
    assert len(dec.feed(nxt[:1000])) == 0
    assert len(dec.release()) == 0 and dec.buffered == 1000            # not flushed
    got = dec.feed(nxt[1000:])
    assert len(got) == 1 and dec.stats.bytes_skipped == 0 and dec.stats.checksum_errors == 0
