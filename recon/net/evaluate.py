"""Evaluation of a trained tracking net on HOT-layout data with ground truth (the library side
of ``capture eval net``).

Each sequence is tracked frame by frame with a ``Tracker`` (reset per sequence, previous-frame
features cached); the input is the camera cloud converted from HOT's normalised frame to metres
and the tactile array. Metrics (``recon.metrics``, mm / %): object IoU and Chamfer distance
against the frame's ground-truth mesh, hand MPJPE (votes after IK), PD and CIoU of the IK hand's
vertices; per category (the object name without its digits) and overall, plus ms per frame.
A frame whose predicted mesh is empty counts IoU 0 and is left out of CD (counted in
``empty_meshes``).
"""
from __future__ import annotations

import re
import time
import weakref

import numpy as np


_HANDS: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def category(name: str) -> str:
    """'box01-Sequence001-Depth001' -> 'box'."""
    return re.sub(r"\d+$", "", name.split("-")[0]) or name


def evaluate(data, tracker, split: str | None = "test", max_sequences: int | None = None,
             max_frames: int | None = None, iou_samples: int = 100_000, progress=None,
             forces: bool = True, orientation: str = "auto", turn_seed: int | None = None) -> dict:
    """{"iou_pct", "cd_mm", "mpjpe_mm", "pd_mm", "ciou_pct", "ms_per_frame", "frames",
    "empty_meshes", "up_axes", "per_category": {cat: {...}}, "per_sequence": {name: {...}}}
    over the split's sequences (None: all) of ``data`` (one root or a list). ``forces=False``:
    the glove is withheld (no tactile input; the tracker's contact comes from its classifier).
    ``orientation``: the run's mode (``recon.net.orientation.ORIENTATION_MODES``; ``auto``: a
    sequence that carries its extrinsics, as the simulator's do, is in a world frame with +z
    up). ``turn_seed``: each sequence is first turned so that a random axis is up (seeded;
    the ground truth with it) and its extrinsics are withheld: the accuracy when the input's
    vertical is unknown.
    ``up_axes``: per sequence, (true up axis of the input, the one the tracker read as up)."""
    from drivers.hot import HotSequence
    from recon import metrics as M
    from recon.eval_refine import detect_convention, load_gt_sequence
    from recon.force_hand import HotHandForward

    from . import orientation as O
    from .data import as_roots, split_sequences
    paths = [p for r in as_roots(data) for p in split_sequences(r, split)][:max_sequences]
    if not paths:
        from drivers.errors import HotFormatError
        raise HotFormatError(f"{data}: no sequences in split {split!r}")
    gt_hand = _HANDS.get(tracker.hand)
    if gt_hand is None:          # building one costs ~1 s; an ablation evaluates 5 times
        gt_hand = _HANDS[tracker.hand] = HotHandForward(tracker.hand)
    rows: dict[str, dict[str, list]] = {}           # per sequence
    total_ms, frames, empty = 0.0, 0, 0
    rng = None if turn_seed is None else np.random.default_rng(turn_seed)
    up_axes = []
    for p in paths:
        seq = load_gt_sequence(p, max_frames)
        view = HotSequence(p)
        h = gt_hand.with_convention(detect_convention(seq, gt_hand))
        gj, gv = h.posed(seq.pose, seq.trans)
        true_up, Q = ("+z", np.eye(3)) if rng is None else O.random_turn(rng)
        gj, gv = O.to_net(gj, Q, seq.centre), O.to_net(gv, Q, seq.centre)
        first = view[0].pointcloud()
        up_known = rng is None and O.hot_up_known(first)
        tracker.orientation = O.resolve(orientation, up_known)
        tracker.reset()
        pj, pv, ious, cds, at_contact = [], [], [], [], []
        meshes = []
        for t in range(seq.frames):
            pc = first if t == 0 else view[t].pointcloud()
            pts = O.to_net(seq.metres(pc["points"]), Q, seq.centre)
            t0 = time.perf_counter()
            pr = tracker.step(pts, seq.forces[t] if forces else None)
            total_ms += 1e3 * (time.perf_counter() - t0)
            frames += 1
            if t == 0:
                up_axes.append((true_up if up_known or rng is not None else None, tracker.up_axis))
            gtm = M.MeshQuery(O.to_net(seq.obj_vertices[t], Q, seq.centre), seq.faces)
            meshes.append(gtm)
            pj.append(pr.keypoints if pr.vertices is None else _ik_joints(tracker, pr))
            pv.append(pr.vertices)
            if len(pr.mesh_faces) == 0:
                empty += 1
                ious.append(0.0)
            else:
                pm = M.MeshQuery(pr.mesh_vertices, pr.mesh_faces)
                ious.append(M.object_iou_pct(pm, gtm, n_samples=iou_samples))
                cds.append(M.chamfer_mm(pm, gtm))
                at_contact.append(M.object_sdf_at_contact_mm(pm, gtm, gv[t]))
            if progress:
                progress(seq.name, t, seq.frames)
        hm = M.hand_metrics(np.stack(pj), gj, np.stack(pv), gv, meshes)
        rows[sequence_key(rows, seq.name, p)] = {
            "iou": ious, "cd": cds, "mpjpe": list(hm.per_frame_mpjpe_mm),
            "pd": list(hm.per_frame_pd_mm), "contact_sdf": finite(at_contact),
            "ciou": finite(hm.per_frame_ciou_pct)}

    out = summary(pool(list(rows.values())))
    out.update(ms_per_frame=total_ms / max(frames, 1), frames=frames, empty_meshes=empty,
               up_axes=up_axes,
               per_category={c: summary(pool(rs)) for c, rs in by_category(rows).items()},
               per_sequence={n: summary(r) for n, r in rows.items()})
    return out


