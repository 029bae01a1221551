"""Benchmark of the force-aware hand-pose optimisation (recon.force_opt).

    python benchmarks/bench_force_opt.py [--quick] [--data DIR] [--sequences N] [--seed S]

1. Speed: ms per frame for a 100-frame sequence, batched (all frames in one optimisation) and
   streaming (one frame at a time, warm-started), with keypoint and all-vertex pairs. The
   sequence is simulated (recon.sim) unless --data gives HOT-style data with GT.
2. Accuracy: the metric table (MPJPE, PD, CIoU before/after; tactile, fixed-M, off) on
   simulated sequences of mixed rigid and deformable objects (generated into a temporary
   directory, never into the repository), or on --data.

Targets (issue 17): <= 10 ms/frame batched and <= 30 ms/frame streaming (keypoint pairs) on a
2-core CPU (issue 9: <= 35 and <= 100); keypoint pairs are timed on both backends (numpy, the
default, and torch; ``--backend B`` for one), vertex pairs on torch (their only path);
``--stream-iterations N`` times the streaming path with N iterations per frame; ``--speed-only``
skips the vertices and the accuracy table;
relative improvement at least the paper's (MPJPE -17 %, PD -32 %, CIoU +35 %) in tactile mode.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

CATEGORIES = ("bottle", "sponge", "box", "toy", "sphere", "plasticine")


def simulate_dataset(n: int, frames: int, seed: int):
    """n in-memory GT sequences (mixed categories) from the simulator."""
    from drivers.glove_layout import default_layout
    from recon import hand as H
    from recon.eval_refine import GTSequence
    from recon.sim.grasp import HandRig
    from recon.sim.objects import make_object
    from recon.sim.simulate import simulate_sequence

    lay = default_layout()
    rng = np.random.default_rng(seed)
    rig = HandRig(H.load())
    seqs = []
    for k in range(n):
        cat = CATEGORIES[k % len(CATEGORIES)]
        obj = make_object(cat, rng, k)
        _, fr = simulate_sequence(obj, rig, rng, frames)
        seqs.append(GTSequence(
            f"{cat}{k:03d}", Path("."), 1.0, np.zeros(3), np.stack([f.pose for f in fr]),
            np.stack([f.trans for f in fr]), lay.scatter(np.stack([f.force for f in fr])),
            [f.obj_vertices for f in fr], np.asarray(obj.faces),
            np.stack([f.hand_vertices for f in fr])))
    return seqs


def bench_speed(seq, hand, noise_mm: float, quick: bool, stream_iterations=None,
                backends=("numpy", "torch"), vertices: bool = True) -> None:
    from dataclasses import replace

    from recon.eval_refine import perturb
    from recon.force_opt import ForceOptConfig, ObjectBatch, StreamingRefiner, refine, warm_up

    pose, trans, _ = perturb([seq], hand, noise_mm, seed=123)
    pose, trans = pose[0], trans[0]
    T = seq.frames
    # warm-up: the torch path's first Adam construction imports torch._dynamo (~2 s, once per
    # process); the first refinement of a process pays its own imports
    warm_up()
    refine(hand, pose[:2], trans[:2], ObjectBatch(seq.obj_vertices[:2], seq.faces), seq.forces[:2],
           ForceOptConfig(iterations=2))
    print(f"speed: {T}-frame sequence, {len(seq.obj_vertices[0])} object vertices, "
          f"{hand.n_vertices} hand vertices, 100 iterations")
    runs = [("keypoints", b) for b in backends] + [("vertices", "torch")] * vertices
    for pairs, backend in runs:
        cfg = ForceOptConfig(pairs=pairs, backend=backend)
        if stream_iterations:
            cfg = replace(cfg, stream_iterations=stream_iterations)
        t = time.perf_counter()
        res = refine(hand, pose, trans, ObjectBatch(seq.obj_vertices, seq.faces), seq.forces, cfg)
        batched = 1000 * (time.perf_counter() - t) / T
        n_stream = 10 if quick else (30 if pairs == "vertices" else T)
        s = StreamingRefiner(hand, cfg)
        t = time.perf_counter()
        for i in range(n_stream):
            s.step(pose[i], trans[i], seq.obj_vertices[i], seq.faces, seq.forces[i])
        stream = 1000 * (time.perf_counter() - t) / n_stream
        print(f"  pairs={pairs:9s} {backend:5s}  batched {batched:7.1f} ms/frame   streaming "
              f"{stream:7.1f} ms/frame ({n_stream} frames)   mean pairs/frame "
              f"{res.diagnostics['pairs'].mean():.0f}")


def bench_accuracy(seqs, hand, noise_mm: float, seed: int, ablation: bool) -> None:
    from dataclasses import replace

    from recon.eval_refine import ABLATION_VARIANTS, PAPER_ABLATION, Evaluator
    from recon.force_opt import ForceOptConfig

    ev = Evaluator(seqs, hand, noise_mm, seed)
    frames = sum(s.frames for s in seqs)
    cats = sorted({s.name.split("-")[0].rstrip("0123456789") for s in seqs})
    print(f"accuracy: {len(seqs)} sequences ({', '.join(cats)}), "
          f"{frames} frames, start noise {noise_mm} mm (alpha {ev.alpha:.3f}), seed {seed}")
    variants = dict(ABLATION_VARIANTS) if ablation else {"full": {}, "fixed-M": {"mode": "fixed"}}
    variants["spec R only"] = {"force_reach_m": 0.0}          # no force reach beyond R = 5 mm
    variants["+ temporal"] = {"temporal_weight": 1.0}         # the optional smoothness term
    base = ForceOptConfig()
    print(f"  {'config':13s} {'MPJPE':>6s} {'PD':>6s} {'CIoU':>6s}   {'dMPJPE':>7s} {'dPD':>6s} "
          f"{'dCIoU':>6s}  | paper {'MPJPE':>5s} {'PD':>5s} {'CIoU':>5s} | ms/frame")
    b = None
    for name, kw in [("net only", None)] + list(variants.items()):
        if kw is None:
            r = ev.run(replace(base, mode="off"))
            d = b = r.before
        else:
            r = ev.run(replace(base, **kw))
            d = r.after
        p = PAPER_ABLATION.get(name, (float("nan"),) * 3)
        rel = [100 * (d[k] - b[k]) / b[k] for k in ("mpjpe_mm", "pd_mm", "ciou_pct")]
        print(f"  {name:13s} {d['mpjpe_mm']:6.2f} {d['pd_mm']:6.2f} {d['ciou_pct']:6.1f}   "
              f"{rel[0]:+6.0f}% {rel[1]:+5.0f}% {rel[2]:+5.0f}%  | paper {p[0]:5.1f} {p[1]:5.1f} "
              f"{p[2]:5.1f} | {r.ms_per_frame:6.1f}")
    print("  paper relative (HOT): full MPJPE -17%, PD -32%, CIoU +35%; fixed-M -5%, -21%, +23%")


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--data", help="HOT-style data with GT instead of simulating")
    ap.add_argument("--speed-data", help="HOT-style sequence for the speed figures (default: "
                                         "simulate a 100-frame one)")
    ap.add_argument("--sequences", type=int, default=None)
    ap.add_argument("--frames", type=int, default=None)
    ap.add_argument("--seed", type=int, default=2024, help="simulation + noise seed")
    ap.add_argument("--noise-mm", type=float, default=13.6)
    ap.add_argument("--ablation", action="store_true", help="all ablation variants")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--stream-iterations", type=int, default=None,
                    help="iterations per streaming frame (default: the config's)")
    ap.add_argument("--backend", choices=("numpy", "torch"), default=None,
                    help="time the keypoint pairs on this backend only (default: both)")
    ap.add_argument("--speed-only", action="store_true",
                    help="the speed figures only (keypoint pairs; no vertices, no accuracy)")
    a = ap.parse_args(argv)
    import torch

    torch.set_num_threads(a.threads)
    from recon.force_hand import HotHandForward

    hand = HotHandForward.load()
    t0 = time.perf_counter()
    if a.speed_only:
        seqs = None
    elif a.data:
        from recon.eval_refine import load_gt_dataset

        seqs = load_gt_dataset(a.data, a.sequences, a.frames)
    else:
        n = a.sequences or (3 if a.quick else 24)
        frames = a.frames or (20 if a.quick else 40)
        seqs = simulate_dataset(n, frames, a.seed)
        print(f"simulated {n} x {frames} frames in {time.perf_counter() - t0:.0f} s")
    if a.speed_data:
        from recon.eval_refine import load_gt_dataset

        speed_seq = load_gt_dataset(a.speed_data, 1)[0]
    else:
        speed_seq = simulate_dataset(1, 30 if a.quick else 100, a.seed + 1)[0]
    from recon.eval_refine import detect_convention

    hand = hand.with_convention(detect_convention((seqs or [speed_seq])[0], hand))
    bench_speed(speed_seq, hand, a.noise_mm, a.quick, a.stream_iterations,
                (a.backend,) if a.backend else ("numpy", "torch"), not a.speed_only)
    if not a.speed_only:
        bench_accuracy(seqs, hand, a.noise_mm, a.seed, a.ablation)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
