"""Training / evaluation samples for the tracking net from HOT-layout directories.

``ROOT/<class id>/<object>/SequenceNNN/DepthNNN/FrameNNN/{pointcloud.npz, points.npz}`` with
``ROOT/<class id>/{train,val,test}.lst`` (what ``capture simulate`` writes; docs/hot-format.md).
Read with ``drivers.hot`` (never unpickling) and ``recon.eval_refine.load_gt_sequence``.

One sample = the pair of frames (t-1, t) of one sequence (t = 0 pairs the first frame with
itself):

- ``prev``, ``cur`` (N, 3) float32: the camera clouds converted from HOT's normalised frame to
  metres (p_m = p_n s + c, c and s from ``pc_ply``: HOT's storage convention, the physical
  metres a camera would give), sampled to N as at inference (``tracker.sample_points``). The
  net's own frame (the cloud's centroid) is computed inside the model from these points alone,
  so nothing of the ground truth's normalised frame reaches the input; ``prev_idx``,
  ``cur_idx``: their precomputed FPS / kNN indices (``pointnet2.precompute_indices``);
- ``forces`` (24, 48) float32: the tactile array M_t;
- ``queries`` (M, 3) float32 m: SDF sample positions, half near the object's surface (Gaussian,
  ``surface_sigma``), half uniform in the cube of ``cfg.half_extent`` around the cloud's
  centroid; ``sdf`` (M,) float32 m, negative inside (``recon.geometry.MeshQuery``);
- ``joints`` (21, 3) float32 m: the ground-truth keypoints (MANO order), in the same frame;
- ``contact`` (M,) bool: queries within l_c of an active taxel of the ground-truth hand.

Per frame, a bank is computed once (on first use) and kept in memory: a random subset of
``SampleConfig.pool`` points of the cloud, ``bank`` x M query positions with their signed
distances and contact labels, the ground-truth keypoints. A sample draws from the banks of its
two frames with a generator seeded by (seed, epoch, index) (``HotPairs.draw``), so an epoch's
samples do not depend on what was computed before (``--resume`` stays exact). Augmentation
(``Augment``; training only): one rotation about the vertical (+z of the simulator's world
frame) and one scale about P_t's centroid for the whole pair (targets transformed with it, the
SDF scaled), depth noise and point dropout per cloud, multiplicative and additive noise on the
tactile array.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from drivers.errors import HotFormatError
from drivers.hot import HotSequence, find_sequences, read_split

from .config import NetConfig

SPLITS = ("train", "val", "test")


def split_names(root, split: str) -> set[str]:
    """Sequence names (``object-SequenceNNN-DepthNNN``) listed in ``ROOT/*/<split>.lst``."""
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    names: set[str] = set()
    for lst in sorted(Path(root).glob(f"*/{split}.lst")):
        names.update(read_split(lst))
    return names


def split_sequences(root, split: str | None) -> list[Path]:
    """The ``DepthNNN`` directories under ``root`` whose name is in the split (all for None).
    HotFormatError for a simulation that never finished (``recon.sim.writer.check_complete``)."""
    from recon.sim.writer import check_complete

    paths = find_sequences(root)
    check_complete(root)
    if split is None:
        return paths
    names = split_names(root, split)
    return [p for p in paths if HotSequence(p).name in names]


@dataclass
class SampleConfig:
    """How samples are drawn (seeded: a sample is a function of (seed, epoch, index))."""

    surface_sigma: float = 0.01
    """Std (m) of the near-surface SDF samples around object vertices."""
    force_threshold: float = 1e-4
    """A taxel is active above this force (HOT units: real data 0 .. ~0.012)."""
    seed: int = 0
    pool: int = 4096
    """Points of each frame's cloud kept in memory (a random subset)."""
    bank: int = 2
    """Query positions per frame in memory, as a multiple of ``NetConfig.sdf_samples``."""

    def __post_init__(self) -> None:
        if not self.surface_sigma > 0 or self.force_threshold < 0:
            raise ValueError("surface_sigma must be > 0 and force_threshold >= 0")
        if not isinstance(self.pool, int) or self.pool < 1 or not isinstance(self.bank, int) \
                or self.bank < 1:
            raise ValueError("pool and bank must be positive integers")