METRICS = ("iou", "cd", "mpjpe", "pd", "ciou", "contact_sdf")
"""Per-frame lists a result row holds: IoU % (one per frame: 0 for an empty mesh), CD mm (frames
with a mesh), MPJPE mm, PD mm, CIoU % (frames where it is defined), the object's signed distance
at the true contact, mm (``recon.metrics.object_sdf_at_contact_mm``; frames with a mesh and a
true contact)."""


def finite(values) -> list:
    """The finite ones of per-frame values (a metric undefined on some frames)."""
    return [float(x) for x in values if np.isfinite(x)]


def empty_row() -> dict:
    return {k: [] for k in METRICS}


def pool(rows: list[dict]) -> dict:
    """Rows' per-frame lists joined (a category from its sequences, the whole set)."""
    return {k: sum((r[k] for r in rows), []) for k in METRICS}


def summary(row: dict) -> dict:
    """A row's means: iou_pct, cd_mm, mpjpe_mm, pd_mm, ciou_pct, contact_sdf_mm (NaN where
    empty) and frames."""
    m = lambda v: float(np.mean(v)) if len(v) else float("nan")   # noqa: E731
    return {"iou_pct": m(row["iou"]), "cd_mm": m(row["cd"]), "mpjpe_mm": m(row["mpjpe"]),
            "pd_mm": m(row["pd"]), "ciou_pct": m(row["ciou"]),
            "contact_sdf_mm": m(row["contact_sdf"]), "frames": len(row["iou"])}


def sequence_key(rows: dict, name: str, path) -> str:
    """A sequence's key in per-sequence results: its name, or name (path) where several roots
    hold a sequence of that name."""
    return name if name not in rows else f"{name} ({path})"


def by_category(rows: dict) -> dict[str, list]:
    """Per-sequence results (keyed as ``sequence_key`` makes them) grouped by category, sorted."""
    cats: dict[str, list] = {}
    for name, r in rows.items():
        cats.setdefault(category(name), []).append(r)
    return dict(sorted(cats.items()))


def _ik_joints(tracker, pr) -> np.ndarray:
    """Keypoints of the IK hand (what MPJPE scores: the net's hand, not the raw votes)."""
    import torch
    h = tracker.hand
    out = h.forward(torch.as_tensor(pr.pose, dtype=h.dtype)[None],
                    torch.as_tensor(pr.trans, dtype=h.dtype)[None], with_mesh=False, with_taxels=False)
    return out.joints[0].numpy().astype(np.float64)
