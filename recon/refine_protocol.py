"""The realistic evaluation protocol of the force-aware refinement (issue 17;
docs/force-optimisation.md, "Realistic protocol").

What the refinement gets, against what the oracle protocol (recon.eval_refine) hands it:

| input  | oracle                                   | realistic (this module)                      |
|--------|------------------------------------------|----------------------------------------------|
| start  | GT + independent Gaussian noise = prior  | recon.refine_start.StartModel (AR(1), heavy  |
|        |                                          | tails, ray bias, occluded/contact fingers)   |
| prior  | the noise parameters                     | fitted on a validation split (refine_prior)  |
| object | the GT mesh                              | degraded rest shape (refine_object)          |
| forces | the clean array                          | ``force_raw`` read through the calibration   |

Metrics are always against the true GT. The seeds are fixed here, before any tuning
(``DEV_SEEDS`` for development, ``VALIDATION_SEED`` for the prior, ``HELDOUT_SEEDS`` evaluated
once at the end), and so are the rows of the report (``protocol_rows``), including the
``strict-paper`` row (R only, all neighbours, region centres, the paper's prior and limits).
Intervals: ``bootstrap`` (percentile, sequences resampled within each simulator seed).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from typing import Literal, get_args

import numpy as np

from drivers.glove_layout import default_layout
from drivers.glove_spec import COLS, ROWS
from drivers.hot import FORCE_UNITS_PER_HOT

from .force_opt import ForceOptConfig
from .refine_object import DEFORMABLE, ObjectDegradation, degrade
from .refine_start import StartModel, realistic_start

DEV_SEEDS = (1701,)
"""Simulator (and noise) seeds used while developing and tuning the method."""
VALIDATION_SEED = 1702
"""The split the prior file is fitted on (never evaluated)."""
HELDOUT_SEEDS = (2101, 2102, 2103)
"""Held-out simulator seeds (noise seed = simulator seed), evaluated once, settings frozen."""
DATASET = "capture simulate --sequences 12 --frames 25 --seed S --no-depth --occupancy-points 0"
"""How each seed's set is made (2 sequences per category: bottle, box, sphere rigid; sponge,
plasticine, toy deformable; realistic sensor, rich grasps, HOT protocol)."""

ADC_DEADBAND = 6
"""Counts above the zero-load count a taxel must read to count as pressed (the tare dead band
of a recording: the ADC noise, 1.5 counts rms, stays below it)."""
# the optimiser's M_j are in HOT units, as on the real HOT sample (drivers.hot.FORCE_UNITS_PER_HOT)

ObjectSource = Literal["degraded", "gt"]
OBJECT_SOURCES: tuple[str, ...] = get_args(ObjectSource)
ForceSource = Literal["raw", "clean"]
FORCE_SOURCES: tuple[str, ...] = get_args(ForceSource)


@dataclass
class ProtocolConfig:
    """Everything the realistic protocol decides about the refinement's inputs."""

    start: StartModel = field(default_factory=StartModel)
    object: ObjectDegradation = field(default_factory=ObjectDegradation)
    object_source: ObjectSource = "degraded"
    """degraded (rest shape + the net's error level) | gt (the true mesh, e.g. the HOT sample)."""
    forces: ForceSource = "raw"
    """raw (``force_raw`` through the calibration; data without raw counts: its recorded
    ``force``) | clean (the recorded ``force`` array as it is)."""

    def __post_init__(self) -> None:
        if self.object_source not in OBJECT_SOURCES:
            raise ValueError(f"object must be one of {', '.join(OBJECT_SOURCES)}, got "
                             f"{self.object_source!r}")
        if self.forces not in FORCE_SOURCES:
            raise ValueError(f"forces must be one of {', '.join(FORCE_SOURCES)}, got "
                             f"{self.forces!r}")

    def to_dict(self) -> dict:
        return asdict(self)


