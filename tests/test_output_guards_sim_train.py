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


# ---- interruptions, bounds, incomplete output (audit) -------------------------------------------
def _children(pid: int) -> set[int]:
    """Pids of the live processes whose parent is ``pid`` (Linux /proc)."""
    out = set()
    for st in __import__("pathlib").Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = st.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.add(int(st.parent.name))
    return out


def _alive(pid: int) -> bool:
    import os

    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    st = __import__("pathlib").Path(f"/proc/{pid}/stat")
    return not (st.exists() and st.read_text().rsplit(")", 1)[1].split()[0] == "Z")


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_stops_a_parallel_simulation_and_its_workers_at_once(tmp_path, sig):
    """--workers 2: the run stops within seconds (queued sequences are not simulated first),
    one line, exit 130, no worker left running, and the output is marked incomplete."""
    from recon.sim.generate import INCOMPLETE

    out = tmp_path / "sim"
    p = subprocess.Popen(CAPTURE + ["simulate", "--out", str(out), "--sequences", "12",
                                    "--frames", "100", "--no-depth", "--occupancy-points", "0",
                                    "--workers", "2", "--quiet"], cwd=REPO,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not list(out.glob("*/*/Sequence*/sim.json")) and time.monotonic() < deadline:
        time.sleep(0.1)                                  # the workers are simulating
    workers = _children(p.pid)
    assert workers, "no worker processes"
    p.send_signal(sig)
    t0 = time.monotonic()
    _, err = p.communicate(timeout=60)
    assert time.monotonic() - t0 < 15, "waited for the queued sequences"
    assert p.returncode == 130, err
    assert "Traceback" not in err and "holds a partial dataset" in err, err
    assert [l for l in err.splitlines() if l.strip()][-1].startswith("capture simulate: error:")
    assert (out / INCOMPLETE).is_file()
    assert len(list(out.glob("*/*/Sequence*/sim.json"))) < 12
    deadline = time.monotonic() + 10
    while any(_alive(w) for w in workers) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(_alive(w) for w in workers), "worker processes outlived the command"


def test_workers_die_with_a_killed_simulation(tmp_path):
    """SIGKILL of the command (no handler can run): its workers stop too, they do not go on
    writing into --out."""
    out = tmp_path / "sim"
    p = subprocess.Popen(CAPTURE + ["simulate", "--out", str(out), "--sequences", "12",
                                    "--frames", "100", "--no-depth", "--occupancy-points", "0",
                                    "--workers", "2", "--quiet"], cwd=REPO,
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while not list(out.glob("*/*/Sequence*/sim.json")) and time.monotonic() < deadline:
        time.sleep(0.1)
    workers = _children(p.pid)
    assert workers
    p.kill()
    p.wait(timeout=30)
    deadline = time.monotonic() + 10
    while any(_alive(w) for w in workers) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(_alive(w) for w in workers)


def test_readers_refuse_an_incomplete_simulation(dataset, tiny_box_sim, tmp_path):
    """An interrupted run's marker: sim-stats and train refuse the root (and a sequence in it),
    and simulate names it when refusing the --out."""
    import shutil

    from recon.sim.generate import INCOMPLETE

    part = tmp_path / "part"
    shutil.copytree(dataset, part)
    (part / INCOMPLETE).write_text("interrupted\n")
    seq = next(part.glob("*/*/Sequence*/Depth*"))
    for sim in (part, seq):
        r = run_capture("sim-stats", "--real", dataset, "--sim", sim, "--quiet", timeout=240)
        assert_one_line_error(r)
        assert "incomplete simulation" in r.stderr and f"remove {part.resolve()}" in r.stderr
    r = run_capture("train", "--data", part, *TRAIN, "--out", tmp_path / "run", timeout=300)
    assert_one_line_error(r)
    assert "incomplete simulation" in r.stderr
    assert not (tmp_path / "run" / "log.csv").exists()
    r = run_capture("simulate", "--out", part, "--frames", "2", *FAST_SIM, timeout=240)
    assert_one_line_error(r)
    assert "incomplete simulated dataset" in r.stderr
    from recon.sim.generate import holds_dataset
    assert holds_dataset(dataset) and not (dataset / INCOMPLETE).exists()   # a finished run


@pytest.mark.parametrize("args, msg", [
    (["--sequences", "100000000000"], "--sequences must be between 1 and 100000"),
    (["--views", "1000000000"], "--views must be between 1 and 64"),
    (["--occupancy-points", "1000000000000"], "--occupancy-points must be between 0 and"),
])
def test_simulate_bounds_sizes_at_once(tmp_path, args, msg):
    """Sizes that would hang building the job list or run out of memory mid-run are refused
    before anything is written."""
    base = ["--categories", "box", "--frames", "2", "--no-depth", "--quiet"]
    r = run_capture("simulate", "--out", tmp_path / "o", *base, *args, timeout=120)
    assert_one_line_error(r)
    assert msg in r.stderr and "internal error" not in r.stderr
    assert not (tmp_path / "o").exists()


def test_train_interrupted_in_its_first_epoch_leaves_no_run(tiny_box_sim, tmp_path):
    """An interruption before the first checkpoint leaves no log.csv: the same --out takes a
    new run (before, a header-only log.csv made it 'a run' that --resume could not continue)."""
    from recon.net.config import NetConfig
    from recon.net.train import TrainConfig, check_out, train

    def stop(epoch, batch, n_batches, terms):
        raise KeyboardInterrupt

    out = tmp_path / "run"
    cfg = TrainConfig(str(tiny_box_sim), str(out), NetConfig.tiny(batch_size=2).to_dict(),
                      epochs=1, seed=1, error_model=False, val_sequences=1, val_frames=1)
    with pytest.raises(KeyboardInterrupt):
        train(cfg, stop)
    assert not (out / "log.csv").exists() and not (out / "last.safetensors").exists()
    check_out(out, resume=False)                          # accepted
    res = train(cfg)
    assert [r["epoch"] for r in res.history] == [1]


def test_train_resume_adds_the_log_row_an_interruption_lost(tiny_box_sim, tmp_path):
    """Checkpoint saved, interrupted before its log row: --resume logs that epoch too."""
    import csv as _csv

    from recon.net.config import NetConfig
    from recon.net.train import TrainConfig, train

    out = tmp_path / "run"
    kw = dict(seed=1, error_model=False, val_sequences=1, val_frames=1)
    net = NetConfig.tiny(batch_size=2).to_dict()
    train(TrainConfig(str(tiny_box_sim), str(out), net, epochs=1, **kw))
    log = out / "log.csv"
    log.write_text(log.read_text().splitlines()[0] + "\n")   # the row of epoch 1 never written
    train(TrainConfig(str(tiny_box_sim), str(out), net, epochs=2, resume=True, **kw))
    assert [int(r["epoch"]) for r in _csv.DictReader(log.open())] == [2]   # header-only: as before
    # with epoch 1 logged and epoch 2 lost: resuming to 3 logs 2 and 3
    log.write_text(log.read_text().splitlines()[0] + "\n1,0,0\n")
    train(TrainConfig(str(tiny_box_sim), str(out), net, epochs=3, resume=True, **kw))
    assert [int(r["epoch"]) for r in _csv.DictReader(log.open())] == [1, 2, 3]


def test_train_sigterm_is_one_line_and_the_run_continues(tiny_box_sim, tmp_path):
    """SIGTERM mid-run: exit 130 with one line that says what was kept; the --out is either
    a run that --resume continues or no run at all (a new run is accepted)."""
    out = tmp_path / "run"
    p = subprocess.Popen(CAPTURE + ["train", "--data", str(tiny_box_sim), "--config", "tiny",
                                    "--epochs", "50", "--quiet", "--out", str(out)], cwd=REPO,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not (out / "tb").exists() and time.monotonic() < deadline:     # training started
        time.sleep(0.1)
    time.sleep(1.0)
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    lines = [l for l in err.splitlines() if l.strip() and not l.startswith("[Open3D")]
    assert "Traceback" not in err and len(lines) == 1 and "interrupted" in lines[0], err
    if (out / "last.safetensors").is_file():
        assert "--resume continues" in err
        r = run_capture("train", "--data", tiny_box_sim, *TRAIN, "--out", out, "--resume",
                        timeout=300)
    else:
        assert "nothing saved" in err and not (out / "log.csv").exists()
        r = run_capture("train", "--data", tiny_box_sim, *TRAIN, "--out", out, timeout=300)
    assert r.returncode == 0, r.stderr


@pytest.mark.parametrize("args, msg", [
    (["--threads", "100000"], "--threads"),             # torch crashed with SIGSEGV
    (["--lr-scale", "nan"], "--lr-scale"),
    (["--val-data", "EMPTY"], "no sequences to validate on"),
    (["--out", "FILE/sub"], "is not a writable directory"),
])
def test_train_bad_options_are_one_line(tiny_box_sim, tmp_path, args, msg):
    (tmp_path / "empty").mkdir()
    (tmp_path / "file").write_text("x\n")
    args = [a.replace("EMPTY", str(tmp_path / "empty")).replace("FILE", str(tmp_path / "file"))
            for a in args]
    out = [] if "--out" in args else ["--out", str(tmp_path / "run")]
    r = run_capture("train", "--data", tiny_box_sim, *TRAIN, *out, *args, timeout=300)
    assert_one_line_error(r)
    assert msg in r.stderr and "internal error" not in r.stderr
    assert not (tmp_path / "run" / "log.csv").exists()


def test_train_refuses_data_simulated_without_depth(dataset, tmp_path):
    """FAST_SIM data has no point clouds: refused up front, not in the first batch."""
    r = run_capture("train", "--data", dataset, "--val-data", dataset, *TRAIN,
                    "--out", tmp_path / "run", timeout=300)
    assert_one_line_error(r)
    assert "without depth" in r.stderr
