"""Training / evaluation samples for the tracking net from HOT-layout directories.

``ROOT/<class id>/<object>/SequenceNNN/DepthNNN/FrameNNN/{pointcloud.npz, points.npz}`` with
``ROOT/<class id>/{train,val,test}.lst`` (what ``capture simulate`` writes; docs/hot-format.md).
Read with ``drivers.hot`` (never unpickling) and ``recon.eval_refine.load_gt_sequence``.

One sample = the pair of frames (t-1, t) of one sequence (t = 0 pairs the first frame with
itself):

- ``prev``, ``cur`` (N, 3) float32: the camera clouds converted from HOT's normalised frame to
  metres (p_m = p_n s + c, c and s from ``pc_ply``: HOT's storage convention, the physical
  metres a camera would give), farthest-point sampled to N. The net's own frame (the cloud's
  centroid) is computed inside the model from these points alone, so nothing of the ground
  truth's normalised frame reaches the input;
- ``forces`` (24, 48) float32: the tactile array M_t;
- ``queries`` (M, 3) float32 m: SDF sample positions, half near the object's surface (Gaussian,
  ``surface_sigma``), half uniform in the cube of ``cfg.half_extent`` around the cloud's
  centroid; ``sdf`` (M,) float32 m, negative inside (``recon.geometry.MeshQuery``);
- ``joints`` (21, 3) float32 m: the ground-truth keypoints (MANO order), in the same frame;
- ``contact`` (M,) bool: queries within l_c of an active taxel of the ground-truth hand.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from drivers.errors import HotFormatError
from drivers.hot import HotSequence, find_sequences

from .config import NetConfig

SPLITS = ("train", "val", "test")


def split_names(root, split: str) -> set[str]:
    """Sequence names (``object-SequenceNNN-DepthNNN``) listed in ``ROOT/*/<split>.lst``."""
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    names: set[str] = set()
    for lst in sorted(Path(root).glob(f"*/{split}.lst")):
        names.update(x.strip() for x in lst.read_text().splitlines() if x.strip())
    return names


def split_sequences(root, split: str | None) -> list[Path]:
    """The ``DepthNNN`` directories under ``root`` whose name is in the split (all for None)."""
    paths = find_sequences(root)
    if split is None:
        return paths
    names = split_names(root, split)
    return [p for p in paths if HotSequence(p).name in names]


@dataclass
class SampleConfig:
    """How samples are drawn (seeded: a sample is a function of (seed, index))."""

    surface_sigma: float = 0.01
    """Std (m) of the near-surface SDF samples around object vertices."""
    force_threshold: float = 1e-4
    """A taxel is active above this force (HOT units: real data 0 .. ~0.012)."""
    seed: int = 0


class HotPairs:
    """Frame pairs of the sequences of one split (``split=None``: every sequence)."""

    def __init__(self, root, split: str | None, cfg: NetConfig, sample: SampleConfig | None = None,
                 hand=None, max_sequences: int | None = None, max_frames: int | None = None):
        from recon.eval_refine import default_hand, detect_convention, load_gt_sequence
        self.cfg, self.sample = cfg, sample or SampleConfig()
        paths = split_sequences(root, split)[:max_sequences]
        if not paths:
            raise HotFormatError(f"{root}: no sequences in split {split!r}")
        self.hand = hand or default_hand()
        self.seqs = [load_gt_sequence(p, max_frames) for p in paths]
        self.views = [HotSequence(p) for p in paths]
        self.conv = [detect_convention(s, self.hand) for s in self.seqs]
        self.index = [(i, t) for i, s in enumerate(self.seqs) for t in range(s.frames)]
        self._joints = {}

    def __len__(self) -> int:
        return len(self.index)

    def _cloud(self, i: int, t: int, rng) -> np.ndarray:
        from .tracker import sample_points
        s = self.seqs[i]
        pts = np.asarray(self.views[i][t].pointcloud()["points"], dtype=np.float64) * s.scale + s.centre
        return sample_points(pts, self.cfg.n_points)

    def _hand(self, i: int, t: int):
        """(joints (21, 3), taxels (456, 3)) of the ground-truth hand, metres, world."""
        key = (i, t)
        if key not in self._joints:
            import torch

            from recon.hand.hot_adapter import hot_to_world_params, params_to_rows
            s = self.seqs[i]
            if self.conv[i] == "hot":
                th, tr = hot_to_world_params(params_to_rows(s.pose[t], s.trans[t]))
            else:
                th, tr = s.pose[t], s.trans[t]
            model = self.hand.model
            out = model.forward(torch.as_tensor(np.asarray(th), dtype=model.dtype).reshape(1, 48),
                                torch.as_tensor(np.asarray(tr), dtype=model.dtype).reshape(1, 3),
                                with_mesh=False)
            self._joints[key] = (out.joints[0].numpy().astype(np.float64),
                                 out.taxels[0].numpy().astype(np.float64))
        return self._joints[key]

    def __getitem__(self, k: int) -> dict:
        from recon.geometry import MeshQuery

        from .contact import LC_M
        i, t = self.index[k]
        rng = np.random.default_rng([self.sample.seed, k])
        s = self.seqs[i]
        cur = self._cloud(i, t, rng)
        prev = self._cloud(i, max(t - 1, 0), rng)
        M = self.cfg.sdf_samples
        verts = s.obj_vertices[t]
        near = verts[rng.integers(0, len(verts), M // 2)] + rng.normal(0, self.sample.surface_sigma, (M // 2, 3))
        c = cur.mean(0)
        uni = c + rng.uniform(-self.cfg.half_extent, self.cfg.half_extent, (M - M // 2, 3))
        q = np.concatenate([near, uni])
        sdf = MeshQuery(verts, s.faces).signed_distance(q)
        joints, taxels = self._hand(i, t)
        forces = np.asarray(s.forces[t], dtype=np.float32)
        contact = np.zeros(M, dtype=bool)
        if taxels is not None:
            from drivers.glove_layout import default_layout
            tf = default_layout().gather(forces)
            act = taxels[tf > self.sample.force_threshold]
            if len(act):
                from scipy.spatial import cKDTree
                contact = cKDTree(act).query(q)[0] <= LC_M
        return {"prev": prev, "cur": cur, "forces": forces, "queries": q.astype(np.float32),
                "sdf": np.asarray(sdf, np.float32), "joints": np.asarray(joints, np.float32),
                "contact": contact, "sequence": s.name, "frame": t}


def collate(samples: list[dict]) -> dict:
    """Stack samples into torch tensors (names and frame numbers as lists)."""
    import torch
    out = {}
    for k in samples[0]:
        v = [s[k] for s in samples]
        out[k] = torch.from_numpy(np.stack(v)) if isinstance(v[0], np.ndarray) else v
    return out
