"""The tracking net's error model: pose error statistics of its IK hand on a validation split,
the force-aware optimisation's L_o prior (``recon.force_opt``, prior "net").

``error_model(net, root, split)`` tracks every sequence of the split (a ``Tracker``, reset per
sequence, no mesh) and compares the IK pose with the ground truth's, both as parameters of the
same hand model in the world frame:

- finger joint j (1..15): e_j = axis-angle of R_gt,j^T R_pred,j (the joint's local rotation,
  i.e. in its parent's frame), expressed in the joint's anatomical frame (the rows of the
  hand's ``joint_limits.frames``: twist, flexion, abduction) -> ``sigma_joint_rad`` (15 x 3);
  ``sigma_finger_rad`` (3): the same pooled over the 15 joints, in the order of
  ``recon.force_opt.NET_SIGMA_FINGER_RAD`` (twist, flexion, abduction);
- global rotation: axis-angle of R_gt,0^T R_pred,0, pooled over its 3 axes;
- translation (m): trans_pred - trans_gt, pooled over the 3 axes;
- ``mpjpe_mm``: mean keypoint error of the IK hand.

Every sigma is the root mean square (the standard deviation about zero, bias included): the
prior is centred on the net's prediction, so its spread about the truth is what L_o needs.
"""
from __future__ import annotations

import numpy as np

FORMAT = "vitam-prior"
VERSION = 1


def _world_params(seq, conv: str, t: int):
    from recon.hand.hot_adapter import hot_to_world_params, params_to_rows
    if conv == "hot":
        th, tr = hot_to_world_params(params_to_rows(seq.pose[t], seq.trans[t]))
    else:
        th, tr = seq.pose[t], seq.trans[t]
    return np.asarray(th, np.float64).reshape(16, 3), np.asarray(tr, np.float64).reshape(3)


def error_model(net, root, split: str | None = "val", hand=None, max_sequences: int | None = None,
                max_frames: int | None = None, progress=None, orientation: str = "auto") -> dict:
    """The error-model dict (module docstring; format "vitam-prior", version 1) of ``net`` on
    the sequences of ``split`` (None: all) under ``root`` (one root or a list), the tracker
    reading each sequence's up axis as ``recon.net.evaluate`` does (``orientation``)."""
    import torch

    from drivers.hot import HotSequence
    from recon.eval_refine import default_hand, detect_convention, load_gt_sequence
    from recon.hand.skinning import axis_angle_to_matrix

    from .data import as_roots, split_sequences
    from .ik import matrix_to_axis_angle
    from .orientation import hot_up_known, resolve
    from .tracker import Tracker
    gt_hand = hand or default_hand()
    model = gt_hand.model
    tracker = Tracker(net, hand=model, with_mesh=False)
    frames = model.joint_limits.frames.to(torch.float64)
    paths = [p for r in as_roots(root) for p in split_sequences(r, split)[:max_sequences]]
    if not paths:
        raise ValueError(f"{root}: no sequences in split {split!r} for the error model")
    e_joint, e_glob, e_trans, mpjpe = [], [], [], []
    for p in paths:
        seq, view = load_gt_sequence(p, max_frames), HotSequence(p)
        conv = detect_convention(seq, gt_hand)
        first = view[0].pointcloud()
        tracker.orientation = resolve(orientation, hot_up_known(first))
        tracker.reset()
        for t in range(seq.frames):
            pc = first if t == 0 else view[t].pointcloud()
            pr = tracker.step(seq.metres(pc["points"]), seq.forces[t])
            th, tr = _world_params(seq, conv, t)
            Rg = axis_angle_to_matrix(torch.as_tensor(th))
            Rp = axis_angle_to_matrix(torch.as_tensor(pr.pose, dtype=torch.float64).reshape(16, 3))
            e = matrix_to_axis_angle(Rg.transpose(-1, -2) @ Rp)                  # (16, 3)
            e_glob.append(e[0].numpy())
            e_joint.append(torch.einsum("jck,jk->jc", frames[1:], e[1:]).numpy())
            e_trans.append(np.asarray(pr.trans, np.float64) - tr)
            with torch.no_grad():
                jp = model.forward(torch.as_tensor(pr.pose, dtype=model.dtype)[None],
                                   torch.as_tensor(pr.trans, dtype=model.dtype)[None],
                                   with_mesh=False).joints[0].numpy()
                jg = model.forward(torch.as_tensor(th.reshape(1, 48), dtype=model.dtype),
                                   torch.as_tensor(tr[None], dtype=model.dtype),
                                   with_mesh=False).joints[0].numpy()
            mpjpe.append(1e3 * float(np.linalg.norm(jp - jg, axis=-1).mean()))
            if progress:
                progress(seq.name, t, seq.frames)
    rms = lambda x, axis=None: np.sqrt(np.mean(np.square(x), axis=axis))     # noqa: E731
    ej = np.stack(e_joint)                                                      # (F, 15, 3)
    return {"format": FORMAT, "version": VERSION,
            "sigma_trans_m": float(rms(np.stack(e_trans))),
            "sigma_global_rad": float(rms(np.stack(e_glob))),
            "sigma_finger_rad": [float(x) for x in rms(ej, axis=(0, 1))],
            "sigma_joint_rad": [[float(x) for x in row] for row in rms(ej, axis=0)],
            "mpjpe_mm": float(np.mean(mpjpe)), "frames": len(mpjpe),
            "split": split or "all",
            "data": {"roots": [str(r) for r in as_roots(root)], "sequences": len(paths),
                     "max_frames": max_frames},
            "components": ["twist", "flexion", "abduction"],
            "statistic": "rms about zero (bias included)"}


def check(em: dict) -> dict:
    """``em`` if it is a valid error model (ValueError otherwise)."""
    if not isinstance(em, dict) or em.get("format") != FORMAT:
        raise ValueError("not a vitam-prior error model")
    if int(em.get("version", 0)) > VERSION:
        raise ValueError(f"error model version {em.get('version')} is newer than {VERSION}")
    sig = [em["sigma_trans_m"], em["sigma_global_rad"], *em["sigma_finger_rad"]]
    if len(em["sigma_finger_rad"]) != 3 or len(em["sigma_joint_rad"]) != 15 or \
            not all(np.isfinite(sig)) or min(sig) <= 0:
        raise ValueError("error model sigmas must be 3 finger components, 15 joints, finite > 0")
    return em
