"""Benchmark of the tracking net (issue 16): inference ms per frame per stage (tracking with the
feature cache, mesh extraction and IK included), training seconds per batch / per epoch, peak
resident memory.

    .venv/bin/python benchmarks/bench_net.py [--data DIR] [--model PATH] [--frames 30]
        [--threads 1] [--turns 1] [--train-batches 10] [--json]

--data: a HOT-layout directory (default: a small `capture simulate` run in a temporary
directory); --model: a checkpoint (default: the shipped one, else an untrained `cpu` net: the
cost of a frame does not depend on the weights, except marching cubes on the mesh found).
Target: total <= 50 ms per frame on the 2-core development machine, `cpu` config (one turn;
--turns N times the tracker with N test-time turns, docs/network.md).
"""
from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _simulate(out: Path) -> Path:
    cmd = [sys.executable, "-m", "capture", "simulate", "--out", str(out), "--sequences", "2",
           "--frames", "12", "--seed", "5", "--occupancy-points", "0", "--quiet"]
    subprocess.run(cmd, check=True, cwd=ROOT)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data")
    ap.add_argument("--model")
    ap.add_argument("--config", default="cpu", help="net preset when no checkpoint (default cpu)")
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--turns", type=int, default=1, help="test-time turns of the tracker")
    ap.add_argument("--train-batches", type=int, default=10)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)

    import torch
    torch.set_num_threads(args.threads)
    from drivers.hot import HotSequence
    from recon.eval_refine import load_gt_sequence
    from recon.net.checkpoint import load_checkpoint
    from recon.net.config import NetConfig
    from recon.net.data import HotPairs, collate, split_sequences
    from recon.net.model import TrackingNet, losses
    from recon.net.tracker import SHIPPED, Tracker

    tmp = None
    data = args.data
    if data is None:
        tmp = tempfile.TemporaryDirectory()
        data = str(_simulate(Path(tmp.name) / "sim"))
    model = args.model or (str(SHIPPED) if SHIPPED.is_file() else None)
    if model:
        net, _, _ = load_checkpoint(model)
    else:
        torch.manual_seed(0)
        net = TrackingNet(NetConfig.preset(args.config)).eval()
    # simulator data says +z is up (what `auto` reads it with); the search is timed apart
    tracker = Tracker(net, orientation="fixed", turns=args.turns)
    searcher = Tracker(net, orientation="search")

    # inference: one sequence after the other, the first frame of each as warm-up
    stages: dict[str, list] = {}
    search_ms: list[float] = []
    n = 0
    for p in split_sequences(data, None):
        seq, view = load_gt_sequence(p), HotSequence(p)
        tracker.reset()
        for t in range(seq.frames):
            pts = seq.metres(view[t].pointcloud()["points"])
            pr = tracker.step(pts, seq.forces[t])
            if t == 0:
                searcher.reset()
                search_ms.append(searcher.step(pts, seq.forces[t]).timings["total"])
                continue
            for k, v in pr.timings.items():
                stages.setdefault(k, []).append(v)
            n += 1
            if n >= args.frames:
                break
        if n >= args.frames:
            break
    infer = {k: float(np.median(v)) for k, v in stages.items()}
    infer_mean = {k: float(np.mean(v)) for k, v in stages.items()}

    # training: batches of the cpu config over the same data (samples drawn by the loader)
    cfg = net.cfg
    ds = HotPairs(data, None, cfg)
    tnet = TrackingNet(cfg).train()
    opt = torch.optim.Adam(tnet.parameters(), lr=cfg.lr)
    bs = cfg.batch_size
    t_load = t_step = 0.0
    for b in range(args.train_batches + 1):
        t0 = time.perf_counter()
        batch = collate([ds.draw(k % len(ds), epoch=0) for k in range(b * bs, (b + 1) * bs)])
        t1 = time.perf_counter()
        o = tnet(batch["prev"], batch["cur"], batch["forces"], batch["queries"],
                 indices=(batch.get("prev_idx"), batch.get("cur_idx")))
        lt = losses(cfg, o, batch["prev"], batch["sdf"], batch["joints"], batch["contact"])
        opt.zero_grad()
        lt.total.backward()
        opt.step()
        t2 = time.perf_counter()
        if b:                        # the first batch fills the loader's per-frame cache
            t_load += t1 - t0
            t_step += t2 - t1
    nb = max(args.train_batches, 1)
    res = {
        "config": args.config if not model else "checkpoint",
        "model": model,
        "threads": args.threads,
        "turns": args.turns,
        "frames": n,
        "infer_ms_median": infer,
        "infer_ms_mean": infer_mean,
        "first_frame_up_search_ms": float(np.median(search_ms)) if search_ms else None,
        "train_s_per_batch": (t_load + t_step) / nb,
        "train_load_s_per_batch": t_load / nb,
        "train_step_s_per_batch": t_step / nb,
        "batch_size": bs,
        "train_s_per_1000_samples": (t_load + t_step) / nb / bs * 1000,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "parameters": sum(p.numel() for p in net.parameters()),
    }
    if tmp is not None:
        tmp.cleanup()
    if args.json:
        print(json.dumps(res, indent=1))
    else:
        print(f"inference ({n} frames, {args.threads} thread(s)), median ms per frame:")
        for k, v in infer.items():
            print(f"  {k:9s} {v:7.1f}   (mean {infer_mean[k]:.1f})")
        if search_ms:
            print(f"  a sequence's first frame with the up-axis search (6 axes): "
                  f"{res['first_frame_up_search_ms']:.0f} ms (median of {len(search_ms)})")
        print(f"training: {res['train_s_per_batch']:.3f} s per batch of {bs} "
              f"(loader {res['train_load_s_per_batch']:.3f}, step {res['train_step_s_per_batch']:.3f}); "
              f"{res['train_s_per_1000_samples']:.0f} s per 1000 samples")
        print(f"peak RSS {res['peak_rss_mb']:.0f} MB; {res['parameters']} parameters")
    return 0


if __name__ == "__main__":
    sys.exit(main())
