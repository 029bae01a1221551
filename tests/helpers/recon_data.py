"""Shared inputs of the reconstruction tests, built once per test process (cached): sessions
imported (sessions.hot_io) from a simulated data set (the ``tiny_box_sim`` fixture: two 2-frame
box grasps with ground truth), a tiny random-init tracking-net checkpoint, small self-made
sessions.

Everything lives in one temporary folder removed at exit; tests copy what they modify."""
from __future__ import annotations

import atexit
import shutil
import tempfile
from functools import lru_cache
from pathlib import Path

FRAMES = 2
"""Frames per sequence of ``tiny_box_sim``."""


@lru_cache(maxsize=1)
def root() -> Path:
    d = Path(tempfile.mkdtemp(prefix="vitam-recon-tests-"))
    atexit.register(shutil.rmtree, d, True)
    return d


@lru_cache(maxsize=4)
def sessions_of(data: Path) -> tuple[Path, ...]:
    """Every sequence of a HOT-layout folder imported as a session (cached per folder)."""
    from recon.sim.generate import write_sessions

    out = root() / f"sessions-{len(list(root().iterdir()))}"
    return tuple(sorted(Path(p) for p in write_sessions(data, out)))


@lru_cache(maxsize=1)
def checkpoint() -> Path:
    from helpers.recon_model import tiny_checkpoint

    return tiny_checkpoint(root() / "tiny-net.safetensors")


@lru_cache(maxsize=1)
def model():
    """The tiny checkpoint loaded once (recon.reconstruct.Model)."""
    from recon.reconstruct import load_model

    return load_model(checkpoint())


def fast_config(**kw):
    """A ReconstructConfig that keeps the tests quick (few refinement iterations, one thread)."""
    from recon.reconstruct import ReconstructConfig

    base = dict(model=str(checkpoint()), chunk=3, threads=1, force_opt={"iterations": 8})
    base.update(kw)
    return ReconstructConfig(**base)


def fast_overrides(**kw) -> dict:
    """``fast_config`` as the Reconstruction tab's config overrides (the tab picks the model)."""
    d = fast_config(**kw).to_dict()
    d.pop("model")
    return d


def wait_batch(qtbot, view, job, timeout_ms: int = 60000) -> dict:
    """Wait for a Reconstruction tab's batch ``job`` to end; the first session's summary."""
    assert job is not None
    qtbot.waitUntil(lambda: not job.running, timeout=timeout_ms)
    return view.batch_results.get(0, {})


def points_session(path, frames: int = 3, glove: bool = True, seed: int = 0, clouds=None) -> Path:
    """A small finished session written with SessionWriter: camera-frame point clouds (metres,
    ``clouds`` or random ones 0.5 m in front of the camera), no extrinsics, and (``glove``) a
    glove frame at each camera frame's time."""
    import numpy as np

    from sessions.writer import SessionWriter, WriterConfig

    rng = np.random.default_rng(seed)
    w = SessionWriter(path, glove=glove, camera_kind="points", points_frame="camera",
                      config=WriterConfig(swmr=False))
    dt = 33_333_333
    for i in range(frames):
        c = clouds[i] if clouds is not None else rng.normal(0, 0.03, (400, 3)) + [0, 0, 0.5]
        t = 1_000_000_000 + i * dt
        w.append_points([np.asarray(c, np.float32)], [t], [t], [i])
        if glove:
            w.append_glove(rng.integers(0, 50, (1, 24, 48)), [t + 1000], [i])
    w.close(final={"frames": {"glove": frames if glove else 0, "camera": frames}, "clean": True})
    return Path(path)