@dataclass
class Augment:
    """Training augmentation (all lengths in metres). Defaults: the ``cpu`` recipe."""

    rotate_deg: float = 180.0
    """Rotation about the vertical (+z), uniform in +-rotate_deg, about P_t's centroid."""
    scale: float = 0.1
    """Uniform scale in [1 - scale, 1 + scale] about P_t's centroid (SDF targets scaled too)."""
    depth_noise: float = 0.002
    """Per-point Gaussian noise, std uniform in [0, depth_noise] per cloud."""
    dropout: float = 0.2
    """Fraction of a cloud's points dropped, uniform in [0, dropout] per cloud."""
    tactile_noise: float = 0.2
    """Multiplicative log-normal noise (std of the log) per taxel."""
    tactile_floor: float = 5e-5
    """Additive Gaussian noise std (HOT units) per taxel, clipped at zero."""

    def __post_init__(self) -> None:
        for k, v in self.to_dict().items():
            if not isinstance(v, (int, float)) or not 0 <= v < float("inf"):
                raise ValueError(f"augment {k} must be a finite number >= 0, got {v!r}")
        if self.scale >= 1 or self.dropout >= 1:
            raise ValueError("augment scale and dropout must be < 1")

    def to_dict(self) -> dict:
        from dataclasses import asdict
        return asdict(self)


@dataclass
class _Bank:
    pool: np.ndarray          # (P, 3) float64 m
    queries: np.ndarray       # (Q, 3) float32 m: first half near the surface, then uniform
    sdf: np.ndarray           # (Q,) float32 m
    contact: np.ndarray       # (Q,) bool
    joints: np.ndarray        # (21, 3) float32 m
    forces: np.ndarray        # (24, 48) float32 HOT units


def _has_depth(seq_dir: Path) -> bool:
    """False when ``seq_dir`` (DepthNNN) is a simulation written without depth (its
    ``sim.json`` says so); True otherwise (real data: its clouds are checked when read)."""
    from recon.sim.writer import read_sim_meta

    return (read_sim_meta(seq_dir).get("config") or {}).get("depth", True) is not False


def as_roots(root) -> list:
    """One root or a list of roots (str / Path)."""
    return [root] if isinstance(root, (str, Path)) else list(root)


