"""capture eval reconstruct: the whole reconstruction pipeline, end to end, against ground truth
(issue 18). Registered by ``capture.commands.eval``."""
from __future__ import annotations

import argparse

from capture.args import add_threads_argument, integer, missing_dir
from capture.commands.reconstruct import add_pipeline_arguments, pipeline_settings


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "reconstruct", help="evaluate the whole reconstruction pipeline (network + refinement)",
        description="Imports each sequence of --data (HOT layout with ground truth: simulator "
                    "output, real HOT directories) as a session, reconstructs it as 'capture "
                    "reconstruct' does with --refine tactile and fixed, then scores object IoU, "
                    "CD and hand MPJPE, PD, CIoU for the network alone and after each refinement, "
                    "per category (and per sequence with --per-sequence), and ms per frame for "
                    "each stage.")
    p.add_argument("--data", required=True, metavar="DIR", help="HOT-layout data with ground truth")
    p.add_argument("--split", default="test", help="split list to evaluate (default test; 'all': every sequence)")
    p.add_argument("--model", metavar="PATH", help="tracking-net checkpoint (default: the shipped one)")
    p.add_argument("--max-sequences", type=integer(min=1), metavar="N",
                   help="only the first N sequences")
    p.add_argument("--max-frames", type=integer(min=1), metavar="N", help="frames per sequence")
    p.add_argument("--chunk", type=integer(min=1),
                   help="frames refined per batch (default: ReconstructConfig's)")
    add_pipeline_arguments(p)
    add_threads_argument(p)
    p.add_argument("--iou-samples", type=integer(min=100_000), default=100_000, metavar="N",
                   help="points sampled for each object IoU (default and minimum 100000)")
    p.add_argument("--per-sequence", action="store_true",
                   help="also print each sequence's table (the JSON always has per_sequence)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true",
                   help='one JSON object: {"net", "tactile", "fixed", "ms_per_frame", "frames", '
                        '"per_category", "per_sequence", ...}')
    return p


def run(args) -> int:
    import sys

    from tqdm import tqdm

    from capture import jsonout
    from capture.cli import CommandError
    from drivers.errors import HotFormatError, first_line
    from recon.reconstruct import ReconstructConfig, load_model
    from recon.reconstruct.evaluate import STAGES, evaluate

    if missing_dir(args.data):
        raise CommandError(f"--data {missing_dir(args.data)}")
    cfg = ReconstructConfig(model=args.model, threads=args.threads, **pipeline_settings(args),
                            **({} if args.chunk is None else {"chunk": args.chunk}))
    try:
        model = load_model(cfg.model, cfg)
    except (FileNotFoundError, ValueError, OSError) as e:
        raise CommandError(first_line(e)) from None
    bar = tqdm(unit="frame", desc="eval reconstruct", disable=True if args.quiet else None,
               file=sys.stderr)

    def prog(name, mode, done, total):
        if bar.total != total:
            bar.total = total
        bar.set_postfix_str(f"{name[:28]} {mode}", refresh=False)
        bar.update(done - bar.n)
    try:
        res = evaluate(args.data, cfg, None if args.split == "all" else args.split,
                       args.max_sequences, args.max_frames, args.iou_samples, model=model,
                       progress=prog)
    except (HotFormatError, RuntimeError, ValueError) as e:
        raise CommandError(first_line(e)) from None
    finally:
        bar.close()
    if args.json:
        print(jsonout.dumps(res))
        return 0
    print(f"{res['frames']} frames, {len(res['sequences'])} sequences")
    head = (f"{'stage':8} {'IoU %':>7} {'CD mm':>7} {'obj@c mm':>8} {'MPJPE mm':>9} {'PD mm':>7} "
            f"{'CIoU %':>7}")
    blocks = [("all", {s: res[s] for s in STAGES})] + list(res["per_category"].items())
    if args.per_sequence:
        blocks += list(res["per_sequence"].items())
    for title, block in blocks:
        print(f"\n[{title}]\n{head}")
        for s in STAGES:
            r = block[s]
            print(f"{s:8} {r['iou_pct']:7.1f} {r['cd_mm']:7.1f} {r['contact_sdf_mm']:8.1f} "
                  f"{r['mpjpe_mm']:9.1f} {r['pd_mm']:7.2f} {r['ciou_pct']:7.1f}")
    base = res["net"]
    for s in ("tactile", "fixed"):
        d = {k: 100 * (base[k] - res[s][k]) / base[k] if base[k] else float("nan")
             for k in ("mpjpe_mm", "pd_mm")}
        ci = res[s]["ciou_pct"] - base["ciou_pct"]
        print(f"{s}: MPJPE {d['mpjpe_mm']:+.1f} %, PD {d['pd_mm']:+.1f} % lower; CIoU {ci:+.1f} points")
    print("obj@c: the network's object's signed distance where the true hand touches it "
          "(median, mm; < 0: it reaches past the true contact, so the refinement pushes the hand "
          "off the true surface)")
    print("ms per frame: " + ", ".join(f"{k} {v:.1f}" for k, v in res["ms_per_frame"].items()))
    return 0
