"""Training loop of the tracking net (``train(TrainConfig)``), seeded and resumable.

Per epoch: the training split's frame pairs (``recon.net.data.HotPairs``) in an order drawn
from (seed, epoch), mini-batches of ``NetConfig.batch_size``, Adam at ``NetConfig.lr``, the
paper's weighted losses (``recon.net.model.losses``). After every epoch: validation on the
``val`` split when it has sequences (mean keypoint error of the votes, mm; mean |SDF error|, mm),
a row in ``OUT/log.csv``, and ``OUT/last.safetensors`` (net, Adam state, history; no pickle).
``resume=True`` continues from ``OUT/last.safetensors``: with the same data the next epoch's
losses equal those of an uninterrupted run (no dropout, no torch RNG in the loop; samples,
augmentation included, are a function of (seed, epoch, index)).

Every ``val_every`` epochs (and after the last) the tracker runs on the first ``val_frames``
frames of a few validation sequences: object IoU / CD and hand MPJPE after IK
(``recon.net.evaluate``). TensorBoard scalars go to ``OUT/tb`` when the ``tensorboard``
package is installed. After the last epoch the net's error model on the validation split
(``recon.net.error_model``) is written into the checkpoint's metadata when ``error_model``.
"""
from __future__ import annotations

import csv
import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from drivers.errors import HotFormatError

from .checkpoint import load_checkpoint, save_checkpoint
from .config import MAX_THREADS, NetConfig
from .data import Augment, HotPairs, SampleConfig, as_roots, collate, split_sequences
from .model import TrackingNet, losses

LOG_FIELDS = ("epoch", "seconds", "loss", "flow", "sdf", "hand", "contact", "classifier", "vote",
              "val_kp_mm", "val_sdf_mm", "val_iou_pct", "val_cd_mm", "val_mpjpe_mm")


@dataclass
class TrainConfig:
    """data: HOT-layout root(s); out: run directory; net: preset name or a NetConfig dict.

    val_data: validate on every sequence of this root (e.g. a simulation with its own seed);
    the training set is then every sequence of ``data`` (all its splits). Without it: train
    on ``data``'s train split, validate on its val split."""

    data: str | list
    out: str
    net: str | dict = "cpu"
    epochs: int = 10
    seed: int = 0
    resume: bool = False
    max_sequences: int | None = None
    max_frames: int | None = None
    threads: int | None = None
    val_data: str | None = None
    augment: dict | None = None
    """``Augment`` fields (None: no augmentation; {} the defaults)."""
    val_every: int = 1
    val_sequences: int = 3
    val_frames: int = 4
    error_model: bool = True
    init: str | None = None
    """Start from this checkpoint's weights (its net config must be this run's) with a fresh
    Adam; epochs count on from its epoch (``epochs`` is the last epoch, as with ``resume``)."""
    lr_scale: float = 1.0
    """Multiplies the net config's learning rates for this run (e.g. 0.2 to fine-tune ``init``
    at a decayed rate); the net config itself is unchanged."""

    def __post_init__(self) -> None:
        if not isinstance(self.epochs, int) or self.epochs < 1:
            raise ValueError("epochs must be an integer >= 1")
        if not (isinstance(self.lr_scale, (int, float)) and 0 < self.lr_scale <= 10):
            raise ValueError("lr_scale must be in (0, 10]")
        if self.init is not None and not Path(self.init).is_file():
            raise ValueError(f"{self.init}: no such checkpoint to start from")
        if not isinstance(self.val_every, int) or self.val_every < 1:
            raise ValueError("val_every must be an integer >= 1")
        if self.threads is not None and not (isinstance(self.threads, int)
                                             and 1 <= self.threads <= MAX_THREADS):
            raise ValueError(f"--threads must be between 1 and {MAX_THREADS}, got {self.threads!r}")
        if self.augment is not None:
            Augment(**self.augment)
        self.net_config()

    def net_config(self) -> NetConfig:
        return NetConfig.preset(self.net) if isinstance(self.net, str) else NetConfig.from_dict(self.net)

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class TrainResult:
    """history: one dict per epoch (LOG_FIELDS); checkpoint: the last one written."""

    history: list = field(default_factory=list)
    checkpoint: Path | None = None


