"""A recording always finishes, and counts exactly (issue 14, the sessions side).

Real recorder threads, real HDF5 files, a real reader in another process; the devices are
StreamDevice subclasses (the hardware layer) with a known behaviour: a burst that overflows the
driver queue by a known number, a sequence jump, a pump that meets a bug, a late camera.
"""
from __future__ import annotations

import subprocess
import sys
import time

import h5py
import numpy as np
import pytest

from helpers import REPO, run_capture
from drivers.camera import DepthFrame
from drivers.device import DeviceState, StreamDevice
from drivers.glove import GloveFrame
from drivers.replay import SyntheticCamera
from sessions import Recorder, RecorderConfig, Session
from sessions import format as F
from sessions.validate import superblock_info, validate


class ScriptedCamera(SyntheticCamera):
    """A synthetic camera that publishes ``before`` frames at its rate, then ``burst`` frames at
    once while holding the queue lock (the reader cannot take any: exactly
    ``burst - queue_size`` are dropped from the driver queue), skips ``skip`` sequence numbers,
    then ``after`` more frames, and finishes."""

    def __init__(self, before=10, burst=0, skip=0, after=10, **kw):
        super().__init__(**kw)
        self.before, self.burst, self.skip, self.after = before, burst, skip, after

    def _frame(self, i):
        t = time.monotonic_ns()
        return DepthFrame(self._images[i % self.cycle], self.intrinsics, t, t, i)

    def _paced(self, seqs):
        for i in seqs:
            if self._stop.wait(1.0 / self.fps):
                return False
            self._publish(self._frame(i))
        return True

    def _run(self):
        i = 0
        if not self._paced(range(self.before)):
            return
        i = self.before
        if self.burst:
            while True:                      # start the burst with an empty queue
                with self._cond:
                    if not self._queue:
                        for k in range(self.burst):
                            self._publish(self._frame(i + k))
                        break
                if self._stop.wait(0.01):
                    return
            i += self.burst
        if self.skip:       # as the OAK driver does: its own line about the jump
            self.log_event("drop", f"seq {i - 1}->{i + self.skip}: {self.skip} frame(s) missing")
        i += self.skip
        if not self._paced(range(i, i + self.after)):
            return
        self.state = DeviceState.FINISHED


def _record(out, glove=None, camera=None, **cfg):
    rec = Recorder(out, glove, camera, config=RecorderConfig(**cfg))
    rec.start()
    assert rec.wait(60), "recording did not finish"
    return rec


# ---- 1. a reader open at the stop --------------------------------------------------------------

READER = """
import sys
from sessions import Session
s = Session(sys.argv[1])
print("open", len(s.camera), flush=True)
sys.stdin.readline()      # hold the file open until told
s.refresh()
print("still", len(s.camera), flush=True)
s.close()
"""


