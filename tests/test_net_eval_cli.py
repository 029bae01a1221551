"""capture eval net: the issue's JSON keys (NaN as null), the ablation, the error model written
into the checkpoint, bad input refused in one line."""
from __future__ import annotations

import json

import torch

from helpers import assert_one_line_error, run_capture
from recon.net.checkpoint import read_error_model, save_checkpoint
from recon.net.config import NetConfig
from recon.net.model import TrackingNet

KEYS = {"iou_pct", "cd_mm", "mpjpe_mm", "pd_mm", "ciou_pct", "contact_sdf_mm", "ms_per_frame", "frames",
        "per_category"}


def test_eval_net_json_ablation_and_error_model(tiny_box_sim, tmp_path):
    torch.manual_seed(0)
    ckpt = save_checkpoint(tmp_path / "m.safetensors", TrackingNet(NetConfig.tiny()), {"epoch": 1})
    r = run_capture("eval", "net", "--data", tiny_box_sim, "--split", "all", "--model", ckpt,
                    "--json", "--ablation", "--error-model", "--max-sequences", "1",
                    "--max-frames", "1", "--quiet",
                    timeout=300)
    assert r.returncode == 0, r.stderr
    assert "NaN" not in r.stdout and "Infinity" not in r.stdout
    out = json.loads(r.stdout)
    assert KEYS <= set(out) and out["frames"] == 1 and set(out["per_category"]) == {"box"}
    assert KEYS - {"ms_per_frame", "per_category"} <= set(out["per_category"]["box"])
    ab = out["ablation"]["variants"]
    assert {"full", "w/o flow", "w/o fusion", "w/o tactile input",
            "no glove (contact from classifier)"} == set(ab)
    assert ab["full"]["mpjpe_mm"] == out["mpjpe_mm"]
    assert ab["w/o flow"]["mpjpe_mm"] != ab["full"]["mpjpe_mm"]        # a part really switched off
    em = read_error_model(ckpt)
    assert em is not None and em["frames"] == 1 and out["error_model"] == em
    for bad in (("--data", tmp_path / "none"), ("--data", tiny_box_sim, "--model", tmp_path / "x")):
        assert_one_line_error(run_capture("eval", "net", *bad, "--quiet", timeout=120))


def test_eval_net_reports_the_up_axis_and_turns_the_data_on_request(tiny_box_sim, tmp_path):
    torch.manual_seed(0)
    ckpt = save_checkpoint(tmp_path / "m.safetensors", TrackingNet(NetConfig.tiny()), {"epoch": 1})
    common = ("eval", "net", "--data", tiny_box_sim, "--split", "all", "--model", ckpt,
              "--max-frames", "1", "--quiet")
    auto = json.loads(run_capture(*common, "--json", timeout=300).stdout)
    # simulator output carries its extrinsics: auto reads it with +z up
    assert auto["orientation"] == "auto" and auto["unknown_up_seed"] is None
    assert auto["up_axes"] == [["+z", "+z"], ["+z", "+z"]]
    turned = json.loads(run_capture(*common, "--json", "--unknown-up", "1", timeout=300).stdout)
    assert [t for t, _ in turned["up_axes"]] == ["+x", "-x"]   # the seed's turns, in order
    assert turned["unknown_up_seed"] == 1 and all(u is not None for _, u in turned["up_axes"])
    assert_one_line_error(run_capture(*common, "--orientation", "down", timeout=120))


def test_eval_net_prints_each_sequence_on_request(tiny_box_sim, tmp_path):
    torch.manual_seed(0)
    ckpt = save_checkpoint(tmp_path / "m.safetensors", TrackingNet(NetConfig.tiny()), {"epoch": 1})
    r = run_capture("eval", "net", "--data", tiny_box_sim, "--split", "all", "--model", ckpt,
                    "--max-frames", "1", "--quiet", "--per-sequence", timeout=300)
    assert r.returncode == 0, r.stderr
    first = [ln.split()[0] for ln in r.stdout.splitlines()[2:]]
    first = first[:first.index("all")]              # the rows above the overall one
    assert first[0] == "box"
    assert sorted(first[1:]) == ["box00-Sequence001-Depth001", "box01-Sequence001-Depth001"]
