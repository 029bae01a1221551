"""capture reconstruct as a user runs it: a real subprocess killed with SIGKILL and resumed,
damaged and foreign sessions skipped with one line while the others go on, one-line errors."""
from __future__ import annotations

import json
import shutil
import signal
import subprocess
import time

import numpy as np
import pytest

from helpers import CAPTURE, REPO, assert_one_line_error, run_capture
from helpers import recon_data as R
from sessions.reconstruction import open_reconstruction, result_path


def test_sigkill_then_resume(tmp_path):
    n = 4
    rng = np.random.default_rng(4)
    clouds = [rng.normal(0, 0.03, (300, 3)) + [0.01 * i, 0, 0.5] for i in range(n)]
    s = R.points_session(tmp_path / "long.h5", frames=n, glove=False, clouds=clouds)
    out = tmp_path / "out"
    args = [str(s), "--out", str(out), "--model", str(R.checkpoint()), "--chunk", "1",
            "--threads", "1"]
    proc = subprocess.Popen(CAPTURE + ["reconstruct", *args], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    res = result_path(s, out)
    deadline = time.monotonic() + 120
    frames = 0
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            if res.exists():
                try:
                    with open_reconstruction(res) as r:     # read while it is being written
                        frames = r.frames
                except Exception:
                    frames = 0
                if frames >= 1:
                    break
            time.sleep(0.05)
        assert proc.poll() is None, "finished before it could be killed: " + proc.stderr.read()
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    with open_reconstruction(res) as r:
        assert r.status == "partial" and 1 <= r.frames < n
        kept = r.frames
        before = [r.hand(i).vertices.copy() for i in range(kept)]
    # without --resume: refused with a reason, nothing changed (the library call the CLI
    # makes; in-process to save a second interpreter start)
    from recon.reconstruct import ReconstructConfig, reconstruct_session
    cfg = ReconstructConfig(model=str(R.checkpoint()), chunk=1, threads=1)
    no = reconstruct_session(s, out, cfg, model=R.model())
    assert no.status == "skipped" and no.remedy == "resume_or_restart"
    summ = reconstruct_session(s, out, cfg, model=R.model(), resume=True)
    assert summ.status == "done" and summ.resumed_from >= kept and summ.frames == n
    with open_reconstruction(res) as r:
        assert r.status == "complete" and r.frames == n
        assert np.array_equal(r.camera_index, np.arange(n))
        for i in range(kept):
            assert np.array_equal(r.hand(i).vertices, before[i])


def test_bad_sessions_are_skipped_and_the_others_go_on(tmp_path, tiny_box_sim, capsys):
    from capture.cli import main

    good = R.sessions_of(tiny_box_sim)[0]
    trunc = tmp_path / "trunc.h5"
    data = good.read_bytes()
    trunc.write_bytes(data[: len(data) // 2])
    junk = tmp_path / "junk.h5"
    junk.write_text("not a session")
    foreign = tmp_path / "res.h5"
    ok = tmp_path / "good.h5"
    shutil.copy(good, ok)
    rc = main(["reconstruct", str(trunc), str(junk), str(ok), "--model", str(R.checkpoint()),
               "--threads", "1", "--frames", "0:1"])
    out = capsys.readouterr()
    assert rc == 1, out.out + out.err
    lines = out.out.splitlines()
    row = {l.split()[0]: l for l in lines if l and not l.startswith(" ")}
    assert "skipped" in row["trunc.h5"] and "skipped" in row["junk.h5"]
    assert "done" in row["good.h5"]
    assert any("truncated" in l or "damaged" in l for l in lines)
    assert "2 of 3 session(s) not reconstructed" in out.out
    # --json is strict JSON: the up-to-date row's undefined timings are null, not NaN
    rc = main(["reconstruct", str(ok), "--model", str(R.checkpoint()), "--threads", "1",
               "--frames", "0:1", "--json"])
    doc = capsys.readouterr().out.strip().splitlines()[-1]
    rows = json.loads(doc, parse_constant=lambda c: pytest.fail(f"{c} in --json output"))
    assert rc == 0 and [r["status"] for r in rows] == ["up-to-date"]
    assert rows[0]["remedy"] == "redo" and rows[0]["reason"].endswith("; --force to redo")
    # the table says it the same way
    assert main(["reconstruct", str(ok), "--model", str(R.checkpoint()), "--threads", "1",
                 "--frames", "0:1"]) == 0
    assert "    already reconstructed; --force to redo" in capsys.readouterr().out.splitlines()
    # a result file is not a session
    from recon.reconstruct import reconstruct_session
    shutil.copy(result_path(ok), foreign)
    summ = reconstruct_session(foreign, None, R.fast_config(), model=R.model())
    assert summ.status == "skipped" and "not a ViTaM session" in summ.reason


def test_one_line_errors(tmp_path, capsys):
    from capture.cli import main

    s = R.points_session(tmp_path / "s.h5", frames=1)
    # through a real interpreter once: the error path that loads the model
    p = run_capture("reconstruct", s, "--model", tmp_path / "none.safetensors")
    assert_one_line_error(p)
    assert "no such checkpoint" in p.stderr
    for args, what in ((["--out", str(s)], "is a file"), (["--ray", "nowhere:1"], "Ray")):
        assert main(["reconstruct", str(s), "--model", str(R.checkpoint()), *args]) == 1
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and what in err[0]
    for frames, what in (("5:2", "B must be greater than A"), ("-1:3", "count from 0"),
                         ("0:-1", "count from 0")):
        p = run_capture("reconstruct", s, f"--frames={frames}")
        assert_one_line_error(p)
        assert what in p.stderr, p.stderr
    assert main(["reconstruct", str(s), "--model", str(R.checkpoint()), "--frames", "100:200"]) == 1
    out = capsys.readouterr()
    assert "no frames to reconstruct in --frames 100:200 (the session has 1 camera frames)" in out.err
    # a file that is not a checkpoint: one line, in-process and before any Ray worker starts
    for args in ([], ["--ray", "local", "--workers", "1"]):
        assert main(["reconstruct", str(s), "--model", str(s), *args]) == 1
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "not a tracking-net checkpoint (it is an HDF5 file)" in err[0], err
    from recon.net.tracker import SHIPPED
    if not SHIPPED.is_file():
        assert main(["reconstruct", str(s)]) == 1
        assert "--model" in capsys.readouterr().err
