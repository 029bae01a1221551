"""capture eval: evaluate the force-aware hand-pose optimisation on HOT-style data with GT.

  capture eval refine --data DIR [--noise-mm 13.6] [--mode tactile|fixed|off]
                      [--pairs keypoints|vertices] [--seed S] [--noise-model pose|joints]
                      [--prior net|paper] [--noise-corr RHO] [--streaming] [--json] [--quiet]
  capture eval ablation --data DIR      the paper's ablation table next to the paper's figures
"""
from __future__ import annotations

import argparse

from capture.args import integer, number
from drivers.errors import first_line

NAME = "eval"
HELP = "evaluate the force-aware hand-pose optimisation (refine, ablation)"
DESCRIPTION = """\
Evaluate the force-aware hand-pose optimisation on HOT-style data with ground truth (e.g. from
'capture simulate'). The start is the GT hand pose perturbed by a seeded noise model whose mean
MPJPE is --noise-mm (the paper's net-only error on HOT: 13.6 mm); the refined poses are scored
with MPJPE, PD and CIoU (docs/force-optimisation.md)."""

def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", required=True, metavar="DIR",
                   help="HOT-style dataset root or one DepthNNN sequence directory, with GT")
    p.add_argument("--noise-mm", type=number(min=0, max=1000, unit="mm"), default=13.6,
                   help="mean MPJPE of the perturbed start (default 13.6)")
    p.add_argument("--seed", type=integer(min=0), default=0, help="noise seed (default 0)")
    p.add_argument("--noise-model", default="pose",
                   help="pose (parameter noise, default) | joints (per-joint voting noise, "
                        "then IK, as the paper's net pipeline)")
    p.add_argument("--noise-corr", type=number(min=0, max=1, max_open=True), default=0.0, metavar="RHO",
                   help="frame-to-frame correlation of the start noise, 0 <= RHO < 1 "
                        "(default 0: independent frames)")
    p.add_argument("--prior", default=None,
                   help="L_o's metric: net (the visual net's error model, default) | paper "
                        "(||theta* - theta||^2 in radians)")
    p.add_argument("--iterations", type=integer(min=0, max=1_000_000), default=None,
                   help="Adam iterations per frame (default: the config's 100)")
    p.add_argument("--max-sequences", type=integer(min=1), default=None, metavar="N",
                   help="use only the first N sequences")
    p.add_argument("--max-frames", type=integer(min=1), default=None, metavar="N",
                   help="use only the first N frames of each sequence")
    p.add_argument("--threads", type=integer(min=1, max=1024), default=None, help="torch threads")
    p.add_argument("--json", action="store_true", help="emit one JSON object")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="eval_command", metavar="WHAT")
    r = sub.add_parser("refine", help="MPJPE, PD, CIoU before/after the optimisation",
                       description="Perturb the GT hand pose, refine, report before/after.")
    _common(r)
    r.add_argument("--mode", default="tactile",
                   help="tactile (glove forces, default) | fixed (M_j = 0.5 near the object) | "
                        "off (no optimisation)")
    r.add_argument("--pairs", default="keypoints",
                   help="keypoints (22 region keypoints, default) | vertices (all hand vertices)")
    r.add_argument("--streaming", action="store_true",
                   help="refine frame by frame, warm-started (the near-live path) instead of "
                        "batched per sequence")
    a = sub.add_parser("ablation", help="the paper's ablation table on this data",
                       description="full, w/o B, w/o E, w/o L_r, w/o L_o, fixed-M, all vertices, "
                                   "side by side with the paper's figures.")
    _common(a)


def _config(args):
    from recon.force_opt import ForceOptConfig

    kw = {}
    if getattr(args, "mode", None) is not None:
        kw["mode"] = args.mode
    if getattr(args, "pairs", None) is not None:
        kw["pairs"] = args.pairs
    if args.iterations is not None:
        kw["iterations"] = args.iterations
    if args.prior is not None:
        kw["prior"] = args.prior
    if args.threads:
        kw["threads"] = args.threads
    return ForceOptConfig(**kw)


def _check(args) -> None:
    from pathlib import Path

    from capture.cli import CommandError
    # the choices live with the optimiser (imported here: it pulls in torch, which `capture
    # --help` should not pay for)
    from recon.eval_refine import NOISE_MODELS
    from recon.force_opt import MODES, PAIRS, PRIORS

    if getattr(args, "mode", "tactile") not in MODES:
        raise CommandError(f"--mode must be one of {', '.join(MODES)}, got {args.mode!r}", 2)
    if getattr(args, "pairs", "keypoints") not in PAIRS:
        raise CommandError(f"--pairs must be one of {', '.join(PAIRS)}, got {args.pairs!r}", 2)
    if args.noise_model not in NOISE_MODELS:
        raise CommandError(f"--noise-model must be {' or '.join(NOISE_MODELS)}, got "
                           f"{args.noise_model!r}", 2)
    if args.prior is not None and args.prior not in PRIORS:
        raise CommandError(f"--prior must be {' or '.join(PRIORS)}, got {args.prior!r}", 2)
    if not Path(args.data).is_dir():
        raise CommandError(f"--data {args.data}: no such directory")


