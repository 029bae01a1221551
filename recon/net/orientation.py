"""Which way is up: the tracker's choice of the input frame's vertical, from the input alone.

The net is trained on the simulator's world frame (+z up, the camera 5 - 60 deg above the
horizon) with rotations about the vertical only, so it reads a cloud whose vertical is another
axis as a scene it never saw: on the real HOT sample (whose world frame has +x up, the camera
below the simulator's horizon) the votes of checkpoint 35d are off by 72 mm and the object IoU
is 2 %; turned so that +x is up, 27 mm and 58 %. Sessions in the camera frame (no extrinsics:
+y down) are the same case. Nothing in a HOT file or a camera frame says where up is, so the tracker tries
each of the six axis directions as up on the first frame of a sequence and keeps the one
whose prediction best explains that frame (``fit_score``), for the whole sequence (the flow
matches frames in one frame).

The candidates are signed axis permutations, so the object's SDF grid maps back exactly (axes
permuted and flipped, no resampling). Pure functions; the tracker (``recon.net.tracker``)
holds the choice.
"""
from __future__ import annotations

import numpy as np

ORIENTATIONS = ("search", "fixed")
"""What a ``Tracker`` does: ``search`` tries the six up directions on a sequence's first frame;
``fixed`` takes the input frame as it comes (+z up)."""

ORIENTATION_MODES = ("auto",) + ORIENTATIONS
"""What a run asks for: ``auto`` is ``fixed`` where the input frame is known to have +z up (a
session's world frame from its extrinsics, the simulator's world, whose HOT-layout frames carry
their extrinsics) and ``search`` where it is not (HOT data, a session's camera frame)."""


EXTRINSICS_KEY = "camera_T_cw"
"""The pointcloud.npz key of the simulator's extrinsics (``recon.sim.writer``); real HOT data
has none."""


def hot_up_known(pointcloud_keys) -> bool:
    """Whether HOT-layout data is in a world frame with +z up, from the keys of its
    pointcloud.npz (or of a HOT import's ``/hot/pointcloud`` group): the simulator's frames
    carry their extrinsics, real HOT data's none."""
    return EXTRINSICS_KEY in pointcloud_keys


def resolve(mode: str, up_known: bool) -> str:
    """The tracker's orientation for a run's ``mode`` (``ORIENTATION_MODES``) on input whose
    +z is, or is not, known to be up."""
    if mode not in ORIENTATION_MODES:
        raise ValueError(f"orientation must be one of {ORIENTATION_MODES}, got {mode!r}")
    if mode == "auto":
        return "fixed" if up_known else "search"
    return mode


UP_CANDIDATES: dict[str, np.ndarray] = {
    "+z": np.eye(3),
    "-z": np.diag([1.0, -1.0, -1.0]),                                   # 180 deg about x
    "+x": np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]]),  # -90 deg about y
    "-x": np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]),  # +90 deg about y
    "+y": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]),  # +90 deg about x
    "-y": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]),  # -90 deg about x
}
"""Input axis taken as up -> the rotation R (3, 3) that turns it to +z (the net's up):
q = R (p - c) + c about a pivot c."""

SCORE_TRUNCATION_M = 0.02
"""Input points farther than this from every predicted surface count this much (m): a few
stray points must not outweigh how well the rest are explained."""

SCORE_POINTS = 2000
"""Input points the score looks at (an even subset, fixed)."""

SEARCH_IK_ITERATIONS = 5
"""L-BFGS iterations of the IK whose residual each candidate is scored with: the count the
search was designed and validated with (docs/network.md). More iterations shrink every
candidate's residual and blur the score (15: the validation root's turned MPJPE 19.6 -> 24.3
mm); the chosen axis is then solved with the tracker's own count."""


MAX_TURNS = 8
"""The most test-time turns a ``Tracker`` averages over (``turns``)."""


def check_turns(turns) -> int:
    """A test-time turn count (``Tracker(turns=...)``, ``ReconstructConfig.turns``) as an int,
    or ValueError naming it: a whole number from 1 to ``MAX_TURNS`` (not a bool or float)."""
    if isinstance(turns, bool) or not isinstance(turns, (int, np.integer)) \
            or not 1 <= turns <= MAX_TURNS:
        raise ValueError(f"turns must be an integer from 1 to {MAX_TURNS}, got {turns!r}")
    return int(turns)


