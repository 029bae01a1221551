"""The rich grasp model (recon/sim/grasp.py enrich_plan, capture simulate --grasp rich):
synergies and per-joint noise, fingers that take no part."""
from __future__ import annotations

import numpy as np
import pytest

from recon.sim.grasp import FINGERS, GRASPS, enrich_plan, make_plan


@pytest.fixture(scope="module")
def obj():
    from recon.sim.generate import SimConfig, object_for

    return object_for(SimConfig(seed=2), "bottle", 0)[0]


def _plans(obj, n=300):
    out = []
    for k in range(n):
        rng = np.random.default_rng([9, k])
        out.append(enrich_plan(make_plan(obj, rng, 40), rng))
    return out


def test_enriched_plans_share_a_synergy_and_vary_participation(obj):
    plans = _plans(obj)
    G = np.stack([p.joint_gain for p in plans])            # (n, 5, 3)
    assert G.min() >= 0.5 and G.max() <= 1.6
    i, m = FINGERS.index("index"), FINGERS.index("middle")
    # the hand-wide synergy: distal curl of index and middle move together, and against the
    # proximal joints
    assert np.corrcoef(G[:, i, 2], G[:, m, 2])[0, 1] > 0.4
    assert np.corrcoef(G[:, i, 2], G[:, m, 0])[0, 1] < -0.2
    A = np.stack([p.active for p in plans])
    assert A.sum(1).min() >= 2 and 0.05 < (~A).mean() < 0.4
    assert A[:, FINGERS.index("thumb")].mean() > A[:, FINGERS.index("little")].mean()
    a = _plans(obj, 3)
    np.testing.assert_array_equal(a[2].joint_gain, plans[2].joint_gain)   # deterministic


def test_passive_fingers_never_touch_and_active_ones_do(obj):
    """A rich grasp with a passive finger: none of that finger's taxels feel pressure in any
    frame, while the active fingers press."""
    from drivers.glove_layout import default_layout
    from recon.sim.generate import get_rig
    from recon.sim.sensor import IDEAL
    from recon.sim.simulate import simulate_sequence

    lay = default_layout()
    rig = get_rig("vitam-hand")
    prefix = {"index": "index", "middle": "middle", "ring": "ring", "little": "little",
              "thumb": "thumb"}
    for k in range(40):
        rng = np.random.default_rng([5, k])
        plan = enrich_plan(make_plan(obj, rng, 24), rng)
        if not plan.active.all():
            break
    else:
        pytest.fail("no rich plan with a passive finger in 40 draws")
    _, frames = simulate_sequence(obj, rig, rng, 24, plan=plan, sensor=IDEAL)
    P = np.stack([f.force_gt for f in frames])
    for i, f in enumerate(FINGERS):
        names = [j for j, n in enumerate(lay.region_names) if n.startswith(prefix[f])]
        taxels = np.isin(lay.region, names)
        if not plan.active[i]:
            assert P[:, taxels].max() == 0, f
    assert P.sum() > 0
    assert "rich" in GRASPS and "simple" in GRASPS


def test_hand_shape_variation_is_stored_and_reproduces_the_gt_hand(tmp_path):
    """--hand-shape: each sequence's hand has its own size and finger length, stored as
    ``betas``; posing the model with the frame's mano rows and those betas gives pc_hand."""
    import torch

    from drivers.hot import HotSequence, find_sequences
    from recon.hand import load
    from recon.hand.hot_adapter import hot_to_world_params
    from recon.sim.generate import SimConfig, generate

    generate(tmp_path, SimConfig(categories=("box",), sequences=3, frames=3, seed=8, depth=False,
                                 occupancy_points=0, hand_shape=1.0, sensor="ideal"))
    model = load()
    sizes = []
    for sq in find_sequences(tmp_path):
        pc, pt = HotSequence(sq)[2].pointcloud(), HotSequence(sq)[2].points()
        c, s = pc["norm"][:3], pc["norm"][3]
        b = pt["betas"]
        assert b.shape == (10,) and np.any(b[:2] != 0) and np.all(b[2:] == 0)
        th, tr = hot_to_world_params(pt["mano"])
        with torch.no_grad():
            out = model.forward(torch.as_tensor(th[None]), torch.as_tensor(tr[None]),
                                torch.as_tensor(b[None]))
        np.testing.assert_allclose(out.vertices[0].numpy(), pt["pc_hand"] * s + c, atol=3e-4)
        sizes.append(b[0])
    assert len(set(np.round(sizes, 6))) == 3
    with pytest.raises(ValueError, match="--hand-shape"):
        SimConfig(hand_shape=-1)