def _fmt(v: float) -> str:
    return "   nan" if v != v else f"{v:6.1f}"


def run(args) -> int:
    import json

    from capture.cli import CommandError

    if args.eval_command not in ("refine", "ablation"):
        raise CommandError("say what to evaluate: 'capture eval refine' or 'capture eval ablation'", 2)
    _check(args)
    from drivers.hot import HotFormatError
    from recon import eval_refine as ev

    cfg = _config(args)
    bar = _Progress(args.eval_command, disable=args.quiet)
    try:
        if args.eval_command == "refine":
            rep = ev.evaluate(args.data, cfg, args.noise_mm, args.seed,
                              max_sequences=args.max_sequences, max_frames=args.max_frames,
                              noise_model=args.noise_model, progress=bar,
                              noise_corr=args.noise_corr, streaming=args.streaming)
        else:
            reps = ev.ablation(args.data, cfg, args.noise_mm, args.seed,
                               max_sequences=args.max_sequences, max_frames=args.max_frames,
                               noise_model=args.noise_model, progress=bar,
                               noise_corr=args.noise_corr)
    except HotFormatError as e:
        raise CommandError(first_line(e)) from None
    finally:
        bar.close()

    if args.eval_command == "refine":
        if args.json:
            print(json.dumps(rep.to_dict()))
            return 0
        print(f"{rep.sequences} sequences, {rep.frames} frames; mode {rep.mode}, pairs "
              f"{rep.pairs}; start noise {rep.noise_mm:.1f} mm (seed {rep.seed})")
        print(f"{'':8s} {'MPJPE mm':>9s} {'PD mm':>7s} {'CIoU %':>7s}")
        for k in ("before", "after"):
            d = getattr(rep, k)
            print(f"{k:8s} {_fmt(d['mpjpe_mm']):>9s} {_fmt(d['pd_mm']):>7s} "
                  f"{_fmt(d['ciou_pct']):>7s}")
        b, a = rep.before, rep.after
        print(f"{'change':8s} {_rel(b['mpjpe_mm'], a['mpjpe_mm']):>9s} "
              f"{_rel(b['pd_mm'], a['pd_mm']):>7s} {_rel(b['ciou_pct'], a['ciou_pct']):>7s}")
        how = "streaming, frame by frame" if args.streaming else "batched over each sequence"
        print(f"{rep.ms_per_frame:.1f} ms per frame ({how})")
        return 0

    if args.json:
        out = {name: r.to_dict() for name, r in reps.items()}
        out["paper"] = {k: dict(zip(("mpjpe_mm", "pd_mm", "ciou_pct"), v))
                        for k, v in ev.PAPER_ABLATION.items()}
        print(json.dumps(out))
        return 0
    first = next(iter(reps.values()))
    print(f"{first.sequences} sequences, {first.frames} frames; start noise "
          f"{first.noise_mm:.1f} mm (seed {first.seed})")
    print(f"{'config':14s} {'MPJPE':>6s} {'PD':>6s} {'CIoU':>6s} | {'paper:':>6s} "
          f"{'MPJPE':>6s} {'PD':>6s} {'CIoU':>6s} | {'ms/frame':>8s}")
    rows = [("net only", first.before, None)] + [(n, r.after, r) for n, r in reps.items()]
    for name, d, r in rows:
        p = ev.PAPER_ABLATION.get(name, (float("nan"),) * 3)
        ms = f"{r.ms_per_frame:8.1f}" if r else f"{'':8s}"
        print(f"{name:14s} {_fmt(d['mpjpe_mm'])} {_fmt(d['pd_mm'])} {_fmt(d['ciou_pct'])} | "
              f"{'':6s} {_fmt(p[0])} {_fmt(p[1])} {_fmt(p[2])} | {ms}")
    return 0


class _Progress:
    """A tqdm bar on stderr (stdout stays clean for --json), in frames refined."""

    def __init__(self, desc: str, disable: bool) -> None:
        self.desc, self.disable, self.bar = desc, disable, None

    def total(self, frames: int) -> None:
        from tqdm import tqdm

        self.bar = tqdm(total=frames, unit="frame", desc=self.desc, disable=self.disable)

    def note(self, text: str) -> None:
        if self.bar is not None:
            self.bar.set_postfix_str(text)

    def update(self, frames: int) -> None:
        if self.bar is not None:
            self.bar.update(frames)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _rel(before: float, after: float) -> str:
    if not before or before != before or after != after:
        return "-"
    return f"{100.0 * (after - before) / abs(before):+.0f}%"
