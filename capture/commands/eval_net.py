"""capture eval net: evaluate the tracking network (issue 16; docs/network.md). Registered by
``capture.commands.eval``."""
from __future__ import annotations

import argparse
import math
import sys

from capture import jsonout
from capture.args import add_threads_argument, add_turns_argument, missing_dir
from drivers.errors import first_line
from recon.net.orientation import ORIENTATION_MODES

DESCRIPTION = """\
Track every sequence of a HOT-layout directory (simulator output or real HOT data, e.g.
../shared/hot_sample) with the tracking net and score it against the ground truth: object IoU
(%) and Chamfer distance (mm), hand MPJPE (mm, the IK hand), PD (mm) and CIoU (%), per
category and overall, and ms per frame. The input is the depth cloud converted from HOT's
normalised frame to metres and the glove's calibrated forces; nothing of the ground truth.

--split picks the sequences from ROOT/*/<split>.lst (default test; 'all' = every sequence;
a root without .lst files is evaluated whole). --ablation also runs the net with parts
switched off at inference (w/o flow, w/o fusion, w/o tactile input, no glove: contact from
the classifier), side by side with the paper's ablation; these are inference-time ablations of
the one trained net, not retrained variants (w/o contact constraint needs retraining with
lambda_C = 0 and is listed as not measured). --error-model computes the net's pose error model
on the split and writes it into the checkpoint (--model) as its L_o prior.

examples:
  capture eval net --data TEST_DIR --split all --json
  capture eval net --data ../shared/hot_sample --split all
  capture eval net --data VAL_DIR --split all --ablation --max-frames 10
  capture eval net --data VAL_DIR --split all --model runs/cpu/last.safetensors --error-model
"""

ABLATION_VARIANTS = (
    ("full", (), True),
    ("w/o flow", ("flow",), True),
    ("w/o fusion", ("fusion",), True),
    ("w/o tactile input", ("tactile",), True),
    ("no glove (contact from classifier)", (), False),
)
"""(name, parts switched off at inference, glove forces given)."""

PAPER_ABLATION = {
    "full": {"iou_pct": 80.5, "cd_mm": 10.9, "mpjpe_mm": 13.6, "source": "Tab. corr_abl, HOT"},
    "w/o flow": {"iou_pct": 64.7, "cd_mm": 20.2, "mpjpe_mm": 16.3, "source": "Tab. corr_abl, HOT"},
    "w/o tactile input": {"iou_pct": 81.0, "cd_mm": 10.9, "source": "Tab. tactile fusion, HOT"},
    "w/o contact constraint": {"iou_pct": 75.9, "cd_mm": 12.8, "ciou_pct": 25.3, "mpjpe_mm": 12.0,
                               "source": "Tab. abl_contact"},
    "no glove (contact from classifier)": {"iou_pct": 78.3, "cd_mm": 12.1, "ciou_pct": 27.6,
                                           "mpjpe_mm": 12.1, "source": "Tab. abl_contact"},
}
"""The paper's numbers for the same variants (vitam-d-paper.tex)."""


def add_parser(sub) -> argparse.ArgumentParser:
    from capture.args import integer
    p = sub.add_parser("net", help="evaluate the tracking network (IoU, CD, MPJPE, PD, CIoU)",
                       description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, help="HOT-layout root (simulated or real)")
    p.add_argument("--model", default=None, help="checkpoint (default: the shipped one)")
    p.add_argument("--split", default="test", choices=("train", "val", "test", "all"),
                   help="sequences from ROOT/*/<split>.lst (default test; all = every one)")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.add_argument("--per-sequence", action="store_true",
                   help="also print each sequence's row (the JSON always has per_sequence)")
    p.add_argument("--ablation", action="store_true", help="also the inference-time ablations")
    p.add_argument("--error-model", action="store_true",
                   help="compute the pose error model on the split and store it in --model")
    p.add_argument("--max-sequences", type=integer(min=1), default=None, metavar="N",
                   help="only the first N sequences")
    p.add_argument("--max-frames", type=integer(min=1), default=None,
                   help="frames per sequence (default all)")
    p.add_argument("--orientation", choices=ORIENTATION_MODES, default="auto",
                   help="which axis is up: fixed = +z; search = the net picks each sequence's "
                        "up axis on its first frame; auto (default) = fixed for sequences that "
                        "carry their extrinsics (simulator output), search for the others")
    p.add_argument("--unknown-up", type=integer(min=0), default=None, metavar="SEED",
                   help="turn each sequence so that a random axis is up (seeded) and withhold "
                        "its extrinsics: the accuracy when the vertical is unknown")
    add_turns_argument(p)
    add_threads_argument(p, "torch threads")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def _paths(data, split, max_sequences):
    from pathlib import Path

    from recon.net.data import split_sequences
    has_lists = any(Path(data).glob("*/*.lst"))
    use = None if split == "all" or not has_lists else split
    return use, split_sequences(data, use)[:max_sequences]


def _fmt(v, nd=1):
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.{nd}f}"


