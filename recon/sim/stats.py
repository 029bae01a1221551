"""Realism statistics of a HOT-layout directory (real or simulated), and their comparison.

``capture sim-stats --real DIR --sim DIR`` prints them side by side with the ratio sim / real.
Every statistic is computed the same way for both directories, from the keys the real HOT
data has (``force``, ``points``, ``points_obj``/``faces``, ``mano``, ``pc_ply``), so that the
simulator's extra ground truth cannot make its numbers look better than the real ones:

- hand and taxels: the built-in hand model posed with the frame's ``mano`` rows
  (``recon.hand.hot_adapter.pose_hot``; the real data's MANO hand has no taxels). For
  simulated data whose hand shape differs from the model's default (``sim.json`` records
  per-sequence shape), the stored ``taxels`` / ``pc_hand`` are used instead, which is what
  posing the varied hand gives.
- object: this frame's (deformed) mesh ``points_obj`` / ``faces``.
- lengths in metres internally, reported in mm; forces in HOT normalised-pressure units.

Only frames that carry force (any taxel > 0) enter the force statistics ("frames with force").
``TARGETS`` are the statistics of issue 15's table, which the ``realistic`` sensor is fitted to
(within +-25 %, ratio 0.75-1.33).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

CONTACT_M = 0.003
"""A region with force is "in contact" when one of its taxels is within 3 mm of the object
(signed distance < 3 mm: inside counts)."""
WEAK_FORCE = 2e-4
"""HOT units: the old simulator's detection threshold; the real sample has 11 % of its active
taxels below it."""

TARGETS = ("regions_in_contact", "active_dist_median_mm", "active_dist_p95_mm",
           "region_force_median", "active_below_2e-4")
"""The statistics of issue 15's table, in its order."""

DESCRIPTIONS = {
    "frames": "frames",
    "frames_with_force": "fraction of frames with force",
    "regions_in_contact": "regions with force with a taxel within 3 mm of the object",
    "active_dist_median_mm": "distance of active taxels from the object, median (mm)",
    "active_dist_p95_mm": "distance of active taxels from the object, 95th pct (mm)",
    "region_force_median": "region mean force M_j (regions with force), median",
    "region_force_p90": "region mean force M_j (regions with force), 90th pct",
    "active_below_2e-4": "fraction of active taxels below 2e-4",
    "force_p10": "active taxel force, 10th pct",
    "force_median": "active taxel force, median",
    "force_p90": "active taxel force, 90th pct",
    "force_max": "active taxel force, max",
    "active_per_frame": "active taxels per frame (mean)",
    "regions_per_frame": "regions with force per frame (mean)",
    "contact_duration": "active run length of a taxel, mean (frames)",
    "cloud_dist_median_mm": "depth points to the GT hand/object surface, median (mm)",
    "cloud_dist_p95_mm": "depth points to the GT hand/object surface, 95th pct (mm)",
}


@dataclass(frozen=True)
class StatsConfig:
    """Options of ``collect``: ``cloud_points`` depth points per frame for the cloud distance
    (a random subset, 0 = skip the cloud), ``first_frames`` only frames 1..N of each sequence
    (0 = all; the real sample is a sequence's first 16 frames, approach and early grasp),
    ``max_frames`` frames read at most (spread evenly over the sequences; 0 = all), ``seed`` of
    the subsets."""

    cloud_points: int = 4000
    max_frames: int = 0
    first_frames: int = 0
    seed: int = 0

    def __post_init__(self) -> None:
        if self.cloud_points < 0:
            raise ValueError("cloud_points must be >= 0")
        if self.max_frames < 0 or self.first_frames < 0:
            raise ValueError("max_frames and first_frames must be >= 0")


def _hand_model():
    from recon.sim.generate import get_rig

    return get_rig("vitam-hand").model


def _frame_geometry(pc: dict, pt: dict, model, use_stored: bool):
    """(taxels (T,3) m, hand vertices (V,3) m, hand faces, object vertices m, faces)."""
    from recon.hand.hot_adapter import normalisation, pose_hot

    c, s = normalisation(pc["pc_ply"])
    faces_h = np.asarray(model.faces.detach().cpu().numpy() if hasattr(model.faces, "detach")
                         else model.faces, np.int64)
    if use_stored and "taxels" in pt and pt.get("pc_hand") is not None:
        tax = np.asarray(pt["taxels"], np.float64) * s + c
        hv = np.asarray(pt["pc_hand"], np.float64) * s + c
    else:
        posed = pose_hot(model, pt["mano"])
        tax, hv = posed["taxels"], posed["vertices"]
    ov = np.asarray(pt["points_obj"], np.float64) * s + c
    return tax, hv, faces_h, ov, np.asarray(pt["faces"], np.int64), c, s


