"""Recording benchmark: virtual devices at 3x the real rates into a session file.

Glove: the virtual glove at 120 Hz (unlimited link) through the real pty -> pyserial -> decoder
path. Camera: the synthetic 640x400 depth source at 90 fps (noisy depth, so compression works for
its money). Figures: dropped frames (target 0, checked against the glove's frame stamps and the
camera's sequence numbers in the file), recorder CPU (target < 1 core; per-thread CPU from
/proc/self/task), MB/s written, RSS over time (target flat).

    .venv/bin/python benchmarks/bench_record.py [--quick] [--seconds S]

--soak [--minutes 10]: real rates with injected field faults instead (glove 40 Hz from the
virtual glove on a pty through the real serial path, camera 30 fps from the fake OAK of
tests/helpers/oak_fake.py through the real OakCamera driver): a glove unplug every
--unplug-every s (60), one of them coming back under a new path (re-enumeration), a glove stall,
1 % corrupted glove frames, a camera reconnect and a camera sequence gap. Reports frames the
devices delivered vs frames in the file (target 0 lost), every injected loss against what the
recording counted for it (per cause, exactly once), the file finished and sound
(sessions.validate), RSS every few seconds (first / last / max: target flat). --json prints the
report as one JSON object; the exit status is 1 when an identity does not hold.
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

TICK = os.sysconf("SC_CLK_TCK")


def thread_cpu() -> dict[str, float]:
    """CPU seconds per thread name (threads of this process)."""
    by_id = {t.native_id: t.name for t in threading.enumerate()}
    out: dict[str, float] = {}
    for tid in os.listdir("/proc/self/task"):
        try:
            with open(f"/proc/self/task/{tid}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        cpu = (int(fields[11]) + int(fields[12])) / TICK
        name = by_id.get(int(tid), f"native-{tid}")
        out[name] = out.get(name, 0.0) + cpu
    return out


def rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return 0.0


def main() -> int:
    from capture.args import number

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="10 s instead of 60 s")
    ap.add_argument("--seconds", type=number(min=0, min_open=True, unit="s"))
    ap.add_argument("--glove-hz", type=number(min=0, min_open=True, max=10000, unit="Hz"),
                    default=None)
    ap.add_argument("--camera-fps", type=number(min=0, min_open=True, max=1000), default=None)
    ap.add_argument("--dir", help="where to write (default: a temporary directory)")
    ap.add_argument("--soak", action="store_true",
                    help="real rates with injected faults (see the module docstring)")
    ap.add_argument("--minutes", type=number(min=0, min_open=True, max=24 * 60), default=None,
                    help="--soak: length in minutes (default 10; --seconds also works)")
    ap.add_argument("--unplug-every", type=number(min=4, unit="s"), default=60.0,
                    help="--soak: seconds between glove unplugs (default 60)")
    ap.add_argument("--json", action="store_true", help="--soak: one JSON object")
    args = ap.parse_args()
    if args.soak:
        seconds = args.seconds or 60.0 * (args.minutes or 10.0)
        return soak_main(seconds, unplug_every_s=args.unplug_every, out_dir=args.dir,
                         as_json=args.json, glove_hz=args.glove_hz or 40.0,
                         camera_fps=args.camera_fps or 30.0)
    seconds = args.seconds or (10.0 if args.quick else 60.0)
    args.glove_hz = args.glove_hz or 120.0
    args.camera_fps = args.camera_fps or 90.0

    from drivers.sources import open_glove
    from drivers.glove_patterns import read_stamp
    from drivers.replay import SyntheticCamera
    from drivers.virtual_glove import VirtualGloveConfig
    from sessions import Recorder, RecorderConfig, Session

    tmp = tempfile.TemporaryDirectory(prefix="bench-record-", dir=args.dir)
    out = Path(tmp.name) / "bench.h5"
    glove = open_glove("emulated", emulator_config=VirtualGloveConfig(rate_hz=args.glove_hz, baudrate=0))
    camera = SyntheticCamera(fps=args.camera_fps, cycle=45)
    rec = Recorder(out, glove, camera, config=RecorderConfig(duration_s=seconds))
    t_wall0 = time.monotonic()
    rec.start()
    proc0 = os.times()
    cpu0 = thread_cpu()
    t_cpu0 = time.monotonic()
    rss = []
    cpu1, proc1, t_cpu1 = cpu0, proc0, t_cpu0
    while not rec.wait(1.0):
        rss.append((time.monotonic() - t_wall0, rss_mb()))
        if rec.status().state == "recording":   # last sample while every thread still runs
            cpu1, proc1, t_cpu1 = thread_cpu(), os.times(), time.monotonic()
    wall = max(1e-3, t_cpu1 - t_cpu0)
    st = rec.status()
    if rec.error:
        print(f"bench_record: recording failed: {rec.error}")
        return 1

    def cpu_of(prefixes):
        return sum(v - cpu0.get(k, 0.0) for k, v in cpu1.items() if k.startswith(prefixes))

    size = out.stat().st_size
    with Session(out) as s:
        ng, nc = len(s.glove), len(s.camera)
        stamps = read_stamp(s.glove.raw())
        glove_missing = int(stamps[-1] + 1 - len(np.unique(stamps))) if ng else 0
        glove_lost_at_start = int(stamps[0]) if ng else 0
        seq = s.camera.seq
        cam_missing = int(np.sum(np.maximum(np.diff(seq) - 1, 0))) if nc > 1 else 0
        dur = st.elapsed_s
    proc_cpu = (proc1.user - proc0.user) + (proc1.system - proc0.system)
    print(f"bench_record: {seconds:g} s, glove {args.glove_hz:g} Hz (virtual, pty), camera "
          f"{args.camera_fps:g} fps 640x400 depth (synthetic)")
    print(f"  frames written      glove {ng} ({ng / dur:.1f}/s), camera {nc} ({nc / dur:.1f}/s)")
    print(f"  dropped frames      glove {st.streams['glove'].dropped} (stamps missing {glove_missing}, "
          f"before first {glove_lost_at_start}), camera {st.streams['camera'].dropped} "
          f"(seq gaps {cam_missing})   [target 0]")
    print(f"  written             {size / 1e6:.1f} MB, {size / 1e6 / dur:.1f} MB/s "
          f"(raw {(ng * 2304 + nc * 512000) / 1e6 / dur:.1f} MB/s before compression)")
    if cpu1:
        # CPU between the first and the last sample taken while recording.
        print(f"  CPU, process total  {proc_cpu / wall:.2f} cores (includes the virtual devices)")
        print(f"  CPU, glove driver   {cpu_of(('glove-reader',)) / wall:.2f} cores (pyserial + decoder)")
        print(f"  CPU, emulators      {cpu_of(('virtual-glove', 'camera-reader')) / wall:.2f} cores "
              f"(virtual glove + synthetic camera; not part of the recorder)")
    rec_cpu = _recorder_cpu_estimate(proc_cpu, cpu_of, wall)
    print(f"  CPU, recorder       {rec_cpu / wall:.2f} cores (process minus emulators: writer, "
          f"pumps, glove driver)   [target < 1]")
    print(f"  CPU, writer thread  {cpu_of(('rec-writer',)) / wall:.2f} cores (batching, compression, HDF5)")
    if rss:
        first = [r for t, r in rss if t <= dur / 3] or [rss[0][1]]
        last = [r for t, r in rss if t >= 2 * dur / 3] or [rss[-1][1]]
        print(f"  RSS                 peak {max(r for _, r in rss):.0f} MB; mean first third "
              f"{np.mean(first):.0f} MB, last third {np.mean(last):.0f} MB   [target flat]")
        print("  RSS over time       " + " ".join(f"{t:.0f}s:{r:.0f}" for t, r in rss[:: max(1, len(rss) // 12)]))
    tmp.cleanup()
    return 0


def _recorder_cpu_estimate(proc_cpu, cpu_of, wall) -> float:
    """Process CPU minus the emulators' threads (which a real setup does not run)."""
    return max(0.0, proc_cpu - cpu_of(("virtual-glove", "camera-reader")))


