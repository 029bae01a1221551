"""capture reconstruct: sessions in, hand and object out (S.recon.h5 beside each session)."""
from __future__ import annotations

import argparse

from capture.args import add_threads_argument, add_turns_argument, integer, number
from recon.net.orientation import ORIENTATION_MODES

NAME = "reconstruct"
HELP = "reconstruct hand and object from sessions (network + force-aware refinement) into S.recon.h5"
DESCRIPTION = """Runs the tracking network over each session's synchronised frames in order, then
refines each frame's hand against that frame's predicted object with the glove's forces
(--refine tactile), a fixed force (fixed) or not at all (off). Writes S.recon.h5 beside each
session (or in --out DIR); the recording is only read. Results are written as they go: after
an interruption --resume continues from the last complete frame; a finished session is left
alone unless --force. With --ray the sessions run on a Ray cluster (docs/cluster.md).
Format of the result: docs/reconstruction-format.md."""

CLI_REMEDY = {"replace": "use --force to replace it",
              "redo": "--force to redo",
              "redo_or_elsewhere": "--force to redo it with these, or --out another folder",
              "resume_or_restart": "--resume to continue or --force to start again",
              "restart": "--force to start again",
              "resume": "--resume continues"}
"""The pipeline's remedies (``recon.reconstruct.REMEDIES``) in the command's flags."""


def _frames(text: str) -> tuple:
    a, sep, b = text.partition(":")
    try:
        if not sep:
            raise ValueError
        start = int(a) if a.strip() else 0
        stop = int(b) if b.strip() else None
    except ValueError:
        raise argparse.ArgumentTypeError(f"--frames takes A:B (camera frames, B exclusive; "
                                         f"either may be empty), not {text!r}") from None
    if start < 0 or (stop is not None and stop < 0):
        raise argparse.ArgumentTypeError(f"--frames {text}: camera frames count from 0 (no "
                                         f"negative indices)")
    if stop is not None and stop <= start:
        raise argparse.ArgumentTypeError(f"--frames {text}: B must be greater than A (B is "
                                         f"exclusive)")
    return start, stop


def add_pipeline_arguments(p: argparse.ArgumentParser) -> None:
    """The pipeline options ``capture reconstruct`` and ``capture eval reconstruct`` share;
    ``pipeline_settings(args)`` turns them into ReconstructConfig fields."""
    p.add_argument("--no-cloud-fit", action="store_true",
                   help="skip the refinement's first step, the hand fitted to the depth cloud")
    p.add_argument("--orientation", choices=ORIENTATION_MODES, default="auto",
                   help="which axis the network reads as up: auto (default) = +z in a world "
                        "frame from extrinsics, else searched on the first frame; fixed = +z; "
                        "search = always searched")
    add_turns_argument(p)


def pipeline_settings(args) -> dict:
    """ReconstructConfig fields from ``add_pipeline_arguments``' options."""
    return {"cloud_fit": {"enabled": False} if args.no_cloud_fit else {},
            "orientation": args.orientation, "turns": args.turns}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("sessions", nargs="+", metavar="S.h5", help="session files")
    p.add_argument("--out", metavar="DIR", help="folder for the results (default: beside each session)")
    p.add_argument("--model", metavar="PATH", help="tracking-net checkpoint (default: the shipped one)")
    p.add_argument("--refine", choices=("tactile", "fixed", "off"), default="tactile",
                   help="force-aware refinement (default tactile; sessions without a glove run fixed)")
    add_pipeline_arguments(p)
    p.add_argument("--frames", type=_frames, metavar="A:B", help="only camera frames A..B-1")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--resume", action="store_true", help="continue partial results")
    g.add_argument("--force", action="store_true", help="replace existing results")
    p.add_argument("--ray", nargs="?", const="auto", metavar="ADDRESS",
                   help="run on a Ray cluster: 'auto' (default; $RAY_ADDRESS or the local "
                        "'ray start' cluster), HOST:PORT, ray://HOST:PORT, or 'local' (start one here)")
    p.add_argument("--workers", type=integer(min=1), help="Ray actors (default: cluster CPUs / --cpus-per-worker)")
    p.add_argument("--cpus-per-worker", type=integer(min=1), default=1, help="CPUs (torch threads) per Ray actor (default 1)")
    p.add_argument("--chunk", type=integer(min=1),
                   help="frames refined per batch, the unit written between flushes (default: "
                        "ReconstructConfig's, docs/reconstruction-format.md)")
    p.add_argument("--max-skew-ms", type=number(min=0, min_open=True), default=50.0,
                   help="camera-glove pairing tolerance (default 50 ms)")
    add_threads_argument(p, "torch threads in this process")
    p.add_argument("--json", action="store_true", help="print the summaries as one JSON list")
    p.add_argument("--quiet", action="store_true", help="no progress bars")


