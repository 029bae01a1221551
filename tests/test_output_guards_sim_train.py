"""`capture simulate` and `capture train` never overwrite or mix into earlier output: an --out
that holds a dataset / a run is refused (one line, nothing touched), output directories are
checked before any work starts, --resume needs a run to resume, the resolution is bounded."""
from __future__ import annotations

import hashlib
import signal
import subprocess
import time

import pytest

from helpers import CAPTURE, REPO, assert_one_line_error, run_capture

# a small, fast simulation: one box sequence, no depth rendering, no occupancy samples
FAST_SIM = ["--categories", "box", "--sequences", "1", "--no-depth", "--occupancy-points", "0",
            "--sensor", "ideal", "--quiet"]


def _snapshot(root):
    """{relative path: sha256} of every file under ``root``."""
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """A real 3-frame simulated dataset, written by the CLI into an existing empty directory
    (which is allowed)."""
    out = tmp_path_factory.mktemp("guard_sim") / "data"
    out.mkdir()
    r = run_capture("simulate", "--out", out, "--frames", "3", *FAST_SIM, timeout=240)
    assert r.returncode == 0, r.stderr
    assert "wrote 1 sequences" in r.stdout
    return out


def test_simulate_refuses_an_out_that_holds_a_dataset(dataset):
    before = _snapshot(dataset)
    assert any(k.endswith("sim.json") for k in before) and any(k.endswith(".lst") for k in before)
    r = run_capture("simulate", "--out", dataset, "--frames", "2", *FAST_SIM, timeout=240)
    assert_one_line_error(r)
    assert str(dataset) in r.stderr and "simulated dataset" in r.stderr
    assert "choose a new --out" in r.stderr
    assert _snapshot(dataset) == before                  # not one byte rewritten or added


def test_simulate_refuses_a_non_empty_out(tmp_path):
    out = tmp_path / "notes"
    out.mkdir()
    (out / "keep.txt").write_text("mine\n")
    r = run_capture("simulate", "--out", out, "--frames", "2", *FAST_SIM, timeout=240)
    assert_one_line_error(r)
    assert str(out) in r.stderr and "choose a new --out or remove it" in r.stderr
    assert _snapshot(out) == {"keep.txt": hashlib.sha256(b"mine\n").hexdigest()}


def test_generate_refuses_a_non_empty_directory(dataset):
    from recon.sim.generate import SimConfig, generate

    before = _snapshot(dataset)
    with pytest.raises(FileExistsError, match="not empty"):
        generate(dataset, SimConfig(categories=("box",), sequences=1, frames=2, depth=False,
                                    occupancy_points=0, sensor="ideal"))
    assert _snapshot(dataset) == before


def test_simulate_checks_the_output_directories_before_simulating(tmp_path):
    """Paths under a regular file (ENOTDIR: unwritable even as root) fail at once, before any
    sequence is simulated, and leave nothing behind."""
    blocker = tmp_path / "ro"
    blocker.write_text("a file, not a directory\n")
    out = tmp_path / "out"
    r = run_capture("simulate", "--out", out, "--frames", "2", "--sessions", blocker / "ss",
                    *FAST_SIM, timeout=240)
    assert_one_line_error(r)
    assert "--sessions" in r.stderr and str(blocker / "ss") in r.stderr
    assert not out.exists(), "the simulation ran before the --sessions check"
    r = run_capture("simulate", "--out", blocker / "out", "--frames", "2", *FAST_SIM,
                    timeout=240)
    assert_one_line_error(r)
    assert "--out" in r.stderr and str(blocker / "out") in r.stderr
    assert "internal error" not in r.stderr
    assert blocker.read_text() == "a file, not a directory\n"


def test_simulate_refuses_sessions_it_would_overwrite(tmp_path):
    sessions = tmp_path / "sessions"
    sessions.mkdir()
    (sessions / "box00-Sequence001-Depth001.h5").write_bytes(b"an earlier session")
    (sessions / "other.h5").write_bytes(b"unrelated")
    out = tmp_path / "out"
    r = run_capture("simulate", "--out", out, "--frames", "2", "--sessions", sessions, *FAST_SIM,
                    timeout=240)
    assert_one_line_error(r)
    assert "box00-Sequence001-Depth001.h5" in r.stderr and str(sessions) in r.stderr
    assert not out.exists(), "the simulation ran before the --sessions check"
    assert (sessions / "box00-Sequence001-Depth001.h5").read_bytes() == b"an earlier session"