def turned(R: np.ndarray, k: int, turns: int) -> np.ndarray:
    """The rotation of the ``k``-th of ``turns`` test-time turns: ``R`` (input frame -> the
    net's, ``UP_CANDIDATES``) followed by k/turns of a full turn about the net's up (+z).
    Quarter turns are exact (entries 0 and +-1), so turns 1, 2 and 4 read the same cloud with
    the same numbers on every platform."""
    q = 4 * k / turns
    if float(q).is_integer():
        c, s = ((1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0))[int(q) % 4]
    else:
        a = 2.0 * np.pi * k / turns
        c, s = float(np.cos(a)), float(np.sin(a))
    Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return Rz @ np.asarray(R, np.float64)


def to_net(points: np.ndarray, R: np.ndarray, pivot: np.ndarray) -> np.ndarray:
    """Input frame -> the net's frame: R (p - c) + c, points (..., 3) m."""
    return (points - pivot) @ R.T + pivot


def from_net(points: np.ndarray, R: np.ndarray, pivot: np.ndarray) -> np.ndarray:
    """The net's frame -> the input frame (the inverse of ``to_net``)."""
    return (points - pivot) @ R + pivot


def grid_from_net(grid: np.ndarray, bounds: tuple, R: np.ndarray, pivot: np.ndarray):
    """An axis-aligned SDF grid (X, Y, Z) over ``bounds`` (lo, hi) in the net's frame, as the
    same grid in the input frame: (grid, (lo, hi)). Exact for the signed axis permutations of
    ``UP_CANDIDATES`` (axes reordered and flipped, values untouched)."""
    R = np.asarray(R, np.float64)
    lo, hi = (np.asarray(b, np.float64) for b in bounds)
    # input axis j is net axis i with q_i = s p_j + ...: the net axes in input-axis order
    src = np.abs(R).argmax(0)
    sign = R[src, np.arange(3)]
    if not np.allclose(np.abs(R[src, np.arange(3)]), 1.0):
        raise ValueError("grid_from_net needs a signed axis permutation")
    g = np.transpose(grid, src)
    new_lo, new_hi = np.empty(3), np.empty(3)
    for j in range(3):
        i, s = src[j], sign[j]
        a, b = lo[i] - pivot[i], hi[i] - pivot[i]
        if s > 0:
            new_lo[j], new_hi[j] = pivot[j] + a, pivot[j] + b
        else:
            new_lo[j], new_hi[j] = pivot[j] - b, pivot[j] - a
            g = np.flip(g, axis=j)
    return np.ascontiguousarray(g), (new_lo, new_hi)


def score_subset(points: np.ndarray, n: int = SCORE_POINTS) -> np.ndarray:
    """An even, fixed subset of at most ``n`` input points (the same for every candidate)."""
    p = np.asarray(points, np.float64).reshape(-1, 3)
    if len(p) <= n:
        return p
    return p[np.linspace(0, len(p) - 1, n).astype(np.int64)]


def fit_score(points: np.ndarray, hand_vertices: np.ndarray | None, mesh_vertices: np.ndarray,
              ik_error_m: float, truncation_m: float = SCORE_TRUNCATION_M) -> float:
    """How badly a prediction explains its own input (m; lower is better), from the input and
    the prediction alone: the mean distance of the input ``points`` to the nearer of the
    predicted hand's vertices and the object mesh's vertices (each truncated at
    ``truncation_m``), plus the IK's mean keypoint residual (votes that no hand can take
    are the sign of a frame the net reads wrongly). All in one frame, metres."""
    from scipy.spatial import cKDTree
    p = np.asarray(points, np.float64).reshape(-1, 3)
    d = np.full(len(p), truncation_m)
    for surf in (hand_vertices, mesh_vertices):
        if surf is not None and len(surf):
            d = np.minimum(d, cKDTree(np.asarray(surf, np.float64)).query(
                p, distance_upper_bound=truncation_m)[0])
    return float(d.mean()) + float(ik_error_m)


def random_turn(rng: np.random.Generator) -> tuple[str, np.ndarray]:
    """One of the six up directions at random, as (the axis that becomes up, the rotation Q
    (3, 3) that turns +z into it): Q = R^T of that candidate. For evaluating the search on data
    whose vertical is then unknown."""
    name = list(UP_CANDIDATES)[int(rng.integers(len(UP_CANDIDATES)))]
    return name, UP_CANDIDATES[name].T.copy()