def read_forces(raw: np.ndarray, calibration=None, deadband: int = ADC_DEADBAND,
                layout=None) -> np.ndarray:
    """Raw ADC counts (T, ROWS, COLS) -> forces (T, ROWS, COLS) in HOT units, as a recording
    reads them: ``calibration.force(raw)`` (default: the glove's default calibration), zero
    within ``deadband`` counts of the zero-load count and on cells without a taxel."""
    from drivers.glove_convert import default_calibration

    cal = calibration or default_calibration()
    lay = layout or default_layout()
    raw = np.asarray(raw).reshape(-1, ROWS, COLS)
    zero = cal.raw_from_force(np.zeros((ROWS, COLS))).astype(np.int64)
    f = cal.force(raw) / FORCE_UNITS_PER_HOT
    on = (raw.astype(np.int64) > zero + deadband) & lay.connected
    return np.where(on, np.clip(f, 0.0, None), 0.0)


@dataclass
class ProtocolInputs:
    """What the refinement gets under the realistic protocol (per sequence)."""

    start_pose: list[np.ndarray]
    start_trans: list[np.ndarray]
    alpha: float
    objects: list[list[np.ndarray]]
    forces: list[np.ndarray]
    info: dict


def protocol_inputs(protocol: ProtocolConfig, seed: int, calibration=None, start=None):
    """The ``inputs`` callable of ``recon.eval_refine.Evaluator`` for this protocol and seed.

    ``start``: optional (poses, trans) per sequence to use instead of the start model (e.g. a
    network's predictions, ``--start net``)."""

    def make(seqs, hand) -> ProtocolInputs:
        if start is None:
            sp, st, alpha, info = realistic_start(seqs, hand, protocol.start, seed,
                                                  [s.camera for s in seqs])
        else:
            sp, st, alpha, info = list(start[0]), list(start[1]), float("nan"), {}
        if protocol.object_source == "degraded":
            objs, oinfo = degrade(seqs, [s.category in DEFORMABLE for s in seqs],
                                  [s.lift for s in seqs], protocol.object, seed + 7919)
            info["object"] = oinfo
        else:
            objs = [s.obj_vertices for s in seqs]
        if protocol.forces == "raw":
            forces = [read_forces(s.force_raw, calibration) if s.force_raw is not None
                      else s.forces for s in seqs]
        else:
            forces = [s.forces for s in seqs]
        info["raw_forces"] = [s.force_raw is not None for s in seqs]
        return ProtocolInputs(sp, st, alpha, objs, forces, info)

    return make


# ---- the report's rows ----------------------------------------------------------------------
STRICT_PAPER = {"force_reach_m": 0.0, "max_neighbours": 64, "contact_keypoints": False,
                "prior": "paper", "limits": "paper", "w_e": 1000.0, "w_b": 300.0, "w_r": 1.0,
                "w_o": 0.1, "robust_force": False, "temporal_weight": 0.0}
"""The paper's method as written: pure ball query R (every neighbour within it), region-centre
keypoints, L_o in radians, the pi/2 limits; the weights the paper prior was tuned with."""


ADDITION_VARIANTS = {
    "force scale 1": {"force_scale": 1.0},
    "+ relative threshold 0.1": {"force_rel_threshold": 0.1},
    "+ persistence 1": {"force_persist": 1},
    "+ temporal w_t 1": {"temporal_weight": 1.0},
    "region centres": {"contact_keypoints": False},
    "pure R (no reach)": {"force_reach_m": 0.0},
    "+ glove slack 4 mm": {"contact_slack_m": 0.004},
}
"""Ablation rows of the realistic protocol beside the paper's (``eval_refine.ABLATION_VARIANTS``):
the switches added for realistic inputs, each against the default."""


