"""The hand model as the force-aware optimiser sees it (``force_opt.PoseForward``).

Wraps the built-in hand (recon.hand, template ``recon/hand/data/vitam_hand_right.npz``) with:

- a fast path for the 22 region keypoints K_j (the centre of each region's taxels on the posed
  skin). Taxels are bound to the skin by barycentric coordinates and the skin is linear-blend
  skinned, so K_j is linear in the 16 bone transforms: K_j = sum_b R_b P_jb + w_jb T_b with
  P_jb = sum_v c_jv W_vb v_v and w_jb = sum_v c_jv W_vb precomputed (c_jv: the taxel-to-vertex
  weights of region j). Exact, and ~50x cheaper than skinning the mesh;
- the HOT posing convention (docs/hot-format.md): world = R_fix @ model(pose, wrist at the
  origin) + trans, R_fix: (x, y, z) -> (z, x, y). ``convention="model"`` skips R_fix;
- twist axes for L_r (the bone direction rows of the template's limit frames) and each vertex's
  nearest taxel (the force of an all-vertex pair, the paper's ablation).

All outputs in metres.
"""
from __future__ import annotations

from typing import Literal

import numpy as np
import torch

from drivers.glove_layout import N_REGIONS

from . import hand
from .force_opt import HandPoints
from .hand.hot_adapter import R_FIX  # (x, y, z) -> (z, x, y), the HOT data's fixed rotation
from .hand.keypoint_kinematics import BoneLinearPoints
from .hand.skeleton import TIP_PARENTS
from .hand.skinning import axis_angle_to_matrix, skin

Convention = Literal["hot", "model"]
"""``hot``: world = R_fix @ model(pose) + trans (HOT data, docs/hot-format.md); ``model``: the
hand model's own frame, world = model(pose) + trans."""