class HotPairs:
    """Frame pairs of the sequences of one split (``split=None``: every sequence) of one or
    several HOT-layout roots."""

    def __init__(self, root, split: str | None, cfg: NetConfig, sample: SampleConfig | None = None,
                 hand=None, max_sequences: int | None = None, max_frames: int | None = None,
                 augment: Augment | None = None):
        from recon.eval_refine import default_hand, detect_convention, load_gt_sequence
        self.cfg, self.sample, self.augment = cfg, sample or SampleConfig(), augment
        paths = []
        for r in as_roots(root):
            paths += split_sequences(r, split)[:max_sequences]
        if not paths:
            raise HotFormatError(f"{root}: no sequences in split {split!r}")
        for p in paths:
            if not _has_depth(p):
                raise HotFormatError(f"{p} was simulated without depth ('capture simulate "
                                     f"--no-depth'): its point clouds are empty, the net "
                                     f"needs them")
        self.hand = hand or default_hand()
        self.seqs = [load_gt_sequence(p, max_frames) for p in paths]
        self.views = [HotSequence(p) for p in paths]
        self.conv = [detect_convention(s, self.hand) for s in self.seqs]
        self.index = [(i, t) for i, s in enumerate(self.seqs) for t in range(s.frames)]
        self._banks: dict = {}

    def __len__(self) -> int:
        return len(self.index)

    def _hand(self, i: int, t: int, taxels: bool = True):
        """(joints (21, 3), taxels (456, 3) or None) of the ground-truth hand, metres, world."""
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
                            with_mesh=False, with_taxels=taxels)
        return (out.joints[0].numpy().astype(np.float64),
                out.taxels[0].numpy().astype(np.float64) if taxels else None)

    def _bank(self, i: int, t: int) -> _Bank:
        key = (i, t)
        b = self._banks.get(key)
        if b is not None:
            return b
        from recon.geometry import MeshQuery

        from .contact import LC_M
        s = self.seqs[i]
        rng = np.random.default_rng([self.sample.seed, 7919, i, t])
        pts = s.metres(self.views[i][t].pointcloud()["points"])
        pts = pts[np.isfinite(pts).all(1)]
        if len(pts) == 0:
            raise HotFormatError(f"{s.name} frame {t}: empty point cloud")
        if len(pts) > self.sample.pool:
            pts = pts[np.sort(rng.choice(len(pts), self.sample.pool, replace=False))]
        Q = self.sample.bank * self.cfg.sdf_samples
        verts = s.obj_vertices[t]
        near = verts[rng.integers(0, len(verts), Q // 2)] + rng.normal(0, self.sample.surface_sigma, (Q // 2, 3))
        h = self.cfg.half_extent
        uni = pts.mean(0) + rng.uniform(-h, h, (Q - Q // 2, 3))
        q = np.concatenate([near, uni])
        sdf = MeshQuery(verts, s.faces).signed_distance(q)
        forces = np.asarray(s.forces[t], dtype=np.float32)
        from drivers.glove_layout import default_layout
        on = default_layout().gather(forces) > self.sample.force_threshold
        # the taxels need the skinned mesh (~0.1 s): only for frames with an active taxel
        joints, taxels = self._hand(i, t, taxels=bool(on.any()))
        contact = np.zeros(Q, dtype=bool)
        if on.any():
            act = taxels[on]
            from scipy.spatial import cKDTree
            contact = cKDTree(act).query(q)[0] <= LC_M
        b = _Bank(pts, q.astype(np.float32), np.asarray(sdf, np.float32), contact,
                  np.asarray(joints, np.float32), forces)
        self._banks[key] = b
        return b

    def __getitem__(self, k: int) -> dict:
        """Sample ``k`` without augmentation (validation; the same for every epoch)."""
        return self.draw(k, None)

    def draw(self, k: int, epoch: int | None) -> dict:
        """Sample ``k`` of ``epoch`` (augmented when the set has an ``Augment`` and epoch is not
        None); a function of (seed, epoch, k) only."""
        from .pointnet2 import precompute_indices
        from .tracker import sample_points
        i, t = self.index[k]
        seed = [self.sample.seed, k] if epoch is None else [self.sample.seed, epoch, k]
        rng = np.random.default_rng(seed)
        aug = self.augment if epoch is not None else None
        bc, bp = self._bank(i, t), self._bank(i, max(t - 1, 0))
        cfg = self.cfg

        def cloud(b: _Bank) -> np.ndarray:
            p = b.pool
            if aug is not None:
                keep = rng.random(len(p)) >= rng.uniform(0, aug.dropout)
                p = p[keep] if keep.sum() >= cfg.n_points else p
                p = p + rng.normal(0, rng.uniform(0, aug.depth_noise), p.shape)
            return sample_points(p, cfg.n_points, cfg.sample_pool, rng)
        cur, prev = cloud(bc), cloud(bp)
        M = cfg.sdf_samples
        Q = len(bc.queries)
        sel = np.concatenate([rng.choice(Q // 2, M // 2, replace=False),
                              Q // 2 + rng.choice(Q - Q // 2, M - M // 2, replace=False)])
        q, sdf, contact = bc.queries[sel], bc.sdf[sel], bc.contact[sel]
        joints, forces = bc.joints, bc.forces
        if aug is not None:
            c = cur.mean(0, dtype=np.float64)
            a = np.deg2rad(rng.uniform(-aug.rotate_deg, aug.rotate_deg))
            sc = rng.uniform(1 - aug.scale, 1 + aug.scale)
            R = sc * np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])

            def tf(x):
                return ((x - c) @ R.T + c).astype(np.float32)
            cur, prev, q, joints = tf(cur), tf(prev), tf(q), tf(joints)
            sdf = (sdf * sc).astype(np.float32)
            f = forces * np.exp(rng.normal(0, aug.tactile_noise, forces.shape))
            forces = np.clip(f + rng.normal(0, aug.tactile_floor, forces.shape), 0, None).astype(np.float32)
        return {"prev": prev, "cur": cur, "forces": forces, "queries": q, "sdf": sdf,
                "joints": joints, "contact": contact,
                "prev_idx": precompute_indices(prev, cfg.sa_npoints, cfg.sa_k),
                "cur_idx": precompute_indices(cur, cfg.sa_npoints, cfg.sa_k),
                "sequence": self.seqs[i].name, "frame": t}


def collate(samples: list[dict]) -> dict:
    """Stack samples into torch tensors (precomputed indices as ``LevelIndices`` lists, names
    and frame numbers as lists)."""
    import torch

    from .pointnet2 import stack_indices
    out = {}
    for k in samples[0]:
        v = [s[k] for s in samples]
        if k.endswith("_idx"):
            out[k] = stack_indices(v)
        else:
            out[k] = torch.from_numpy(np.stack(v)) if isinstance(v[0], np.ndarray) else v
    return out
