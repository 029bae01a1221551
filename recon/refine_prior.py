"""L_o's error model for the realistic protocol: fitted on a validation split, stored as a file.

The prior is what a user of the method would have: the start's errors measured on data that is
not evaluated (a validation split, another simulator seed), never the parameters of the model
that made the errors. The file format is the one the network checkpoint's error model uses
(``recon.net.checkpoint.read_error_model``), so the two are interchangeable:

    {"format": "vitam-prior", "version": 1,
     "sigma_trans_m": float, "sigma_global_rad": float,
     "sigma_finger_rad": [twist, flexion, abduction],        (NET_SIGMA_FINGER_RAD's order)
     "sigma_joint_rad": [[twist, flexion, abduction]] x 15,  (MANO finger-joint order)
     "mpjpe_mm": float, "frames": int, "source": {...}}

Sigmas are root-mean-square errors about zero (a bias counts as error: L_o is centred on the
prediction), translation per axis in metres, rotations in radians, finger components in each
joint's anatomical frame (the hand model's limit frames).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from drivers.fileio import atomic_write_text

from . import metrics as M

PRIOR_FORMAT = "vitam-prior"
PRIOR_VERSION = 1


def fit_prior(hand, gt_pose, gt_trans, start_pose, start_trans, source: dict | None = None
              ) -> dict:
    """The error model of a start: lists of per-sequence (T, 48) / (T, 3) arrays (GT and start).

    Only the errors are used, so the result cannot carry the parameters of whatever made them."""
    gp, gt = np.concatenate(gt_pose), np.concatenate(gt_trans)
    sp, st = np.concatenate(start_pose), np.concatenate(start_trans)
    dp = (sp - gp).reshape(-1, 16, 3)
    dt = st - gt
    lf = getattr(hand, "limit_frames", None)
    F = np.asarray(lf)[1:] if lf is not None else np.broadcast_to(np.eye(3), (15, 3, 3))
    comp = np.einsum("jck,bjk->bjc", F, dp[:, 1:])          # (N, 15, 3) twist, flex, abd
    rms = lambda x, axis=None: np.sqrt(np.mean(np.square(x), axis=axis))
    err = M.mpjpe_mm(hand.joints(sp, st), hand.joints(gp, gt))
    return {"format": PRIOR_FORMAT, "version": PRIOR_VERSION,
            "sigma_trans_m": float(rms(dt)), "sigma_global_rad": float(rms(dp[:, 0])),
            "sigma_finger_rad": [float(v) for v in rms(comp, (0, 1))],
            "sigma_joint_rad": [[float(v) for v in row] for row in rms(comp, 0)],
            "mpjpe_mm": float(err.mean()), "frames": int(len(dt)), "source": source or {}}


def check_prior(doc: dict, what: str = "prior") -> dict:
    """The document if it is a valid error model (ValueError with one line otherwise)."""
    if not isinstance(doc, dict) or doc.get("format") != PRIOR_FORMAT:
        raise ValueError(f"{what} is not a {PRIOR_FORMAT} document")
    if int(doc.get("version", -1)) != PRIOR_VERSION:
        raise ValueError(f"{what}: unsupported {PRIOR_FORMAT} version {doc.get('version')!r}")
    try:
        sig = [float(doc["sigma_trans_m"]), float(doc["sigma_global_rad"]),
               *map(float, doc["sigma_finger_rad"])]
        joint = np.asarray(doc.get("sigma_joint_rad", [[1.0] * 3] * 15), dtype=np.float64)
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"{what}: missing or bad sigma ({e})") from None
    if len(sig) != 5 or joint.shape != (15, 3) or min(sig) <= 0 or joint.min() <= 0 \
            or not np.all(np.isfinite(joint)) or not np.all(np.isfinite(sig)):
        raise ValueError(f"{what}: sigmas must be positive and finite (3 finger components, "
                         "15 x 3 joint values)")
    return doc


def save_prior(doc: dict, path: str | Path) -> None:
    atomic_write_text(Path(path), json.dumps(check_prior(doc), indent=1) + "\n")


def load_prior(path: str | Path) -> dict:
    """A prior file, or a network checkpoint's error model (``recon.net.checkpoint``)."""
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"prior {p}: no such file")
    if p.suffix.lower() == ".json":
        try:
            doc = json.loads(p.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise ValueError(f"prior {p}: not JSON ({e})") from None
        return check_prior(doc, f"prior {p}")
    try:   # a checkpoint: its error model (the network's validation errors)
        from .net.checkpoint import read_error_model
    except ImportError:
        raise ValueError(f"prior {p}: not a .json prior file, and this build cannot read "
                         "network checkpoints' error models") from None
    doc = read_error_model(p)
    if doc is None:
        raise ValueError(f"prior {p}: the checkpoint has no error model")
    return check_prior(doc, f"prior {p}")


def prior_config(doc: dict) -> dict:
    """ForceOptConfig fields for a prior document (the ``net`` prior, per-joint sigmas)."""
    check_prior(doc)
    out = {"prior": "net", "prior_sigma_trans_m": float(doc["sigma_trans_m"]),
           "prior_sigma_global_rad": float(doc["sigma_global_rad"]),
           "prior_sigma_finger_rad": tuple(float(v) for v in doc["sigma_finger_rad"])}
    if "sigma_joint_rad" in doc:
        out["prior_sigma_joint_rad"] = tuple(tuple(float(v) for v in r)
                                             for r in doc["sigma_joint_rad"])
    return out


def assert_not_noise(doc: dict, start_model, alpha: float, rtol: float = 0.02) -> None:
    """Refuse a prior that equals the start model's own parameters (x alpha): the optimiser
    must not be handed the covariance of the errors it corrects (ValueError)."""
    pairs = [(doc["sigma_trans_m"], alpha * start_model.trans_m),
             (doc["sigma_global_rad"], alpha * start_model.global_rad),
             *zip(doc["sigma_finger_rad"], [alpha * v for v in start_model.finger_rad])]
    same = [abs(a - b) <= rtol * max(abs(b), 1e-12) for a, b in pairs]
    if sum(same) >= 3:
        raise ValueError("the prior equals the start model's noise parameters: fit it on a "
                         "validation split (capture eval prior) instead")
