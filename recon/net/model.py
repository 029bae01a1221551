"""The visual-tactile tracking net, wired (``TrackingNet``), and its losses.

Per frame t (inputs P_{t-1}, P_t (B, N, 3) metres in the camera / world frame they come in,
optional tactile forces M_t):

1. backbone I (PointNet++, translation-invariant features): F_t, and F_{t-1} (cached by the
   ``Tracker`` from the previous step);
2. flow module at the coarse level ``cfg.flow_level``: f_{t-1 -> t} at the points of P_{t-1};
3. backbone I' on P_{t-1} + f with the flow's disparity features as input: F_t^f;
4. fusion (self-attention on F_t, cross-attention to F_t^f): F_v at P_t, plus a tactile
   embedding of the 22 region forces M_j (when ``cfg.tactile``);
5. object decoder (tri-plane) -> SDF at query positions; hand decoder -> 21 keypoint votes;
   contact classifier -> contact logits at the query positions.

Frame: the decoders work relative to c_t = the centroid of P_t (computed from the input alone);
every output is returned in the input frame (keypoints, flow) or as a function of input-frame
positions (``sdf(q)``).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import nn

from drivers.glove_layout import N_REGIONS, default_layout

from .config import NetConfig
from .contact import ContactClassifier, classifier_loss, contact_loss, taxel_forces
from .flow import FlowModule, FlowOutput, flow_loss
from .fusion import Fusion
from .hand_decoder import HandDecoder, HandVotes, hand_loss, vote_loss
from .object_decoder import ObjectDecoder
from .pointnet2 import LevelIndices, PointNet2


@dataclass
class FrameFeatures:
    """Backbone output of one frame (cacheable): points (B, N, 3) input frame, features
    (B, N, d), levels [(xyz, feats)] of the set abstraction, the indices used."""

    points: torch.Tensor
    features: torch.Tensor
    levels: list
    indices: list


@dataclass
class NetOutput:
    """centre (B, 3) c_t; flow (FlowOutput, metres, at P_{t-1}); fused (B, N, d) F_v; planes
    (B, 3, d, D, D) object features (query them with ``TrackingNet.sdf``); votes (HandVotes,
    keypoints in the input frame); sdf (B, M) m and contact_logits (B, M) at the queries (None
    without queries); current: the frame's FrameFeatures (cache them for the next step)."""

    centre: torch.Tensor
    flow: FlowOutput
    fused: torch.Tensor
    planes: torch.Tensor
    votes: HandVotes
    sdf: torch.Tensor | None
    contact_logits: torch.Tensor | None
    current: FrameFeatures


ABLATIONS = ("flow", "fusion", "tactile")
"""Parts ``TrackingNet.forward`` can switch off at inference."""


def region_means(forces: torch.Tensor, layout=None) -> torch.Tensor:
    """(B, ROWS, COLS) or (B, T) calibrated forces -> (B, 22) mean force M_j per region."""
    lay = layout or default_layout()
    tf = taxel_forces(forces, lay).to(torch.float32)
    reg = torch.as_tensor(lay.region, dtype=torch.long)
    member = torch.zeros(N_REGIONS, tf.shape[-1], dtype=tf.dtype)
    member[reg, torch.arange(tf.shape[-1])] = 1.0
    return tf @ (member / member.sum(1, keepdim=True).clamp_min(1.0)).T