def protocol_rows(base: ForceOptConfig) -> dict[str, ForceOptConfig]:
    """The rows of the realistic report, fixed before tuning: the method (tactile) and fixed-M
    with the same pairing rule (its near points pair within the same reach), fixed-M with the
    paper's 3 mm rule, and the strict-paper tactile / fixed-M pair."""
    known = {f for f in base.to_dict()}
    strict = {k: v for k, v in STRICT_PAPER.items() if k in known}
    return {
        "tactile": replace(base, mode="tactile").validate(),
        "fixed-M (same pairing)": replace(base, mode="fixed", fixed_reach=True).validate(),
        "fixed-M (3 mm rule)": replace(base, mode="fixed", fixed_reach=False).validate(),
        "strict-paper tactile": replace(base, mode="tactile", **strict).validate(),
        "strict-paper fixed-M": replace(base, mode="fixed", fixed_reach=False,
                                        **strict).validate(),
    }


# ---- intervals --------------------------------------------------------------------------------
METRICS = ("mpjpe_mm", "pd_mm", "ciou_pct")
_PF = {"mpjpe_mm": "per_frame_mpjpe_mm", "pd_mm": "per_frame_pd_mm",
       "ciou_pct": "per_frame_ciou_pct"}


def _means(seq_metrics: list) -> np.ndarray:
    """(3,) pooled frame means (CIoU over frames with GT contact) of HandMetrics."""
    out = []
    for k in METRICS:
        v = np.concatenate([getattr(m, _PF[k]) for m in seq_metrics])
        v = v[~np.isnan(v)]
        out.append(float(v.mean()) if len(v) else float("nan"))
    return np.asarray(out)


def bootstrap(entries: list[dict], n: int = 1000, seed: int = 0) -> dict:
    """Pooled before/after means and relative changes (%) with percentile 95 % intervals.

    ``entries``: per sequence ``{"group": seed index, "before": HandMetrics, "after":
    HandMetrics}``; sequences are resampled with replacement within each group (the groups
    themselves when every group is a single sequence)."""
    rng = np.random.default_rng(seed)
    groups = {}
    for k, e in enumerate(entries):
        groups.setdefault(e["group"], []).append(k)

    def stat(idx):
        b = _means([entries[i]["before"] for i in idx])
        a = _means([entries[i]["after"] for i in idx])
        with np.errstate(divide="ignore", invalid="ignore"):
            rel = np.where(np.abs(b) > 0, 100.0 * (a - b) / np.abs(b), np.nan)
        return b, a, rel

    b, a, rel = stat(range(len(entries)))
    glist = list(groups.values())
    # stratified by group (seed) where the groups hold several sequences; groups of one
    # sequence each (e.g. one real sequence under several noise seeds): the groups resampled
    by_group = all(len(g) == 1 for g in glist) and len(glist) > 1
    draws = []
    for _ in range(n):
        if by_group:
            idx = np.concatenate([glist[k] for k in rng.integers(0, len(glist), len(glist))])
        else:
            idx = np.concatenate([rng.choice(g, size=len(g)) for g in glist])
        draws.append(stat(idx)[2])
    draws = np.asarray(draws)
    ok = np.isfinite(draws).any(0)
    lo, hi = np.full(3, np.nan), np.full(3, np.nan)
    lo[ok] = np.nanpercentile(draws[:, ok], 2.5, axis=0)
    hi[ok] = np.nanpercentile(draws[:, ok], 97.5, axis=0)
    return {"sequences": len(entries), "frames": int(sum(len(e["before"].per_frame_mpjpe_mm)
                                                         for e in entries)),
            "before": dict(zip(METRICS, b.tolist())), "after": dict(zip(METRICS, a.tolist())),
            "change_pct": dict(zip(METRICS, rel.tolist())),
            "ci95_pct": {k: [float(lo[i]), float(hi[i])] for i, k in enumerate(METRICS)}}


def summarise(entries: list[dict], n: int = 1000, seed: int = 0) -> dict:
    """``bootstrap`` over all sequences and per category (entries carry ``category``)."""
    out = {"all": bootstrap(entries, n, seed)}
    for cat in sorted({e["category"] for e in entries}):
        out[cat] = bootstrap([e for e in entries if e["category"] == cat], n, seed)
    return out