# ---- --soak: real rates, injected faults, exact accounting ------------------------------------
REQUIRED_API = {
    # what the harness drives (helper APIs of issue 14): (module, object) -> the names it uses;
    # checked first, so a part not landed yet is one clear line instead of an AttributeError
    ("drivers.virtual_glove", "VirtualGlove"): ("unplug", "replug", "stall", "serial_class"),
    ("drivers.virtual_glove", "VirtualGloveConfig"): ("corrupt_fraction",),
    ("drivers.virtual_glove", "VirtualGloveStats"): ("frames_sent", "frames_corrupted", "unplugs",
                                                     "replugs", "stalls", "frames_unplugged"),
    ("drivers.glove", "GloveConfig"): ("stall_timeout_s", "stall_reconnect_s",
                                       "reconnect_interval_s"),
    ("drivers.glove", "GloveCounters"): ("frames_lost", "resyncs", "stalls"),
    ("sessions.record_streams", None): ("LOSS_CAUSES",),
}


class SoakSetupError(RuntimeError):
    """An API the soak harness needs is missing (a part of issue 14 not landed yet)."""


def check_soak_api() -> None:
    import dataclasses
    import importlib

    missing = []
    for (mod_name, obj_name), names in REQUIRED_API.items():
        where = mod_name + (f".{obj_name}" if obj_name else "")
        try:
            obj = importlib.import_module(mod_name)
            if obj_name:
                obj = getattr(obj, obj_name)
        except (ImportError, AttributeError) as e:
            missing.append(f"{where} ({e})")
            continue
        fields = ({f.name for f in dataclasses.fields(obj)} if dataclasses.is_dataclass(obj)
                  else set())
        missing += [f"{where}.{n}" for n in names if n not in fields and not hasattr(obj, n)]
    if missing:
        raise SoakSetupError("missing API: " + ", ".join(missing))


