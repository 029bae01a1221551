"""Recording benchmark: virtual devices at 3x the real rates into a session file.

Glove: the virtual glove at 120 Hz (unlimited link) through the real pty -> pyserial -> decoder
path. Camera: the synthetic 640x400 depth source at 90 fps (noisy depth, so compression works for
its money). Figures: dropped frames (target 0, checked against the glove's frame stamps and the
camera's sequence numbers in the file), recorder CPU (target < 1 core; per-thread CPU from
/proc/self/task), MB/s written, RSS over time (target flat).

    .venv/bin/python benchmarks/bench_record.py [--quick] [--seconds S]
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
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="10 s instead of 60 s")
    ap.add_argument("--seconds", type=float)
    ap.add_argument("--glove-hz", type=float, default=120.0)
    ap.add_argument("--camera-fps", type=float, default=90.0)
    ap.add_argument("--dir", help="where to write (default: a temporary directory)")
    args = ap.parse_args()
    seconds = args.seconds or (10.0 if args.quick else 60.0)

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


if __name__ == "__main__":
    sys.exit(main())
