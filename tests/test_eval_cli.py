"""`capture eval refine|ablation` through the CLI entry point (in-process ``capture.cli.main``,
and one real subprocess), on HOT-style data.

The data: a few frames of the real HOT sample (GT poses posed with the built-in hand) copied
into a temporary HOT tree, and the simulator's output when it is importable.
"""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from helpers import REPO, run_capture


class _Result:
    def __init__(self, returncode: int, stdout: str, stderr: str) -> None:
        self.returncode, self.stdout, self.stderr = returncode, stdout, stderr


@pytest.fixture
def _capture(capsys):
    """Run ``capture ARGS`` in this process (torch is imported once for the whole module)."""
    from capture.cli import main

    def run(*args: str) -> _Result:
        try:
            rc = main(list(args))
        except SystemExit as e:   # argparse errors
            rc = e.code
        out = capsys.readouterr()
        return _Result(rc, out.out, out.err)

    return run


def test_subprocess_entry_point_reports_one_line(tmp_path):
    # the real entry point in a child process (``python -m capture``, as the console script)
    r = run_capture("eval", "refine", "--data", tmp_path / "nope")
    assert r.returncode == 1
    assert "no such directory" in r.stderr and len(r.stderr.strip().splitlines()) == 1


@pytest.fixture(scope="module")
def small_hot(hot_sample_seq, tmp_path_factory) -> Path:
    """Frames 2-5 of the HOT sample (hand in contact) as their own HOT tree."""
    root = tmp_path_factory.mktemp("hot") / "000" / "bottle05" / "Sequence001" / "Depth013"
    for k, i in enumerate(range(2, 6), start=1):
        shutil.copytree(hot_sample_seq / f"Frame{i:03d}", root / f"Frame{k:03d}")
    return root.parents[2]