def _uses_varied_shape(seq_dir: Path) -> bool:
    from .writer import read_sim_meta

    return any(abs(float(b)) > 0 for b in read_sim_meta(seq_dir).get("hand_betas") or [])


def collect(root: str | Path, cfg: StatsConfig = StatsConfig(), progress=None) -> dict:
    """Pool the per-frame quantities of every sequence under ``root`` (a HOT root or one
    DepthNNN directory). ``progress(n_done, n_total)`` after each frame. Returns a dict of
    pooled numpy arrays (see ``summarise``)."""
    from drivers.errors import HotFormatError
    from drivers.glove_layout import default_layout
    from drivers.hot import HotSequence, find_sequences
    from recon.geometry import MeshQuery

    from .writer import check_complete

    seqs = find_sequences(root)
    check_complete(root)
    if not seqs:
        raise HotFormatError(f"{root} holds no HOT sequences (DepthNNN/FrameNNN/pointcloud.npz)")
    lay = default_layout()
    model = _hand_model()
    rng = np.random.default_rng(cfg.seed)
    frames = [(sq, fr) for sq in seqs
              for fr in HotSequence(sq).frames[:cfg.first_frames or None]]
    if cfg.max_frames and len(frames) > cfg.max_frames:
        keep = np.unique(np.linspace(0, len(frames) - 1, cfg.max_frames).round().astype(int))
        frames = [frames[i] for i in keep]
    varied = {sq: _uses_varied_shape(sq) for sq in seqs}
    P = {k: [] for k in ("dist", "force", "region_force", "region_contact", "n_active",
                         "n_regions", "cloud")}
    n_frames = n_force = 0
    runs: list[int] = []
    last_seq, run_len = None, None
    for i, (sq, fr) in enumerate(frames):
        pc, pt = fr.pointcloud(), fr.points()
        missing = [k for k in ("force", "pc_ply") if k not in pc] + \
            [k for k in ("mano", "points_obj", "faces") if k not in (pt or {})]
        if missing:
            raise HotFormatError(f"{fr.path}: no {', '.join(missing)}: sim-stats needs HOT data "
                                 f"with ground truth (hand, object and the normalisation)")
        f = lay.gather(np.asarray(pc["force"], np.float64))
        active = f > 0
        # contact duration: runs of consecutive active frames per taxel, within a sequence
        if sq != last_seq:
            if run_len is not None:
                runs.extend(run_len[run_len > 0].tolist())
            run_len = np.zeros(len(f), int)
            last_seq = sq
        ended = (~active) & (run_len > 0)
        runs.extend(run_len[ended].tolist())
        run_len = np.where(active, run_len + 1, 0)
        n_frames += 1
        need_cloud = cfg.cloud_points and pc.get("points") is not None and len(pc["points"])
        if not active.any() and not need_cloud:
            if progress:
                progress(i + 1, len(frames))
            continue
        tax, hv, hf, ov, of, c, s = _frame_geometry(pc, pt, model, varied[sq])
        q = MeshQuery(ov, of)
        if active.any():
            n_force += 1
            sd = q.signed_distance(tax)
            P["dist"].append(np.abs(sd[active]))
            P["force"].append(f[active])
            M = lay.region_means(pc["force"])
            for j in np.flatnonzero(M > 0):
                P["region_contact"].append(bool((sd[lay.region == j] < CONTACT_M).any()))
            P["region_force"].append(M[M > 0])
            P["n_active"].append(int(active.sum()))
            P["n_regions"].append(int((M > 0).sum()))
        if need_cloud:
            pts = np.asarray(pc["points"], np.float64)
            if len(pts) > cfg.cloud_points:
                pts = pts[rng.choice(len(pts), cfg.cloud_points, replace=False)]
            pts = pts * s + c
            d = np.minimum(q.distance(pts), MeshQuery(hv, hf).distance(pts))
            P["cloud"].append(d)
        if progress:
            progress(i + 1, len(frames))
    if run_len is not None:
        runs.extend(run_len[run_len > 0].tolist())
    out = {k: (np.concatenate(v) if v and isinstance(v[0], np.ndarray) else np.asarray(v))
           for k, v in P.items()}
    out["runs"] = np.asarray(runs, float)
    out["n_frames"] = n_frames
    out["n_force_frames"] = n_force
    return out


def _q(x, p):
    return float(np.percentile(x, p)) if len(x) else float("nan")