def soak_schedule(seconds: float, unplug_every_s: float) -> list[tuple[float, str, dict]]:
    """(t_s, what, args) of the injected faults, sorted by time. Glove unplugs every
    ``unplug_every_s`` (1.5 s off; the second comes back under a new path, or the first when
    there is one only), one 2 s glove stall half-way between two unplugs, a camera reconnect
    (1 s off) and a 3-frame camera sequence gap, none closer than 1 s to another fault or to
    the last 3 s of the run."""
    ev: list[tuple[float, str, dict]] = []
    unplugs = [t for t in np.arange(unplug_every_s, seconds - 3.0, unplug_every_s)]
    if not unplugs and seconds > 6.0:
        unplugs = [seconds / 2]
    for k, t in enumerate(unplugs):
        new_path = k == (1 if len(unplugs) > 1 else 0)
        ev.append((float(t), "glove_unplug", {"off_s": 1.5, "new_path": new_path}))
    gaps = [0.0] + unplugs + [seconds - 3.0]
    slots = sorted(((b - a, a) for a, b in zip(gaps, gaps[1:])), reverse=True)
    (w0, a0) = slots[0]
    # the longest quiet interval hosts the stall; the next ones the camera faults
    ev.append((a0 + 0.5 * w0 - 1.0, "glove_stall", {"seconds": 2.0}))
    (w1, a1) = slots[1] if len(slots) > 1 else (w0, a0)
    if len(slots) > 1:
        ev.append((a1 + 0.3 * w1, "camera_reconnect", {"off_s": 1.0}))
        ev.append((a1 + 0.75 * w1, "camera_gap", {"skip": 3}))
    else:
        ev.append((a0 + 0.15 * w0, "camera_reconnect", {"off_s": 1.0}))
        ev.append((a0 + 0.85 * w0, "camera_gap", {"skip": 3}))
    return sorted(ev, key=lambda e: e[0])