def _adam(net: TrackingNet, cfg: NetConfig, scale: float = 1.0) -> torch.optim.Adam:
    """Adam at cfg.lr, the hand decoder at cfg.lr * cfg.hand_lr_scale (both x ``scale``)."""
    hand = {id(p) for p in net.hand.parameters()}
    rest = [p for p in net.parameters() if id(p) not in hand]
    lr = cfg.lr * scale
    return torch.optim.Adam([{"params": rest},
                             {"params": list(net.hand.parameters()),
                              "lr": lr * cfg.hand_lr_scale}], lr=lr)


def _opt_state(opt: torch.optim.Adam, params) -> dict:
    out = {}
    for i, p in enumerate(params):
        st = opt.state.get(p)
        if st:
            out[f"adam.{i}.exp_avg"] = st["exp_avg"]
            out[f"adam.{i}.exp_avg_sq"] = st["exp_avg_sq"]
            out[f"adam.{i}.step"] = torch.as_tensor(st["step"], dtype=torch.float64).reshape(1)
    return out


def _load_opt_state(opt: torch.optim.Adam, params, extra: dict) -> None:
    for i, p in enumerate(params):
        if f"adam.{i}.exp_avg" in extra:
            opt.state[p] = {"step": torch.tensor(float(extra[f"adam.{i}.step"][0])),
                            "exp_avg": extra[f"adam.{i}.exp_avg"].clone(),
                            "exp_avg_sq": extra[f"adam.{i}.exp_avg_sq"].clone()}


@torch.no_grad()
def validate(net: TrackingNet, ds: HotPairs) -> dict:
    """Mean keypoint error of the votes (mm) and mean |SDF error| (mm) over ``ds``."""
    net.eval()
    kp, sd = [], []
    bs = net.cfg.batch_size
    for s in range(0, len(ds), bs):
        b = collate([ds[k] for k in range(s, min(s + bs, len(ds)))])
        out = net(b["prev"], b["cur"], b["forces"], b["queries"],
                  indices=(b["prev_idx"], b["cur_idx"]))
        kp.append((out.votes.keypoints - b["joints"]).norm(dim=-1).mean(-1))
        sd.append((out.sdf - b["sdf"]).abs().mean(-1))
    net.train()
    return {"val_kp_mm": 1e3 * float(torch.cat(kp).mean()), "val_sdf_mm": 1e3 * float(torch.cat(sd).mean())}


