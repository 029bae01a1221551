"""capture eval: evaluate the force-aware hand-pose optimisation on HOT-style data with GT.

  capture eval refine --data DIR [DIR ...] [--protocol realistic|oracle] [--prior net|paper|FILE]
                      [--object degraded|gt] [--forces raw|clean] [--noise-mm 13.6]
                      [--mode tactile|fixed|off] [--pairs keypoints|vertices] [--seed S]
                      [--noise-model pose|joints] [--noise-corr RHO] [--streaming] [--json]
  capture eval table --data DIR [DIR ...] --prior FILE   the realistic protocol's rows (tactile,
                      fixed-M with the same pairing and with the 3 mm rule, strict-paper) with
                      bootstrap 95 % intervals, per category
  capture eval prior --data VALDIR --out FILE   fit L_o's error model on a validation split
  capture eval ablation --data DIR      the paper's ablation table next to the paper's figures
"""
from __future__ import annotations

import argparse
from dataclasses import replace

from capture.args import add_threads_argument, integer, missing_dir, number
from drivers.errors import first_line

NAME = "eval"
HELP = "evaluate the refinement, the network and the whole pipeline (refine, ablation, table, prior, net, reconstruct)"
DESCRIPTION = """\
Evaluate the force-aware hand-pose optimisation on HOT-style data with ground truth (e.g. from
'capture simulate'). The realistic protocol (default) starts from a tracking-net-like error
model (AR(1), heavy-tailed, biased along the camera ray, worse on occluded and touching fingers)
whose mean MPJPE is --noise-mm, refines against a degraded object (the network's error level)
with the glove's raw counts read through the calibration, and scores MPJPE, PD and CIoU against
the true GT. --protocol oracle is the earlier, optimistic protocol (GT object, clean forces,
noise = prior). docs/force-optimisation.md."""

def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", required=True, metavar="DIR", nargs="+",
                   help="HOT-style dataset root(s) or DepthNNN sequence directories, with GT; "
                        "several roots (e.g. one per simulator seed) are pooled, root i with "
                        "noise seed --seed + i")
    p.add_argument("--protocol", default=None,
                   help="realistic (default) | oracle (GT object, clean forces, noise = prior; "
                        "the default when --noise-model is given)")
    p.add_argument("--object", default="degraded", dest="object_source",
                   help="realistic protocol: degraded (GT rest shape at the network's error, "
                        "default) | gt (the true mesh)")
    p.add_argument("--forces", default="raw",
                   help="realistic protocol: raw (force_raw through the calibration, default) | "
                        "clean (the recorded force arrays)")
    p.add_argument("--calibration", default=None, metavar="FILE",
                   help="glove calibration file for --forces raw (default: the glove default)")
    p.add_argument("--noise-mm", type=number(min=0, max=1000, unit="mm"), default=13.6,
                   help="mean MPJPE of the perturbed start (default 13.6)")
    p.add_argument("--seed", type=integer(min=0), default=0, help="noise seed (default 0)")
    p.add_argument("--noise-model", default=None,
                   help="oracle protocol: pose (parameter noise, default) | joints (per-joint "
                        "voting noise, then IK, as the paper's net pipeline)")
    p.add_argument("--noise-corr", type=number(min=0, max=1, max_open=True), default=None,
                   metavar="RHO",
                   help="frame-to-frame correlation of the start noise, 0 <= RHO < 1 "
                        "(default: 0.9 realistic, 0 oracle)")
    p.add_argument("--prior", default=None,
                   help="L_o: net (the config's built-in error model, default) | paper "
                        "(||theta* - theta||^2 in radians) | FILE (a fitted error model, "
                        "'capture eval prior', or a network checkpoint's)")
    p.add_argument("--iterations", type=integer(min=0, max=1_000_000), default=None,
                   help="Adam iterations per frame (default: the config's 100)")
    p.add_argument("--max-sequences", type=integer(min=1), default=None, metavar="N",
                   help="use only the first N sequences")
    p.add_argument("--max-frames", type=integer(min=1), default=None, metavar="N",
                   help="use only the first N frames of each sequence")
    add_threads_argument(p, "torch threads")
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
    t = sub.add_parser("table", help="the realistic protocol's rows with 95 %% intervals",
                       description="tactile, fixed-M (same pairing), fixed-M (3 mm rule), "
                                   "strict-paper tactile and fixed-M on the same start, object "
                                   "and forces; bootstrap 95 % intervals over the sequences of "
                                   "every --data root, overall and per category.")
    _common(t)
    t.add_argument("--bootstrap", type=integer(min=10, max=100_000), default=1000, metavar="N",
                   help="bootstrap resamples (default 1000)")
    f = sub.add_parser("prior", help="fit L_o's error model on a validation split",
                       description="Draw the realistic protocol's start on a validation split "
                                   "(not the evaluated data) and store the RMS errors of the "
                                   "start as a vitam-prior file for --prior FILE.")
    f.add_argument("--data", required=True, metavar="DIR", help="the validation split")
    f.add_argument("--out", required=True, metavar="FILE", help="the prior file to write (.json)")
    f.add_argument("--seed", type=integer(min=0), default=1702, help="start seed (default 1702)")
    f.add_argument("--noise-mm", type=number(min=0, max=1000, unit="mm"), default=13.6,
                   help="mean MPJPE of the start (default 13.6)")
    f.add_argument("--max-sequences", type=integer(min=1), default=None, metavar="N",
                   help="use only the first N sequences")
    f.add_argument("--max-frames", type=integer(min=1), default=None, metavar="N",
                   help="use only the first N frames of each sequence")
    # Evaluations of the other stages live in their own modules (each owns its options).
    from capture.commands import eval_net, eval_reconstruct
    eval_net.add_parser(sub)
    eval_reconstruct.add_parser(sub)


