"""capture simulate's train/val/test split files: by sequence, disjoint, deterministic."""
from __future__ import annotations

import numpy as np

from recon.sim.generate import Job, SimConfig, generate, jobs, split_of


def _lists(root):
    out = {}
    for cls in sorted(p for p in root.iterdir() if p.is_dir()):
        for s in ("train", "val", "test"):
            out.setdefault(s, []).extend((cls / f"{s}.lst").read_text().split())
    return out


def _run(root, seed, workers=1):
    cfg = SimConfig(categories=("box", "toy"), sequences=14, frames=2, seed=seed, depth=False,
                    occupancy_points=0, views=2, sensor="ideal")
    generate(root, cfg, workers=workers)
    return _lists(root)


def test_splits_disjoint_by_sequence_and_deterministic(tmp_path):
    a = _run(tmp_path / "a", 9)
    names = sum(a.values(), [])
    assert len(names) == len(set(names)) == 14 * 2           # every view listed once
    seq = lambda n: n.rsplit("-", 1)[0]                       # noqa: E731  object-SequenceNNN
    split_of_seq = {}
    for s, ns in a.items():
        for n in ns:
            assert split_of_seq.setdefault(seq(n), s) == s     # all views of a sequence together
    assert set(split_of_seq.values()) == {"train", "val", "test"}
    assert not (set(map(seq, a["train"])) & set(map(seq, a["test"])))
    assert not (set(map(seq, a["train"])) & set(map(seq, a["val"])))
    assert _run(tmp_path / "b", 9, workers=2) == a            # deterministic, any workers


def test_split_assignment_follows_the_seed():
    cfg = [SimConfig(sequences=400, seed=s) for s in (1, 2)]
    got = [[split_of(c, j) for j in jobs(c)] for c in cfg]
    assert got[0] == [split_of(cfg[0], j) for j in jobs(cfg[0])]
    assert got[0] != got[1]
    frac = np.mean([g == "train" for g in got[0]])
    assert 0.6 < frac < 0.85                                  # ~80 % train after the fixed ones
    # every object's 2nd sequence is test and its 3rd val, so small runs have every split
    assert split_of(cfg[0], Job(0, "box", 0, 2)) == "test"
    assert split_of(cfg[0], Job(0, "box", 0, 3)) == "val"
