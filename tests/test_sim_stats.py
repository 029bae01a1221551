"""capture sim-stats (recon/sim/stats.py): the statistics of a real and a simulated HOT
directory side by side, and the realistic sensor's fit to the real sample (issue 15)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from helpers import assert_one_line_error, run_capture
from recon.sim.stats import TARGETS, StatsConfig, compare, dataset_stats, summarise


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    from recon.sim.generate import SimConfig, generate

    out = tmp_path_factory.mktemp("simstats")
    generate(out / "ideal", SimConfig(categories=("bottle", "sponge"), sequences=2, frames=10,
                                      seed=4, width=96, height=60, occupancy_points=0,
                                      sensor="ideal"))
    return out


def test_summarise_on_hand_made_pools():
    pooled = {"dist": np.array([0.001, 0.002, 0.003, 0.010]),
              "force": np.array([1e-4, 5e-4, 1e-3, 3e-3]),
              "region_force": np.array([2e-4, 4e-4, 6e-4]),
              "region_contact": np.array([True, False, True, True]),
              "n_active": np.array([3, 1]), "n_regions": np.array([2, 1]),
              "cloud": np.array([0.0005, 0.0015]), "runs": np.array([1.0, 3.0]),
              "n_frames": 4, "n_force_frames": 2}
    s = summarise(pooled)
    assert s["regions_in_contact"] == 0.75
    assert s["active_dist_median_mm"] == pytest.approx(2.5)
    assert s["region_force_median"] == pytest.approx(4e-4)
    assert s["active_below_2e-4"] == 0.25
    assert s["active_per_frame"] == 2 and s["frames_with_force"] == 0.5
    assert s["contact_duration"] == 2.0 and s["cloud_dist_median_mm"] == pytest.approx(1.0)
    rows = compare(s, {**s, "regions_in_contact": 0.5})
    assert [r["name"] for r in rows[:len(TARGETS)]] == list(TARGETS)
    by = {r["name"]: r for r in rows}
    assert by["regions_in_contact"]["ratio"] == pytest.approx(0.5 / 0.75)     # sim / real
    assert by["regions_in_contact"]["ok"] is False and by["active_below_2e-4"]["ok"] is True
    assert by["force_median"]["ok"] is None


def test_ideal_simulation_is_the_near_oracle_of_the_issue(tiny):
    """The old sensor: every region with force touches the object, taxels on the surface,
    nothing below 2e-4 (issue 15's 'simulator now' column)."""
    s = dataset_stats(tiny / "ideal", StatsConfig(cloud_points=500))
    assert s["regions_in_contact"] > 0.9
    assert s["active_dist_median_mm"] < 1.5
    assert s["active_below_2e-4"] == 0
    # 96 px wide: fx ~66 px, so the stereo noise is ~7x that of the default 640 px camera
    assert 0 < s["cloud_dist_median_mm"] < 5.0


def test_cli_same_directory_gives_ratio_one(tiny):
    r = run_capture("sim-stats", "--real", tiny / "ideal", "--sim", tiny / "ideal", "--json",
                    "--cloud-points", "300", timeout=240)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["targets_met"] is True
    for row in doc["rows"]:
        if row["real"] not in (None, 0):
            assert row["ratio"] == pytest.approx(1.0), row
    t = run_capture("sim-stats", "--real", tiny / "ideal", "--sim", tiny / "ideal",
                    "--cloud-points", "0", timeout=240)
    assert t.returncode == 0 and "| statistic | sim | real | ratio |" in t.stdout
    assert "5/5 within" in t.stdout
    assert "frame" in t.stderr                     # the progress bar
    assert "no frame with force" not in t.stdout


def test_cli_a_simulation_without_force_says_why_its_rows_are_out(tmp_path):
    """Two frames of approach: the glove never touches, so the force statistics are undefined;
    the table says so instead of a bare column of nan/OUT."""
    from recon.sim.generate import SimConfig, generate

    generate(tmp_path / "s", SimConfig(categories=("box",), sequences=1, frames=2, seed=4,
                                       width=48, height=32, occupancy_points=0, depth=False))
    t = run_capture("sim-stats", "--real", tmp_path / "s", "--sim", tmp_path / "s",
                    "--cloud-points", "0", "--quiet", timeout=240)
    assert t.returncode == 0, t.stderr
    assert "note: --sim has no frame with force" in t.stdout, t.stdout
    assert "note: --real has no frame with force" in t.stdout


@pytest.mark.parametrize("args, msg", [
    (["--real", "/nonexistent/hot", "--sim", "."], "--real"),
    (["--real", ".", "--sim", "/nonexistent/sim"], "--sim"),
    (["--real", "docs", "--sim", "docs"], "no HOT sequences"),
    (["--real", ".", "--sim", ".", "--cloud-points", "-1"], "--cloud-points"),
])
def test_cli_bad_input_one_line_error(args, msg):
    r = run_capture("sim-stats", *args, "--quiet", timeout=60)
    assert_one_line_error(r)
    assert msg in r.stderr


def test_cli_data_without_ground_truth_is_named(tiny, tmp_path):
    import shutil

    shutil.copytree(tiny / "ideal", tmp_path / "nogt")
    for f in (tmp_path / "nogt").rglob("points.npz"):
        f.unlink()                                   # a recording exported to HOT has no GT
    r = run_capture("sim-stats", "--real", tmp_path / "nogt", "--sim", tiny / "ideal", "--quiet",
                    timeout=60)
    assert_one_line_error(r)
    assert "no mano, points_obj, faces: sim-stats needs HOT data with ground truth" in r.stderr


FIT_CHECK = dict(sequences=36, frames=40, seed=303)
"""The realistic simulation the sensor's final values were checked on (6 sequences per
category; its frames 1-16 against the real sample's frames 1-16; docs/simulator.md). Smaller
sets scatter too much from seed to seed (12-18 sequences: M_j median 0.9-2.5x) for a +-25 %
test."""


def test_realistic_sensor_meets_the_real_sample_within_25_percent(hot_sample_seq, tmp_path):
    from recon.sim.generate import SimConfig, generate
    from recon.sim.stats import sim_stats

    generate(tmp_path, SimConfig(depth=False, occupancy_points=0, **FIT_CHECK))
    res = sim_stats(hot_sample_seq, tmp_path, StatsConfig(cloud_points=0, first_frames=16))
    bad = [(r["name"], round(r["ratio"], 3)) for r in res["rows"] if r["target"] and not r["ok"]]
    assert not bad, bad
    assert res["targets_met"]
