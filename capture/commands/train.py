"""capture train: train the visual-tactile tracking net on HOT-layout data (docs/network.md)."""
from __future__ import annotations

import argparse

from capture.args import add_threads_argument, integer, number

NAME = "train"
HELP = "train the visual-tactile tracking net (recon.net) on HOT-layout data"
DESCRIPTION = """\
Train the tracking net on the train split (ROOT/*/train.lst) of a HOT-layout directory, e.g.
the output of `capture simulate`; validate on the val split after every epoch. With
--val-data, every sequence of the --data roots is trained on and every sequence of the
--val-data root is the validation set (a simulation with its own seed). Augmentation (rotation
about the vertical, scale, depth noise, point dropout, tactile noise) unless --no-augment.
Writes OUT/log.csv, OUT/tb (TensorBoard, when installed) and OUT/last.safetensors
(safetensors + JSON config, never pickle) every epoch; --resume continues from
OUT/last.safetensors after an interruption. An OUT that already holds a run is refused without
--resume (nothing is overwritten), and --resume needs OUT/last.safetensors. After the last epoch
the net's error model on the validation set is stored in the checkpoint. Seeded and
deterministic on the CPU.

examples:
  capture train --data data/hot-sim --config cpu --epochs 20 --out runs/cpu
  capture train --data data/hot-sim --config cpu --epochs 20 --out runs/cpu --resume
  capture train --data sim-a --data sim-b --val-data sim-val --config cpu --threads 1
  capture train --data sim-a --val-data sim-val --init runs/cpu/last.safetensors --lr-scale 0.2 \
      --epochs 17 --out runs/cpu-fine
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", required=True, action="append",
                   help="HOT-layout root with train/val .lst files (repeat for several roots)")
    p.add_argument("--val-data", default=None,
                   help="validate on every sequence of this root; train on every sequence of --data")
    p.add_argument("--no-augment", action="store_true", help="no training augmentation")
    p.add_argument("--val-every", type=integer(min=1), default=1,
                   help="tracking validation (IoU, CD, MPJPE) every N epochs (default 1)")
    p.add_argument("--config", choices=("cpu", "paper", "tiny"), default="cpu",
                   help="net configuration (default cpu; paper needs a GPU)")
    p.add_argument("--epochs", type=integer(min=1), default=10, help="epochs (default 10)")
    p.add_argument("--out", default="runs/net",
                   help="run directory (default runs/net); must not hold a run unless --resume")
    p.add_argument("--resume", action="store_true",
                   help="continue the run in OUT (from OUT/last.safetensors)")
    p.add_argument("--seed", type=integer(min=0), default=0, help="random seed (default 0)")
    p.add_argument("--init", metavar="CKPT", default=None,
                   help="start from this checkpoint's weights (same --config) with a fresh Adam; "
                        "epochs count on from its epoch")
    p.add_argument("--lr-scale", type=number(min=0, min_open=True, max=10), default=1.0,
                   metavar="X",
                   help="multiply the config's learning rates (e.g. 0.2 to fine-tune --init)")
    p.add_argument("--vote-weight", type=number(min=0), default=None, metavar="W",
                   help="weight of the per-point vote loss (default: the config's; 0 = the "
                        "paper's objective; docs/network.md)")
    p.add_argument("--max-sequences", type=integer(min=1), default=None,
                   help="use at most this many sequences per split")
    add_threads_argument(p, "torch threads (default: torch's, one per core)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from capture.cli import CommandError
    from capture.interrupts import interrupted, sigterm_as_interrupt
    from drivers.errors import HotFormatError
    from recon.net.train import TrainConfig, train

    try:
        data = args.data[0] if len(args.data) == 1 else list(args.data)
        net = args.config
        if args.vote_weight is not None:
            from dataclasses import replace
            from recon.net.config import NetConfig
            base = NetConfig.preset(args.config)
            net = replace(base, loss=replace(base.loss, vote=args.vote_weight)).to_dict()
        cfg = TrainConfig(data=data, out=args.out, net=net, epochs=args.epochs,
                          seed=args.seed, resume=args.resume, max_sequences=args.max_sequences,
                          threads=args.threads, val_data=args.val_data,
                          augment=None if args.no_augment else {}, val_every=args.val_every,
                          init=args.init, lr_scale=args.lr_scale)
    except ValueError as e:
        raise CommandError(str(e)) from None
    from tqdm import tqdm
    bar = None

    def progress(epoch, batch, n_batches, terms):
        nonlocal bar
        if bar is None or bar.total != n_batches or batch == 0:
            if bar is not None:
                bar.close()
            bar = tqdm(total=n_batches, unit="batch", disable=args.quiet,
                       desc=f"epoch {epoch + 1}/{args.epochs}")
        bar.update(1)
        bar.set_postfix_str(" ".join(f"{k} {v:.4g}" for k, v in terms.items()))

    try:
        with sigterm_as_interrupt():          # SIGTERM: as Ctrl-C, the last checkpoint kept
            res = train(cfg, progress)
    except (HotFormatError, ValueError) as e:
        raise CommandError(str(e)) from None
    except (KeyboardInterrupt, ImportError) as e:
        if not interrupted(e):
            raise
        if not (Path(cfg.out) / "last.safetensors").is_file():
            raise CommandError(f"interrupted before the first epoch finished: nothing saved in "
                               f"{cfg.out} (start the run again)", 130) from None
        raise CommandError(f"interrupted; the checkpoint of the last finished epoch is kept in "
                           f"{cfg.out} (--resume continues from it)", 130) from None
    finally:
        if bar is not None:
            bar.close()
    last = res.history[-1] if res.history else {}
    extra = "".join(f", {k} {last[k]:.2f}" for k in ("val_kp_mm", "val_sdf_mm", "val_iou_pct",
                                                      "val_cd_mm", "val_mpjpe_mm") if k in last)
    print(f"trained {len(res.history)} epochs; last loss {last.get('loss', float('nan')):.4g}"
          f"{extra}; checkpoint {res.checkpoint}")
    return 0
