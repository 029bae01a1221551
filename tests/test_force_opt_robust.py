"""The realistic protocol's additions to the optimiser (issue 17): fixed-M with the tactile
mode's pairing rule, robust forces (relative threshold, contact persistence) and the per-joint
prior sigmas; toy hand against a dense box (real KD-tree, real Adam)."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from helpers.force_opt_toys import TIP, ToyHand, dense_box, region_force
from recon.force_opt import ForceOptConfig, ObjectBatch, persistent, refine, region_forces
from recon.metrics import MeshQuery


@pytest.fixture(scope="module")
def box():
    v, f = dense_box()
    return v, f, MeshQuery(v, f)


def _hover(q_mm: float, tz: float = 0.022):
    """Pose and trans with the toy fingertip ``q_mm`` above the box top, the palm at ``tz``
    (the finger bent well within the toy's 1 rad limits)."""
    p = np.zeros((1, 48))
    p[0, 4] = np.arcsin((tz - q_mm / 1000) / 0.02)
    return p, np.array([[0.0, 0.0, tz]])


def _tip(hand, res, q):
    kp = hand(torch.as_tensor(res.pose), torch.as_tensor(res.trans)).keypoints.numpy()[0]
    return q.signed_distance(kp)[TIP]


def test_fixed_mode_with_the_tactile_pairing_rule_reaches_as_far(box):
    """A tip 12 mm above the box: tactile (force on it) pulls it within its reach; fixed-M
    with the 3 mm rule does not see it; fixed-M with the same pairing rule does."""
    v, f, q = box
    hand = ToyHand()
    pose, tr = _hover(12.0)
    objs = ObjectBatch([v], f)
    cfg = ForceOptConfig(iterations=150)
    tact = refine(hand, pose, tr, objs, region_force(TIP, 0.01), cfg)
    paper = refine(hand, pose, tr, objs, None, ForceOptConfig(mode="fixed", iterations=150))
    same = refine(hand, pose, tr, objs, None,
                  ForceOptConfig(mode="fixed", fixed_reach=True, iterations=150))
    start = refine(hand, pose, tr, objs, None, ForceOptConfig(mode="off"))
    assert _tip(hand, start, q) > 0.011
    assert _tip(hand, tact, q) < 0.006
    assert _tip(hand, paper, q) == pytest.approx(_tip(hand, start, q), abs=3e-4)
    assert _tip(hand, same, q) < 0.006
    assert same.diagnostics["pairs"][0] > paper.diagnostics["pairs"][0]


def test_relative_threshold_drops_ghost_regions(box):
    v, f, q = box
    hand = ToyHand()
    pose, tr = _hover(4.0, tz=0.014)
    force = region_force(TIP, 0.001) + region_force(0, 0.02)   # a weak ghost on the tip
    objs = ObjectBatch([v], f)
    # only the finger moves (the strong region's palm keypoint cannot follow its pull)
    kw = {"optimise_trans": False, "optimise_global_rot": False}
    plain = refine(hand, pose, tr, objs, force, ForceOptConfig(**kw))
    robust = refine(hand, pose, tr, objs, force, ForceOptConfig(force_rel_threshold=0.1, **kw))
    assert _tip(hand, plain, q) < 0.0025         # the ghost pulled the tip down
    assert _tip(hand, robust, q) > 0.0037        # ignored: the tip stays where it was


def test_persistence_keeps_majority_contacts_only():
    has = np.array([[0], [1], [0], [0], [1], [1], [1], [0]], bool)
    out = persistent(has, 1)
    # the isolated blip (frame 1) goes; the run of three stays, its ends included
    assert out[:, 0].tolist() == [False, False, False, False, True, True, True, False]
    assert persistent(has, 0) is has
    # in the optimiser: a one-frame force does not act, a persistent one does
    f = np.stack([region_force(TIP, 0.01)[0] if k in (1, 4, 5, 6) else np.zeros((24, 48))
                  for k in range(8)])
    reg = region_forces(f)
    assert (reg[:, TIP] > 0).sum() == 4
    with pytest.raises(ValueError, match="force_persist"):
        ForceOptConfig(force_persist=-1)


def test_per_joint_prior_sigmas_validate():
    ok = ForceOptConfig(prior_sigma_joint_rad=tuple((0.05, 0.2, 0.1) for _ in range(15)))
    assert ForceOptConfig.from_dict(ok.to_dict()) == ok
    with pytest.raises(ValueError, match="prior_sigma_joint_rad"):
        ForceOptConfig(prior_sigma_joint_rad=((0.1, 0.1, 0.1),))
