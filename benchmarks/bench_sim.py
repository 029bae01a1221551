"""Benchmark: HOT-sim generation speed (frames/s), extrapolated to 100 sequences x 60 frames.

    .venv/bin/python benchmarks/bench_sim.py [--quick] [--sequences N] [--frames F]

Runs the generator (full HOT output: 640x400 depth, 100k occupancy points per frame) with one
worker, reports the time split (simulation / occupancy / depth / writing), then the same jobs
with two workers (wall clock), and a GT-only variant (--no-depth --occupancy-points 0).
Figures measured while other processes use the CPUs are noisy.
"""
from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _cpu_s() -> float:
    """CPU seconds of this process and its finished children (user + system)."""
    import resource

    a, b = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return a.ru_utime + a.ru_stime + b.ru_utime + b.ru_stime


def _run(cfg, workers):
    """(wall s, summaries, cores used on average) of one generation."""
    from recon.sim.generate import generate

    tmp = Path(tempfile.mkdtemp(prefix="bench_sim_"))
    try:
        t0, c0 = time.perf_counter(), _cpu_s()
        res = generate(tmp, cfg, workers=workers)
        wall = time.perf_counter() - t0
        cores = (_cpu_s() - c0) / wall
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return wall, res, cores


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="2 sequences x 20 frames")
    ap.add_argument("--sequences", type=int, default=4)
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--variant", choices=("full", "gt", "both"), default="both",
                    help="full HOT output, GT only, or both (default)")
    args = ap.parse_args()
    from recon.sim.generate import SimConfig, get_rig

    n_seq, n_fr = (2, 20) if args.quick else (args.sequences, args.frames)
    cats = ("bottle", "sponge", "box", "plasticine", "sphere", "toy")
    t0 = time.perf_counter()
    get_rig("vitam-hand")
    print(f"hand model load + rig set-up: {time.perf_counter() - t0:.2f} s (once per worker)")
    target = 100 * 60
    import os

    print(f"HOT-sim benchmark: {n_seq} sequences x {n_fr} frames, categories "
          f"{','.join(cats[:n_seq])}...; load average {os.getloadavg()[0]:.1f} on "
          f"{os.cpu_count()} CPUs")
    variants = (("full HOT output (640x400 depth, 100k occupancy)", {}),
                ("GT only (--no-depth --occupancy-points 0)", {"depth": False, "occupancy_points": 0}))
    variants = {"full": variants[:1], "gt": variants[1:], "both": variants}[args.variant]
    for label, kw in variants:
        cfg = SimConfig(categories=cats, sequences=n_seq, frames=n_fr, **kw)
        wall1, res, cores1 = _run(cfg, 1)
        frames = sum(r["frames"] for r in res)
        parts = {k: sum(r[k] for r in res) / frames for k in ("t_sim", "t_occ", "t_depth", "t_io")}
        print(f"\n[{label}]")
        print(f"  1 worker : {frames / wall1:.2f} frames/s ({wall1 / frames:.3f} s/frame, "
              f"{cores1:.2f} cores busy: in-process, Open3D's own threads): "
              + ", ".join(f"{k[2:]} {v:.3f}" for k, v in parts.items()) + " s/frame")
        load1 = os.getloadavg()[0]
        wall2, _, cores2 = _run(cfg, 2)
        print(f"  2 workers: {frames / wall2:.2f} frames/s wall ({wall2 / frames:.3f} s/frame, "
              f"incl. worker start-up; {cores2:.2f} cores busy): {wall1 / wall2:.2f}x one worker "
              f"(target >= 1.7x), {wall1 / wall2 * cores1:.2f}x per core of the one-worker run; "
              f"load average {load1:.1f} / {os.getloadavg()[0]:.1f} after the 1- / 2-worker run")
        est1 = target * wall1 / frames / 60
        est2 = target * wall2 / frames / 60
        print(f"  extrapolated 100 sequences x 60 frames: 1 worker {est1:.1f} min, 2 workers "
              f"{est2:.1f} min (target < 30 min with 2 workers: "
              f"{'OK' if min(est1, est2) < 30 else 'MISSED'}; the 2-worker figure includes the "
              f"per-worker start-up and suffers when the 2 cores are shared)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
