"""A ~20 s version of `benchmarks/bench_record.py --soak` (issue 14): a real recording at real
rates (virtual glove on a pty, fake OAK hardware under the real OakCamera driver) with injected
faults, run in its own process; the accounting identities must hold. The 10-minute run and its
figures (RSS) are the benchmark's, not asserted here."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

from helpers import REPO

BENCH = REPO / "benchmarks" / "bench_record.py"

# a real-rate recording with timed faults: run alone, not beside another test
pytestmark = pytest.mark.serial


@pytest.fixture(scope="module")
def soak_report():
    proc = subprocess.run([sys.executable, str(BENCH), "--soak", "--seconds", "20",
                           "--unplug-every", "6", "--json"], capture_output=True, text=True,
                          cwd=REPO, timeout=240)
    assert proc.returncode in (0, 1), proc.stderr[-3000:]
    lines = [l for l in proc.stdout.splitlines() if l.startswith("{")]
    assert lines, proc.stdout[-2000:] + proc.stderr[-2000:]
    return json.loads(lines[-1])


@pytest.mark.slow
def test_soak_smoke_every_identity_holds(soak_report):
    r = soak_report
    # the estimate's tolerance is the benchmark's (idle machine); checked loosely below
    fails = [f for f in r["failures"] if "counted lost while disconnected" not in f]
    assert fails == [], json.dumps(r["failures"], indent=1)


@pytest.mark.slow
def test_soak_smoke_injected_faults_each_counted_once(soak_report):
    g, c = soak_report["glove"], soak_report["camera"]
    # the schedule really injected every kind of fault
    assert g["unplugs_injected"] == 2 and g["reenumerations_injected"] == 1
    assert g["stalls_injected"] == 1 and c["reconnects_injected"] == 1
    assert c["skipped_injected"] == 3
    assert g["corrupted_injected"] > 0          # 1 % of ~600 frames (seeded)
    # injected vs recorded, per cause
    assert g["lost_recorded"]["lost_on_wire"] == g["corrupted_injected"]
    assert g["lost_recorded"]["queue_overflow"] == 0 and g["lost_recorded"]["writer_backlog"] == 0
    assert g["lost_events"] == g["reconnect_events"] == g["unplugs_injected"]
    assert g["stall_events"] == g["stalls_injected"]
    assert len(set(g["paths"])) >= 2
    assert c["lost_recorded"]["sequence_gap"] == c["skipped_injected"]
    assert c["reconnect_events"] == c["reconnects_injected"]
    # frames the devices delivered are all in the file, once, in order
    assert g["delivered_not_in_file"] == 0 and c["delivered_not_in_file"] == 0
    assert g["duplicates"] == 0 and g["out_of_order"] == 0 and g["first_index_in_file"] == 0
    assert c["duplicates"] == 0 and c["out_of_order"] == 0
    # the glove's frames: sent = in the file + counted lost on the way + those the unplugs cut
    disc = g["lost_recorded"]["disconnected"]
    assert g["sent"] == (g["in_file"] + g["lost_recorded_total"] - disc
                         + g["missing_in_flight_at_unplug"] + g["missing_sent_before_reopen"])
    # ... and what the unplugs cut, with the frames never sent meanwhile, is counted as
    # "disconnected": an estimate from the host's receive times, whose accuracy is the pty
    # test's and the 10-minute soak's (a loaded test machine reads late); here: counted, once
    hole = (g["never_sent_while_unplugged"] + g["missing_in_flight_at_unplug"]
            + g["missing_sent_before_reopen"])
    assert hole > 0 and 0.5 * hole <= disc <= 1.5 * hole
    assert c["lost_recorded"]["disconnected"] >= max(1, c["lost_in_queue_at_unplug"])


@pytest.mark.slow
def test_soak_smoke_file_is_finished_and_sound(soak_report):
    f = soak_report["file"]
    assert soak_report["error"] is None
    assert f["finished"] and f["sound"], f
    assert soak_report["final"]["clean"] is True
