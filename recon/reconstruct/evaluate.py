"""The end-to-end evaluation (library side of ``capture eval reconstruct``): the whole pipeline
as a user runs it, scored against ground truth.

Each HOT-layout sequence with ground truth is imported as a session (sessions.hot_io, a
temporary folder), reconstructed with ``reconstruct_session`` once per refinement mode
(``tactile`` and ``fixed``; the network's output is the same in both runs, scored as ``net``),
and only then compared with the ground truth: object IoU and Chamfer distance of the predicted
mesh, hand MPJPE, PD and CIoU of the network's and the refined hands (recon.metrics), per
category and overall, plus ms per frame for each stage. The refinement starts from the
network's own hand and refines against the network's own object with the session's forces:
ground truth is read only for scoring.
"""
from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from .config import ReconstructConfig

STAGES = ("net", "tactile", "fixed")


def evaluate(data, config: ReconstructConfig | None = None, split: str | None = "test",
             max_sequences: int | None = None, max_frames: int | None = None,
             iou_samples: int = 100_000, model=None, progress=None) -> dict:
    """``{"net": {...}, "tactile": {...}, "fixed": {...}, "ms_per_frame": {...}, "frames": N,
    "sequences": [...], "per_category": {cat: {stage: {...}}}, "per_sequence": {name: {stage:
    {...}}}}``; each stage dict holds
    iou_pct, cd_mm, contact_sdf_mm (the network's object: the same for every stage), mpjpe_mm,
    pd_mm, ciou_pct, frames. ``progress(sequence name, stage, done, total)`` after every
    reconstructed frame: frames done and to do over all runs (each sequence is reconstructed
    twice, ``tactile`` and ``fixed``)."""
    from drivers.errors import HotFormatError
    from drivers.hot import HotSequence
    from recon import metrics as M
    from recon.eval_refine import detect_convention, load_gt_sequence
    from recon.force_hand import HotHandForward
    from recon.net.data import split_sequences
    from recon.net.evaluate import by_category, empty_row, finite, pool, sequence_key, summary
    from sessions.hot_io import import_hot
    from sessions.reconstruction import open_reconstruction

    from .pipeline import load_model, reconstruct_session

    cfg = config or ReconstructConfig()
    paths = split_sequences(data, split)[:max_sequences]
    if not paths:
        raise HotFormatError(f"{data}: no sequences in split {split!r}")
    model = model or load_model(cfg.model, cfg)
    total = 2 * sum(min(len(HotSequence(p).frames), max_frames or np.inf) for p in paths)
    done = 0
    gt_hand = HotHandForward(model.tracker.hand)
    rows: dict[str, dict[str, dict[str, list]]] = {}        # per sequence, then stage
    ms = {"net": [], "refine_tactile": [], "refine_fixed": [], "write": []}
    names = []
    with tempfile.TemporaryDirectory(prefix="vitam-eval-recon-") as tmp:
        tmp = Path(tmp)
        for k, p in enumerate(paths):
            seq = load_gt_sequence(p, max_frames)
            names.append(seq.name)
            h = gt_hand.with_convention(detect_convention(seq, gt_hand))
            gj, gv = h.posed(seq.pose, seq.trans)
            meshes = [M.MeshQuery(v, seq.faces) for v in seq.obj_vertices]
            sess = import_hot(p, tmp / f"s{k:04d}.h5")
            seq_row = rows[sequence_key(rows, seq.name, p)] = {s: empty_row() for s in STAGES}
            for mode in ("tactile", "fixed"):
                from dataclasses import replace
                run_cfg = replace(cfg, refine=mode, frames=(0, seq.frames))
                tick = None if progress is None else (
                    lambda i, n, name=seq.name, mode=mode, base=done:
                    progress(name, mode, base + i, total))
                summ = reconstruct_session(sess, tmp / mode, run_cfg, model=model, force=True,
                                           progress=tick)
                done += seq.frames
                if summ.status != "done":
                    raise RuntimeError(f"{seq.name}: reconstruction {summ.status}: {summ.reason}")
                with open_reconstruction(summ.out) as r:
                    idx = r.camera_index
                    d = r.diagnostics_table()
                    stages = [("net", False), (mode, True)] if mode == "tactile" else [(mode, True)]
                    for stage, refined in stages:
                        pj = np.stack([r.hand(i, refined).joints for i in range(r.frames)])
                        pv = np.stack([r.hand(i, refined).vertices for i in range(r.frames)])
                        hm = M.hand_metrics(pj, gj[idx], pv, gv[idx], [meshes[j] for j in idx])
                        row = seq_row[stage]
                        row["mpjpe"] += list(hm.per_frame_mpjpe_mm)
                        row["pd"] += list(hm.per_frame_pd_mm)
                        row["ciou"] += finite(hm.per_frame_ciou_pct)
                    if mode == "tactile":
                        ms["net"] += list(d["net_ms"])
                        ms["write"] += list(d["write_ms"])
                        ious, cds, at_contact = [], [], []
                        for i, j in enumerate(idx):
                            v, f = r.object_mesh(i)
                            if len(f):
                                pm = M.MeshQuery(v, f)
                                ious.append(M.object_iou_pct(pm, meshes[j], n_samples=iou_samples))
                                cds.append(M.chamfer_mm(pm, meshes[j]))
                                at_contact.append(M.object_sdf_at_contact_mm(pm, meshes[j], gv[j]))
                            else:
                                ious.append(0.0)
                        for s in STAGES:      # one object (and one IoU per frame) for every stage
                            seq_row[s]["iou"] += ious
                            seq_row[s]["cd"] += cds
                            seq_row[s]["contact_sdf"] += finite(at_contact)
                    ms[f"refine_{mode}"] += list(d["refine_ms"])
    out = {s: summary(pool([c[s] for c in rows.values()])) for s in STAGES}
    m = lambda v: float(np.mean(v)) if len(v) else float("nan")   # noqa: E731
    out["ms_per_frame"] = {k: m(v) for k, v in ms.items()}
    out["ms_per_frame"]["total_tactile"] = (out["ms_per_frame"]["net"] +
                                           out["ms_per_frame"]["refine_tactile"] +
                                           out["ms_per_frame"]["write"])
    out["frames"] = int(out["net"]["frames"])
    out["sequences"] = names
    out["per_category"] = {c: {s: summary(pool([r[s] for r in rs])) for s in STAGES}
                           for c, rs in by_category(rows).items()}
    out["per_sequence"] = {n: {s: summary(r[s]) for s in STAGES} for n, r in rows.items()}
    out["config"] = cfg.to_dict()
    out["model_sha256"] = model.info.get("sha256")
    return out
