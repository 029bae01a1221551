"""``Tracker``: the net as a per-frame tracker, with the previous frame's features cached (one
backbone pass per frame).

    from recon.net.tracker import Tracker, load
    tracker = load()                 # the shipped cpu checkpoint, or load(path)
    tracker.reset()
    pred = tracker.step(points, forces)    # points (n, 3) m, forces (24, 48) calibrated or None

Points in metres in the camera / world frame they come in; every output is in that frame.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from .hand_decoder import HandDecoder
from .object_decoder import extract_mesh
from .pointnet2 import precompute_indices, stack_indices

SHIPPED = Path(__file__).with_name("data") / "vitam-net-cpu.safetensors"
"""The shipped cpu checkpoint (package data)."""


@dataclass
class FramePrediction:
    """One frame: sdf_grid (R, R, R) m over bounds ((3,), (3,)) m; mesh vertices (V, 3) m and
    faces (F, 3); keypoints (21, 3) m (votes); pose (48,) axis-angle, trans (3,) m and vertices
    (2608, 3) m of the hand model (IK of the votes); contact (T,) bool per glove taxel (active
    taxels with a glove, the classifier at the taxels without); flow (N, 3) m at the previous
    frame's points (the first frame after ``reset`` is matched against itself); timings ms per
    stage (sample, backbone, net = flow + I' + fusion + decoders, mesh, hand = IK + skin +
    contact; orient = the other up axes tried on a sequence's first frame; total); up_axis:
    the input axis the net read as up (``recon.net.orientation``)."""

    sdf_grid: np.ndarray
    bounds: tuple
    mesh_vertices: np.ndarray
    mesh_faces: np.ndarray
    keypoints: np.ndarray
    pose: np.ndarray
    trans: np.ndarray
    vertices: np.ndarray | None
    contact: np.ndarray
    flow: np.ndarray
    timings: dict = field(default_factory=dict)
    up_axis: str = "+z"


def sample_points(points, n: int, pool: int | None = 3, rng=None) -> np.ndarray:
    """(n, 3) float32 from a cloud, spread evenly over it: a random subset of ``pool`` x n
    points (``pool=None``: the whole cloud), a voxel grid sized to leave ~1.25 n occupied
    voxels (two refinements of the voxel size, assuming a surface-like cloud), one random point
    per voxel, n of them at random (or all, topped up with random other points). ``rng``:
    default a fixed seed, so that inference is deterministic. A cloud with fewer than n
    points is repeated (deterministically) up to n. Replaces exact farthest-point sampling,
    which is a Python loop of n steps (tens of ms for n = 512) and was the largest cost of a
    frame; the voxel grid costs ~1 ms and covers the cloud nearly as evenly."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    p = p[np.isfinite(p).all(1)]
    if len(p) == 0:
        raise ValueError("empty point cloud")
    if len(p) < n:
        return np.resize(p, (n, 3)).astype(np.float32)
    rng = np.random.default_rng(0) if rng is None else rng
    if pool is not None and len(p) > pool * n:
        p = p[rng.choice(len(p), pool * n, replace=False)]
    else:
        p = p[rng.permutation(len(p))]
    lo = p.min(0)
    ext = float((p.max(0) - lo).max())
    if ext <= 0:
        return p[:n].astype(np.float32)
    target = 1.25 * n
    v = ext / np.sqrt(target)
    for _ in range(3):
        key = np.floor((p - lo) / v).astype(np.int64)
        key = (key[:, 0] * 1_000_003 + key[:, 1]) * 1_000_033 + key[:, 2]
        _, first = np.unique(key, return_index=True)
        if len(first) >= n and len(first) <= 2 * target:
            break
        v *= np.sqrt(max(len(first), 1) / target)
    if len(first) >= n:
        pick = first[rng.choice(len(first), n, replace=False)]
    else:
        rest = np.setdiff1d(np.arange(len(p)), first)
        pick = np.concatenate([first, rest[rng.choice(len(rest), n - len(first), replace=False)]])
    return p[np.sort(pick)].astype(np.float32)


class Tracker:
    """Stateful per-frame inference around a ``TrackingNet``."""

    def __init__(self, net, hand=None, mesh_resolution: int | None = None,
                 ik_iterations: int | None = None, with_mesh: bool = True,
                 warm_start: bool = True, ablate: tuple = (), orientation: str = "search",
                 turns: int = 1):
        """``warm_start``: the IK starts from the previous frame's pose (the analytic start on
        the first frame after ``reset``). ``ablate``: parts switched off at inference (see
        ``TrackingNet.forward``; 'contact' = the classifier's contact instead of the glove's).
        ``orientation``: ``search`` picks the input frame's up axis on each sequence's first
        frame (``recon.net.orientation``); ``fixed`` takes +z as up. ``turns``: test-time
        turns about the vertical (1 - ``orientation.MAX_TURNS``): the net reads the frame
        turned by k/turns of a full turn for each k, each turn tracked with its own previous
        features, and the hand's votes and the object's SDF are the turns' average (about
        ``turns`` times the net's cost; docs/network.md, "Test-time turns")."""
        from .orientation import ORIENTATIONS, check_turns
        if orientation not in ORIENTATIONS:
            raise ValueError(f"orientation must be one of {ORIENTATIONS}, got {orientation!r}")
        turns = check_turns(turns)
        from recon.hand import load as load_hand
        self.net = net.eval()
        self.cfg = net.cfg
        self.hand = hand or load_hand()
        self.mesh_resolution = mesh_resolution or self.cfg.mesh_resolution or self.cfg.grid + 1
        self.ik_iterations = self.cfg.ik_iterations if ik_iterations is None else ik_iterations
        self.with_mesh = with_mesh
        self.warm_start = warm_start
        self.ablate = tuple(ablate)
        self.orientation = orientation
        self.turns = turns
        self._prev = None           # the previous frame's features, one per turn
        self._pose = None
        self._frame = None          # (up axis name, R, pivot) of this sequence, once chosen

    def reset(self) -> None:
        """Forget the previous frame (the next step has zero flow, the IK starts afresh) and,
        with ``orientation='search'``, the sequence's up axis."""
        self._prev = None
        self._pose = None
        self._frame = None

    @property
    def up_axis(self) -> str | None:
        """The input axis this sequence is read with as up ('+z' ... '-y'); None before the
        first step after ``reset``."""
        return None if self._frame is None else self._frame[0]

    def orient(self, points, forces=None) -> str:
        """Choose this sequence's up axis on ``points`` (as ``step`` does on the first frame
        after ``reset``; a resumed run calls it on the sequence's first frame so that it reads
        the rest as the uninterrupted run did). Returns the axis; the previous-frame features
        are left as they were."""
        prev, pose, turns = self._prev, self._pose, self.turns
        self._frame = None
        self._prev = None
        self._pose = None
        self.turns = 1                  # the axis does not depend on the turns: read once
        try:
            self.step(points, forces)
        finally:
            self._prev, self._pose, self.turns = prev, pose, turns
        return self.up_axis

    def set_warm_start(self, pose, trans) -> None:
        """Start the next step's IK from this hand: pose (48,) axis-angle, trans (3,) m (e.g. a
        stored previous frame when a run resumes, so it continues as it would have)."""
        self._pose = (torch.as_tensor(np.asarray(pose), dtype=torch.float64).reshape(1, -1),
                      torch.as_tensor(np.asarray(trans), dtype=torch.float64).reshape(1, 3))

    @torch.no_grad()
    def step(self, points, forces=None) -> FramePrediction:
        """One frame: ``points`` (n, 3) m, ``forces`` (24, 48) / (456,) calibrated or None.
        Every output is in the frame ``points`` come in."""
        from . import orientation as O
        t0 = time.perf_counter()
        xs = sample_points(points, self.cfg.n_points, self.cfg.sample_pool)
        sample_s = time.perf_counter() - t0
        f = None if forces is None else torch.as_tensor(np.asarray(forces, np.float32))[None]
        orient_ms, pred, passes = None, None, []
        if self._frame is None:
            pivot = xs.astype(np.float64).mean(0)
            if self.orientation == "search":     # turns > 1 decode their combined pass below
                pred, p = self._search(xs, f, pivot, sample_s, final=self.turns == 1)
                orient_ms = 1e3 * (time.perf_counter() - t0) - pred.timings["total"]
                passes, self._frame = [p], p.frame
            else:
                self._frame = ("+z", O.UP_CANDIDATES["+z"], pivot)
        prev = self._prev or [None] * self.turns
        passes += [self._infer(*((xs, sample_s) if k == 0 else self._resample(points, k)), f,
                               self._turn(k), prev=prev[k], with_object=self.turns == 1)
                   for k in range(len(passes), self.turns)]
        if self.turns > 1:
            pred = self._decode(self._combine(passes), f, self.ik_iterations)[0]
        elif pred is None:
            pred = self._decode(passes[0], f, self.ik_iterations)[0]
        if orient_ms is not None:
            pred.timings["orient"] = orient_ms
            pred.timings["total"] = 1e3 * (time.perf_counter() - t0)
        self._prev = [q.cur for q in passes]
        self._pose = (torch.as_tensor(pred.pose)[None].to(torch.float64),
                      torch.as_tensor(pred.trans)[None].to(torch.float64))
        return pred

    def _resample(self, points, k: int) -> tuple:
        """The k-th turn's own sample of the cloud (seeded by k: deterministic, and a
        different subset from the other turns', which the average gains from) and the seconds
        it took."""
        t0 = time.perf_counter()
        xs = sample_points(points, self.cfg.n_points, self.cfg.sample_pool,
                           rng=np.random.default_rng(k))
        return xs, time.perf_counter() - t0

    def _turn(self, k: int) -> tuple:
        """This sequence's frame (up axis, R, pivot) turned by the k-th test-time turn."""
        from .orientation import turned
        name, R, pivot = self._frame
        return (name, R if k == 0 else turned(R, k, self.turns), pivot)

    def _search(self, xs, f, pivot, sample_s: float, final: bool = True):
        """The up-axis search on a sequence's first frame: the net read with each candidate
        axis as up, its votes solved with ``orientation.SEARCH_IK_ITERATIONS`` of IK and scored
        (``orientation.fit_score``); with ``final``, the best pass's hand is then solved with
        the tracker's own IK. Returns (FramePrediction, the chosen _Pass)."""
        from . import orientation as O
        ref = O.score_subset(xs)
        best = None
        for name, R in O.UP_CANDIDATES.items():
            p = self._infer(xs, sample_s, f, (name, R, pivot), surfaces=True)
            pred, err = self._decode(p, f, O.SEARCH_IK_ITERATIONS, surfaces=True)
            sc = O.fit_score(ref, pred.vertices, pred.mesh_vertices, err)
            if best is None or sc < best[0]:
                best = (sc, p, pred)
        _, p, pred = best
        if final and self.ik_iterations != O.SEARCH_IK_ITERATIONS:
            pred = self._decode(p, f, self.ik_iterations, surfaces=True)[0]
        return pred, p

    def _infer(self, xs, sample_s: float, f, frame, surfaces: bool = False, prev=None,
               with_object: bool = True) -> _Pass:
        """The net on the sampled cloud ``xs`` (input frame) read in ``frame`` = (up axis, R,
        pivot), up to the votes: the object in the input frame, the votes in the input frame,
        this frame's features. ``sample_s``: the seconds ``sample_points`` took (counted in
        the timings); ``surfaces``: the mesh even without ``with_mesh`` (the up-axis search
        scores it); ``prev``: the previous frame's features read in the same frame (None: a
        sequence's first frame, matched against itself); ``with_object``: decode the object's
        SDF (test-time turns decode it once, from every turn, in ``_combine``)."""
        from . import orientation as O
        _, R, pivot = frame
        rotated = _rotated(R)
        t = {"sample": sample_s}
        last = time.perf_counter()
        t_start = last - sample_s

        def lap(k):
            nonlocal last
            now = time.perf_counter()
            t[k] = now - last
            last = now
        xn = O.to_net(xs.astype(np.float64), R, pivot).astype(np.float32) if rotated else xs
        # numpy / cKDTree indices: at batch 1 far cheaper than torch's per-iteration FPS loop
        idx = stack_indices([precompute_indices(xn, self.cfg.sa_npoints, self.cfg.sa_k)])
        t["sample"] += time.perf_counter() - last
        last = time.perf_counter()
        cur = self.net.encode(torch.from_numpy(xn)[None], idx)
        lap("backbone")
        prev = cur if prev is None else prev
        out = self.net(prev, cur, f, ablate=self.ablate) if self.ablate else self.net(prev, cur, f)
        lap("net")
        if with_object:
            g, bounds, verts, faces = self._object(out, frame, surfaces)
        else:
            g, bounds, verts, faces = None, None, np.zeros((0, 3)), np.zeros((0, 3), np.int64)
        lap("mesh")
        kp = out.votes.keypoints
        if rotated:
            kp = torch.from_numpy(O.from_net(kp[0].numpy().astype(np.float64), R, pivot)
                                  .astype(kp.numpy().dtype))[None]
        return _Pass(frame, cur, out, g, bounds, verts, faces, kp, t, t_start)

    def _object(self, out, frame, surfaces: bool, query=None):
        """The object of a net pass ``out`` read in ``frame``: (SDF grid, bounds, mesh
        vertices, faces) in the input frame. ``query``: what reads the SDF in the pass's
        decoder cube (default: the pass's own decoder; ``_combine`` passes the turns'
        average)."""
        from . import orientation as O
        _, R, pivot = frame
        grid, (lo, hi) = self.net.object.sdf_grid_banded(out.planes, self.mesh_resolution,
                                                         query=query)
        c = out.centre[0].numpy().astype(np.float64)
        bounds = (lo + c, hi + c)
        g = grid[0].numpy()
        verts, faces = (extract_mesh(g, bounds) if self.with_mesh or surfaces
                        else (np.zeros((0, 3)), np.zeros((0, 3), np.int64)))
        if _rotated(R):
            verts = O.from_net(verts, R, pivot)
            g, bounds = O.grid_from_net(g, bounds, R, pivot)
        return g, bounds, verts, faces

    def _combine(self, passes: list) -> _Pass:
        """The test-time turns' passes as one (the first turn's features, flow and contact):
        the votes averaged in the input frame, and the object decoded over the first turn's
        cube with, at each grid point, the mean SDF of the turns whose decoder cube holds the
        point. Timings: each stage summed over the turns."""
        from . import orientation as O
        p0 = passes[0]
        start = time.perf_counter()
        _, R0, pivot = p0.frame
        dec = self.net.object
        c0 = p0.out.centre[0].numpy().astype(np.float64)
        others = [(q.out.planes, q.frame[1], q.out.centre[0].numpy().astype(np.float64))
                  for q in passes[1:]]

        def read(q: torch.Tensor) -> torch.Tensor:
            """SDF (1, M) m at q (1, M, 3): points of the first turn's cube (its net frame,
            about its centre)."""
            x = O.from_net(q[0].numpy().astype(np.float64) + c0, R0, pivot)   # input frame
            acc = dec.query(p0.out.planes, q)[0].to(torch.float64)
            n = torch.ones_like(acc)
            for planes, R, c in others:
                qk = O.to_net(x, R, pivot) - c
                inside = torch.from_numpy((np.abs(qk) <= dec.half_extent).all(1))
                v = dec.query(planes, torch.from_numpy(qk.astype(np.float32))[None])[0]
                acc += torch.where(inside, v.to(torch.float64), 0.0)
                n += inside.to(torch.float64)
            return (acc / n).to(q.dtype)[None]

        g, bounds, verts, faces = self._object(p0.out, p0.frame, False, query=read)
        kp = np.mean([q.kp[0].numpy().astype(np.float64) for q in passes], axis=0)
        t = {k: sum(q.t.get(k, 0.0) for q in passes) for k in p0.t}
        t["mesh"] += time.perf_counter() - start
        return _Pass(p0.frame, p0.cur, p0.out, g, bounds, verts, faces,
                     torch.from_numpy(kp.astype(p0.kp.numpy().dtype))[None], t, p0.t_start)

    def _decode(self, p: _Pass, f, iterations: int, surfaces: bool = False):
        """The hand of a net pass: ``iterations`` of IK on its votes, the contact, and the
        frame's FramePrediction in the input frame. ``surfaces``: the hand's vertices even
        without ``with_mesh``. Returns (FramePrediction, IK residual m)."""
        from . import orientation as O
        name, R, pivot = p.frame
        rotated = _rotated(R)
        start = time.perf_counter()
        init = self._pose if self.warm_start else None
        res, hv = HandDecoder.pose(self.hand, p.kp, iterations,
                                   with_mesh=self.with_mesh or surfaces, init=init)
        if f is not None and "contact" not in self.ablate:
            from .contact import active_taxels
            contact = active_taxels(f, self.cfg.contact_threshold)[0].numpy()
        else:
            # the taxels on the predicted hand (a skinning pass) only for the classifier
            tax = self.hand.forward(res.pose.to(self.hand.dtype), res.trans.to(self.hand.dtype),
                                    with_mesh=False).taxels
            if rotated:
                tax = torch.from_numpy(O.to_net(tax[0].numpy().astype(np.float64), R, pivot))[None]
            out = p.out
            contact = (self.net.contact(tax.to(out.fused) - out.centre[:, None], out.fused,
                                        p.cur.points - out.centre[:, None])[0] > 0).numpy()
        t = dict(p.t, hand=time.perf_counter() - start)
        t["total"] = time.perf_counter() - p.t_start
        flow = p.out.flow.flow[0].numpy()
        if rotated:
            flow = (flow.astype(np.float64) @ R).astype(flow.dtype)
        pred = FramePrediction(p.grid, p.bounds, p.verts, p.faces, p.kp[0].numpy(),
                               res.pose[0].numpy(), res.trans[0].numpy(),
                               None if hv is None else hv[0].numpy(), contact, flow,
                               {k: 1e3 * v for k, v in t.items()}, name)
        return pred, float(res.error[0])

    def predict_sequence(self, frames) -> list[FramePrediction]:
        """Offline: reset, then ``step`` over (points, forces) pairs (not batched yet)."""
        self.reset()
        return [self.step(p, f) for p, f in frames]


def _rotated(R) -> bool:
    """Whether a frame's R turns the input at all (identity: the input is read as it comes)."""
    return not np.array_equal(np.asarray(R), np.eye(3))


@dataclass
class _Pass:
    """One pass of the net on a frame read in one up axis, before the hand's IK
    (``Tracker._infer``): in the input frame except ``cur`` and ``out``, the net's own."""

    frame: tuple
    """(up axis, R, pivot)."""
    cur: object
    """This frame's backbone features (the next frame's flow matches against them)."""
    out: object
    """The net's outputs."""
    grid: np.ndarray
    bounds: tuple
    verts: np.ndarray
    faces: np.ndarray
    kp: torch.Tensor
    """(1, 21, 3) the votes."""
    t: dict
    """Seconds per stage so far."""
    t_start: float
    """perf_counter at the frame's start (its sampling included)."""


def load(path=None, **kw) -> Tracker:
    """A ``Tracker`` over the checkpoint at ``path`` (default: the shipped one)."""
    from .checkpoint import load_checkpoint
    p = Path(path) if path is not None else SHIPPED
    if not p.is_file():
        raise FileNotFoundError(f"no tracking-net checkpoint at {p}")
    net, _, _ = load_checkpoint(p)
    return Tracker(net, **kw)
