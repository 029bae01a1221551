"""The shipped CPU checkpoint (recon/net/data/vitam-net-cpu.safetensors): it loads through
``recon.net.tracker.load()``, carries its error model, and tracks a small freshly simulated
sequence (a seed used neither for training, validation nor the held-out test) to a fixed IoU
and MPJPE floor (docs/network.md: the measured values, with a margin)."""
from __future__ import annotations

import pytest

from recon.net.tracker import SHIPPED

# measured on this sequence with the shipped checkpoint (docs/network.md), with a margin
IOU_FLOOR_PCT = 60.0         # measured 76.9 % (the previous checkpoints: 35d 75.4 %, 18b 69.9 %)
MPJPE_CEILING_MM = 30.0      # measured 16.4 mm (35d 16.9, 18b 39.8; an untrained cpu net votes ~170 mm off)

pytestmark = pytest.mark.skipif(not SHIPPED.is_file(), reason="no shipped checkpoint")


@pytest.fixture(scope="module")
def fresh_sim(tmp_path_factory):
    from recon.sim.generate import SimConfig, generate
    out = tmp_path_factory.mktemp("shipped_sim")
    generate(out, SimConfig(categories=("box",), sequences=1, frames=4, seed=41,
                            occupancy_points=0), workers=1)
    return out


def test_the_shipped_checkpoint_loads_and_reaches_its_floor(fresh_sim):
    from recon.net.checkpoint import read_error_model, read_header
    from recon.net.evaluate import evaluate
    from recon.net.tracker import load
    head = read_header(SHIPPED)
    assert head["config"].n_points == 512 and SHIPPED.stat().st_size < 20 * 2 ** 20
    assert head["meta"]["data"]["train"] and head["meta"]["epoch"] >= 1
    em = read_error_model(None)
    assert em is not None and em["split"] == "all" and em["frames"] > 50
    r = evaluate(fresh_sim, load(), None)
    assert r["frames"] == 4
    assert r["iou_pct"] >= IOU_FLOOR_PCT and r["mpjpe_mm"] <= MPJPE_CEILING_MM, r


def test_test_time_turns_reach_the_floor_too(fresh_sim):
    """Four test-time turns (``Tracker(turns=4)``) read the same sequence; their average must
    hold the single reading's floor (docs/network.md, "Test-time turns": better on the
    development sets, not necessarily on one 4-frame sequence; measured here: IoU 78.0 %,
    MPJPE 13.5 mm against one reading's 76.9 % and 15.8 mm)."""
    from recon.net.evaluate import evaluate
    from recon.net.tracker import load
    r = evaluate(fresh_sim, load(turns=4), None)
    assert r["frames"] == 4
    assert r["iou_pct"] >= IOU_FLOOR_PCT and r["mpjpe_mm"] <= MPJPE_CEILING_MM, r


def test_the_search_finds_up_when_the_frame_is_turned(fresh_sim):
    """The same sequence turned so that +x is up (as in real HOT data) and its extrinsics
    withheld: read with +z up the net is lost (63.6 mm); the search recovers the unturned
    accuracy (16.5 mm; measured with the shipped 39f)."""
    import numpy as np

    from recon.net.evaluate import evaluate
    from recon.net.orientation import random_turn
    from recon.net.tracker import load
    assert random_turn(np.random.default_rng(1))[0] == "+x"
    tr = load()
    fixed = evaluate(fresh_sim, tr, None, orientation="fixed", turn_seed=1)
    search = evaluate(fresh_sim, tr, None, orientation="search", turn_seed=1)
    assert search["up_axes"][0][0] == "+x" and search["up_axes"][0][1] != "+z"
    assert search["iou_pct"] >= IOU_FLOOR_PCT and search["mpjpe_mm"] <= MPJPE_CEILING_MM, search
    assert fixed["mpjpe_mm"] > search["mpjpe_mm"] + 15.0, (fixed, search)
    # auto on the unturned simulator output: its extrinsics say +z is up, nothing is searched
    auto = evaluate(fresh_sim, tr, None)
    assert auto["up_axes"] == [("+z", "+z")]


def test_the_real_hot_sample_is_read_with_its_own_up(hot_sample_seq):
    """Real HOT data stores no extrinsics, so the net searches its up axis (docs/network.md:
    with 35d, +z as up gave IoU 2.5 %, MPJPE 91.9 mm on the sample; the search, on these 6
    frames with the shipped 39f: 56.8 % and 30.8 mm)."""
    from recon.net.evaluate import evaluate
    from recon.net.tracker import load
    r = evaluate(hot_sample_seq, load(), None, max_frames=6)
    assert r["up_axes"][0][0] is None and r["up_axes"][0][1] != "+z"
    assert r["iou_pct"] >= 40.0 and r["mpjpe_mm"] <= 35.0, r