def _config(args):
    from recon.force_opt import ForceOptConfig

    kw = {}
    if getattr(args, "mode", None) is not None:
        kw["mode"] = args.mode
    if getattr(args, "pairs", None) is not None:
        kw["pairs"] = args.pairs
    if args.iterations is not None:
        kw["iterations"] = args.iterations
    if args.prior in ("net", "paper"):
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

    if args.protocol is None:
        args.protocol = "oracle" if args.noise_model is not None else "realistic"
    if args.protocol not in ("realistic", "oracle"):
        raise CommandError(f"--protocol must be realistic or oracle, got {args.protocol!r}", 2)
    if args.protocol == "realistic" and args.noise_model is not None:
        raise CommandError("--noise-model belongs to --protocol oracle", 2)
    if args.noise_model is None:
        args.noise_model = "pose"
    from recon.refine_protocol import FORCE_SOURCES, OBJECT_SOURCES
    if args.object_source not in OBJECT_SOURCES:
        raise CommandError(f"--object must be one of {', '.join(OBJECT_SOURCES)}, got "
                           f"{args.object_source!r}", 2)
    if args.forces not in FORCE_SOURCES:
        raise CommandError(f"--forces must be one of {', '.join(FORCE_SOURCES)}, got "
                           f"{args.forces!r}", 2)
    if args.protocol == "oracle" and len(args.data) > 1:
        raise CommandError("--protocol oracle takes one --data directory", 2)
    if getattr(args, "mode", "tactile") not in MODES:
        raise CommandError(f"--mode must be one of {', '.join(MODES)}, got {args.mode!r}", 2)
    if getattr(args, "pairs", "keypoints") not in PAIRS:
        raise CommandError(f"--pairs must be one of {', '.join(PAIRS)}, got {args.pairs!r}", 2)
    if args.noise_model not in NOISE_MODELS:
        raise CommandError(f"--noise-model must be {' or '.join(NOISE_MODELS)}, got "
                           f"{args.noise_model!r}", 2)
    if args.prior is not None and args.prior not in PRIORS and not Path(args.prior).is_file():
        if Path(args.prior).suffix or "/" in args.prior:
            raise CommandError(f"--prior {args.prior}: no such file", 2)
        raise CommandError(f"--prior must be {' or '.join(PRIORS)} or a prior FILE, got "
                           f"{args.prior!r}", 2)
    for d in args.data:
        if missing_dir(d):
            raise CommandError(f"--data {missing_dir(d)}")


def _prior_doc(args) -> dict | None:
    """The prior document of ``--prior FILE`` (None for net / paper / not given)."""
    from capture.cli import CommandError
    from recon.refine_prior import load_prior

    if args.prior is None or args.prior in ("net", "paper"):
        return None
    try:
        return load_prior(args.prior)
    except (ValueError, OSError) as e:
        raise CommandError(first_line(e)) from None


def _fit_prior(args) -> int:
    from capture.cli import CommandError
    from drivers.hot import HotFormatError
    from recon.refine_prior import save_prior
    from recon.refine_protocol import ProtocolConfig, fit_prior_on
    from recon.refine_start import StartModel

    from drivers.fileio import replace_refusal

    if missing_dir(args.data):
        raise CommandError(f"--data {missing_dir(args.data)}")
    why = replace_refusal(args.out)
    if why:
        raise CommandError(f"--out {why}")
    try:
        doc = fit_prior_on(args.data, protocol=ProtocolConfig(StartModel(
            target_mpjpe_mm=args.noise_mm)), seed=args.seed, max_sequences=args.max_sequences,
            max_frames=args.max_frames)
        save_prior(doc, args.out)
    except (HotFormatError, ValueError, OSError) as e:
        raise CommandError(first_line(e)) from None
    f = ", ".join(f"{v:.3f}" for v in doc["sigma_finger_rad"])
    print(f"prior from {doc['frames']} frames (start MPJPE {doc['mpjpe_mm']:.1f} mm): "
          f"translation {1000 * doc['sigma_trans_m']:.1f} mm, global {doc['sigma_global_rad']:.3f}"
          f" rad, fingers (twist, flexion, abduction) {f} rad -> {args.out}")
    return 0


