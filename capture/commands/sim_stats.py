"""capture sim-stats: realism statistics of a simulated HOT directory against a real one."""
from __future__ import annotations

import argparse

from capture.args import integer

NAME = "sim-stats"
HELP = "compare a simulated HOT directory's tactile/depth statistics with a real one"
DESCRIPTION = """\
Realism statistics of a real HOT directory and a simulated one (e.g. from 'capture simulate'),
side by side with the ratio sim / real: where active taxels lie relative to the object, how
many regions with force touch it, force magnitudes and their quantiles, active taxels per
frame, contact duration, and the depth cloud's distance to the GT surfaces (recon/sim/stats.py,
docs/simulator.md). Statistics marked * are issue 15's table; the realistic sensor is fitted
to have each within +-25 % of the real sample's (ratio 0.75-1.33).

examples:
  capture sim-stats --real ../shared/hot_sample --sim data/hot-sim
  capture sim-stats --real ../shared/hot_sample --sim data/hot-sim --first-frames 16 --json
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--real", required=True, metavar="DIR", help="real HOT root or DepthNNN dir")
    p.add_argument("--sim", required=True, metavar="DIR", help="simulated HOT root or DepthNNN dir")
    p.add_argument("--max-frames", type=integer(min=0), default=0, metavar="N",
                   help="read at most N frames of each directory, spread evenly (default: all)")
    p.add_argument("--first-frames", type=integer(min=0), default=0, metavar="N",
                   help="only frames 1..N of each sequence (default: all; the real sample is "
                        "the first 16 frames of a sequence)")
    p.add_argument("--cloud-points", type=integer(min=0), default=4000, metavar="N",
                   help="depth points per frame for the cloud distance (default 4000; 0 = skip)")
    p.add_argument("--json", action="store_true", help="emit one JSON object")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from capture import jsonout
    from capture.cli import CommandError
    from recon.sim.stats import StatsConfig, format_table, sim_stats

    try:
        cfg = StatsConfig(cloud_points=args.cloud_points, max_frames=args.max_frames,
                          first_frames=args.first_frames)
    except ValueError as e:
        raise CommandError(str(e)) from None
    from tqdm import tqdm

    bars = {}

    def progress(which, i, n):
        if which not in bars:
            for b in bars.values():
                b.close()
            bars[which] = tqdm(total=n, unit="frame", desc=which, disable=args.quiet or args.json)
        bars[which].update(1)

    try:
        res = sim_stats(args.real, args.sim, cfg, progress)
    finally:
        for b in bars.values():
            b.close()
    if args.json:
        print(jsonout.dumps(res, indent=1))        # NaN -> null, as every --json
    else:
        print(format_table(res["rows"]))
        n_ok = sum(1 for r in res["rows"] if r["target"] and r["ok"])
        n_t = sum(1 for r in res["rows"] if r["target"])
        print(f"\n* issue 15's table: {n_ok}/{n_t} within +-25 % of the real data")
        for side in ("real", "sim"):
            if not res[side].get("frames_with_force"):
                print(f"note: --{side} has no frame with force: its force statistics are "
                      f"undefined (shown as nan, counted as outside the band)")
    return 0
