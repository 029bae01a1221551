"""recon.net.evaluate: the metrics dictionary on a tiny simulated set with an untrained net."""
from __future__ import annotations

import math

import pytest
import torch

from recon.net.config import NetConfig
from recon.net.evaluate import category, evaluate
from recon.net.model import TrackingNet
from recon.net.tracker import Tracker


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    from recon.sim.generate import SimConfig, generate
    out = tmp_path_factory.mktemp("evalsim")
    generate(out, SimConfig(categories=("box",), sequences=1, frames=2, seed=5, width=80,
                            height=56, occupancy_points=200, protocol="full"), workers=1)
    return out


def test_category():
    assert category("box01-Sequence001-Depth001") == "box"
    assert category("bottle05-Sequence001-Depth002") == "bottle"


def test_evaluate_reports_every_metric(sim):
    torch.manual_seed(0)
    tr = Tracker(TrackingNet(NetConfig.tiny()), ik_iterations=3, mesh_resolution=8)
    r = evaluate(sim, tr, split=None)
    assert r["frames"] == 2 and set(r["per_category"]) == {"box"}
    for k in ("iou_pct", "mpjpe_mm", "pd_mm", "ms_per_frame"):
        assert math.isfinite(r[k]), k
    assert 0 <= r["iou_pct"] <= 100 and r["mpjpe_mm"] > 0
    assert r["empty_meshes"] <= 2 and "cd_mm" in r and "ciou_pct" in r and "contact_sdf_mm" in r


def test_each_sequence_is_reported_and_a_repeated_name_kept_apart(sim):
    """The same root twice: two sequences of one name, each its own row; the category and the
    overall figures pool their frames."""
    torch.manual_seed(0)
    tr = Tracker(TrackingNet(NetConfig.tiny()), ik_iterations=3, mesh_resolution=8)
    r = evaluate([sim, sim], tr, split=None)
    seqs = r["per_sequence"]
    assert len(seqs) == 2 and r["frames"] == 4 and r["per_category"]["box"]["frames"] == 4
    first, second = seqs
    assert first == "box00-Sequence001-Depth001" and second.startswith(first + " (")
    assert [s["frames"] for s in seqs.values()] == [2, 2]
    assert math.isclose(r["mpjpe_mm"], (seqs[first]["mpjpe_mm"] + seqs[second]["mpjpe_mm"]) / 2)
