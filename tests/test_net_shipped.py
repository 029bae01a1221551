"""The shipped CPU checkpoint (recon/net/data/vitam-net-cpu.safetensors): it loads through
``recon.net.tracker.load()``, carries its error model, and tracks a small freshly simulated
sequence (a seed used neither for training, validation nor the held-out test) to a fixed IoU
and MPJPE floor (docs/network.md: the measured values, with a margin)."""
from __future__ import annotations

import pytest

from recon.net.tracker import SHIPPED

# measured on this sequence with the shipped checkpoint (docs/network.md), with a margin
IOU_FLOOR_PCT = 60.0         # measured 75.4 % (the previous checkpoint, 18b: 69.9 %)
MPJPE_CEILING_MM = 30.0      # measured 16.9 mm (18b: 39.8; an untrained cpu net votes ~170 mm off)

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