# ---- drivers ----------------------------------------------------------------------------------
def fit_prior_on(data, hand=None, protocol: ProtocolConfig | None = None,
                 seed: int = VALIDATION_SEED, max_sequences=None, max_frames=None) -> dict:
    """Fit the error model of the protocol's start on a validation split (a data directory
    that is not evaluated): the start is drawn with ``seed`` and only its errors are kept."""
    from .eval_refine import default_hand, detect_convention, load_gt_dataset
    from .refine_prior import fit_prior

    protocol = protocol or ProtocolConfig()
    seqs = load_gt_dataset(data, max_sequences, max_frames)
    hand = hand or default_hand()
    if hasattr(hand, "with_convention"):
        hand = hand.with_convention(detect_convention(seqs[0], hand))
    sp, st, alpha, _ = realistic_start(seqs, hand, protocol.start, seed, [s.camera for s in seqs])
    return fit_prior(hand, [s.pose for s in seqs], [s.trans for s in seqs], sp, st,
                     source={"data": str(data), "seed": seed, "sequences": len(seqs),
                             "start": "realistic"})


def run_protocol(datas: list, rows: dict[str, ForceOptConfig], protocol: ProtocolConfig,
                 prior: dict | None, seed: int, hand=None, max_sequences=None, max_frames=None,
                 progress=None, streaming: bool = False, calibration=None,
                 n_boot: int = 1000) -> dict:
    """Every row on every data directory (data i uses noise seed ``seed + i``), summarised with
    bootstrap intervals per category. ``prior``: a vitam-prior document applied to every row
    with the ``net`` prior (None: the config's own sigmas); it is refused when it equals the
    start model's parameters. Returns a JSON-ready dict (``rows``: name -> summary)."""
    from .eval_refine import Evaluator, default_hand, load_gt_dataset
    from .refine_prior import assert_not_noise, prior_config

    hand = hand or default_hand()
    loaded = [load_gt_dataset(d, max_sequences, max_frames) for d in datas]
    if progress:
        progress.total(len(rows) * sum(s.frames for seqs in loaded for s in seqs))
    entries = {name: [] for name in rows}
    ms = {name: 0.0 for name in rows}
    frames = 0
    info = []
    for g, seqs in enumerate(loaded):
        if progress:
            progress.note(f"preparing {datas[g]}: start, object, forces")
        ev = Evaluator(seqs, hand, protocol.start.target_mpjpe_mm, seed + g,
                       inputs=protocol_inputs(protocol, seed + g, calibration))
        if prior is not None and ev.alpha == ev.alpha:
            assert_not_noise(prior, protocol.start, ev.alpha)
        cfgs = [replace(c, **prior_config(prior)).validate() if prior is not None
                and c.prior == "net" else c for c in rows.values()]
        if progress:
            progress.note("")
        reps = ev.run_all(cfgs, progress.update if progress else None, streaming)
        for name, rep in zip(rows, reps):
            ms[name] += rep.ms_per_frame * rep.frames
            for p in rep.per_sequence:
                entries[name].append({"group": g, "category": p["category"],
                                      "before": p["metrics_before"], "after": p["metrics_after"]})
        frames += sum(s.frames for s in seqs)
        info.append({"data": str(datas[g]), "seed": seed + g, "alpha": ev.alpha,
                     "object": ev.inputs.info.get("object"),
                     "raw_forces": int(sum(ev.inputs.info["raw_forces"])),
                     "sequences": len(seqs)})
    out = {"protocol": protocol.to_dict(), "prior": prior, "seed": seed, "sets": info,
           "frames": frames, "rows": {}}
    for k, (name, cfg) in enumerate(zip(rows, cfgs)):
        s = summarise(entries[name], n_boot, seed)
        s["ms_per_frame"] = ms[name] / max(frames, 1)
        s["config"] = cfg.to_dict()
        out["rows"][name] = s
    return out
