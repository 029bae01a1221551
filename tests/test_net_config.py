"""recon.net.config: presets, validation, round trip."""
from __future__ import annotations

import json

import pytest

from recon.net.config import LossWeights, NetConfig


def test_paper_preset_has_the_papers_sizes_and_weights():
    c = NetConfig.paper()
    assert (c.n_points, c.grid, c.feat_dim, c.disp_dim) == (1024, 64, 128, 64)
    assert (c.loss.flow, c.loss.sdf, c.loss.hand, c.loss.contact) == (0.01, 0.5, 1.0, 0.05)
    assert c.contact_lc == pytest.approx(0.003)
    assert len(c.sa_npoints) == 3


@pytest.mark.parametrize("name", ["paper", "cpu", "tiny"])
def test_round_trip_through_json(name):
    c = NetConfig.preset(name)
    d = json.loads(json.dumps(c.to_dict()))
    assert NetConfig.from_dict(d) == c


def test_cpu_is_smaller_than_paper():
    c, p = NetConfig.cpu(), NetConfig.paper()
    assert c.n_points < p.n_points and c.grid < p.grid and c.feat_dim < p.feat_dim


@pytest.mark.parametrize("kw", [dict(n_points=0), dict(planes="cube"), dict(feat_dim=30, heads=4),
                                dict(sa_npoints=(2000, 10, 5)), dict(sa_k=(4, 4)),
                                dict(grid=30), dict(half_extent=-1.0), dict(flow_level=7),
                                dict(n_points=True)])
def test_invalid_settings_are_refused(kw):
    with pytest.raises(ValueError):
        NetConfig.paper(**kw)


def test_unknown_keys_and_bad_weights_are_refused():
    d = NetConfig.cpu().to_dict()
    with pytest.raises(ValueError, match="unknown"):
        NetConfig.from_dict({**d, "n_pionts": 3})
    with pytest.raises(ValueError, match="unknown loss"):
        NetConfig.from_dict({**d, "loss": {"flw": 1.0}})
    with pytest.raises(ValueError):
        LossWeights(sdf=-1.0)
    with pytest.raises(ValueError):
        NetConfig.preset("huge")