def check_out(out, resume: bool) -> None:
    """ValueError unless ``out`` may take this run: without ``resume`` it must not hold a run
    (its checkpoint and log would be overwritten); with it, it must hold a checkpoint to
    continue from."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} exists and is not a directory")
    last, log = out / "last.safetensors", out / "log.csv"
    if resume:
        if not last.is_file():
            raise ValueError(f"--resume: nothing to resume in {out} (no last.safetensors); "
                             f"leave out --resume to start a new run")
    elif last.exists() or log.exists():
        raise ValueError(f"{out} already holds a training run: --resume continues it, or "
                         f"choose another --out")


def train(cfg: TrainConfig, progress=None) -> TrainResult:
    """Train (or continue) a run; ``progress(epoch, batch, n_batches, terms)`` is called after
    every batch. Returns the history and the last checkpoint's path. ``cfg.out`` is checked
    first (``check_out``): a run is never overwritten, and a resume needs a checkpoint."""
    check_out(cfg.out, cfg.resume)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    out = Path(cfg.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ValueError(f"--out {out} is not a writable directory ({e.strerror or e})") from None
    last = out / "last.safetensors"
    ncfg = cfg.net_config()
    torch.manual_seed(cfg.seed)
    net = TrackingNet(ncfg)
    params = list(net.parameters())
    opt = _adam(net, ncfg, cfg.lr_scale)
    history, start = [], 0
    resuming = cfg.resume                     # check_out: there is a checkpoint
    if resuming or cfg.init is not None:
        src = last if resuming else Path(cfg.init)
        net, meta, extra = load_checkpoint(src)
        if not (net.cfg == ncfg if resuming else net.cfg.same_model(ncfg)):
            raise ValueError(f"{src}: the checkpoint's net config differs from --config")
        net.cfg = ncfg       # --init may change the training-only settings (loss weights, rates)
        net.train()
        params = list(net.parameters())
        opt = _adam(net, ncfg, cfg.lr_scale)
        if resuming:
            _load_opt_state(opt, params, extra)
        history, start = list(meta.get("history", [])), int(meta["epoch"])
        # --init must leave epochs to train (--resume of a finished run may: it only refreshes
        # the error model)
        if not resuming and start >= cfg.epochs:
            raise ValueError(f"{src} is at epoch {start}: --epochs must be larger to train on")
    net.train()
    sample = SampleConfig(seed=cfg.seed)
    aug = Augment(**cfg.augment) if cfg.augment is not None else None
    train_split = None if cfg.val_data else "train"
    ds = HotPairs(cfg.data, train_split, ncfg, sample, max_sequences=cfg.max_sequences,
                  max_frames=cfg.max_frames, augment=aug)
    val_root, val_split = (cfg.val_data, None) if cfg.val_data else (cfg.data, "val")
    val = None
    has_val = any(split_sequences(r, val_split) for r in as_roots(val_root))
    if cfg.val_data and not has_val:
        raise HotFormatError(f"--val-data {cfg.val_data}: no sequences to validate on")
    if has_val:
        val = HotPairs(val_root, val_split, ncfg, SampleConfig(seed=cfg.seed + 1), hand=ds.hand,
                       max_sequences=cfg.max_sequences, max_frames=cfg.max_frames)
    log = out / "log.csv"
    if resuming:
        _sync_log(log, history)
    tb = _tensorboard(out)
    meta = {}
    for epoch in range(start, cfg.epochs):
        t0 = time.perf_counter()
        order = np.random.default_rng([cfg.seed, epoch]).permutation(len(ds))
        bs = ncfg.batch_size
        n_batches = (len(order) + bs - 1) // bs
        sums: dict = {}
        for bi in range(n_batches):
            b = collate([ds.draw(int(k), epoch) for k in order[bi * bs:(bi + 1) * bs]])
            o = net(b["prev"], b["cur"], b["forces"], b["queries"],
                    indices=(b["prev_idx"], b["cur_idx"]))
            lt = losses(ncfg, o, b["prev"], b["sdf"], b["joints"], b["contact"])
            opt.zero_grad()
            lt.total.backward()
            opt.step()
            terms = {"loss": lt.total.item(), **{k: v.item() for k, v in lt.terms.items()}}
            for k, v in terms.items():
                sums[k] = sums.get(k, 0.0) + v
            if progress:
                progress(epoch, bi, n_batches, terms)
        row = {k: v / n_batches for k, v in sums.items()}
        row["epoch"] = epoch + 1
        row["train_seconds"] = time.perf_counter() - t0
        if val is not None:
            row.update(validate(net, val))
            if (epoch + 1) % cfg.val_every == 0 or epoch + 1 == cfg.epochs:
                row.update(validate_tracking(net, val_root, val_split, ds.hand, cfg))
        row["seconds"] = time.perf_counter() - t0
        history.append(row)
        meta = {"epoch": epoch + 1, "history": history, "train": cfg.to_dict(),
                "software": _software_version(), "data": data_provenance(cfg),
                "validation": {k: v for k, v in row.items() if k.startswith("val_")}}
        # the checkpoint first, then its log row: an interruption in between leaves a row to
        # add on --resume (_sync_log), never a row of an epoch that was not saved, and an
        # interrupted first epoch leaves no log.csv (OUT holds no run: check_out accepts it)
        save_checkpoint(last, net, meta, extra=_opt_state(opt, params))
        _append_log(log, [row])
        if tb is not None:
            for k, v in row.items():
                if k != "epoch" and isinstance(v, float):
                    tb.add_scalar(k, v, epoch + 1)
            tb.flush()
    if tb is not None:
        tb.close()
    if cfg.error_model and val is not None and last.is_file():
        from .checkpoint import read_header
        from .error_model import error_model
        head = read_header(last)
        if "error_model" not in head["meta"] or head["meta"].get("error_model_epoch") != head["meta"]["epoch"]:
            net, meta, extra = load_checkpoint(last)
            meta["error_model"] = error_model(net, val_root, val_split, hand=ds.hand)
            meta["error_model_epoch"] = meta["epoch"]
            save_checkpoint(last, net, meta, extra=extra)
    return TrainResult(history, last if last.is_file() else None)


def _append_log(log: Path, rows: list) -> None:
    """Append ``rows`` (history dicts) to ``log`` (CSV, LOG_FIELDS), with the header when the
    file is new."""
    new = not log.is_file()
    with log.open("a", newline="") as f:
        w = csv.writer(f)
        if new:
            w.writerow(LOG_FIELDS)
        for row in rows:
            w.writerow([row.get(k, "") for k in LOG_FIELDS])


def _sync_log(log: Path, history: list) -> None:
    """On --resume: add the checkpoint's epochs that ``log`` lacks after its last row (an
    interruption between saving a checkpoint and logging its epoch). A missing log is started
    afresh with the next epoch (as before)."""
    if not log.is_file():
        return
    try:
        with log.open(newline="") as f:
            done = [int(r["epoch"]) for r in csv.DictReader(f) if r.get("epoch", "").isdigit()]
    except (OSError, ValueError, KeyError, csv.Error):
        return                                  # not ours to repair: leave it as it is
    last = max(done, default=None)
    if last is not None:
        _append_log(log, [r for r in history if int(r.get("epoch", 0)) > last])


@torch.no_grad()
def validate_tracking(net: TrackingNet, root, split, hand, cfg: TrainConfig) -> dict:
    """IoU / CD / MPJPE (after IK) of the tracker on the first ``cfg.val_frames`` frames of
    ``cfg.val_sequences`` validation sequences (a cheap periodic check)."""
    from .evaluate import evaluate
    from .tracker import Tracker
    net.eval()
    r = evaluate(root, Tracker(net, hand=hand.model), split,
                 max_sequences=cfg.val_sequences, max_frames=cfg.val_frames)
    net.train()
    return {"val_iou_pct": r["iou_pct"], "val_cd_mm": r["cd_mm"], "val_mpjpe_mm": r["mpjpe_mm"]}


def data_provenance(cfg: TrainConfig) -> dict:
    """The training / validation roots with the simulator version and seed each records
    (``sim.json`` of its first sequence; {} for data that is not simulated)."""
    out = {}
    for key, roots in (("train", as_roots(cfg.data)), ("val", as_roots(cfg.val_data) if cfg.val_data else [])):
        out[key] = [dict(root=str(r), **_sim_info(r)) for r in roots]
    return out


def _sim_info(root) -> dict:
    for p in sorted(Path(root).glob("*/*/Sequence*/sim.json"))[:1]:
        try:
            j = json.loads(p.read_text())
        except (OSError, ValueError):
            return {}
        c = j.get("config", {})
        sensor = c.get("sensor")
        return {"format": j.get("format"), "format_version": j.get("version"),
                "seed": c.get("seed", j.get("seed")), "sequences": c.get("sequences"),
                "frames": c.get("frames"), "camera": c.get("camera"), "grasp": c.get("grasp"),
                "sensor": sensor.get("model") if isinstance(sensor, dict) else sensor,
                "software": j.get("software")}
    return {}


def _tensorboard(out: Path):
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:              # tensorboard not installed: the CSV log only
        return None
    return SummaryWriter(str(out / "tb"))


def _software_version() -> str:
    try:
        from importlib.metadata import version
        return version("vitam-capture")
    except Exception:          # not installed as a distribution (e.g. a worktree on PYTHONPATH)
        return "unknown"


def history_json(res: TrainResult) -> str:
    return json.dumps(res.history, indent=1)
