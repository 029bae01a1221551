"""capture eval reconstruct: the whole pipeline on HOT-layout data with ground truth, one JSON
object with every stage's metrics (a tiny random net: the plumbing is checked, not accuracy)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from capture.cli import main
from helpers import recon_data as R


def test_eval_reconstruct_json(tiny_box_sim, capsys):
    rc = main(["eval", "reconstruct", "--data", str(tiny_box_sim), "--split", "all",
               "--max-sequences", "2", "--model", str(R.checkpoint()), "--json",
               "--turns", "2", "--threads", "2"])   # (2 threads: torch's own on 2 cores)
    out = capsys.readouterr().out
    assert rc == 0, out
    res = json.loads(out.strip().splitlines()[-1],        # strict JSON: no NaN
                     parse_constant=lambda c: pytest.fail(f"{c} in --json output"))
    assert set(res) >= {"net", "tactile", "fixed", "ms_per_frame", "frames", "per_category"}
    assert res["frames"] == 2 * R.FRAMES
    assert res["config"]["turns"] == 2 and res["config"]["threads"] == 2   # as asked, stored
    for s in ("net", "tactile", "fixed"):
        r = res[s]
        assert r["frames"] == 2 * R.FRAMES and r["mpjpe_mm"] > 0 and r["pd_mm"] >= 0
        assert 0 <= r["iou_pct"] <= 100
    assert res["net"]["iou_pct"] == res["tactile"]["iou_pct"]      # one object for every stage
    assert res["net"]["contact_sdf_mm"] == res["fixed"]["contact_sdf_mm"]
    if res["net"]["ciou_pct"] is None:     # the first frames' true hand touches nothing yet
        assert res["net"]["contact_sdf_mm"] is None
    assert set(res["per_category"]) == {"box"}
    # each sequence on its own; the category pools their frames
    assert set(res["per_sequence"]) == set(res["sequences"]) and len(res["sequences"]) == 2
    for s in ("net", "tactile", "fixed"):
        seqs = [res["per_sequence"][n][s] for n in res["sequences"]]
        assert [r["frames"] for r in seqs] == [R.FRAMES, R.FRAMES]
        assert np.isclose(res["per_category"]["box"][s]["mpjpe_mm"],
                          np.mean([r["mpjpe_mm"] for r in seqs]))
    ms = res["ms_per_frame"]
    assert ms["net"] > 0 and ms["refine_tactile"] > 0 and ms["write"] > 0
    assert main(["eval", "reconstruct", "--data", "/no/such/dir"]) == 1


def test_eval_reconstruct_prints_each_sequence_on_request(tiny_box_sim, capsys):
    args = ["eval", "reconstruct", "--data", str(tiny_box_sim), "--split", "all",
            "--max-sequences", "2", "--max-frames", "1", "--model", str(R.checkpoint())]
    assert main(args) == 0
    plain = capsys.readouterr().out
    assert main(args + ["--per-sequence"]) == 0
    out = capsys.readouterr().out
    names = [ln.strip("[]") for ln in out.splitlines() if ln.startswith("[")]
    assert names[:2] == ["all", "box"] and len(names) == 4
    assert all("-Sequence" in n for n in names[2:])
    assert sum(ln.startswith("[") for ln in plain.splitlines()) == 2


def test_eval_reconstruct_progress_counts_frames_of_every_run(tiny_box_sim):
    """The bar's ETA needs a total: frames done and to do over both runs (tactile, fixed) of
    every sequence, after every reconstructed frame."""
    from recon.reconstruct import ReconstructConfig
    from recon.reconstruct.evaluate import evaluate
    calls = []
    res = evaluate(tiny_box_sim, ReconstructConfig(model=str(R.checkpoint())), None,
                   max_sequences=2, max_frames=2, progress=lambda *a: calls.append(a))
    assert res["frames"] == 4
    assert {c[3] for c in calls} == {8}                      # 2 sequences x 2 frames x 2 runs
    done = [c[2] for c in calls]
    assert done == sorted(done) and done[0] == 0 and done[-1] == 8
    assert [c[1] for c in calls[:2]] == ["tactile", "tactile"] and calls[-1][1] == "fixed"
    assert {c[0] for c in calls} == set(res["sequences"])