def summarise(pooled: dict) -> dict[str, float]:
    """Statistics (``DESCRIPTIONS``) from ``collect``'s pooled arrays; NaN where undefined."""
    P = pooled
    nan = float("nan")
    mean = lambda x: float(np.mean(x)) if len(x) else nan     # noqa: E731
    return {
        "frames": float(P["n_frames"]),
        "frames_with_force": P["n_force_frames"] / max(P["n_frames"], 1),
        "regions_in_contact": mean(P["region_contact"]),
        "active_dist_median_mm": _q(P["dist"], 50) * 1e3,
        "active_dist_p95_mm": _q(P["dist"], 95) * 1e3,
        "region_force_median": _q(P["region_force"], 50),
        "region_force_p90": _q(P["region_force"], 90),
        "active_below_2e-4": mean(P["force"] < WEAK_FORCE) if len(P["force"]) else nan,
        "force_p10": _q(P["force"], 10),
        "force_median": _q(P["force"], 50),
        "force_p90": _q(P["force"], 90),
        "force_max": float(P["force"].max()) if len(P["force"]) else nan,
        "active_per_frame": mean(P["n_active"]),
        "regions_per_frame": mean(P["n_regions"]),
        "contact_duration": mean(P["runs"]),
        "cloud_dist_median_mm": _q(P["cloud"], 50) * 1e3,
        "cloud_dist_p95_mm": _q(P["cloud"], 95) * 1e3,
    }


def dataset_stats(root: str | Path, cfg: StatsConfig = StatsConfig(), progress=None
                  ) -> dict[str, float]:
    """``summarise(collect(root, cfg))``."""
    return summarise(collect(root, cfg, progress))


def compare(real: dict[str, float], sim: dict[str, float]) -> list[dict]:
    """Rows {name, description, sim, real, ratio (sim / real), target (in issue 15's table),
    ok (ratio within 0.75-1.33, or None when not a target)}, targets first."""
    names = list(TARGETS) + [k for k in DESCRIPTIONS if k not in TARGETS]
    rows = []
    for k in names:
        r, s = real.get(k, float("nan")), sim.get(k, float("nan"))
        if np.isfinite(r) and np.isfinite(s) and r == s:
            ratio = 1.0                      # also 0 / 0: the same (e.g. none below 2e-4)
        else:
            ratio = s / r if np.isfinite(r) and r != 0 and np.isfinite(s) else float("nan")
        tgt = k in TARGETS
        rows.append({"name": k, "description": DESCRIPTIONS[k], "sim": s, "real": r,
                     "ratio": ratio, "target": tgt,
                     "ok": (bool(0.75 <= ratio <= 1.33) if tgt else None)})
    return rows


def format_table(rows: list[dict]) -> str:
    """A markdown table of ``compare``'s rows (targets marked with *)."""
    def num(x):
        if not np.isfinite(x):
            return "-"
        return f"{x:.3g}" if abs(x) < 1e-2 or abs(x) >= 1e4 else f"{x:.3f}".rstrip("0").rstrip(".")

    lines = ["| statistic | sim | real | ratio | |", "|---|---|---|---|---|"]
    for r in rows:
        mark = ("ok" if r["ok"] else "OUT") if r["target"] else ""
        lines.append(f"| {'* ' if r['target'] else ''}{r['description']} | {num(r['sim'])} | "
                     f"{num(r['real'])} | {num(r['ratio'])} | {mark} |")
    return "\n".join(lines)


def sim_stats(real_root: str | Path, sim_root: str | Path, cfg: StatsConfig = StatsConfig(),
              progress=None) -> dict:
    """Statistics of a real and a simulated HOT directory side by side (``capture sim-stats``).
    ``progress(which, n_done, n_total)`` with which = "real" | "sim". Returns {"real": stats,
    "sim": stats, "rows": compare(...), "targets_met": bool, "config": cfg fields}."""
    from dataclasses import asdict

    from drivers.errors import HotFormatError
    from drivers.hot import find_sequences

    from .writer import check_complete

    # both directories before any work (the real one may take minutes)
    roots = (("--real", real_root), ("--sim", sim_root))
    for name, root in roots:
        if not Path(root).is_dir():
            raise HotFormatError(f"{name} {root} is not a directory")
    for name, root in roots:
        check_complete(root, name)
        if not find_sequences(root):
            raise HotFormatError(f"{name} {root} holds no HOT sequences "
                                 f"(DepthNNN/FrameNNN/pointcloud.npz)")
    cb = (lambda which: (lambda i, n: progress(which, i, n))) if progress else (lambda which: None)
    real = dataset_stats(real_root, cfg, cb("real"))
    sim = dataset_stats(sim_root, cfg, cb("sim"))
    rows = compare(real, sim)
    return {"real": real, "sim": sim, "rows": rows,
            "targets_met": all(r["ok"] for r in rows if r["target"]), "config": asdict(cfg)}
