"""capture demo: record ~10 s from the virtual glove and a replay camera, show the file, then
reconstruct its first seconds (network + force-aware refinement) and print the summary."""
from __future__ import annotations

import argparse

from capture.args import integer, number

NAME = "demo"
HELP = ("record ~10 s from the virtual glove + a replay camera (self-generated data), show it, "
        "then reconstruct its first seconds")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--duration", type=number(min=0, min_open=True, max=3600, unit="s"), default=10.0,
                   help="seconds to record (default 10)")
    p.add_argument("--out", metavar="FILE.h5", help="default ./recordings/demo-<UTC>.h5")
    p.add_argument("--model", metavar="PATH", help="tracking-net checkpoint (default: the shipped one)")
    p.add_argument("--reconstruct-frames", type=integer(min=0), default=60, metavar="N",
                   help="camera frames to reconstruct (default 60, 2 s; 0: skip)")


def run(args) -> int:
    import sys
    import tempfile

    from capture.commands import info, record, validate
    from sessions.demo_data import write_demo_sequence
    from sessions.record import RecordRequest, default_out

    model = _model(args) if args.reconstruct_frames else None   # a bad --model: before recording
    out = args.out or default_out(prefix="demo-")
    with tempfile.TemporaryDirectory(prefix="vitam-demo-") as tmp:
        seq = write_demo_sequence(tmp)
        print(f"demo: generated a HOT-style sequence in {seq}")
        print(f"demo: recording {args.duration:g} s: virtual glove (40 Hz) + replay camera (30 fps, looped)")
        req = RecordRequest(out=out, glove="emulated", camera=f"replay:{seq}",
                            duration_s=args.duration,
                            metadata={"subject": "demo", "object": "demobox", "task": "demo",
                                      "notes": "capture demo", "command": " ".join(sys.argv[1:])},
                            glove_rate_hz=40.0, replay_rate_hz=30.0, replay_loop=True)
        rc = record.record_and_report(req, prog="capture demo")
        if rc:
            return rc
        norm = _normalisation(seq)
    print()
    info.show(out)
    rc = validate.check(out)
    if rc or not args.reconstruct_frames:
        return rc
    return _reconstruct(out, args, norm, model)


def _config(args, norm=None):
    from recon.reconstruct import ReconstructConfig

    # the replayed clouds are the simulator's own world frame (+z up), which a live recording
    # of a replay does not say: nothing to search
    return ReconstructConfig(model=args.model, frames=(0, args.reconstruct_frames),
                             hot_normalisation=norm, orientation="fixed")


def _model(args):
    """The reconstruction's model, loaded before anything is recorded: a bad ``--model`` is a
    one-line error; without a shipped checkpoint (and no ``--model``) the demo records only."""
    from capture.cli import CommandError
    from drivers.errors import first_line
    from recon.reconstruct import load_model

    cfg = _config(args)
    try:
        return load_model(cfg.model, cfg)
    except (FileNotFoundError, ValueError, OSError) as e:
        if args.model is not None:
            raise CommandError(f"--model {first_line(e)}") from None
        print(f"demo: no reconstruction at the end: {first_line(e)}")
        return None


def _normalisation(seq) -> tuple:
    """The replayed sequence's normalised frame (the recording stores HOT's normalised clouds
    as the replay camera served them; the sequence's own pc_ply says how they map to metres)."""
    from drivers.hot import HotSequence
    from recon.hand.hot_adapter import normalisation

    c, s = normalisation(HotSequence(seq)[0].pointcloud()["pc_ply"])
    return tuple(float(x) for x in c), float(s)


def _reconstruct(out, args, norm, model) -> int:
    import sys

    from tqdm import tqdm

    from capture.commands.reconstruct import print_table
    from recon.reconstruct import reconstruct_session

    if model is None:
        return 0
    cfg = _config(args, norm)
    print()
    print(f"demo: reconstructing the first {args.reconstruct_frames} camera frames "
          f"(network + tactile refinement)")
    with tqdm(total=args.reconstruct_frames, unit="frame", desc="reconstruct", disable=None,
              file=sys.stderr) as bar:
        def prog(done, total):
            bar.total = total
            bar.n = done
            bar.refresh()
        summ = reconstruct_session(out, None, cfg, model=model, progress=prog)
    print_table([summ])
    if summ.ok:
        print(f"demo: result {summ.out} (view it: capture export {summ.out} --gltf demo.glb)")
    return 0 if summ.ok else 1
