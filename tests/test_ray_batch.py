"""The Ray path: a two-session batch on a real local Ray instance (ray.init(num_cpus=2), one
start for this module) gives the same results as the in-process run."""
from __future__ import annotations

import time

import numpy as np
import pytest

from helpers import recon_data as R
from recon.reconstruct import batch
from sessions.reconstruction import open_reconstruction

# a Ray instance takes both cores and its own worker processes: run alone
pytestmark = pytest.mark.serial


@pytest.fixture(scope="module")
def ray_local():
    import ray

    t0 = time.perf_counter()
    res = batch.connect_ray("local", num_cpus=2)
    print(f"ray start: {time.perf_counter() - t0:.1f} s, {res.get('CPU')} CPUs")
    yield ray
    ray.shutdown()


def test_ray_batch_equals_in_process(ray_local, tiny_box_sim, tmp_path):
    sessions = R.sessions_of(tiny_box_sim)
    assert len(sessions) == 2
    cfg = R.fast_config()
    local = batch.run_local(sessions, tmp_path / "local", cfg, model=R.model())
    seen = []
    remote = batch.run_ray(sessions, tmp_path / "ray", cfg, workers=2, on_done=seen.append)
    assert [s.status for s in local] == ["done", "done"], [s.reason for s in local]
    assert [s.status for s in remote] == ["done", "done"], [s.reason for s in remote]
    assert len(seen) == 2
    for a, b in zip(local, remote):
        assert a.frames == b.frames == R.FRAMES
        with open_reconstruction(a.out) as ra, open_reconstruction(b.out) as rb:
            assert rb.source == ra.source and rb.model["sha256"] == ra.model["sha256"]
            assert ra.status == rb.status == "complete"
            for i in range(ra.frames):
                for refined in (False, True):
                    ha, hb = ra.hand(i, refined), rb.hand(i, refined)
                    assert np.allclose(ha.pose, hb.pose, atol=1e-5)
                    assert np.allclose(ha.vertices, hb.vertices, atol=1e-5)
                va, fa = ra.object_mesh(i)
                vb, fb = rb.object_mesh(i)
                assert np.array_equal(fa, fb) and np.allclose(va, vb, atol=1e-5)
                assert np.array_equal(ra.contact(i), rb.contact(i))
    # a finished batch is a no-op on Ray too; a missing session fails with a reason, once retried
    again = batch.run_ray([*sessions, tmp_path / "missing.h5"], tmp_path / "ray", cfg, workers=2)
    assert [s.status for s in again] == ["up-to-date", "up-to-date", "skipped"]
    assert "no such file" in again[2].reason
