"""recon.net.train: a smoke run on two tiny sequences; the loss decreases; resume after an
interruption gives the same next epoch as an uninterrupted run."""
from __future__ import annotations

import csv

import pytest

from recon.net.config import NetConfig
from recon.net.train import TrainConfig, train


@pytest.fixture(scope="module")
def sim(tiny_box_sim):
    return tiny_box_sim


def _net():
    return NetConfig.tiny(batch_size=2, lr=3e-3).to_dict()


FAST = dict(error_model=False, val_sequences=1, val_frames=1)   # the tracking checks: elsewhere


def test_training_lowers_the_loss_and_resume_continues_identically(sim, tmp_path):
    full = train(TrainConfig(str(sim), str(tmp_path / "a"), _net(), epochs=3, seed=1, **FAST))
    losses = [r["loss"] for r in full.history]
    assert len(losses) == 3 and losses[-1] < losses[0]
    rows = list(csv.DictReader(open(tmp_path / "a" / "log.csv")))
    assert [int(r["epoch"]) for r in rows] == [1, 2, 3]
    # interrupted after 1 epoch, then resumed to 3
    train(TrainConfig(str(sim), str(tmp_path / "b"), _net(), epochs=1, seed=1, **FAST))
    res = train(TrainConfig(str(sim), str(tmp_path / "b"), _net(), epochs=3, seed=1, resume=True,
                            **FAST))
    assert [r["epoch"] for r in res.history] == [1, 2, 3]
    for a, b in zip(full.history, res.history):
        assert a["loss"] == pytest.approx(b["loss"], rel=1e-5, abs=1e-9)
    with pytest.raises(ValueError):
        TrainConfig(str(sim), str(tmp_path), "tiny", epochs=0)


def test_capture_train_command(sim, tmp_path):
    from helpers import assert_one_line_error, run_capture
    from recon.net.checkpoint import read_header
    r = run_capture("train", "--data", str(sim), "--config", "tiny", "--epochs", "1",
                    "--vote-weight", "0.5", "--out", str(tmp_path / "run"), "--quiet", timeout=300)
    assert r.returncode == 0, r.stderr
    assert "trained 1 epochs" in r.stdout and (tmp_path / "run" / "last.safetensors").is_file()
    stored = read_header(tmp_path / "run" / "last.safetensors")["config"]
    assert stored.loss.vote == 0.5 and stored.same_model(NetConfig.tiny())
    assert_one_line_error(run_capture("train", "--data", str(sim), "--config", "tiny",
                                      "--vote-weight", "-1", "--out", str(tmp_path / "neg"), "--quiet"))
    bad = run_capture("train", "--data", str(tmp_path / "nothing"), "--config", "tiny",
                      "--out", str(tmp_path / "x"), "--quiet")
    assert_one_line_error(bad)


def test_fine_tune_from_a_checkpoint_at_a_scaled_rate(sim, tmp_path):
    """--init: the weights of another run, a fresh Adam at lr x lr_scale, epochs counting on."""
    import torch

    from recon.net.checkpoint import load_checkpoint
    from recon.net.train import _adam

    base = train(TrainConfig(str(sim), str(tmp_path / "base"), _net(), epochs=1, seed=1, **FAST))
    ck = str(base.checkpoint)
    fine = train(TrainConfig(str(sim), str(tmp_path / "fine"), _net(), epochs=2, seed=1, init=ck,
                             lr_scale=0.25, **FAST))
    assert [r["epoch"] for r in fine.history] == [1, 2]
    rows = list(csv.DictReader(open(tmp_path / "fine" / "log.csv")))
    assert [int(r["epoch"]) for r in rows] == [2]            # this run's epochs only
    net, meta, _ = load_checkpoint(fine.checkpoint)
    assert meta["epoch"] == 2 and meta["train"]["init"] == ck and meta["train"]["lr_scale"] == 0.25
    # the scaled rate, and other weights after the second epoch than resuming the base run
    # (its Adam state at the full rate; the epoch's loss itself is taken before the updates)
    opt = _adam(net, net.cfg, 0.25)
    assert [g["lr"] for g in opt.param_groups] == pytest.approx(
        [net.cfg.lr * 0.25, net.cfg.lr * 0.25 * net.cfg.hand_lr_scale])
    resumed = train(TrainConfig(str(sim), str(tmp_path / "base"), _net(), epochs=2, seed=1,
                                resume=True, **FAST))
    w_fine = torch.cat([p.flatten() for p in net.parameters()])
    w_res = torch.cat([p.flatten() for p in load_checkpoint(resumed.checkpoint)[0].parameters()])
    assert not torch.allclose(w_fine, w_res)
    # --init (ck: the base run, now at epoch 2) may change the training-only settings (here
    # the vote loss), not the network
    from dataclasses import replace
    tiny = NetConfig.from_dict(_net())
    voting = replace(tiny, loss=replace(tiny.loss, vote=0.5)).to_dict()
    v = train(TrainConfig(str(sim), str(tmp_path / "vote"), voting, epochs=3, seed=1, init=ck, **FAST))
    assert v.history[-1]["vote"] > 0
    assert load_checkpoint(v.checkpoint)[0].cfg.loss.vote == 0.5
    # and the inference-only ones (the IK's iterations: a checkpoint saved under the earlier
    # default of 5 fine-tunes under today's)
    ik = replace(tiny, ik_iterations=tiny.ik_iterations + 3).to_dict()
    k = train(TrainConfig(str(sim), str(tmp_path / "ik"), ik, epochs=3, seed=1, init=ck, **FAST))
    assert load_checkpoint(k.checkpoint)[0].cfg.ik_iterations == tiny.ik_iterations + 3
    wider = replace(tiny, feat_dim=2 * tiny.feat_dim).to_dict()
    with pytest.raises(ValueError, match="differs from --config"):
        train(TrainConfig(str(sim), str(tmp_path / "wide"), wider, epochs=3, seed=1, init=ck, **FAST))
    with pytest.raises(ValueError, match="epochs must be larger"):
        train(TrainConfig(str(sim), str(tmp_path / "again"), _net(), epochs=1, seed=1, init=ck, **FAST))
    with pytest.raises(ValueError, match="no such checkpoint"):
        TrainConfig(str(sim), str(tmp_path), _net(), init=str(tmp_path / "none.safetensors"))
    with pytest.raises(ValueError, match="lr_scale"):
        TrainConfig(str(sim), str(tmp_path), _net(), lr_scale=0.0)
