"""GUI frame time at full device rates: virtual glove (40 Hz, over a pty) + synthetic depth
camera (30 fps, 640x400) with all views open and a recording running through the real recorder.

Figures: view refresh rate achieved (target >= 30 Hz), refresh time per frame (mean, p95, max,
ms), share of device frames the views drew, event-loop lag (how late a 10 ms probe timer fires),
and the recorder's dropped frames per stream (target 0).

Runs offscreen (2-D fallback of the 3-D view) in this process, then, when xvfb-run is available,
again under Xvfb with the OpenGL view (Mesa software rendering: slower than any real GPU).

Then the same recording offscreen with **near-live** on (the Reconstruction tab's niced worker
process following the live file): near-live latency (how far the shown frame is behind live when
it is drawn, p50/p95 s; target <= 0.5 s), the worker's own latency (capture -> result ready),
reconstructed frames/s (target >= 5), frames skipped, the worker's CPU share and niceness, view
refresh rate and the recorder's drops (target 0). The model: ``--model PATH``, else the shipped
checkpoint, else a randomly initialised net of the shipped CPU preset (NetConfig.cpu(): the
same compute as the trained one, so the timing holds; the shapes are meaningless).

Usage: python benchmarks/bench_gui.py [--quick] [--seconds S] [--no-gl] [--no-nearlive]
                                      [--model CKPT]
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def recording_demo_window(out_dir: Path, use_gl: bool | None, name: str, before_demo=None):
    """The app's window with the demo devices (virtual glove, synthetic camera at 30 fps),
    recording into ``out_dir`` as ``name``: (app, window, pump), where ``pump(cond, timeout)``
    runs the event loop until ``cond()`` holds or ``timeout`` s pass and returns ``cond()``.
    ``before_demo(window)``: settings applied before the devices start."""
    from PySide6 import QtCore

    from capture.gui.app import make_app
    from capture.gui.main_window import MainWindow

    app = make_app()
    w = MainWindow(sessions_dir=out_dir, refresh_hz=30.0, use_gl=use_gl)
    w.resize(1480, 900)
    w.show()
    if before_demo is not None:
        before_demo(w)
    w.start_demo("synthetic:30")

    def pump(cond, timeout):
        t_end = time.monotonic() + timeout
        while not cond() and time.monotonic() < t_end:
            app.processEvents(QtCore.QEventLoop.ProcessEventsFlag.AllEvents, 20)
            time.sleep(0.002)
        return cond()

    if not pump(lambda: w.hub.glove is not None and w.hub.camera is not None, 20):
        raise SystemExit("devices did not start")
    w.recording.name.setText(name)
    w.recording.toggle()
    if not pump(lambda: w.recording.is_recording, 20):
        raise SystemExit("recording did not start")
    return app, w, pump


def measure(seconds: float, out_dir: Path, use_gl: bool | None) -> dict:
    from PySide6 import QtCore

    app, w, pump = recording_demo_window(out_dir, use_gl, "bench")
    pump(lambda: False, 1.0)  # settle

    # event-loop lag probe
    lags = []
    probe = QtCore.QTimer()
    probe.setTimerType(QtCore.Qt.TimerType.PreciseTimer)
    last = [time.perf_counter()]

    def tick():
        now = time.perf_counter()
        lags.append(max(0.0, (now - last[0]) - 0.010))
        last[0] = now

    probe.timeout.connect(tick)
    probe.start(10)
    w.clock.durations_s.clear()
    w.clock.ticks.clear()
    g0, c0 = w.hub.glove.counters.frames, w.hub.camera.counters.frames
    t0_drawn, c0_drawn = w.tactile.frames_drawn, w.cloud.frames_drawn
    n_ticks0 = 0
    t0 = time.perf_counter()
    cpu0 = time.process_time()
    pump(lambda: False, seconds)
    elapsed = time.perf_counter() - t0
    cpu = time.process_time() - cpu0
    probe.stop()
    import numpy as np

    d = np.asarray(w.clock.durations_s) * 1e3
    ticks = np.asarray(w.clock.ticks)
    g_frames = w.hub.glove.counters.frames - g0
    c_frames = w.hub.camera.counters.frames - c0
    res = {
        "mode": "OpenGL 3-D view" if w.cloud.use_gl else "2-D fallback (offscreen)",
        "seconds": round(elapsed, 1),
        "refresh_hz": round((len(ticks) - n_ticks0 - 1) / max(ticks[-1] - ticks[0], 1e-9), 1) if len(ticks) > 1 else 0.0,
        "refresh_ms_mean": round(float(d.mean()), 2) if len(d) else None,
        "refresh_ms_p95": round(float(np.percentile(d, 95)), 2) if len(d) else None,
        "refresh_ms_max": round(float(d.max()), 2) if len(d) else None,
        "glove_hz": round(g_frames / elapsed, 1),
        "camera_fps": round(c_frames / elapsed, 1),
        "glove_frames_drawn_pct": round(100 * (w.tactile.frames_drawn - t0_drawn) / max(g_frames, 1), 1),
        "camera_frames_drawn_pct": round(100 * (w.cloud.frames_drawn - c0_drawn) / max(c_frames, 1), 1),
        "event_loop_lag_ms_p95": round(float(np.percentile(lags, 95)) * 1e3, 2) if lags else None,
        "event_loop_lag_ms_max": round(float(max(lags)) * 1e3, 2) if lags else None,
        "process_cpu_pct": round(100 * cpu / elapsed, 1),
    }
    w.recording.toggle()
    pump(lambda: not w.recording.is_recording and not w.recording._busy, 30)
    st = w.recording.last_status
    res["recorder_dropped"] = {n: s.dropped for n, s in st.streams.items()} if st else None
    res["recorded_frames"] = {n: s.frames for n, s in st.streams.items()} if st else None
    w.close()
    return res


def nearlive_model(arg: str | None, tmp: Path) -> tuple[str, str]:
    """(checkpoint, description) for the near-live run."""
    from recon.net.tracker import SHIPPED

    if arg:
        return arg, f"{arg}"
    if SHIPPED.is_file():
        return str(SHIPPED), f"shipped ({SHIPPED.name})"
    import torch

    from recon.net.checkpoint import save_checkpoint
    from recon.net.config import NetConfig
    from recon.net.model import TrackingNet

    torch.manual_seed(0)
    path = tmp / "cpu-random.safetensors"
    save_checkpoint(path, TrackingNet(NetConfig.cpu()).eval(), meta={"note": "bench: random init"})
    return str(path), "random-init NetConfig.cpu() (no trained checkpoint shipped: timing only)"


def _cpu_s(pid: int) -> float:
    """utime + stime of a process, seconds (Linux /proc)."""
    stat = Path(f"/proc/{pid}/stat").read_text()
    f = stat[stat.rindex(")") + 2:].split()
    return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")


def measure_nearlive(seconds: float, out_dir: Path, model: str, model_desc: str) -> dict:
    """Recording at full rates (offscreen) with near-live on; see the module doc."""
    import numpy as np

    def nearlive_on(w) -> None:
        w.tabs.setCurrentWidget(w.recon)
        w.recon.model_path = model
        w.recon.nearlive_check.setChecked(True)

    app, w, pump = recording_demo_window(out_dir, False, "bench-nearlive", before_demo=nearlive_on)
    v = w.recon
    if not pump(lambda: v.nearlive_frames >= 3, 120):
        raise SystemExit(f"near-live showed no frames: {v.latency_label.text()}")
    pump(lambda: False, 2.0)     # settle
    v.nearlive_latency_s.clear()
    done_lat, stage_ms = [], []

    def on_message(kind, p) -> None:
        if kind == "frame":
            done_lat.append((p["t_done_ns"] - p["t_frame_ns"]) / 1e9)
            stage_ms.append((p["net_ms"], p["refine_ms"]))
    v.nearlive.message.connect(on_message)
    f0, sk0 = v.nearlive_frames, v.nearlive_skipped
    w.clock.durations_s.clear()
    w.clock.ticks.clear()
    pid = v.nearlive.pid
    cpu0, t0 = _cpu_s(pid), time.perf_counter()
    nice = v.nearlive_info.get("nice")
    pump(lambda: False, seconds)
    elapsed = time.perf_counter() - t0
    cpu = _cpu_s(pid) - cpu0
    lat = np.asarray(v.nearlive_latency_s)
    frames = v.nearlive_frames - f0
    ticks = np.asarray(w.clock.ticks)
    res = {"mode": "near-live (offscreen)", "model": model_desc, "seconds": round(elapsed, 1),
           "nearlive_latency_s_p50": round(float(np.percentile(lat, 50)), 3) if len(lat) else None,
           "nearlive_latency_s_p95": round(float(np.percentile(lat, 95)), 3) if len(lat) else None,
           "worker_latency_s_p50": round(float(np.percentile(done_lat, 50)), 3) if done_lat else None,
           "worker_latency_s_p95": round(float(np.percentile(done_lat, 95)), 3) if done_lat else None,
           "recon_fps": round(frames / elapsed, 2), "frames_skipped": v.nearlive_skipped - sk0,
           "worker_cpu_pct": round(100 * cpu / elapsed, 1), "worker_nice": nice,
           # the worker's own stage times: what a frame costs it beside the app and recorder
           "worker_net_ms_median": round(float(np.nanmedian([a for a, _ in stage_ms])), 1) if stage_ms else None,
           "worker_refine_ms_median": round(float(np.nanmedian([b for _, b in stage_ms])), 1) if stage_ms else None,
           "refresh_hz": round((len(ticks) - 1) / max(ticks[-1] - ticks[0], 1e-9), 1) if len(ticks) > 1 else 0.0}
    w.recording.toggle()
    pump(lambda: not w.recording.is_recording and not w.recording._busy, 30)
    st = w.recording.last_status
    res["recorder_dropped"] = {n: s.dropped for n, s in st.streams.items()} if st else None
    res["recorded_frames"] = {n: s.frames for n, s in st.streams.items()} if st else None
    res["recorded_rates"] = {n: round(s.rate_hz, 1) for n, s in st.streams.items()} if st else None
    res["recorder_lost"] = {n: {c: k for c, k in s.lost.items() if k}
                            for n, s in st.streams.items()} if st else None
    w.close()
    return res


def show_nearlive(res: dict) -> None:
    print(f"mode: {res['mode']}   ({res['seconds']} s, recording glove + camera; model {res['model']})")
    p50, p95 = res["nearlive_latency_s_p50"], res["nearlive_latency_s_p95"]
    ok = "ok" if p95 is not None and p95 <= 0.5 else "ABOVE TARGET"
    print(f"  near-live latency     p50 {p50} s, p95 {p95} s behind live when drawn   (target <= 0.5 s: {ok})")
    print(f"  worker latency        p50 {res['worker_latency_s_p50']} s, p95 {res['worker_latency_s_p95']} s "
          f"(camera frame -> result ready)")
    ok = "ok" if res["recon_fps"] >= 5 else "BELOW TARGET"
    print(f"  reconstructed         {res['recon_fps']} frames/s   (target >= 5: {ok}); "
          f"{res['frames_skipped']} newer frames skipped")
    print(f"  worker                nice {res['worker_nice']}, {res['worker_cpu_pct']} % of one core; "
          f"per frame: network {res['worker_net_ms_median']} ms, refinement {res['worker_refine_ms_median']} ms (medians)")
    print(f"  view refresh          {res['refresh_hz']} Hz")
    drops = res["recorder_dropped"]
    ok = "ok" if drops is not None and not any(drops.values()) else "DROPS"
    print(f"  recorder dropped      {drops}   (target 0: {ok}); causes {res.get('recorder_lost')}; "
          f"written {res['recorded_frames']}, rates {res['recorded_rates']}")


def show(res: dict) -> None:
    print(f"mode: {res['mode']}   ({res['seconds']} s, glove {res['glove_hz']} Hz, "
          f"camera {res['camera_fps']} fps, recording)")
    ok = "ok" if res["refresh_hz"] >= 29.0 else "BELOW TARGET"
    print(f"  view refresh          {res['refresh_hz']:6.1f} Hz   (target >= 30: {ok})")
    print(f"  refresh time          mean {res['refresh_ms_mean']} ms, p95 {res['refresh_ms_p95']} ms, "
          f"max {res['refresh_ms_max']} ms")
    print(f"  frames drawn          glove {res['glove_frames_drawn_pct']} % (<= 75 % at 30 Hz views), "
          f"camera {res['camera_frames_drawn_pct']} %")
    print(f"  event-loop lag        p95 {res['event_loop_lag_ms_p95']} ms, max {res['event_loop_lag_ms_max']} ms")
    print(f"  process CPU           {res['process_cpu_pct']} % of one core (GUI + devices + recorder)")
    drops = res["recorder_dropped"]
    ok = "ok" if drops is not None and not any(drops.values()) else "DROPS"
    print(f"  recorder dropped      {drops}   (target 0: {ok}); written {res['recorded_frames']}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--seconds", type=float)
    ap.add_argument("--no-gl", action="store_true", help="skip the Xvfb/OpenGL run")
    ap.add_argument("--no-nearlive", action="store_true", help="skip the near-live run")
    ap.add_argument("--only-nearlive", action="store_true", help="only the near-live run")
    ap.add_argument("--model", metavar="CKPT", help="near-live checkpoint (default: shipped, "
                                                    "else a random-init CPU-preset net)")
    ap.add_argument("--child", choices=("offscreen", "gl", "nearlive"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    seconds = args.seconds or (5.0 if args.quick else 20.0)
    if args.child:
        with tempfile.TemporaryDirectory() as d:
            if args.child == "nearlive":
                model, desc = nearlive_model(args.model, Path(d))
                res = measure_nearlive(seconds, Path(d), model, desc)
            else:
                res = measure(seconds, Path(d), use_gl=None if args.child == "gl" else False)
        print("RESULT " + json.dumps(res))
        return 0
    runs = [] if args.only_nearlive else [("offscreen", {"QT_QPA_PLATFORM": "offscreen"}, [])]
    if not args.no_gl and not args.only_nearlive:
        if shutil.which("xvfb-run"):
            runs.append(("gl", {}, ["xvfb-run", "-a", "-s", "-screen 0 1920x1080x24"]))
        else:
            print("(xvfb-run not found: OpenGL run skipped)")
    if not args.no_nearlive:
        runs.append(("nearlive", {"QT_QPA_PLATFORM": "offscreen"}, []))
    for name, extra_env, prefix in runs:
        env = dict(os.environ, **extra_env)
        if name == "gl":
            env.pop("QT_QPA_PLATFORM", None)
        cmd = prefix + [sys.executable, __file__, "--child", name, "--seconds", str(seconds)]
        if name == "nearlive" and args.model:
            cmd += ["--model", args.model]
        p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=seconds + 300)
        line = next((ln for ln in p.stdout.splitlines() if ln.startswith("RESULT ")), None)
        if p.returncode or line is None:
            print(f"{name} run failed (rc={p.returncode}): {p.stderr.strip().splitlines()[-1:] }")
            continue
        (show_nearlive if name == "nearlive" else show)(json.loads(line[7:]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
