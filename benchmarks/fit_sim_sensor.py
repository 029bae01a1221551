"""Fit the realistic tactile sensor's parameters to the real HOT sample (issue 15).

Simulates a small set of sequences (all six categories, HOT protocol, 40 frames, no depth; their
frames 1-16 are compared with the real sample, a sequence's frames 1-16), computes ``recon.sim.stats`` for it and for the real sample,
and runs a coordinate search in log space over the sensor parameters that shape the compared
statistics. The objective is the largest |log(sim / real)| over the issue's table
(``stats.TARGETS``), plus 0.3 x the mean |log ratio| of a few other force statistics (``EXTRA``). The geometry (grasps) does
not depend on the sensor parameters, so each evaluation is one small simulation.

    python benchmarks/fit_sim_sensor.py [--real ../shared/hot_sample] [--sequences 12]
        [--seed 101] [--rounds 3] [--check-seed 202] [--json fit.json]

Prints each accepted step and the final table (sim vs real, ratio), for the fit seed and for an
independent check seed. Copy the fitted values into ``recon.sim.sensor.SensorConfig``'s defaults
and docs/simulator.md.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

FREE = ("floor", "gain", "palm_thickness_mm", "offset_mm", "twist_deg", "thickness_mm", "noise", "row_crosstalk",
        "col_crosstalk", "hysteresis", "lag_frames")
"""Parameters the search moves; the rest (saturation, dead, ADC) are set from direct
observations of the sample (its top readings, no reading in frame 1) and the hardware."""
FIRST = 16
"""The real sample is frames 1-16 of a longer sequence (approach and early grasp): the
simulated sequences are ``--frames`` long (default 40, the training data's length) and only
their first 16 frames are compared."""
EXTRA = ("force_median", "force_p90", "active_per_frame", "region_force_p90")


def simulate(sensor, seed: int, sequences: int, frames: int, out: Path) -> Path:
    from recon.sim.generate import SimConfig, generate

    cfg = SimConfig(sequences=sequences, frames=frames, seed=seed, depth=False,
                    occupancy_points=0, sensor=sensor)
    generate(out, cfg, workers=1)
    return out


def evaluate(sensor, real: dict, seed: int, sequences: int, frames: int, first: int = FIRST
             ) -> tuple[float, dict]:
    from recon.sim.stats import StatsConfig, TARGETS, dataset_stats

    with tempfile.TemporaryDirectory() as d:
        simulate(sensor, seed, sequences, frames, Path(d))
        sim = dataset_stats(d, StatsConfig(cloud_points=0, first_frames=first))
    err = [abs(np.log(max(sim[k], 1e-12) / real[k])) for k in TARGETS]
    extra = [abs(np.log(max(sim[k], 1e-12) / real[k])) for k in EXTRA]
    return max(err) + 0.3 * float(np.mean(extra)), sim


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--real", default=str(REPO.parent / "shared" / "hot_sample"))
    ap.add_argument("--sequences", type=int, default=12)
    ap.add_argument("--first", type=int, default=FIRST, help="frames compared per sequence")
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--seed", type=int, default=101)
    ap.add_argument("--check-seed", type=int, default=202)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--step", type=float, default=1.6, help="initial multiplicative step")
    ap.add_argument("--json", help="write the fitted parameters and tables here")
    args = ap.parse_args(argv)

    from recon.sim.sensor import SensorConfig
    from recon.sim.stats import StatsConfig, compare, dataset_stats, format_table

    real = dataset_stats(args.real, StatsConfig(cloud_points=0))
    best = SensorConfig()
    t0 = time.time()
    f_best, sim_best = evaluate(best, real, args.seed, args.sequences, args.frames, args.first)
    print(f"start: objective {f_best:.3f} ({time.time() - t0:.0f} s per evaluation)", flush=True)
    step = args.step
    for r in range(args.rounds):
        for name in FREE:
            for fac in (step, 1.0 / step):
                val = getattr(best, name) * fac
                try:
                    cand = replace(best, **{name: val})
                except ValueError:
                    continue
                f, sim = evaluate(cand, real, args.seed, args.sequences, args.frames, args.first)
                if f < f_best:
                    best, f_best, sim_best = cand, f, sim
                    print(f"round {r + 1}: {name} -> {val:.4g}: objective {f:.3f}", flush=True)
                    break
        step = np.sqrt(step)
    print("\nfitted:", json.dumps({k: getattr(best, k) for k in FREE}, indent=1))
    print(f"\nfit seed {args.seed}:\n" + format_table(compare(real, sim_best)))
    _, sim_chk = evaluate(best, real, args.check_seed, args.sequences, args.frames, args.first)
    print(f"\ncheck seed {args.check_seed}:\n" + format_table(compare(real, sim_chk)))
    if args.json:
        Path(args.json).write_text(json.dumps({"sensor": asdict(best), "objective": f_best,
                                               "fit": compare(real, sim_best),
                                               "check": compare(real, sim_chk)}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