def run_soak(seconds: float, unplug_every_s: float = 60.0, out_dir: str | None = None,
             glove_hz: float = 40.0, camera_fps: float = 30.0, corrupt_fraction: float = 0.01,
             rss_every_s: float = 3.0, keep: bool = False, progress=None) -> dict:
    """Record ``seconds`` with the faults of ``soak_schedule``; returns the report (a dict;
    ``report["ok"]``: every identity holds, ``report["failures"]``: those that do not)."""
    check_soak_api()
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from helpers.oak_fake import FakeHardware, World, make_fake_dai

    from drivers.glove import GloveDevice
    from drivers.glove_patterns import read_stamp
    from drivers.oak import OakCamera, OakConfig
    from drivers.virtual_glove import VirtualGlove, VirtualGloveConfig
    from sessions import Recorder, RecorderConfig, Session
    from sessions.record_streams import LOSS_CAUSES
    from sessions.validate import validate

    tmp_name = tempfile.mkdtemp(prefix="bench-soak-", dir=out_dir)
    out = Path(tmp_name) / "soak.h5"
    schedule = soak_schedule(seconds, unplug_every_s)

    # ---- devices: virtual glove on a pty -> GloveDevice; fake OAK hardware -> OakCamera ------
    vg = VirtualGlove(VirtualGloveConfig(rate_hz=glove_hz, corrupt_fraction=corrupt_fraction,
                                         seed=1))
    vg.open()
    glove = GloveDevice(vg.path, reconnect=True, reconnect_interval_s=0.2, stall_timeout_s=1.0,
                        serial_class=vg.serial_class(), port_lister=vg.usb_ports("SOAK0001"))
    hw = FakeHardware("18443010SOAK000000")
    dai = make_fake_dai(World(hw))
    camera = OakCamera(OakConfig(fps=camera_fps) if _has_field(OakConfig, "fps") else None,
                       dai=dai)
    emitted: list[tuple[int, int]] = []       # (pipeline start, sequence number)
    cam_stop = threading.Event()
    cam_pause = threading.Event()       # set: the hardware makes no frames (end of the run)
    cam_skip = [0]

    def camera_hardware() -> None:
        period = 1.0 / camera_fps
        nxt = time.monotonic()
        while not cam_stop.is_set():
            nxt += period
            if hw.streaming and not cam_pause.is_set():
                skip, cam_skip[0] = cam_skip[0], 0
                try:
                    epoch = hw.opens        # the sequence numbers restart with each pipeline
                    emitted.extend((epoch, q) for q in hw.emit(1, skip=skip))
                except RuntimeError:        # unplugged between the check and the emit
                    cam_skip[0] += skip
            cam_stop.wait(max(0.0, nxt - time.monotonic()))

    rec = Recorder(out, glove, camera, config=RecorderConfig(reconnect_interval_s=0.5))
    injected = {"glove_unplugs": 0, "glove_replugs_new_path": 0, "glove_stalls": 0,
                "camera_reconnects": 0, "camera_skipped": 0}
    unplug_windows: list[tuple[int, int]] = []    # (first index never sent, count never sent)
    paths = [vg.path]
    rss: list[tuple[float, float]] = []
    t0 = time.monotonic()
    rec.start()
    vg.start()                                   # after the port is open: frame 0 is recorded
    cam_thread = threading.Thread(target=camera_hardware, name="soak-oak-hw", daemon=True)
    cam_thread.start()
    pending = list(schedule)
    replug_at: list[tuple[float, str, dict]] = []
    next_rss = 0.0
    try:
        while True:
            t = time.monotonic() - t0
            if t >= next_rss:
                rss.append((round(t, 1), round(rss_mb(), 1)))
                next_rss += rss_every_s
                if progress:
                    progress(t, rec.status())
            if t >= seconds:
                break
            while pending and pending[0][0] <= t:
                _, what, kw = pending.pop(0)
                if what == "glove_unplug":
                    vg.unplug()
                    # the next index the glove makes; from here to the replug it sends nothing
                    idx = vg.stats.frames_sent + vg.stats.frames_unplugged
                    unplugged_before = vg.stats.frames_unplugged
                    injected["glove_unplugs"] += 1
                    replug_at.append((t + kw["off_s"], "glove_replug",
                                      dict(kw, idx=idx, before=unplugged_before)))
                elif what == "glove_stall":
                    vg.stall(kw["seconds"])
                    injected["glove_stalls"] += 1
                elif what == "camera_reconnect":
                    hw.unplug()
                    injected["camera_reconnects"] += 1
                    replug_at.append((t + kw["off_s"], "camera_plug", {}))
                elif what == "camera_gap":
                    cam_skip[0] += kw["skip"]
                    injected["camera_skipped"] += kw["skip"]
            for item in [r for r in replug_at if r[0] <= t]:
                replug_at.remove(item)
                _, what, kw = item
                if what == "glove_replug":
                    paths.append(vg.replug(new_path=kw["new_path"]))
                    injected["glove_replugs_new_path"] += int(kw["new_path"])
                    unplug_windows.append((kw["idx"], vg.stats.frames_unplugged - kw["before"]))
                else:
                    hw.plug()
            time.sleep(0.05)
        # ---- the end: the devices go quiet, the recorder drains what they delivered, stops --
        for _, what, kw in replug_at:                # a fault still open: close it first
            if what == "glove_replug":
                paths.append(vg.replug(new_path=kw["new_path"]))
                unplug_windows.append((kw["idx"], vg.stats.frames_unplugged - kw["before"]))
            else:
                hw.plug()
        stalls_before_end = vg.stats.stalls
        vg.stall(3600.0)                              # quiet, without a device loss
        cam_pause.set()
        time.sleep(0.6)                               # < the glove's 1 s stall timeout
        rec.stop(timeout=120)
    finally:
        cam_stop.set()
        cam_thread.join(5.0)
        vg.stop()
    wall = time.monotonic() - t0
    rss.append((round(wall, 1), round(rss_mb(), 1)))
    status = rec.status()
    final_path = rec.result_path or out

    # ---- the file ----------------------------------------------------------------------------
    report: dict = {"seconds": seconds, "wall_s": round(wall, 1), "schedule": [
        {"t_s": round(t, 1), "fault": w, **{k: v for k, v in kw.items()}} for t, w, kw in schedule],
        "error": rec.error}
    v = validate(final_path)
    report["file"] = {"path": str(final_path), "finished": final_path.name.endswith(".h5")
                      and not str(final_path).endswith(".partial") and Path(final_path).exists(),
                      "sound": v.sound, "state": v.state, "problems": list(v.problems),
                      "size_mb": round(Path(final_path).stat().st_size / 1e6, 1)
                      if Path(final_path).exists() else None}
    with Session(final_path) as s:
        final = s.final
        events = s.events
        n_glove = len(s.glove)
        stamps = np.concatenate([read_stamp(s.glove.raw(slice(a, min(n_glove, a + 4096))))
                                 for a in range(0, n_glove, 4096)]) if n_glove else np.zeros(0, int)
        cam_seq = np.asarray(s.camera.seq, dtype=np.int64)
        cam_t = np.asarray(s.camera.t_host_ns, dtype=np.int64)
    kinds: dict[str, int] = {}
    for e in events:
        kinds[e.kind] = kinds.get(e.kind, 0) + 1
    glove_events = [e for e in events if e.detail.startswith("glove")]
    cam_events = [e for e in events if e.detail.startswith("camera")]

    def count(evs, kind):
        return sum(1 for e in evs if e.kind == kind)

    lost = final.get("lost", {})
    lost_g = {c: int(lost.get("glove", {}).get(c, 0)) for c in LOSS_CAUSES}
    lost_c = {c: int(lost.get("camera", {}).get(c, 0)) for c in LOSS_CAUSES}

    # ---- glove: ground truth from the frame index each frame carries -------------------------
    st = vg.stats
    last_index = st.frames_sent + st.frames_unplugged - 1
    never_sent = set()
    for idx, n in unplug_windows:
        never_sent.update(range(idx, idx + n))
    in_file = set(int(x) for x in stamps)
    first = int(stamps[0]) if len(stamps) else 0
    expected = set(range(0, last_index + 1)) - never_sent
    missing = sorted(expected - in_file)
    missing_set = set(missing)
    at_unplug, at_reopen = [], []
    for idx, n in unplug_windows:
        k = idx - 1                  # sent just before the unplug, dropped with the pty
        while k in missing_set and k not in at_unplug:
            at_unplug.append(k)
            k -= 1
        k = idx + n                  # sent after the replug, before the host reopened the port
        while k in missing_set and k not in at_reopen:
            at_reopen.append(k)
            k += 1
    other_missing = [m for m in missing if m not in set(at_unplug) | set(at_reopen)]
    recorded_g = sum(lost_g.values())
    glove = {
        "sent": st.frames_sent, "corrupted_injected": st.frames_corrupted,
        "never_sent_while_unplugged": st.frames_unplugged,
        "in_file": n_glove, "duplicates": n_glove - len(in_file),
        "out_of_order": int(np.sum(np.diff(stamps) <= 0)) if len(stamps) > 1 else 0,
        "first_index_in_file": first,
        "missing": len(missing), "missing_in_flight_at_unplug": len(at_unplug),
        "missing_sent_before_reopen": len(at_reopen),
        "missing_otherwise": len(other_missing), "missing_indices": missing[:64],
        "unplug_windows": unplug_windows,
        "lost_recorded": lost_g, "lost_recorded_total": recorded_g,
        "delivered_not_in_file": len(other_missing) - st.frames_corrupted,
        "unplugs_injected": injected["glove_unplugs"], "lost_events": count(glove_events, "lost"),
        "reconnect_events": count(glove_events, "reconnect"),
        "reenumerations_injected": injected["glove_replugs_new_path"],
        "paths": paths, "stalls_injected": injected["glove_stalls"],
        "stall_events": count(glove_events, "stall"), "resets_seen": getattr(st, "resets", 0),
        "decoder": final.get("decoder", {}).get("glove"),
        "stalls_before_end": stalls_before_end,
    }
    report["glove"] = glove
    # ---- camera: ground truth from the sequence numbers the hardware emitted -----------------
    # the driver keeps sequence numbers continuous across reconnects (the hardware restarts
    # them with each pipeline): compare counts, and the file's numbers must be increasing
    cam_in_file = len(set(int(x) for x in cam_seq))
    cam_extra = max(0, cam_in_file - len(emitted))
    by_epoch: dict[int, int] = {}
    for ep, _ in emitted:
        by_epoch[ep] = by_epoch.get(ep, 0) + 1
    # frames in the file per pipeline: split at the camera's reconnect events
    cuts = sorted(e.t_ns for e in cam_events if e.kind == "reconnect")
    in_file_per = np.bincount(np.searchsorted(cuts, cam_t), minlength=len(cuts) + 1).tolist()
    emitted_per = [by_epoch[k] for k in sorted(by_epoch)]
    cam_at_unplug = cam_missing_other = 0
    if len(emitted_per) == len(in_file_per):
        for k, (em, got) in enumerate(zip(emitted_per, in_file_per)):
            short = max(0, em - got)
            if k < len(emitted_per) - 1:
                cam_at_unplug += short       # in the host queue when the device went away
            else:
                cam_missing_other += short
    else:
        cam_missing_other = max(0, len(emitted) - cam_in_file)
    cam_missing = list(range(cam_missing_other))
    camera_r = {
        "emitted": len(emitted), "in_file": len(cam_seq),
        "pipelines": len(by_epoch), "emitted_per_pipeline": emitted_per,
        "in_file_per_pipeline": in_file_per, "lost_in_queue_at_unplug": cam_at_unplug,
        "duplicates": len(cam_seq) - cam_in_file, "not_emitted_in_file": cam_extra,
        "out_of_order": int(np.sum(np.diff(cam_seq) <= 0)) if len(cam_seq) > 1 else 0,
        "delivered_not_in_file": len(cam_missing),
        "first_seq_in_file": int(cam_seq[0]) if len(cam_seq) else None,
        "skipped_injected": injected["camera_skipped"],
        "lost_recorded": lost_c, "lost_recorded_total": sum(lost_c.values()),
        "reconnects_injected": injected["camera_reconnects"],
        "lost_events": count(cam_events, "lost"), "reconnect_events": count(cam_events, "reconnect"),
    }
    report["camera"] = camera_r
    report["events"] = kinds
    report["final"] = {k: final.get(k) for k in ("frames", "received", "dropped", "lost",
                                                  "not_recorded", "clean")}
    r = [m for _, m in rss]
    report["rss_mb"] = {"first": r[0], "last": r[-1], "max": max(r),
                        "after_warmup": r[min(2, len(r) - 1)], "samples": rss}
    report["status_line"] = status.line() if hasattr(status, "line") else None

    # ---- the identities ----------------------------------------------------------------------
    fails = []

    def need(ok, text):
        if not ok:
            fails.append(text)

    need(rec.error is None, f"recording error: {rec.error}")
    need(report["file"]["finished"] and v.sound, f"file not finished and sound: {v.state} "
                                                  f"{v.problems}")
    need(glove["duplicates"] == 0 and glove["out_of_order"] == 0, "glove frames duplicated or "
                                                                   "out of order")
    need(first == 0, f"glove frames before the first in the file: {first}")
    # every frame the glove sent is in the file or counted lost, under its cause, once
    disc_g = lost_g.get("disconnected", 0)
    need(len(other_missing) == recorded_g - disc_g,
         f"glove: {len(other_missing)} frames missing (outside unplugs) but "
         f"{recorded_g - disc_g} counted lost outside them {lost_g}")
    # the hole an unplug leaves (never sent, in flight at the unplug, sent before the port was
    # re-opened) is counted as "disconnected": estimated from the frame clock, so within a few
    # frames per unplug (the reported error)
    hole_g = st.frames_unplugged + len(at_unplug) + len(at_reopen)
    glove["disconnected_hole"] = hole_g
    glove["disconnected_error"] = disc_g - hole_g
    need(abs(disc_g - hole_g) <= 3 * injected["glove_unplugs"] + 0.05 * hole_g,
         f"glove: {hole_g} frames missing over {injected['glove_unplugs']} unplugs, "
         f"{disc_g} counted lost while disconnected")
    need(lost_g.get("lost_on_wire", 0) == st.frames_corrupted,
         f"glove: {st.frames_corrupted} corrupted frames injected, "
         f"{lost_g.get('lost_on_wire', 0)} counted lost on the wire")
    # frames sent just before an unplug and still in the pty when it closed go with it (not
    # countable by the host: frame numbers are the host's): reported, at most 2 per unplug
    need(len(at_unplug) <= 2 * injected["glove_unplugs"],
         f"glove: {len(at_unplug)} frames sent just before {injected['glove_unplugs']} unplugs "
         "are neither in the file nor counted")
    # frames sent after a replug while no program had the port open are flushed on open (a real
    # adapter drops them too): not a loss of the recording, reported as
    # glove["missing_sent_before_reopen"]
    need(lost_g.get("queue_overflow", 0) + lost_g.get("writer_backlog", 0) == 0,
         f"glove: frames dropped by the host {lost_g}")
    need(glove["lost_events"] == injected["glove_unplugs"]
         and glove["reconnect_events"] == injected["glove_unplugs"],
         f"glove: {injected['glove_unplugs']} unplugs, {glove['lost_events']} lost and "
         f"{glove['reconnect_events']} reconnect events")
    need(glove["stall_events"] == injected["glove_stalls"],
         f"glove: {injected['glove_stalls']} stalls injected, {glove['stall_events']} stall "
         "events")
    need(len(set(paths)) >= 2 if injected["glove_replugs_new_path"] else True,
         "glove: the re-enumeration did not give a new path")
    need(glove["resets_seen"] == 0, f"glove: the board was reset {glove['resets_seen']} times "
                                    "(DTR toggled on open)")
    need(camera_r["duplicates"] == 0 and camera_r["out_of_order"] == 0
         and camera_r["not_emitted_in_file"] == 0,
         f"camera: frames duplicated, out of order or never emitted in the file {camera_r}")
    need(len(cam_missing) == 0, f"camera: {len(cam_missing)} frames the camera delivered are not "
                                "in the file")
    need(lost_c.get("sequence_gap", 0) == injected["camera_skipped"],
         f"camera: {injected['camera_skipped']} sequence numbers skipped, counted {lost_c}")
    # emitted = in the file + counted lost (beyond the skipped numbers, which were never
    # emitted) + frames the hardware layer discarded with its queues when it went away
    disc_c = lost_c.get("disconnected", 0)
    need(len(emitted) == cam_in_file + (sum(lost_c.values()) - disc_c - injected["camera_skipped"])
         + cam_at_unplug,
         f"camera: emitted {len(emitted)} != in file {cam_in_file} + counted "
         f"{sum(lost_c.values()) - disc_c} - skipped {injected['camera_skipped']} + in the "
         f"queue at an unplug {cam_at_unplug}")
    # the reconnect's hole (the frames in the queue at the unplug, then none until the new
    # pipeline runs) is counted as "disconnected", from the time between frames and the fps
    off_c = sum(kw["off_s"] for _, what, kw in schedule if what == "camera_reconnect")
    need(cam_at_unplug + camera_fps * off_c * 0.9 <= disc_c
         <= cam_at_unplug + camera_fps * (off_c + 3.0 * injected["camera_reconnects"]),
         f"camera: {disc_c} frames counted lost over {injected['camera_reconnects']} "
         f"reconnects ({off_c:g} s unplugged at {camera_fps:g} fps, {cam_at_unplug} in the "
         "queue)")
    need(cam_at_unplug <= injected["camera_reconnects"],
         f"camera: {cam_at_unplug} frames lost in the queue at "
         f"{injected['camera_reconnects']} unplugs (more than one each)")
    need(camera_r["reconnect_events"] == injected["camera_reconnects"],
         f"camera: {injected['camera_reconnects']} reconnects injected, "
         f"{camera_r['reconnect_events']} reconnect events")
    report["failures"] = fails
    report["ok"] = not fails
    if keep:
        report["kept"] = tmp_name
    else:
        import shutil
        shutil.rmtree(tmp_name, ignore_errors=True)
    return report