def run(args) -> int:
    import sys
    from pathlib import Path

    from tqdm import tqdm

    from capture import jsonout
    from capture.cli import CommandError
    from drivers.errors import first_line
    from recon.reconstruct import ReconstructConfig
    from recon.reconstruct import batch

    if args.out:
        o = Path(args.out)
        if o.exists() and not o.is_dir():
            raise CommandError(f"--out {o} is a file; it names a folder for the results")
    try:
        chunk = {} if args.chunk is None else {"chunk": args.chunk}
        cfg = ReconstructConfig(refine=args.refine, frames=args.frames, model=args.model,
                                max_skew_ms=args.max_skew_ms, threads=args.threads,
                                **pipeline_settings(args), **chunk)
    except ValueError as e:
        raise CommandError(first_line(e), 2) from None
    rows = []
    disable = True if args.json or args.quiet else None    # None: shown on a terminal only
    if args.ray is None:
        try:
            from recon.reconstruct import load_model
            model = load_model(cfg.model, cfg)
        except (FileNotFoundError, ValueError, OSError) as e:
            raise CommandError(first_line(e)) from None
        overall = tqdm(total=len(args.sessions), unit="session", desc="sessions", position=0,
                       disable=disable, file=sys.stderr)
        bars = {}

        def start(s):
            bars[s] = tqdm(total=None, unit="frame", desc=Path(s).name[:32], position=1,
                           leave=False, disable=disable, file=sys.stderr)

        def prog(s, done, total):
            b = bars.get(s)
            if b is not None:
                if b.total != total:
                    b.total = total
                b.n = done
                b.refresh()

        def done(summ):
            b = bars.pop(summ.session, None)
            if b is not None:
                b.close()
            overall.update(1)
            rows.append(summ)
        try:
            batch.run_local(args.sessions, args.out, cfg, resume=args.resume, force=args.force,
                            model=model, on_start=start, progress=prog, on_done=done)
        except KeyboardInterrupt:
            overall.close()
            raise CommandError("interrupted; the results written so far are kept "
                               "(--resume continues them)", 130) from None
        overall.close()
    else:
        if cfg.model is None:
            from recon.net.tracker import SHIPPED
            if not SHIPPED.is_file():
                raise CommandError(f"no trained tracking-net checkpoint is shipped yet ({SHIPPED}); "
                                   f"give one with --model PATH")
        else:
            # the header here (JSON only, no tensors): a foreign file is one line now, not a
            # dead actor on every worker later
            from recon.net.checkpoint import read_header
            try:
                read_header(cfg.model)
            except (ValueError, OSError) as e:
                raise CommandError(first_line(e)) from None
            cfg.model = str(Path(cfg.model).resolve())
        try:
            res = batch.connect_ray(args.ray, num_cpus=(args.workers or 2) * args.cpus_per_worker
                                    if args.ray == "local" else None)
        except ConnectionError as e:
            raise CommandError(first_line(e)) from None
        print(f"ray: {res.get('CPU', 0):g} CPUs", file=sys.stderr)
        overall = tqdm(total=len(args.sessions), unit="session", desc="sessions (ray)",
                       disable=disable, file=sys.stderr)

        def done(summ):
            overall.update(1)
            rows.append(summ)
        rows_sorted = batch.run_ray(args.sessions, args.out, cfg, resume=args.resume,
                                    force=args.force, workers=args.workers,
                                    cpus_per_worker=args.cpus_per_worker, on_done=done)
        overall.close()
        rows = rows_sorted
    if args.json:         # the reason as printed (the remedy in flags); the remedy's key too
        print(jsonout.dumps([dict(r.to_dict(), reason=r.advice(CLI_REMEDY)) for r in rows],
                            default=str))
    else:
        print_table(rows)
    for r in rows:        # the failures on stderr too, one line each, for scripts and logs
        if not r.ok:
            print(f"capture reconstruct: {Path(r.session).name}: {r.status}: {r.advice(CLI_REMEDY)}",
                  file=sys.stderr)
    return 0 if all(r.ok for r in rows) else 1


def print_table(rows) -> None:
    """session | frames | net ms | refine ms | up (the axis read as up) | status (reason below
    a failed one)."""
    from pathlib import Path

    def ms(v):
        return "-" if v != v else f"{v:.1f}"
    head = ("session", "frames", "net ms", "refine ms", "up", "status")
    body = [(Path(r.session).name, f"{r.frames}/{r.total}" if r.total else str(r.frames),
             ms(r.net_ms), ms(r.refine_ms), r.up_axis or "-", r.status) for r in rows]
    w = [max(len(x) for x in col) for col in zip(head, *body)] if body else [len(h) for h in head]
    print("  ".join(h.ljust(n) for h, n in zip(head, w)))
    for r, line in zip(rows, body):
        print("  ".join(x.ljust(n) for x, n in zip(line, w)))
        if r.reason or r.remedy:
            print(f"    {r.advice(CLI_REMEDY)}")
        for wmsg in r.warnings:
            print(f"    warning: {wmsg}")
    bad = [r for r in rows if not r.ok]
    if bad:
        print(f"{len(bad)} of {len(rows)} session(s) not reconstructed")
