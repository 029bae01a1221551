"""recon.net.error_model and checkpoint.read_error_model: the net's pose error statistics on a
validation split, stored in a checkpoint, read back as the force optimisation's L_o prior."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from recon.net.checkpoint import read_error_model, save_checkpoint
from recon.net.config import NetConfig
from recon.net.error_model import check, error_model
from recon.net.evaluate import evaluate
from recon.net.model import TrackingNet
from recon.net.tracker import Tracker


@pytest.fixture(scope="module")
def sim(tiny_box_sim):
    return tiny_box_sim


def test_error_model_format_agrees_with_evaluate_and_round_trips(sim, tmp_path):
    torch.manual_seed(0)
    net = TrackingNet(NetConfig.tiny()).eval()
    em = error_model(net, sim, None)
    check(em)
    assert em["format"] == "vitam-prior" and em["version"] == 1 and em["frames"] == 4
    assert len(em["sigma_finger_rad"]) == 3 and np.shape(em["sigma_joint_rad"]) == (15, 3)
    # the pooled finger sigma is the RMS of the per-joint ones
    assert np.allclose(em["sigma_finger_rad"], np.sqrt(np.mean(np.square(em["sigma_joint_rad"]), 0)))
    # the same IK hand against the same ground truth as the evaluation's MPJPE
    r = evaluate(sim, Tracker(net, with_mesh=True), None, iou_samples=100_000)
    assert em["mpjpe_mm"] == pytest.approx(r["mpjpe_mm"], rel=1e-6)
    p = save_checkpoint(tmp_path / "m.safetensors", net, {"error_model": em})
    assert read_error_model(p) == em
    from recon.refine_prior import load_prior, prior_config
    assert prior_config(load_prior(p))["prior_sigma_finger_rad"] == tuple(em["sigma_finger_rad"])
    assert read_error_model(save_checkpoint(tmp_path / "n.safetensors", net, {})) is None
    with pytest.raises(FileNotFoundError):
        read_error_model(tmp_path / "missing.safetensors")
    with pytest.raises(ValueError):
        check(dict(em, sigma_finger_rad=[0.1, 0.2]))