def run(args) -> int:
    from pathlib import Path

    from capture.cli import CommandError
    if missing_dir(args.data):
        raise CommandError(f"--data {missing_dir(args.data)}")
    if args.model is not None and not Path(args.model).is_file():
        raise CommandError(f"--model {args.model}: " + ("a directory, not a checkpoint file"
                                                        if Path(args.model).is_dir() else "no such file"))
    if args.error_model and args.model is None:
        raise CommandError("--error-model writes into the checkpoint: give it with --model")
    import torch
    if args.threads:
        torch.set_num_threads(args.threads)
    from drivers.errors import HotFormatError
    from drivers.hot import HotSequence
    from recon.net.checkpoint import load_checkpoint, save_checkpoint
    from recon.net.evaluate import evaluate
    from recon.net.tracker import SHIPPED, Tracker

    split, paths = _paths(args.data, args.split, args.max_sequences)
    if not paths:
        raise CommandError(f"{args.data}: no sequences in split {args.split!r}")
    model = args.model or str(SHIPPED)
    try:
        net, meta, extra = load_checkpoint(model)
    except FileNotFoundError:
        raise CommandError(f"no tracking-net checkpoint at {model}") from None
    except (ValueError, OSError) as e:
        msg = first_line(e)
        raise CommandError(msg if model in msg else f"{model}: {msg}") from None
    from tqdm import tqdm
    per_seq = [min(len(HotSequence(p)), args.max_frames or 10 ** 9) for p in paths]
    variants = ABLATION_VARIANTS if args.ablation else ABLATION_VARIANTS[:1]
    total = sum(per_seq) * len(variants) + (sum(per_seq) if args.error_model else 0)
    bar = tqdm(total=total, unit="frame", disable=args.quiet, file=sys.stderr, desc="eval net")

    def progress(name, t, n):
        bar.update(1)
        bar.set_postfix_str(name)
    results = {}
    try:
        for name, ablate, with_forces in variants:
            bar.set_description(f"eval net: {name}")
            tr = Tracker(net, ablate=ablate, turns=args.turns)
            results[name] = evaluate(args.data, tr, split, max_sequences=args.max_sequences,
                                     max_frames=args.max_frames, progress=progress,
                                     forces=with_forces, orientation=args.orientation,
                                     turn_seed=args.unknown_up)
        em = None
        if args.error_model:
            from recon.net.error_model import error_model
            bar.set_description("eval net: error model")
            em = error_model(net, args.data, split, max_sequences=args.max_sequences,
                             max_frames=args.max_frames, progress=progress,
                             orientation=args.orientation)
    except HotFormatError as e:
        raise CommandError(str(e)) from None
    finally:
        bar.close()
    if em is not None:
        meta = dict(meta, error_model=em, error_model_epoch=meta.get("epoch"))
        save_checkpoint(model, net, meta, extra=extra)
    out = dict(results["full"])
    out["split"] = args.split
    out["model"] = model
    out["orientation"] = args.orientation
    out["turns"] = args.turns
    out["unknown_up_seed"] = args.unknown_up
    if args.ablation:
        out["ablation"] = {"kind": "inference-time (one trained net, parts switched off)",
                           "variants": {k: {m: v[m] for m in ("iou_pct", "cd_mm", "mpjpe_mm",
                                                              "pd_mm", "ciou_pct",
                                                              "contact_sdf_mm", "frames")}
                                        for k, v in results.items()},
                           "not_measured": {"w/o contact constraint": "needs retraining with "
                                                                      "lambda_C = 0"},
                           "paper": PAPER_ABLATION}
    if em is not None:
        out["error_model"] = em
    if args.json:
        print(jsonout.dumps(out, indent=1))
        return 0
    print(f"{out['frames']} frames ({args.split}), {out['ms_per_frame']:.1f} ms per frame, "
          f"{out['empty_meshes']} empty meshes")
    rows = list(out["per_category"].items())
    if args.per_sequence:
        rows += list(out["per_sequence"].items())
    rows.append(("all", out))
    w = max(12, *(len(c) for c, _ in rows))
    print(f"{'category':{w}s} {'IoU %':>7s} {'CD mm':>7s} {'MPJPE':>7s} {'PD mm':>7s} {'CIoU %':>7s} "
          f"{'obj@c mm':>8s} frames")
    for c, r in rows:
        print(f"{c:{w}s} {_fmt(r['iou_pct']):>7s} {_fmt(r['cd_mm']):>7s} {_fmt(r['mpjpe_mm']):>7s} "
              f"{_fmt(r['pd_mm']):>7s} {_fmt(r['ciou_pct']):>7s} {_fmt(r['contact_sdf_mm']):>8s} "
              f"{r['frames']}")
    print("obj@c: the predicted object's signed distance where the true hand touches it (median, "
          "mm; < 0: it reaches past the true contact)")
    ups = out["up_axes"]
    if args.orientation != "fixed":
        line = (f"up axis: {sum(u != '+z' for _, u in ups)} of {len(ups)} sequences read with "
                f"another axis than +z up")
        if args.unknown_up is not None:       # every sequence's own up is then known
            line += f"; {sum(t == u for t, u in ups)} of {len(ups)} as the data's own up"
        print(line)
    if args.ablation:
        print("\nablation (inference-time)      ours: IoU / CD / MPJPE / CIoU      paper (HOT): IoU / CD / MPJPE / CIoU")
        names = [n for n, _, _ in variants] + ["w/o contact constraint"]
        for n in names:
            r = results.get(n)
            p = PAPER_ABLATION.get(n, {})
            ours = ("not measured (needs retraining)" if r is None else
                    " / ".join(_fmt(r[k]) for k in ("iou_pct", "cd_mm", "mpjpe_mm", "ciou_pct")))
            paper = " / ".join(_fmt(p.get(k)) for k in ("iou_pct", "cd_mm", "mpjpe_mm", "ciou_pct"))
            print(f"  {n:36s} {ours:34s} {paper}")
    if em is not None:
        print(f"error model ({em['frames']} frames) written to {model}: MPJPE {em['mpjpe_mm']:.1f} mm, "
              f"sigma trans {1e3 * em['sigma_trans_m']:.1f} mm, global {em['sigma_global_rad']:.3f} rad, "
              f"fingers (twist, flexion, abduction) {', '.join(f'{x:.3f}' for x in em['sigma_finger_rad'])} rad")
    return 0
