"""Training loop of the tracking net (``train(TrainConfig)``), seeded and resumable.

Per epoch: the training split's frame pairs (``recon.net.data.HotPairs``) in an order drawn
from (seed, epoch), mini-batches of ``NetConfig.batch_size``, Adam at ``NetConfig.lr``, the
paper's weighted losses (``recon.net.model.losses``). After every epoch: validation on the
``val`` split when it has sequences (mean keypoint error of the votes, mm; mean |SDF error|, mm),
a row in ``OUT/log.csv``, and ``OUT/last.safetensors`` (net, Adam state, history; no pickle).
``resume=True`` continues from ``OUT/last.safetensors``: with the same data the next epoch's
losses equal those of an uninterrupted run (no dropout, no torch RNG in the loop; samples are a
function of (seed, epoch, index)).

Not yet here (issue 16): augmentation, TensorBoard, IoU / CD / MPJPE-after-IK validation, the
error model stored in the checkpoint.
"""
from __future__ import annotations

import csv
import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from .checkpoint import load_checkpoint, save_checkpoint
from .config import NetConfig
from .data import HotPairs, SampleConfig, collate, split_sequences
from .model import TrackingNet, losses

LOG_FIELDS = ("epoch", "seconds", "loss", "flow", "sdf", "hand", "contact", "classifier",
              "val_kp_mm", "val_sdf_mm")


@dataclass
class TrainConfig:
    """data: HOT-layout root; out: run directory; net: preset name or a NetConfig dict."""

    data: str
    out: str
    net: str | dict = "cpu"
    epochs: int = 10
    seed: int = 0
    resume: bool = False
    max_sequences: int | None = None
    max_frames: int | None = None
    threads: int | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.epochs, int) or self.epochs < 1:
            raise ValueError("epochs must be an integer >= 1")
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
        out = net(b["prev"], b["cur"], b["forces"], b["queries"])
        kp.append((out.votes.keypoints - b["joints"]).norm(dim=-1).mean(-1))
        sd.append((out.sdf - b["sdf"]).abs().mean(-1))
    net.train()
    return {"val_kp_mm": 1e3 * float(torch.cat(kp).mean()), "val_sdf_mm": 1e3 * float(torch.cat(sd).mean())}


def train(cfg: TrainConfig, progress=None) -> TrainResult:
    """Train (or continue) a run; ``progress(epoch, batch, n_batches, terms)`` is called after
    every batch. Returns the history and the last checkpoint's path."""
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    last = out / "last.safetensors"
    ncfg = cfg.net_config()
    torch.manual_seed(cfg.seed)
    net = TrackingNet(ncfg)
    params = list(net.parameters())
    opt = torch.optim.Adam(params, lr=ncfg.lr)
    history, start = [], 0
    if cfg.resume and last.is_file():
        net, meta, extra = load_checkpoint(last)
        if net.cfg != ncfg:
            raise ValueError(f"{last}: the checkpoint's net config differs from --config")
        net.train()
        params = list(net.parameters())
        opt = torch.optim.Adam(params, lr=ncfg.lr)
        _load_opt_state(opt, params, extra)
        history, start = meta["history"], int(meta["epoch"])
    net.train()
    sample = SampleConfig(seed=cfg.seed)
    ds = HotPairs(cfg.data, "train", ncfg, sample, max_sequences=cfg.max_sequences,
                  max_frames=cfg.max_frames)
    val = None
    if split_sequences(cfg.data, "val"):
        val = HotPairs(cfg.data, "val", ncfg, SampleConfig(seed=cfg.seed + 1), hand=ds.hand,
                       max_sequences=cfg.max_sequences, max_frames=cfg.max_frames)
    log = out / "log.csv"
    if not cfg.resume or not log.is_file():
        with log.open("w", newline="") as f:
            csv.writer(f).writerow(LOG_FIELDS)
    for epoch in range(start, cfg.epochs):
        t0 = time.perf_counter()
        sample.seed = cfg.seed * 100003 + epoch
        order = np.random.default_rng([cfg.seed, epoch]).permutation(len(ds))
        bs = ncfg.batch_size
        n_batches = (len(order) + bs - 1) // bs
        sums: dict = {}
        for bi in range(n_batches):
            b = collate([ds[int(k)] for k in order[bi * bs:(bi + 1) * bs]])
            o = net(b["prev"], b["cur"], b["forces"], b["queries"])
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
        if val is not None:
            row.update(validate(net, val))
        row["seconds"] = time.perf_counter() - t0
        history.append(row)
        with log.open("a", newline="") as f:
            csv.writer(f).writerow([row.get(k, "") for k in LOG_FIELDS])
        meta = {"epoch": epoch + 1, "history": history, "train": cfg.to_dict(),
                "software": _software_version()}
        save_checkpoint(last, net, meta, extra=_opt_state(opt, params))
    return TrainResult(history, last if last.is_file() else None)


def _software_version() -> str:
    try:
        from importlib.metadata import version
        return version("vitam-capture")
    except Exception:          # not installed as a distribution (e.g. a worktree on PYTHONPATH)
        return "unknown"


def history_json(res: TrainResult) -> str:
    return json.dumps(res.history, indent=1)
