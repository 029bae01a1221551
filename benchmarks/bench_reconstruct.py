"""Benchmark of `capture reconstruct` (recon.reconstruct): end to end, and the Ray path.

    python benchmarks/bench_reconstruct.py [--quick] [--model PATH] [--frames N] [--no-ray]
        [--turns N]

Data: two simulated grasps (recon.sim, 160 x 100 depth) imported as sessions into a temporary
folder (never the repository). Model: --model, else the shipped CPU checkpoint, else a
random-init NetConfig.cpu() net of the same architecture (speed is the same; said so).

1. In-process, end to end: ms per frame of reconstruct_session (network + tactile refinement
   + writing the result file, after a warm-up), with the per-stage means.
2. Ray (local instance, ray.init(num_cpus=2)): 1 worker on 1 session vs 2 workers on 2
   sessions (1 CPU, 1 torch thread each): throughput in frames/s inside the actors (actor
   start-up, i.e. the model load, excluded and reported apart) and by wall clock.

Targets (issue 18): <= 100 ms per frame end to end on a 2-core CPU; 2 workers within 10 % of
2x one worker's throughput. --turns N: the network's test-time turns (the target is for the
default, 1).
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def make_sessions(tmp: Path, frames: int) -> list[Path]:
    from recon.sim.generate import SimConfig, generate, write_sessions

    data = tmp / "sim"
    generate(data, SimConfig(categories=("box", "bottle"), sequences=2, frames=frames, seed=11,
                             width=160, height=100, occupancy_points=1000, protocol="full"),
             workers=1)
    return sorted(Path(p) for p in write_sessions(data, tmp / "sessions"))


def model_path(arg: str | None, tmp: Path) -> tuple[str, str]:
    from recon.net.tracker import SHIPPED

    if arg:
        return arg, f"checkpoint {arg}"
    if SHIPPED.is_file():
        return str(SHIPPED), f"shipped checkpoint {SHIPPED.name}"
    import torch

    from recon.net.checkpoint import save_checkpoint
    from recon.net.config import NetConfig
    from recon.net.model import TrackingNet
    torch.manual_seed(0)
    p = save_checkpoint(tmp / "cpu-random.safetensors", TrackingNet(NetConfig.cpu()).eval())
    return str(p), "random-init NetConfig.cpu() (no trained checkpoint shipped yet; same speed)"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--model")
    ap.add_argument("--frames", type=int)
    ap.add_argument("--no-ray", action="store_true")
    ap.add_argument("--turns", type=int, default=1, help="the network's test-time turns")
    a = ap.parse_args(argv)
    frames = a.frames or (12 if a.quick else 40)
    from recon.reconstruct import ReconstructConfig, batch, load_model, reconstruct_session

    print(f"machine: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f} (shared machine: "
          f"figures are noisy)")
    with tempfile.TemporaryDirectory(prefix="bench-recon-") as tmp:
        tmp = Path(tmp)
        t = time.perf_counter()
        sessions = make_sessions(tmp, frames)
        print(f"data: {len(sessions)} simulated sessions x {frames} frames "
              f"({time.perf_counter() - t:.1f} s to simulate)")
        mp, what = model_path(a.model, tmp)
        print(f"model: {what}")
        cfg = ReconstructConfig(model=mp, threads=1, turns=a.turns)
        t = time.perf_counter()
        model = load_model(mp, cfg)
        print(f"model load: {time.perf_counter() - t:.2f} s")
        # warm-up (first-call costs: lazy imports, allocator, caches)
        reconstruct_session(sessions[0], tmp / "warm", replace(cfg, frames=(0, 3)), model=model)
        t = time.perf_counter()
        s = reconstruct_session(sessions[0], tmp / "local", cfg, model=model)
        wall = time.perf_counter() - t
        assert s.status == "done", s.reason
        e2e = 1e3 * wall / s.frames
        from sessions.reconstruction import open_reconstruction
        import numpy as np
        with open_reconstruction(s.out) as r:
            refined = int(np.isfinite(r.diagnostics_table()["total"]).sum())
        print(f"in-process, end to end ({s.frames} frames, refine tactile, chunk {cfg.chunk}, "
              f"1 thread, {cfg.turns} turn(s)): {e2e:.1f} ms/frame  [net {s.net_ms:.1f} + "
              f"refine {s.refine_ms:.1f} + "
              f"write {s.write_ms:.1f} ms; rest: reading the session, posing; {refined} of "
              f"{s.frames} frames refined (a frame without a predicted mesh is not)]  "
              f"target <= 100: {'met' if e2e <= 100 else 'NOT met'}")
        if a.no_ray:
            return 0
        t = time.perf_counter()
        batch.connect_ray("local", num_cpus=2)
        print(f"ray start (local, 2 CPUs): {time.perf_counter() - t:.1f} s")
        runs = {}
        for n in (1, 2):
            t = time.perf_counter()
            res = batch.run_ray(sessions[:n], tmp / f"ray{n}", cfg, workers=n, force=True)
            wall = time.perf_counter() - t
            assert all(r.status == "done" for r in res), [r.reason for r in res]
            fr = sum(r.frames for r in res)
            inside = max(r.seconds for r in res)
            runs[n] = (fr / inside, fr / wall, wall - inside)
            print(f"ray, {n} worker(s) on {n} session(s): {fr / inside:.2f} frames/s inside the "
                  f"actors, {fr / wall:.2f} frames/s wall (actor start + model load "
                  f"{wall - inside:.1f} s)")
        ratio = runs[2][0] / runs[1][0]
        print(f"ray speed-up 2 workers / 1 worker: {ratio:.2f}x (target >= 1.8x: "
              f"{'met' if ratio >= 1.8 else 'NOT met'}); by wall clock {runs[2][1] / runs[1][1]:.2f}x")
        if ratio < 1.8:
            print(f"  reason: 2 actors need 2 free cores; this machine's load average is "
                  f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
        import ray
        ray.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
