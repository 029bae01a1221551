"""capture eval reconstruct: the whole pipeline on HOT-layout data with ground truth, one JSON
object with every stage's metrics (a tiny random net: the plumbing is checked, not accuracy)."""
from __future__ import annotations

import json

from capture.cli import main
from helpers import recon_data as R


def test_eval_reconstruct_json(tiny_box_sim, capsys):
    rc = main(["eval", "reconstruct", "--data", str(tiny_box_sim), "--split", "all",
               "--max-sequences", "1", "--model", str(R.checkpoint()), "--json"])
    out = capsys.readouterr().out
    assert rc == 0, out
    res = json.loads(out.strip().splitlines()[-1])
    assert set(res) >= {"net", "tactile", "fixed", "ms_per_frame", "frames", "per_category"}
    assert res["frames"] == R.FRAMES
    for s in ("net", "tactile", "fixed"):
        r = res[s]
        assert r["frames"] == R.FRAMES and r["mpjpe_mm"] > 0 and r["pd_mm"] >= 0
        assert 0 <= r["iou_pct"] <= 100
    assert res["net"]["iou_pct"] == res["tactile"]["iou_pct"]      # one object for every stage
    assert set(res["per_category"]) == {"box"}
    ms = res["ms_per_frame"]
    assert ms["net"] > 0 and ms["refine_tactile"] > 0 and ms["write"] > 0
    assert main(["eval", "reconstruct", "--data", "/no/such/dir"]) == 1