class TrackingNet(nn.Module):
    """The whole net for one ``NetConfig``."""

    def __init__(self, cfg: NetConfig):
        super().__init__()
        self.cfg = cfg
        self.backbone = PointNet2.from_config(cfg)
        self.flow = FlowModule.from_config(cfg)
        self.backbone_flow = PointNet2.from_config(cfg, in_dim=cfg.disp_dim)
        self.fusion = Fusion.from_config(cfg)
        self.tactile = nn.Sequential(nn.Linear(N_REGIONS, cfg.feat_dim), nn.ReLU(),
                                     nn.Linear(cfg.feat_dim, cfg.feat_dim)) if cfg.tactile else None
        self.object = ObjectDecoder.from_config(cfg)
        self.hand = HandDecoder.from_config(cfg)
        self.contact = ContactClassifier.from_config(cfg)

    def encode(self, points: torch.Tensor, indices: list[LevelIndices] | None = None) -> FrameFeatures:
        """Backbone I on one frame (B, N, 3)."""
        f, levels, idx = self.backbone(points, None, indices)
        return FrameFeatures(points, f, levels, idx)

    def forward(self, prev: torch.Tensor | FrameFeatures, cur: torch.Tensor | FrameFeatures,
                forces: torch.Tensor | None = None, queries: torch.Tensor | None = None,
                ablate: tuple = (), indices: tuple | None = None) -> NetOutput:
        """prev / cur: (B, N, 3) point clouds (or their cached ``FrameFeatures``); forces
        (B, ROWS, COLS) / (B, T) calibrated, or (B, 22) region means, or None (zeros);
        queries (B, M, 3) input-frame positions for the SDF and contact heads.

        ``ablate`` (inference-time ablations of a net trained with every part, ``ABLATIONS``):
        'flow' = zero flow and disparity features (I' sees P_{t-1} as it is), 'fusion' = F_v is
        F_t (no transformer), 'tactile' = no tactile input (zero region forces).
        ``indices``: (prev, cur) precomputed ``LevelIndices`` lists (or None each) for the
        backbone, as the data loader gives them."""
        ip, ic = indices if indices is not None else (None, None)
        fp = prev if isinstance(prev, FrameFeatures) else self.encode(prev, ip)
        fc = cur if isinstance(cur, FrameFeatures) else self.encode(cur, ic)
        centre = fc.points.mean(dim=1)                                        # (B, 3)
        lv = self.cfg.flow_level - 1
        (xp, ffp), (xc, ffc) = fp.levels[lv], fc.levels[lv]
        fl = self.flow(xp, ffp, xc, ffc, fp.points)
        if "flow" in ablate:
            fl = FlowOutput(torch.zeros_like(fl.flow), torch.zeros_like(fl.coarse_flow), fl.prob,
                            fl.matched, fl.neighbours, torch.zeros_like(fl.disparity),
                            torch.zeros_like(fl.dense_features))
        warped = fp.points + fl.flow
        # I' groups P_{t-1} + f with P_{t-1}'s own FPS / kNN indices: the flow moves points
        # by far less than the group radii, and it saves a second sampling pass per frame.
        ff, _, _ = self.backbone_flow(warped, fl.dense_features, fp.indices)
        c = centre[:, None]
        fv = fc.features if "fusion" in ablate else self.fusion(fc.features, fc.points - c, ff, warped - c)
        if self.tactile is not None:
            if forces is None or "tactile" in ablate:
                m = fv.new_zeros(fv.shape[0], N_REGIONS)
            else:
                f = torch.as_tensor(forces)
                m = f.to(fv) if f.shape[-1] == N_REGIONS and f.dim() == 2 else region_means(f).to(fv)
            fv = fv + self.tactile(m * self.cfg.force_scale)[:, None]
        planes = self.object.planes(fv, fc.points - c)
        votes = self.hand(fv, fc.points - c)
        votes = HandVotes(votes.keypoints + c, votes.weights, votes.offsets)
        sdf = logits = None
        if queries is not None:
            sdf = self.object.query(planes, queries - c)
            logits = self.contact(queries - c, fv, fc.points - c)
        return NetOutput(centre, fl, fv, planes, votes, sdf, logits, fc)

    def sdf(self, out: NetOutput, queries: torch.Tensor) -> torch.Tensor:
        """SDF (B, M) m at input-frame queries (B, M, 3) from a forward's planes."""
        return self.object.query(out.planes, queries - out.centre[:, None])


@dataclass
class LossTerms:
    """The paper's four terms (and the classifier's), the weighted total."""

    total: torch.Tensor
    terms: dict = field(default_factory=dict)


def losses(cfg: NetConfig, out: NetOutput, prev_points: torch.Tensor, sdf_target: torch.Tensor,
           joints_target: torch.Tensor, contact: torch.Tensor | None = None) -> LossTerms:
    """L = lambda_f L_flow + lambda_S L_SDF + lambda_H L_Hand + lambda_C L_C (+ the contact
    classifier's BCE, weight lambda_C, when ``contact`` labels are given; + the per-point vote
    loss, weight ``vote``, when it is not 0).

    sdf_target (B, M) m at the forward's queries; joints_target (B, 21, 3) m input frame;
    contact (B, M) bool c_x at the queries (from the glove on the ground-truth or predicted
    hand: ``recon.net.contact.contact_labels``)."""
    w = cfg.loss
    u = cfg.loss_unit
    # the logged terms stay in metres (m^2 for the hand); the total is in loss_unit units
    t = {"flow": flow_loss(prev_points, out.flow.flow, out.current.points),
         "sdf": (out.sdf - sdf_target).abs().mean(),
         "hand": hand_loss(out.votes.keypoints, joints_target)}
    total = (w.flow * t["flow"] + w.sdf * t["sdf"]) / u + w.hand * t["hand"] / u ** 2
    if w.vote:
        t["vote"] = vote_loss(out.votes, out.current.points, joints_target, cfg.vote_radius)
        total = total + w.vote * t["vote"] / u
    if contact is not None:
        t["contact"] = contact_loss(out.sdf, contact)
        t["classifier"] = classifier_loss(out.contact_logits, contact)
        total = total + w.contact * (t["contact"] / u + t["classifier"])
    return LossTerms(total, {k: v.detach() for k, v in t.items()})