def test_simulate_sessions_into_an_existing_directory(tmp_path):
    """Not refused: an existing --sessions directory with other files, and --sessions inside
    --out (the checks leave no directory behind that would make --out non-empty)."""
    sessions = tmp_path / "sessions"
    sessions.mkdir()
    (sessions / "other.h5").write_bytes(b"unrelated")
    r = run_capture("simulate", "--out", tmp_path / "a", "--frames", "2", "--sessions", sessions,
                    *FAST_SIM, timeout=240)
    assert r.returncode == 0, r.stderr
    assert (sessions / "box00-Sequence001-Depth001.h5").is_file()
    assert (sessions / "other.h5").read_bytes() == b"unrelated"
    r = run_capture("simulate", "--out", tmp_path / "b", "--frames", "2",
                    "--sessions", tmp_path / "b" / "sessions", *FAST_SIM, timeout=240)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "b" / "sessions" / "box00-Sequence001-Depth001.h5").is_file()


@pytest.mark.parametrize("res", ["100000x100000", "5000x400", "640x8"])
def test_simulate_bounds_the_resolution(tmp_path, res):
    r = run_capture("simulate", "--out", tmp_path / "o", "--sequences", "1", "--frames", "2",
                    "--resolution", res, "--quiet", timeout=240)
    assert_one_line_error(r)
    assert "internal error" not in r.stderr
    assert "--resolution" in r.stderr and "4096x4096" in r.stderr and res in r.stderr
    assert not (tmp_path / "o").exists()


# ---- capture train --------------------------------------------------------------------------------
TRAIN = ["--config", "tiny", "--epochs", "1", "--quiet"]


@pytest.fixture(scope="module")
def run_dir(tiny_box_sim, tmp_path_factory):
    """A real one-epoch tiny training run (the network tests' settings, no error model)."""
    from recon.net.config import NetConfig
    from recon.net.train import TrainConfig, train

    out = tmp_path_factory.mktemp("guard_run")
    train(TrainConfig(str(tiny_box_sim), str(out), NetConfig.tiny(batch_size=2).to_dict(),
                      epochs=1, seed=1, error_model=False, val_sequences=1, val_frames=1))
    assert (out / "last.safetensors").is_file() and (out / "log.csv").is_file()
    return out


def test_train_refuses_to_overwrite_a_run(tiny_box_sim, run_dir):
    before = _snapshot(run_dir)
    r = run_capture("train", "--data", tiny_box_sim, *TRAIN, "--out", run_dir, timeout=300)
    assert_one_line_error(r)
    assert f"{run_dir} already holds a training run" in r.stderr
    assert "--resume continues it, or choose another --out" in r.stderr
    assert _snapshot(run_dir) == before


def test_train_refuses_a_log_without_a_checkpoint(tiny_box_sim, tmp_path):
    """An interrupted first epoch leaves OUT/log.csv only: still a run, not overwritten."""
    (tmp_path / "log.csv").write_text("epoch,loss\n")
    r = run_capture("train", "--data", tiny_box_sim, *TRAIN, "--out", tmp_path, timeout=300)
    assert_one_line_error(r)
    assert "already holds a training run" in r.stderr
    assert (tmp_path / "log.csv").read_text() == "epoch,loss\n"


def test_train_resume_needs_a_checkpoint(tiny_box_sim, tmp_path):
    for out in (tmp_path / "new", tmp_path):            # absent, and an existing empty directory
        r = run_capture("train", "--data", tiny_box_sim, *TRAIN, "--out", out, "--resume",
                        timeout=300)
        assert_one_line_error(r)
        assert "nothing to resume" in r.stderr and str(out) in r.stderr
        assert not (out / "last.safetensors").exists() and not (out / "log.csv").exists()


def test_train_resume_continues_a_run(tiny_box_sim, run_dir):
    """--resume of the run (already at --epochs 1) is accepted and keeps its history."""
    r = run_capture("train", "--data", tiny_box_sim, *TRAIN, "--out", run_dir, "--resume",
                    timeout=300)
    assert r.returncode == 0, r.stderr
    assert "trained 1 epochs" in r.stdout
    rows = (run_dir / "log.csv").read_text().splitlines()
    assert len(rows) == 2                                 # header + the one epoch, not rewritten


def test_an_interrupted_simulation_says_what_it_left(tmp_path):
    out = tmp_path / "sim"
    p = subprocess.Popen(CAPTURE + ["simulate", "--out", str(out), "--sequences", "6", "--frames",
                                    "40", "--occupancy-points", "0", "--quiet"], cwd=REPO,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not out.exists() and time.monotonic() < deadline:   # started writing
        time.sleep(0.1)
    time.sleep(0.5)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    assert "Traceback" not in err and "holds a partial dataset: remove it" in err, err