class HotHandForward:
    """Differentiable hand poser for the optimiser and numpy poser for the metrics."""

    def __init__(self, model, convention: Convention = "hot") -> None:
        """``model``: a recon.hand HandModel (built-in vitam-hand; no pose blend shapes)."""
        if convention not in ("hot", "model"):
            raise ValueError("convention must be 'hot' or 'model'")
        if getattr(model, "_pose_blend", None) is not None:
            raise ValueError("the fast keypoint path needs a model without pose blend shapes")
        self.model = model
        self.convention = convention
        f64 = lambda x: torch.as_tensor(np.asarray(x.detach().cpu() if torch.is_tensor(x) else x,
                                                   dtype=np.float64))
        v0 = f64(model.v_template).numpy()
        W = f64(model.weights).numpy()
        self.v_template = torch.as_tensor(v0)
        self.faces = np.asarray(model.faces, dtype=np.int64)
        self.weights = torch.as_tensor(W)
        self.J = f64(model.rest_joints)
        self.tips = f64(model.rest_tips)
        self.rfix = torch.as_tensor(R_FIX if convention == "hot" else np.eye(3))
        V = len(v0)
        # taxel anchors -> vertex weights Ct (T, V), then region means C (22, V)
        tri = self.faces[np.asarray(model.taxel_tri, dtype=np.int64)]
        bary = np.asarray(model.taxel_bary, dtype=np.float64)
        n_tax = len(bary)
        Ct = np.zeros((n_tax, V))
        np.add.at(Ct, (np.repeat(np.arange(n_tax), 3), tri.reshape(-1)), bary.reshape(-1))
        reg = np.asarray(model.taxel_region, dtype=np.int64)
        R = np.zeros((N_REGIONS, n_tax))
        R[reg, np.arange(n_tax)] = 1.0
        R /= np.maximum(R.sum(1, keepdims=True), 1)
        C = R @ Ct
        self._kp_w = torch.as_tensor(C @ W)                                   # (22, 16)
        self._kp_P = torch.as_tensor(np.einsum("jv,vb,vk->jbk", C, W, v0, optimize=True))   # (22, 16, 3)
        # the same basis per taxel, for contact keypoints (force-weighted taxel centroids)
        self._tx_w = torch.as_tensor(Ct @ W)                                  # (T, 16)
        self._tx_P = torch.as_tensor(np.einsum("tv,vb,vk->tbk", Ct, W, v0, optimize=True))  # (T, 16, 3)
        self.taxel_region = torch.as_tensor(reg)
        self.limit_frames = f64(model.joint_limits.frames).numpy()            # (16, 3, 3)
        self.twist_axes = torch.as_tensor(self.limit_frames[1:, 0].copy())    # (15, 3)
        self._limit_cache: dict = {}
        self._const_cache: dict = {}
        self._np_points: BoneLinearPoints | None = None
        self._vertex_bases: dict = {}
        from scipy.spatial import cKDTree

        self.vertex_taxel = torch.as_tensor(
            cKDTree(np.asarray(model.taxel_rest, dtype=np.float64)).query(v0)[1])
        self.n_vertices = V
        flat = [0] + [j for lvl in self._LEVELS for j in lvl]
        self._order = [flat.index(j) for j in range(16)]

    @classmethod
    def load(cls, name: str = "vitam-hand", convention: Convention = "hot") -> "HotHandForward":
        """The named recon.hand model (default: the built-in vitam-hand, right)."""
        return cls(hand.load(name), convention)

    def with_convention(self, convention: Convention) -> "HotHandForward":
        return self if convention == self.convention else type(self)(self.model, convention)

    def limit_loss(self, pose: torch.Tensor) -> torch.Tensor:
        """(B,) the hand model's joint-limit violation (radians^2) for a (B, 48) pose."""
        F, lo, hi = self._limits(pose.dtype)
        a = torch.einsum("jck,bjk->bjc", F, pose.reshape(pose.shape[0], 16, 3))
        return (torch.relu(lo - a) ** 2 + torch.relu(a - hi) ** 2).sum((1, 2))

    def _limits(self, key: torch.dtype) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        if key not in self._limit_cache:   # constants, converted once per dtype
            lim = self.model.joint_limits
            lo, hi = lim.lo.to(key), lim.hi.to(key)
            self._limit_cache[key] = (
                torch.as_tensor(self.limit_frames).to(key),
                torch.where(torch.isfinite(lo), lo, torch.full_like(lo, -1e6)),
                torch.where(torch.isfinite(hi), hi, torch.full_like(hi, 1e6)))
        return self._limit_cache[key]

    # ---- kinematics ---------------------------------------------------------------------
    _LEVELS = ((1, 4, 7, 10, 13), (2, 5, 8, 11, 14), (3, 6, 9, 12, 15))

    def _fk(self, pose: torch.Tensor):
        """World rotations Rw (B, 16, 3, 3), joints Jp (B, 16, 3), LBS translations T.

        Same chain as recon.hand.skinning.forward_kinematics (MANO tree: wrist, then three
        levels of five finger joints), written as three batched matmuls: the optimiser calls it
        every iteration, where per-op overhead dominates at small batch sizes.
        """
        B = pose.shape[0]
        c = self._consts(pose.dtype)
        rot = axis_angle_to_matrix(pose.reshape(B, 16, 3))
        J = c["J"]
        R = rot[:, 0]
        Rs, Ps = [R[:, None]], [J[0].expand(B, 1, 3)]
        Rp, Pp = R[:, None], J[0].expand(B, 1, 3)
        for lvl, bone in zip(c["levels"], c["bones"]):
            Pc = Pp + (Rp @ bone)[..., 0]
            Rc = Rp @ rot[:, lvl]
            Rs.append(Rc)
            Ps.append(Pc)
            Rp, Pp = Rc, Pc
        order = c["order"]
        Rw = torch.cat(Rs, 1)[:, order]
        Jp = torch.cat(Ps, 1)[:, order]
        T = Jp - (Rw @ c["J_col"])[..., 0]
        return Rw, Jp, T

    def _consts(self, dtype) -> dict:
        """The kinematic constants in ``dtype``, converted once (per-call conversions and index
        tensors cost as much as the arithmetic at the optimiser's batch sizes)."""
        c = self._const_cache.get(dtype)
        if c is None:
            J = self.J.to(dtype)
            prev = [[0] * 5] + [list(lvl) for lvl in self._LEVELS[:-1]]
            levels = [torch.as_tensor(lvl) for lvl in self._LEVELS]
            c = {"J": J, "J_col": J[..., None],
                 "levels": levels,
                 "bones": [(J[list(lvl)] - J[p])[None, :, :, None]
                           for lvl, p in zip(self._LEVELS, prev)],
                 "order": torch.as_tensor(self._order),
                 "kp_P": self._kp_P.to(dtype), "kp_w": self._kp_w.to(dtype),
                 "rfix_T": self.rfix.to(dtype).T.contiguous(),
                 "tips": self.tips.to(dtype)}
            self._const_cache[dtype] = c
        return c

    def _world(self, p: torch.Tensor, trans: torch.Tensor) -> torch.Tensor:
        """Model-frame points (B, N, 3) with the wrist at the origin -> world metres."""
        return p @ self._consts(p.dtype)["rfix_T"] + trans[:, None, :]

    def region_basis(self, weights: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-frame keypoint basis for taxel weights (B, 22, T) (rows sum to 1).

        Returns (P (B, 22, 16, 3), w (B, 22, 16)) for ``keypoints(..., basis=...)``: K_j is then
        the weighted centroid of region j's taxel anchors on the posed skin (still linear in
        the bone transforms, so exact and as cheap as the fixed region means).
        """
        P, w = self._taxel_basis(weights)
        return torch.as_tensor(P), torch.as_tensor(w)

    def _taxel_basis(self, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``region_basis`` in numpy float64: (P (B, 22, 16, 3), w (B, 22, 16))."""
        c = np.asarray(weights, dtype=np.float64)
        return (np.einsum("bjt,tnk->bjnk", c, self._tx_P.numpy(), optimize=True),
                np.einsum("bjt,tn->bjn", c, self._tx_w.numpy(), optimize=True))

    # ---- numpy keypoints with their gradient (recon.force_opt_numpy) ---------------------
    def numpy_points(self) -> BoneLinearPoints:
        """The region keypoints' kinematics in numpy float64 with the gradient written out
        (``BoneLinearPoints``; the same points as ``keypoints``)."""
        if self._np_points is None:
            self._np_points = BoneLinearPoints(self.J.numpy(), self.rfix.numpy())
        return self._np_points

    def numpy_region_basis(self, weights: np.ndarray | None = None
                           ) -> tuple[np.ndarray, np.ndarray]:
        """``numpy_points().points``'s basis: the fixed region means (``weights`` None) or,
        for taxel weights (B, 22, T), the per-frame centroids ``region_basis`` gives."""
        P, w = ((self._kp_P.numpy(), self._kp_w.numpy()) if weights is None
                else self._taxel_basis(weights))
        return self.numpy_points().basis(P, w)

    def numpy_vertex_basis(self, stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """``numpy_points().points``'s basis for every ``stride``-th skinned vertex (no pose
        blend shapes: the skin is linear in the bone transforms); cached per stride."""
        if stride not in self._vertex_bases:
            v0 = self.v_template.numpy()[::stride]
            W = self.weights.numpy()[::stride]
            self._vertex_bases[stride] = self.numpy_points().basis(W[:, :, None] * v0[:, None, :], W)
        return self._vertex_bases[stride]

    def numpy_limits(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``limit_loss``'s constants in numpy: frames (16, 3, 3), lo and hi (16, 3) radians
        (+-1e6 where a component has no limit), for ``keypoint_kinematics.limit_loss_grad``."""
        F, lo, hi = self._limits(torch.float64)
        return F.numpy(), lo.numpy(), hi.numpy()

    def keypoints(self, pose: torch.Tensor, trans: torch.Tensor, basis=None) -> torch.Tensor:
        """(B, 22, 3) region keypoints, differentiable (fast path).

        ``basis``: optional per-frame (P, w) from ``region_basis`` (e.g. force-weighted contact
        centroids); default: the mean of each region's taxel anchors.
        """
        Rw, _, T = self._fk(pose)
        if basis is None:
            c = self._consts(pose.dtype)
            P, w = c["kp_P"], c["kp_w"]
            k = torch.einsum("bnik,jnk->bji", Rw, P) + torch.einsum("jn,bni->bji", w, T)
        else:
            P, w = basis[0].to(pose), basis[1].to(pose)
            k = torch.einsum("bnik,bjnk->bji", Rw, P) + torch.einsum("bjn,bni->bji", w, T)
        return self._world(k, trans)

    def vertices_t(self, pose: torch.Tensor, trans: torch.Tensor) -> torch.Tensor:
        """(B, V, 3) skinned vertices, differentiable."""
        Rw, Jp, _ = self._fk(pose)
        v = skin(self.v_template.to(pose), self.weights.to(pose), Rw, Jp, self.J.to(pose))
        return self._world(v, trans)

    def joints_t(self, pose: torch.Tensor, trans: torch.Tensor) -> torch.Tensor:
        """(B, 21, 3): 16 joints then 5 tips (MANO order), differentiable."""
        Rw, Jp, _ = self._fk(pose)
        par = list(TIP_PARENTS)
        tips = Jp[:, par] + (Rw[:, par] @ (self.tips.to(pose) - self.J.to(pose)[par])[..., None])[..., 0]
        return self._world(torch.cat([Jp, tips], 1), trans)

    def __call__(self, pose: torch.Tensor, trans: torch.Tensor, vertices: bool,
                 basis=None) -> HandPoints:
        if vertices:
            return HandPoints(self.keypoints(pose, trans, basis), self.vertices_t(pose, trans))
        return HandPoints(self.keypoints(pose, trans, basis))

    # ---- numpy helpers for the metrics ----------------------------------------------------
    def joints(self, pose: np.ndarray, trans: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return self.joints_t(torch.as_tensor(np.asarray(pose, np.float64).reshape(-1, 48)),
                                 torch.as_tensor(np.asarray(trans, np.float64).reshape(-1, 3))).numpy()

    def posed(self, pose: np.ndarray, trans: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(joints (B, 21, 3), vertices (B, V, 3)) in world metres."""
        p = torch.as_tensor(np.asarray(pose, np.float64).reshape(-1, 48))
        t = torch.as_tensor(np.asarray(trans, np.float64).reshape(-1, 3))
        with torch.no_grad():
            return self.joints_t(p, t).numpy(), self.vertices_t(p, t).numpy()
