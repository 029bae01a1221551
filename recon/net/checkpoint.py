"""Checkpoints of the tracking net: one safetensors file, the config and metadata as JSON in
its header. Never pickle: loading a stranger's file reads tensors and JSON, it cannot run code.

Header metadata (all strings): ``format`` = "vitam-net", ``version``, ``config`` (the
``NetConfig.to_dict()`` JSON), ``meta`` (free JSON: training data, simulator version and seed,
software version, validation metrics, error model, epoch, optimiser state names...).
"""
from __future__ import annotations

import json
from pathlib import Path


from .config import NetConfig

FORMAT = "vitam-net"
VERSION = 1


def save_checkpoint(path, net, meta: dict | None = None, extra: dict | None = None) -> Path:
    """Write ``net``'s parameters (and ``extra`` tensors, prefixed "extra.", e.g. optimiser
    state) with its config and ``meta`` to ``path`` (.safetensors). Returns the path."""
    from safetensors.torch import save_file
    path = Path(path)
    tensors = {f"net.{k}": v.detach().contiguous().clone() for k, v in net.state_dict().items()}
    for k, v in (extra or {}).items():
        tensors[f"extra.{k}"] = v.detach().contiguous().clone()
    header = {"format": FORMAT, "version": str(VERSION), "config": json.dumps(net.cfg.to_dict()),
              "meta": json.dumps(meta or {})}
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    save_file(tensors, str(tmp), metadata=header)
    tmp.replace(path)
    return path


def read_header(path) -> dict:
    """The JSON header of a checkpoint: {'config': NetConfig, 'meta': dict, 'version': int}.
    ValueError when it is not a vitam-net checkpoint or a newer version."""
    from safetensors import safe_open
    p = Path(path)
    if p.is_dir():
        raise IsADirectoryError(f"{p} is a directory, not a tracking-net checkpoint")
    if not p.is_file():
        raise FileNotFoundError(f"{p}: no such checkpoint")
    try:
        with safe_open(str(p), framework="pt") as f:
            md = f.metadata() or {}
    except Exception as e:       # safetensors' own error types: a foreign or damaged file
        from drivers.errors import first_line
        from drivers.fileio import file_format
        what = file_format(p)
        raise ValueError(f"{p} is not a tracking-net checkpoint ("
                         f"{f'it is {what}' if what else first_line(e)})") from None
    if md.get("format") != FORMAT:
        raise ValueError(f"{path}: not a {FORMAT} checkpoint")
    version = int(md.get("version", "0"))
    if version > VERSION:
        raise ValueError(f"{path}: checkpoint version {version} is newer than this software ({VERSION})")
    return {"config": NetConfig.from_dict(json.loads(md["config"])),
            "meta": json.loads(md.get("meta", "{}")), "version": version}


def load_checkpoint(path):
    """(TrackingNet in eval mode, meta dict, extra tensors dict) from ``path``."""
    from safetensors.torch import load_file

    from .model import TrackingNet
    head = read_header(path)
    tensors = load_file(str(path))
    net = TrackingNet(head["config"])
    net.load_state_dict({k[4:]: v for k, v in tensors.items() if k.startswith("net.")})
    net.eval()
    extra = {k[6:]: v for k, v in tensors.items() if k.startswith("extra.")}
    return net, head["meta"], extra


def read_error_model(path=None) -> dict | None:
    """The net's error model (``recon.net.error_model``: format "vitam-prior") stored in the
    metadata of the checkpoint at ``path`` (None: the shipped checkpoint), or None when the
    checkpoint has none or, for ``path=None``, when no checkpoint is shipped. Reads the JSON
    header only (no tensors, no code)."""
    from .error_model import check
    from .tracker import SHIPPED
    p = Path(path) if path is not None else SHIPPED
    if path is None and not p.is_file():
        return None
    if not p.is_file():
        raise FileNotFoundError(f"no tracking-net checkpoint at {p}")
    em = read_header(p)["meta"].get("error_model")
    return None if em is None else check(em)