def _run_realistic(args, cfg, prior) -> int:
    """refine / ablation / table under the realistic protocol (recon.refine_protocol)."""
    from capture import jsonout
    from capture.cli import CommandError
    from drivers.hot import HotFormatError
    from recon import eval_refine as ev
    from recon import refine_protocol as rp
    from recon.refine_start import StartModel

    start = StartModel(target_mpjpe_mm=args.noise_mm,
                       rho=0.9 if args.noise_corr is None else args.noise_corr)
    protocol = rp.ProtocolConfig(start, object_source=args.object_source, forces=args.forces)
    cal = None
    if args.calibration:
        from drivers.glove_convert import GloveCalibration
        try:
            cal = GloveCalibration.load(args.calibration)
        except Exception as e:   # any unreadable file is one line for the user
            raise CommandError(f"--calibration {args.calibration}: {first_line(e)}") from None
    if args.eval_command == "refine":
        rows = {"config": cfg}
    elif args.eval_command == "ablation":
        rows = {n: replace(cfg, **kw).validate() for n, kw in
                {**ev.ABLATION_VARIANTS, **rp.ADDITION_VARIANTS}.items()}
    else:
        rows = rp.protocol_rows(cfg)
    bar = _Progress(args.eval_command, disable=args.quiet)
    try:
        out = rp.run_protocol(args.data, rows, protocol, prior, args.seed,
                              max_sequences=args.max_sequences, max_frames=args.max_frames,
                              progress=bar, streaming=getattr(args, "streaming", False),
                              calibration=cal, n_boot=getattr(args, "bootstrap", 1000))
    except (HotFormatError, ValueError) as e:
        raise CommandError(first_line(e)) from None
    finally:
        bar.close()
    head = (f"realistic protocol: {len(args.data)} set(s), {out['frames']} frames; start "
            f"{args.noise_mm:.1f} mm (AR(1) rho {start.rho}, heavy-tailed, ray bias; seeds "
            f"{', '.join(str(s['seed']) for s in out['sets'])}); object {args.object_source}"
            + "".join(f" (IoU {s['object']['iou_pct']:.0f} %, CD {s['object']['cd_mm']:.1f} mm)"
                      for s in out["sets"][:1] if s["object"]) + f"; forces {args.forces}; "
            f"prior {'file ' + args.prior if prior is not None else cfg.prior + ' (built-in)'}")
    if args.eval_command == "refine":
        r = out["rows"]["config"]["all"]
        if args.json:
            print(jsonout.dumps({"before": r["before"], "after": r["after"],
                                 "ms_per_frame": out["rows"]["config"]["ms_per_frame"],
                                 "frames": out["frames"], "mode": cfg.mode, "pairs": cfg.pairs}))
            return 0
        print(head)
        print(f"{'':8s} {'MPJPE mm':>9s} {'PD mm':>7s} {'CIoU %':>7s}")
        for k in ("before", "after"):
            d = r[k]
            print(f"{k:8s} {_fmt(d['mpjpe_mm']):>9s} {_fmt(d['pd_mm']):>7s} "
                  f"{_fmt(d['ciou_pct']):>7s}")
        ch, ci = r["change_pct"], r["ci95_pct"]
        print("change   " + "  ".join(_ci(ch[k], ci[k], " %") for k in rp.METRICS)
              + "  (95 % interval)")
        how = "streaming, frame by frame" if args.streaming else "batched over each sequence"
        print(f"{out['rows']['config']['ms_per_frame']:.1f} ms per frame ({how})")
        return 0
    if args.json:
        if args.eval_command == "ablation":
            out["paper"] = {k: dict(zip(rp.METRICS, v)) for k, v in ev.PAPER_ABLATION.items()}
        print(jsonout.dumps(out))
        return 0
    print(head)
    if args.eval_command == "ablation":
        first = next(iter(out["rows"].values()))["all"]
        _print_ablation([("net only", first["before"], None)] + [
            (n, r["all"]["after"], r["ms_per_frame"]) for n, r in out["rows"].items()])
        return 0
    row0 = next(iter(out["rows"].values()))
    for g in [k for k, v in row0.items() if isinstance(v, dict) and "before" in v]:
        first = next(iter(out["rows"].values()))[g]
        b = first["before"]
        print(f"\n[{g}] {first['sequences']} sequences, {first['frames']} frames; start MPJPE "
              f"{b['mpjpe_mm']:.2f} mm, PD {b['pd_mm']:.2f} mm, CIoU {b['ciou_pct']:.1f} %")
        print(f"{'row':24s} {'MPJPE change [95 %]':>24s} {'PD change [95 %]':>24s} "
              f"{'CIoU change [95 %]':>24s}")
        for name, r in out["rows"].items():
            ch, ci = r[g]["change_pct"], r[g]["ci95_pct"]
            print(f"{name:24s} " + " ".join(f"{_ci(ch[k], ci[k]):>24s}" for k in rp.METRICS))
    return 0