def test_reader_in_another_process_does_not_break_the_stop(tmp_path):
    out = tmp_path / "held.h5"
    cam = SyntheticCamera(fps=50, width=64, height=40, cycle=2)
    rec = Recorder(out, None, cam, config=RecorderConfig())
    rec.start()
    partial = F.partial_path(out)
    deadline = time.monotonic() + 30
    while not (partial.exists() and rec.status().streams["camera"].frames >= 5):
        assert time.monotonic() < deadline, "no frames recorded"
        time.sleep(0.05)
    reader = subprocess.Popen([sys.executable, "-c", READER, str(partial)], cwd=REPO,
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert reader.stdout.readline().startswith("open"), "reader could not open the file"
        path = rec.stop(wait=True, timeout=60)
        assert rec.error is None, rec.error
        assert path == out and out.exists() and not partial.exists()
        reader.stdin.write("\n")
        reader.stdin.flush()
        assert reader.stdout.readline().startswith("still")
        assert reader.wait(30) == 0
    finally:
        if reader.poll() is None:
            reader.kill()
            reader.wait()
    with Session(out) as s:
        assert s.state == "closed"
        assert s.final["clean"] is True
        assert s.final["frames"]["camera"] == len(s.camera) > 0
        assert s.devices["camera"]["synthetic"] is True
    assert validate(out).sound


def test_repair_finishes_a_closed_file_left_as_partial(tmp_path):
    """A stop that closed the file but did not rename it (the 1.1 recorder, when a reader held
    the file and the final reopen failed): validate says so, --repair finishes it."""
    out = tmp_path / "closed.h5"
    _record(out, camera=ScriptedCamera(before=8, after=0, fps=100, width=32, height=24,
                                       cycle=2))
    partial = F.partial_path(out)
    out.rename(partial)
    with h5py.File(partial, "r+") as f:        # what the failed reopen left: no summary
        f.attrs[F.A_FINAL] = "{}"
        if F.SUMMARY in f:
            f[F.SUMMARY].resize(0, axis=0)
    v = run_capture("validate", out, "--json")
    assert v.returncode == 1, v.stdout + v.stderr            # not sound: still .partial
    r = run_capture("validate", out, "--repair")
    assert r.returncode == 0, r.stdout + r.stderr
    assert out.exists() and not partial.exists()
    with Session(out) as s:
        assert s.state == "closed" and s.final["frames"]["camera"] == 8
    assert run_capture("validate", out).returncode == 0


# ---- 2. every lost frame once, per cause --------------------------------------------------------

def test_queue_overflow_counted_once(tmp_path):
    q, burst = 8, 30               # 22 frames dropped from the driver queue, exactly
    cam = ScriptedCamera(before=5, burst=burst, after=80, fps=100, width=32, height=24, cycle=2,
                         queue_size=q)
    rec = _record(tmp_path / "burst.h5", camera=cam)
    st = rec.status().streams["camera"]
    assert cam.counters.dropped == burst - q
    assert st.frames == 5 + q + 80
    assert st.dropped == burst - q, st
    assert st.lost["queue_overflow"] == burst - q and st.lost["sequence_gap"] == 0
    with Session(rec.result_path) as s:
        assert s.final["dropped"]["camera"] == burst - q
        assert s.final["lost"]["camera"]["queue_overflow"] == burst - q
        reported = sum(int(e.detail.split(": ")[1].split()[0]) for e in s.events
                       if e.kind in ("drop", "gap") and e.detail.startswith("camera"))
        assert reported == burst - q, [e for e in s.events if e.kind in ("drop", "gap")]
    assert f"{burst - q} drop" in rec.status().line()


def test_sequence_gap_counted_once(tmp_path):
    cam = ScriptedCamera(before=6, skip=7, after=6, fps=100, width=32, height=24, cycle=2)
    rec = _record(tmp_path / "gap.h5", camera=cam)
    st = rec.status().streams["camera"]
    assert st.dropped == 7 and st.lost["sequence_gap"] == 7 and st.lost["queue_overflow"] == 0
    with Session(rec.result_path) as s:
        assert s.final["lost"]["camera"]["sequence_gap"] == 7
        gaps = [e.detail for e in s.events if e.kind in ("gap", "drop")]
        assert gaps == ["camera: 7 frames missing (seq 5 -> 13)"]      # once in the events
        assert any(e.kind == "note" and "7 frame(s) missing" in e.detail for e in s.events)


# ---- 3. the glove decoder's counters, device events, receive times ------------------------------

class ScriptedGlove(StreamDevice):
    """A glove at the hardware layer: ``n`` frames with receive times, decoder counters that
    say 3 frames were lost on the wire, and a stall and a gap in its event log."""

    kind = "glove"

    def __init__(self, n=40):
        super().__init__(queue_size=1000)
        self.n = n
        from drivers.glove import GloveCounters
        self.counters = GloveCounters()

    def __str__(self):
        return "glove(scripted)"

    def _open(self):
        pass

    def _close(self):
        pass

    def _run(self):
        for i in range(self.n):
            if self._stop.wait(0.005):
                return
            t = time.monotonic_ns()
            if i == self.n // 2:
                c = self.counters
                c.bytes_skipped += 9000
                c.resyncs += 1
                c.frames_lost += 3
                c.checksum_errors += 1
                self.log_event("gap", "glove: 3 frames lost on the wire (9000 bytes skipped)")
                self.log_event("stall", "glove: no frame for 1.0 s")
            self._publish(GloveFrame(np.full((24, 48), i, np.uint16), t - 1000, i, t))
        self.state = DeviceState.FINISHED


def test_glove_decoder_counters_events_and_receive_times(tmp_path):
    g = ScriptedGlove(40)
    rec = _record(tmp_path / "glove.h5", glove=g)
    st = rec.status().streams["glove"]
    assert st.frames == 40 and st.dropped == 3 and st.lost["lost_on_wire"] == 3
    with Session(rec.result_path) as s:
        fin = s.final
        assert fin["dropped"]["glove"] == 3
        assert fin["decoder"]["glove"] == {"bytes_read": 0, "bytes_skipped": 9000,
                                           "checksum_errors": 1, "resyncs": 1,
                                           "frames_lost": 3}
        kinds = [(e.kind, e.detail) for e in s.events]
        assert ("stall", "glove: no frame for 1.0 s") in kinds
        assert ("gap", "glove: 3 frames lost on the wire (9000 bytes skipped)") in kinds
        tr = s.glove.t_receive_ns
        assert tr is not None and np.array_equal(tr - s.glove.t_host_ns, np.full(40, 1000))
        assert s.version >= (1, 2)
    assert "stall" in F.EVENT_KINDS
    info = run_capture("info", rec.result_path)
    assert info.returncode == 0, info.stderr
    assert "lost: lost on wire 3" in info.stdout and "bytes skipped 9000" in info.stdout
    assert "1 'stall' event(s)" in validate(rec.result_path).warnings


def test_older_files_without_new_datasets_read(tmp_path):
    """A 1.1-style file (no /summary, no t_receive_ns, no colour) reads as before."""
    p = tmp_path / "old.h5"
    with h5py.File(p, "w") as f:
        f.attrs.update({F.A_FORMAT: F.FORMAT_NAME, F.A_VERSION: "1.1",
                        F.A_FINAL: '{"clean": true, "frames": {"glove": 2}}',
                        F.A_DEVICES: '{"glove": {"kind": "glove"}}'})
        f.create_dataset(F.STATE, data=np.array([F.STATE_CLOSED], np.int8))
        f.create_dataset(F.EVENTS, shape=(0,), maxshape=(None,), dtype=F.EVENT_DTYPE)
        f.create_dataset(F.G_RAW, data=np.zeros((2, 24, 48), np.uint16))
        f.create_dataset(F.G_T, data=np.array([1, 2], np.int64))
        f.create_dataset(F.G_SEQ, data=np.array([0, 1], np.int64))
    with Session(p) as s:
        assert s.final["frames"] == {"glove": 2} and s.devices == {"glove": {"kind": "glove"}}
        assert s.glove.t_receive_ns is None and len(s.glove) == 2


# ---- 4. a pump that dies, a camera that is late -------------------------------------------------

class BuggyGlove(ScriptedGlove):
    """A device whose frames break the pump (a bug in a driver: a frame without ``seq``)."""

    def _run(self):
        for i in range(10):
            if self._stop.wait(0.005):
                return
            t = time.monotonic_ns()
            self._publish(GloveFrame(np.zeros((24, 48), np.uint16), t, i, t))
        self._publish(object())          # not a frame: the pump meets an AttributeError
        self._stop.wait()


def test_pump_that_dies_marks_its_stream_failed(tmp_path):
    cam = ScriptedCamera(before=40, after=0, fps=50, width=32, height=24, cycle=2)
    rec = _record(tmp_path / "buggy.h5", glove=BuggyGlove(), camera=cam)
    assert rec.error and "glove: recording thread failed" in rec.error
    st = rec.status().streams["glove"]
    assert st.state == "failed"
    with Session(rec.result_path) as s:
        assert s.final["clean"] is False
        assert "AttributeError" in s.final["failed"]["glove"]
        errs = [e.detail for e in s.events if e.kind == "error"]
        assert any("glove: recording thread failed" in d for d in errs), errs
        assert len(s.glove) == 10 and len(s.camera) == 40     # the camera kept recording


class LateCamera(ScriptedCamera):
    def _run(self):
        if self._stop.wait(1.0):
            return
        super()._run()


def test_late_camera_is_said_not_dropped(tmp_path):
    g = ScriptedGlove(200)
    cam = LateCamera(before=10, after=0, fps=100, width=32, height=24, cycle=2)
    rec = _record(tmp_path / "late.h5", glove=g, camera=cam, first_frame_timeout_s=0.3)
    st = rec.status().streams["camera"]
    assert st.dropped == 0 and st.not_recorded == 10, st
    assert st.note and "first-frame timeout" in st.note
    assert "not recorded" in rec.status().line()
    with Session(rec.result_path) as s:
        assert s.camera is None and len(s.glove) == 200
        assert s.final["not_recorded"]["camera"] == 10 and s.final["dropped"]["camera"] == 0
        errs = [e.detail for e in s.events if e.kind == "error"]
        assert any("arrived after the 0.3 s first-frame timeout" in d for d in errs), errs


# ---- 5. durable and readable by HDF5 1.10 -------------------------------------------------------

def _layout_message_versions(path) -> list[int]:
    """Versions of the data-layout messages of every dataset (object header v2, chunk 0).
    HDF5 1.10 reads layout versions up to 4 (2.0's libver='latest' writes 5)."""
    out = []
    with h5py.File(path, "r") as f:
        addrs = []
        f.visititems(lambda n, o: addrs.append(h5py.h5o.get_info(o.id).addr)
                     if isinstance(o, h5py.Dataset) else None)
    data = open(path, "rb").read()
    for a in addrs:
        assert data[a:a + 4] == b"OHDR", "object header v2 expected (1.10 format)"
        flags = data[a + 5]
        p = a + 6 + (16 if flags & 0x20 else 0) + (4 if flags & 0x10 else 0)
        w = 1 << (flags & 3)
        size = int.from_bytes(data[p:p + w], "little")
        p += w
        end = p + size
        while p + 4 <= end:
            mtype, msize = data[p], int.from_bytes(data[p + 1:p + 3], "little")
            p += 4 + (2 if flags & 0x04 else 0)
            if mtype == 0x08:
                out.append(data[p])
            p += msize
    return out


def test_file_is_fsynced_before_the_rename(tmp_path, monkeypatch):
    import os
    synced = []
    real = os.fsync

    def spy(fd):
        synced.append(os.readlink(f"/proc/self/fd/{fd}"))
        return real(fd)

    monkeypatch.setattr(os, "fsync", spy)
    out = tmp_path / "v110.h5"
    _record(out, camera=ScriptedCamera(before=5, after=0, fps=100, width=32, height=24,
                                       cycle=2))
    # the file itself was fsynced (under its .partial name, before the rename), then the folder
    assert str(F.partial_path(out)) in synced
    assert synced.index(str(F.partial_path(out))) < synced.index(str(tmp_path))


def test_files_are_readable_by_hdf5_110(tmp_path):
    out = tmp_path / "v110.h5"
    _record(out, camera=ScriptedCamera(before=5, after=0, fps=100, width=32, height=24,
                                       cycle=2))
    sb = superblock_info(out)
    assert sb is not None and sb["version"] == 3          # 1.10 reads superblocks 0..3
    vers = _layout_message_versions(out)
    assert vers and max(vers) <= 4, vers


# ---- 6. colour frames ---------------------------------------------------------------------------

class ColorCamera(ScriptedCamera):
    """Depth with a colour image of its own size, intrinsics and distortion; frame 3 has none."""

    def _frame(self, i):
        from drivers.camera import Intrinsics
        t = time.monotonic_ns()
        color = None
        if i != 3:
            color = np.zeros((48, 64, 3), np.uint8)
            color[:, :, 0] = 40 + 10 * i           # flat B, G, R planes: JPEG keeps them
            color[:, :, 1] = 120
            color[:, :, 2] = 200
        return DepthFrame(self._images[i % self.cycle], self.intrinsics, t, t, i, color=color,
                          color_intrinsics=Intrinsics(64, 48, 50.0, 51.0, 31.5, 23.5),
                          color_distortion=np.array([0.1, -0.05, 0.001, 0.002, 0.0]))


def test_color_frames_recorded_and_read_back(tmp_path):
    out = tmp_path / "color.h5"
    _record(out, camera=ColorCamera(before=8, after=0, fps=100, width=32, height=24, cycle=2))
    with Session(out) as s:
        c = s.camera
        assert c.has_color and len(c) == 8
        assert c.color_intrinsics.fx == 50.0 and c.color_intrinsics.width == 64
        assert np.allclose(c.color_distortion, [0.1, -0.05, 0.001, 0.002, 0.0])
        assert c.color(3) is None and c.color_t_host_ns[3] == -1
        for i in (0, 7):
            img = c.color(i)
            assert img.shape == (48, 64, 3) and img.dtype == np.uint8
            assert np.abs(img.astype(int) - [40 + 10 * i, 120, 200]).max() <= 3
        assert np.array_equal(c.color_t_host_ns[[0, 7]], c.t_host_ns[[0, 7]])
        assert s.f[F.C_COLOR].shape[0] < 8 * 48 * 64 * 3 / 4     # compressed
    assert validate(out).sound
    info = run_capture("info", out)
    assert "colour: 7 frames (jpeg)" in info.stdout, info.stdout


class AlignedColorCamera(ScriptedCamera):
    """Depth aligned to colour (the OAK's align_to_color): colour of the depth's size and
    intrinsics; frame 2 has none."""

    def _frame(self, i):
        t = time.monotonic_ns()
        color = None
        if i != 2:
            color = np.zeros((self.intrinsics.height, self.intrinsics.width, 3), np.uint8)
            color[:, :, 0] = 30 + 20 * i
            color[:, :, 1] = 90
            color[:, :, 2] = 210
        return DepthFrame(self._images[i % self.cycle], self.intrinsics, t, t, i, color=color,
                          color_intrinsics=self.intrinsics)


def test_open3d_export_writes_the_colour_only_when_registered_with_the_depth(tmp_path):
    import cv2
    import json as _json

    for name, cam, registered in (
            ("aligned", AlignedColorCamera(before=5, after=0, fps=100, width=32, height=24, cycle=2), True),
            ("own-view", ColorCamera(before=5, after=0, fps=100, width=32, height=24, cycle=2), False)):
        out = tmp_path / f"{name}.h5"
        _record(out, camera=cam)
        r = run_capture("export", out, "--open3d", tmp_path / name)
        assert r.returncode == 0, r.stderr
        cfg = _json.loads((tmp_path / name / "config.json").read_text())
        assert cfg["icp_method"] == ("color" if registered else "point_to_plane")
        for i in range(5):
            img = cv2.imread(str(tmp_path / name / "color" / f"{i:06d}.jpg"))
            assert img.shape == (24, 32, 3)            # always the depth's size
            want = [30 + 20 * i, 90, 210] if registered and i != 2 else [128, 128, 128]
            assert np.abs(img.astype(int) - want).max() <= 3, (name, i)


def test_repair_keeps_colour_frames(tmp_path):
    """An interrupted colour recording (made here by taking the finished file back to the
    'recording' state under its .partial name) repairs with its colour frames."""
    out = tmp_path / "cut.h5"
    _record(out, camera=ColorCamera(before=6, after=0, fps=100, width=32, height=24, cycle=2))
    partial = F.partial_path(out)
    out.rename(partial)
    with h5py.File(partial, "r+") as f:
        f[F.STATE][0] = F.STATE_RECORDING
        f[F.C_COLOR_END].resize(5, axis=0)           # a batch cut after the depth was written
    r = run_capture("validate", out, "--repair")
    assert r.returncode == 0, r.stdout + r.stderr
    with Session(out) as s:
        assert s.state == "repaired" and len(s.camera) == 5
        assert s.f[F.C_DEPTH].shape[0] == 5 and s.f[F.C_COLOR_T].shape[0] == 5
        assert s.camera.color(4).shape == (48, 64, 3) and s.camera.color(3) is None


def test_writer_without_colour_has_no_colour(tmp_path):
    out = tmp_path / "nocolor.h5"
    _record(out, camera=ScriptedCamera(before=3, after=0, fps=100, width=32, height=24, cycle=2))
    with Session(out) as s:
        assert not s.camera.has_color
        with pytest.raises(F.SessionFormatError):
            s.camera.color(0)


def test_glove_frames_lost_on_the_wire_over_a_pty(tmp_path):
    """The real glove driver on a pty, a virtual glove corrupting 5 % of its frames: every frame
    it sent is either in the file or counted lost on the wire, once; the decoder's counters and
    the raw receive times are stored."""
    from drivers.glove_patterns import read_stamp
    from drivers.sources import open_glove
    from drivers.virtual_glove import VirtualGloveConfig

    g = open_glove("emulated", emulator_config=VirtualGloveConfig(
        rate_hz=200, baudrate=0, frames=400, corrupt_fraction=0.05, seed=3))
    rec = _record(tmp_path / "wire.h5", glove=g, duration_s=4.0)
    sent, corrupted = g.emulator.stats.frames_sent, g.emulator.stats.frames_corrupted
    assert sent == 400 and corrupted > 0
    with Session(rec.result_path) as s:
        n = len(s.glove)
        lost = s.final["lost"]["glove"]
        assert lost["lost_on_wire"] == corrupted and n + corrupted == sent
        assert s.final["dropped"]["glove"] == corrupted
        assert sum(lost.values()) == corrupted                  # once, under one cause
        assert s.final["decoder"]["glove"]["frames_lost"] == corrupted
        assert s.final["decoder"]["glove"]["bytes_skipped"] > 0
        wire = [e for e in s.events if e.kind == "gap" and "lost on the wire" in e.detail]
        assert sum(int(e.detail.split(": ")[1].split()[0]) for e in wire) == corrupted
        stamps = read_stamp(s.glove.raw())
        assert len(np.setdiff1d(np.arange(sent), stamps)) == corrupted
        tr = s.glove.t_receive_ns
        assert tr is not None and np.all(tr > 0)