def _has_field(cls, name: str) -> bool:
    import dataclasses
    return any(f.name == name for f in dataclasses.fields(cls))


def soak_main(seconds: float, *, unplug_every_s: float = 60.0, out_dir: str | None = None,
              as_json: bool = False, glove_hz: float = 40.0, camera_fps: float = 30.0) -> int:
    import json

    every = 3.0 if seconds <= 120 else 30.0        # a status line this often
    last = [-every]

    def progress(t, st):
        if t - last[0] < every - 0.5:
            return
        last[0] = t
        if not as_json:
            print(f"  {t:6.0f} s  {st.line() if hasattr(st, 'line') else ''}"[:160], flush=True)

    try:
        rep = run_soak(seconds, unplug_every_s, out_dir, glove_hz, camera_fps, progress=progress)
    except SoakSetupError as e:
        print(f"bench_record --soak: {e}", file=sys.stderr)
        return 2
    if as_json:
        print(json.dumps(rep, default=str))
        return 0 if rep["ok"] else 1
    g, c, f, m = rep["glove"], rep["camera"], rep["file"], rep["rss_mb"]
    print(f"bench_record --soak: {seconds:g} s ({rep['wall_s']:g} s wall), glove {glove_hz:g} Hz "
          f"(virtual, pty, {100 * 0.01:g} % corrupted), camera {camera_fps:g} fps (fake OAK)")
    print("  faults              " + "; ".join(f"{e['t_s']:g}s {e['fault']}" for e in rep["schedule"]))
    print(f"  glove               sent {g['sent']}, in file {g['in_file']}, delivered but not in "
          f"file {g['delivered_not_in_file']} [target 0]")
    print(f"    injected/counted  corrupted {g['corrupted_injected']}/"
          f"{g['lost_recorded'].get('lost_on_wire')} lost on the wire; unplugs "
          f"{g['unplugs_injected']}/{g['lost_events']} lost, {g['reconnect_events']} reconnect "
          f"events; stalls {g['stalls_injected']}/{g['stall_events']}; new path "
          f"{g['reenumerations_injected']} ({' -> '.join(g['paths'])})")
    print(f"    counted per cause {g['lost_recorded']}; missing at unplug "
          f"{g['missing_in_flight_at_unplug']}; never sent while unplugged "
          f"{g['never_sent_while_unplugged']}; sent after a replug before the port was reopened "
          f"{g['missing_sent_before_reopen']} (flushed on open, as on a real adapter)")
    print(f"  camera              emitted {c['emitted']}, in file {c['in_file']}, delivered but not "
          f"in file {c['delivered_not_in_file']} (+ {c['lost_in_queue_at_unplug']} in the queue at "
          f"an unplug); skipped {c['skipped_injected']} counted "
          f"{c['lost_recorded']}; reconnects {c['reconnects_injected']}/{c['reconnect_events']}")
    print(f"  file                {'finished' if f['finished'] else 'NOT finished'}, "
          f"{'sound' if f['sound'] else 'NOT sound'} ({f['state']}), {f['size_mb']} MB")
    print(f"  RSS                 first {m['first']} MB, after warm-up {m['after_warmup']} MB, "
          f"last {m['last']} MB, max {m['max']} MB   [target flat]")
    print("  RSS over time       " + " ".join(f"{t:.0f}s:{r:.0f}" for t, r in
                                              m["samples"][:: max(1, len(m["samples"]) // 12)]))
    if rep["failures"]:
        print("  FAILED: " + "\n          ".join(rep["failures"]))
        return 1
    print("  every identity holds")
    return 0


if __name__ == "__main__":
    sys.exit(main())