def _ci(change: float, ci, unit: str = "") -> str:
    """'+x.x [lo, hi]', or '-' where the start is 0 (no relative change)."""
    import math

    if not math.isfinite(change):
        return "-"
    return f"{change:+.1f}{unit} [{ci[0]:+.1f}, {ci[1]:+.1f}]"


def _fmt(v: float) -> str:
    return "   nan" if v != v else f"{v:6.1f}"


def run(args) -> int:
    from capture import jsonout
    from capture.cli import CommandError

    if args.eval_command == "net":
        from capture.commands import eval_net
        return eval_net.run(args)
    if args.eval_command == "reconstruct":
        from capture.commands import eval_reconstruct
        return eval_reconstruct.run(args)
    if args.eval_command == "prior":
        return _fit_prior(args)
    if args.eval_command not in ("refine", "ablation", "table"):
        raise CommandError("say what to evaluate: 'capture eval refine', 'table', 'ablation', "
                           "'prior', 'net' or 'reconstruct'", 2)
    _check(args)
    from drivers.hot import HotFormatError
    from recon import eval_refine as ev

    cfg = _config(args)
    prior = _prior_doc(args)
    if args.protocol == "realistic":
        return _run_realistic(args, cfg, prior)
    if args.eval_command == "table":
        raise CommandError("'capture eval table' is the realistic protocol's report", 2)
    if prior is not None:
        from recon.refine_prior import prior_config
        cfg = replace(cfg, **prior_config(prior)).validate()
    corr = args.noise_corr or 0.0
    bar = _Progress(args.eval_command, disable=args.quiet)
    try:
        if args.eval_command == "refine":
            rep = ev.evaluate(args.data[0], cfg, args.noise_mm, args.seed,
                              max_sequences=args.max_sequences, max_frames=args.max_frames,
                              noise_model=args.noise_model, progress=bar,
                              noise_corr=corr, streaming=args.streaming)
        else:
            reps = ev.ablation(args.data[0], cfg, args.noise_mm, args.seed,
                               max_sequences=args.max_sequences, max_frames=args.max_frames,
                               noise_model=args.noise_model, progress=bar,
                               noise_corr=corr)
    except HotFormatError as e:
        raise CommandError(first_line(e)) from None
    finally:
        bar.close()

    if args.eval_command == "refine":
        if args.json:
            print(jsonout.dumps(rep.to_dict()))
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
        print(jsonout.dumps(out))
        return 0
    first = next(iter(reps.values()))
    print(f"{first.sequences} sequences, {first.frames} frames; start noise "
          f"{first.noise_mm:.1f} mm (seed {first.seed})")
    _print_ablation([("net only", first.before, None)] +
                    [(n, r.after, r.ms_per_frame) for n, r in reps.items()])
    return 0


def _print_ablation(lines: list) -> None:
    """The ablation table: (row name, metrics after, ms per frame or None) beside the paper's
    rows, the name column as wide as the longest name."""
    from recon import eval_refine as ev

    w = max(14, *(len(n) for n, _, _ in lines))
    print(f"{'config':{w}s} {'MPJPE':>6s} {'PD':>6s} {'CIoU':>6s} | {'paper:':>6s} "
          f"{'MPJPE':>6s} {'PD':>6s} {'CIoU':>6s} | {'ms/frame':>8s}")
    for name, d, ms in lines:
        p = ev.PAPER_ABLATION.get(name, (float("nan"),) * 3)
        m = f"{ms:8.1f}" if ms is not None else f"{'':8s}"
        print(f"{name:{w}s} {_fmt(d['mpjpe_mm'])} {_fmt(d['pd_mm'])} {_fmt(d['ciou_pct'])} | "
              f"{'':6s} {_fmt(p[0])} {_fmt(p[1])} {_fmt(p[2])} | {m}")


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