def test_refine_json_schema_and_improvement(_capture, small_hot):
    r = _capture("eval", "refine", "--data", str(small_hot), "--noise-mm", "10", "--seed", "3",
                 "--iterations", "30", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert set(out) == {"before", "after", "ms_per_frame", "frames", "mode", "pairs"}
    for k in ("before", "after"):
        assert set(out[k]) == {"mpjpe_mm", "pd_mm", "ciou_pct"}
    assert out["frames"] == 4 and out["mode"] == "tactile" and out["pairs"] == "keypoints"
    assert out["before"]["mpjpe_mm"] == pytest.approx(10.0, abs=0.05)   # the noise model's target
    assert out["ms_per_frame"] > 0
    # the same seed gives the same start; off mode changes nothing
    r2 = _capture("eval", "refine", "--data", str(small_hot), "--noise-mm", "10", "--seed", "3",
                  "--mode", "off", "--json")
    off = json.loads(r2.stdout)
    assert off["before"] == out["before"] and off["after"] == off["before"]


def test_joints_noise_model_hits_target_and_is_seeded(_capture, small_hot):
    """Per-joint voting noise + IK: the start hits --noise-mm (within the secant tolerance),
    the same seed gives the same start, and another seed another one."""
    args = ["eval", "refine", "--data", str(small_hot), "--noise-mm", "10", "--noise-model",
            "joints", "--mode", "off", "--json"]
    a = json.loads(_capture(*args, "--seed", "1").stdout)
    b = json.loads(_capture(*args, "--seed", "1").stdout)
    c = json.loads(_capture(*args, "--seed", "2").stdout)
    assert a["before"]["mpjpe_mm"] == pytest.approx(10.0, rel=0.02)
    assert a["before"] == b["before"] and c["before"] != a["before"]


def test_prior_choice_and_progress_bar(_capture, small_hot):
    """--prior paper is the paper's plain L_o (a different result from the default net prior);
    a progress bar in frames goes to stderr (stdout stays one JSON object) unless --quiet."""
    args = ["eval", "refine", "--data", str(small_hot), "--noise-mm", "10", "--seed", "3",
            "--iterations", "20", "--json"]
    net = _capture(*args)
    assert net.returncode == 0, net.stderr
    assert "refine" in net.stderr and "4/4" in net.stderr and "frame" in net.stderr
    paper = _capture(*args, "--prior", "paper", "--quiet")
    assert paper.returncode == 0 and paper.stderr == ""
    a, b = json.loads(net.stdout), json.loads(paper.stdout)
    assert a["before"] == b["before"] and a["after"] != b["after"]
    bad = _capture(*args, "--prior", "flat")
    assert bad.returncode == 2 and "--prior must be net or paper" in bad.stderr
    bad = _capture(*args, "--prior", "nope.json")
    assert bad.returncode == 2 and "--prior nope.json: no such file" in bad.stderr
    import h5py
    with h5py.File(small_hot.parent / "rec.h5", "w"):
        pass                                      # an HDF5 file is neither a prior nor a checkpoint
    bad = _capture(*args, "--prior", str(small_hot.parent / "rec.h5"))
    assert bad.returncode == 1 and "not a tracking-net checkpoint (it is an HDF5 file)" in bad.stderr
    assert "internal error" not in bad.stderr


def test_streaming_evaluation_and_correlated_noise(_capture, small_hot):
    """--streaming refines frame by frame (the near-live path) from the same start as the
    batch; --noise-corr draws a different, still calibrated start; bad values are refused."""
    args = ["eval", "refine", "--data", str(small_hot), "--noise-mm", "10", "--seed", "3",
            "--iterations", "20", "--json", "--quiet"]
    batch = json.loads(_capture(*args).stdout)
    stream = _capture(*args, "--streaming")
    assert stream.returncode == 0, stream.stderr
    st = json.loads(stream.stdout)
    assert st["before"] == batch["before"] and st["frames"] == 4
    assert st["after"] != batch["after"]
    corr = json.loads(_capture(*args, "--noise-corr", "0.8").stdout)
    assert corr["before"]["mpjpe_mm"] == pytest.approx(10.0, abs=0.05)
    assert corr["before"] != batch["before"]
    bad = _capture(*args, "--noise-corr", "1.0")
    assert bad.returncode == 2 and "--noise-corr" in bad.stderr


def test_correlated_noise_is_an_ar1_process():
    from recon.eval_refine import correlate

    x = np.random.default_rng(0).normal(size=(20000, 3))
    y = correlate(x, 0.9)
    assert np.allclose(y.std(0), 1.0, atol=0.05)
    lag1 = (y[1:] * y[:-1]).mean(0) / y.var(0)
    assert np.allclose(lag1, 0.9, atol=0.02)
    assert correlate(x, 0.0) is x


def test_refine_text_report(_capture, small_hot):
    r = _capture("eval", "refine", "--data", str(small_hot), "--mode", "fixed", "--iterations",
                 "10", "--max-frames", "2", "--noise-mm", "8")
    assert r.returncode == 0, r.stderr
    assert "before" in r.stdout and "after" in r.stdout and "ms per frame" in r.stdout


def test_ablation_table(_capture, small_hot):
    r = _capture("eval", "ablation", "--data", str(small_hot), "--iterations", "5",
                 "--max-frames", "2")
    assert r.returncode == 0, r.stderr
    for name in ("net only", "full", "w/o B", "w/o E", "w/o L_r", "w/o L_o", "fixed-M",
                 "all vertices"):
        assert name in r.stdout
    assert "11.3" in r.stdout   # the paper's full-optimisation MPJPE, side by side


def test_missing_dir(_capture, tmp_path):
    r = _capture("eval", "refine", "--data", str(tmp_path / "nope"))
    assert r.returncode != 0
    assert "no such directory" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_dir_without_gt(_capture, tmp_path):
    from drivers.hot import write_frame

    d = tmp_path / "000" / "thing" / "Sequence001" / "Depth001"
    pc = {"points": np.zeros((10, 3)), "force": np.zeros((24, 48)),
          "pc_ply": np.random.default_rng(0).normal(size=(50, 3)).astype(np.float32)}
    write_frame(d / "Frame001", pc, {"points": np.zeros((5, 3), np.float32)})
    r = _capture("eval", "refine", "--data", str(tmp_path))
    assert r.returncode != 0
    assert "no ground truth" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    # a directory with no HOT sequences at all
    empty = tmp_path / "empty"
    empty.mkdir()
    r = _capture("eval", "refine", "--data", str(empty))
    assert r.returncode != 0 and "no HOT sequences" in r.stderr


@pytest.mark.parametrize("args, needle", [
    (["--mode", "magic"], "--mode must be one of"),
    (["--pairs", "faces"], "--pairs must be one of"),
    (["--noise-mm", "-1"], "--noise-mm"),
    (["--noise-model", "gauss"], "--noise-model must be"),
])
def test_bad_options(_capture, tmp_path, args, needle):
    r = _capture("eval", "refine", "--data", str(tmp_path), *args)
    assert r.returncode == 2
    assert needle in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_no_subcommand(_capture):
    r = _capture("eval")
    assert r.returncode == 2 and "capture eval refine" in r.stderr


def test_evaluation_of_more_frames_than_open3d_holds_scenes(tmp_path):
    """1100 frames (Open3D crashes the process past ~1000 live raycasting scenes): the evaluator
    scores them all, keeping only one sequence's object meshes alive. In a subprocess, so a crash fails the test."""
    script = """
import numpy as np, open3d as o3d
from recon.eval_refine import Evaluator, GTSequence
from recon.force_hand import HotHandForward
m = o3d.geometry.TriangleMesh.create_sphere(0.04, 12)
v, f = np.asarray(m.vertices) + [0.0, 0.0, -0.06], np.asarray(m.triangles)
T = 50
seqs = [GTSequence(f"s{k}", None, 1.0, np.zeros(3), np.zeros((T, 48)), np.zeros((T, 3)),
                   np.zeros((T, 24, 48)), [v] * T, f) for k in range(22)]
ev = Evaluator(seqs, HotHandForward.load(convention="model"), noise_mm=0.0)
pd = np.concatenate([m.per_frame_pd_mm for m in ev._before])
print(len(pd), pd.min(), pd.max())
"""
    r = subprocess.run([sys.executable, "-c", script], cwd=REPO, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    frames, lo, hi = r.stdout.split()
    # every frame scored against its own mesh: the same hand in the same ball everywhere
    assert int(frames) == 1100 and 0.0 < float(lo) == float(hi)
