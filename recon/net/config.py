"""Configuration of the tracking network (``NetConfig``), stored verbatim with checkpoints.

Two presets: ``NetConfig.paper()`` (the paper's sizes: N = 1024 points, volume D = 64,
point features d = 128, disparity features d' = 64; needs a GPU to train) and
``NetConfig.cpu()`` (the shipped default, small enough for a 2-core CPU). Lengths are metres.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace

PLANES = ("triplane", "volume")
MAX_THREADS = 1024
"""Most torch threads a run may ask for (``--threads``): far above any CPU's cores; torch
crashes (SIGSEGV) when asked for ~100000."""
TRAINING_ONLY = ("loss", "loss_unit", "vote_radius", "hand_lr_scale", "lr", "batch_size")
"""NetConfig fields that only shape training (the weights' meaning is the same under any)."""
INFERENCE_ONLY = ("ik_iterations",)
"""NetConfig fields that only shape inference after the network (the IK's iterations): a
checkpoint trained under one value is the same network under any other."""


@dataclass
class LossWeights:
    """The paper's loss weights: L = lambda_f L_flow + lambda_S L_SDF + lambda_H L_Hand +
    lambda_C L_C, and one of ours, ``vote`` (0 = the paper's objective)."""

    flow: float = 0.01
    sdf: float = 0.5
    hand: float = 1.0
    contact: float = 0.05
    vote: float = 0.0
    """Weight of the per-point vote loss (``recon.net.hand_decoder.vote_loss``): every point
    within ``NetConfig.vote_radius`` of a keypoint is told its own offset to it, as PVN3D and
    VoteNet train their votes. Not in the paper, whose L_Hand only scores the weighted sum of
    the votes: one gradient per keypoint, spread over all points by the softmax."""

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not v >= 0 or v != v \
                    or v == float("inf"):
                raise ValueError(f"loss weight {f.name} must be a finite number >= 0, got {v!r}")


@dataclass
class NetConfig:
    """Sizes and settings of the tracking net. Validated on construction (ValueError naming the
    field). Lengths in metres, in the input frame (the cloud's centroid, axes of the camera /
    world frame the points come in; never a ground-truth frame)."""

    n_points: int = 1024
    """N: points sampled (farthest-point sampling) from the depth cloud per frame."""
    feat_dim: int = 128
    """d: per-point feature size of the backbone."""
    disp_dim: int = 64
    """d': disparity feature size of the flow module."""
    grid: int = 64
    """D: resolution of the feature planes (tri-plane) / volume the object decoder scatters to."""
    planes: str = "triplane"
    """'triplane' (three D x D planes, 2-D U-Net: CPU-friendly) or 'volume' (paper: D^3, 3-D
    U-Net; not implemented yet)."""
    sa_npoints: tuple = (512, 128, 32)
    """Centroids per set-abstraction level (3 levels, as in the paper)."""
    sa_k: tuple = (16, 16, 16)
    """Neighbours grouped per set-abstraction level."""
    sa_radius: tuple = (0.02, 0.04, 0.08)
    """Ball radius (m) per level: neighbours beyond it are replaced by the nearest one."""
    sa_dims: tuple = (64, 128, 256)
    """Feature width after each set-abstraction level."""
    flow_k: int = 16
    """Neighbours in frame t matched for each coarse point of frame t-1 (flow module)."""
    flow_level: int = 1
    """Set-abstraction level (1-based) at which flow is matched (coarse level)."""
    heads: int = 4
    """Attention heads in the fusion transformer."""
    fusion_layers: int = 1
    """Self-attention + cross-attention blocks in the fusion module."""
    unet_depth: int = 3
    """Down/up-sampling steps of the tri-plane U-Net."""
    decoder_hidden: int = 128
    """Hidden width of the 5-layer SDF MLP."""
    decoder_layers: int = 5
    """Layers of the SDF MLP (paper: 5)."""
    n_keypoints: int = 21
    """Hand keypoints voted for (MANO order, recon.hand.KEYPOINT_NAMES)."""
    half_extent: float = 0.25
    """Half side (m) of the cube, centred on the input cloud's centroid, that the object
    decoder covers."""
    sdf_samples: int = 2048
    """M: SDF sample positions per frame during training (paper: 2048)."""
    contact_lc: float = 0.003
    """l_c (m): SDF samples within this distance of an active taxel are 'in contact'."""
    contact_threshold: float = 1e-4
    """Calibrated force (HOT units, pressure / 17 MPa: the real sample's readings are 0 ..
    ~0.012) above which a taxel counts as active."""
    force_scale: float = 100.0
    """The 22 region forces M_j (HOT units) are multiplied by this before the tactile MLP, so
    that its input is of order 0.1 - 1."""
    plane_dim: int = 0
    """Channels of the tri-plane features and U-Net (F_v is projected to it); 0 = feat_dim."""
    sample_pool: int = 3
    """Input sampling (``tracker.sample_points``): a random subset of ``sample_pool`` x N points
    of the cloud, then a voxel grid with one point per voxel down to N (exact farthest-point
    sampling, a loop of N steps, cost tens of ms)."""
    mesh_resolution: int = 0
    """Grid points per axis of the SDF grid marching cubes runs on at inference; 0 = grid + 1."""
    ik_iterations: int = 30
    """L-BFGS iterations of the inverse kinematics (recon.net.ik.solve) after the analytic
    start (warm-started from the previous frame by the tracker)."""
    tactile: bool = True
    """Feed the tactile array (22 region forces M_j) to the net."""
    loss: LossWeights = field(default_factory=LossWeights)
    loss_unit: float = 1.0
    """Length unit (m) of the loss terms (flow, SDF and contact in units, the hand's squared
    error in units^2). The paper's weights were set in HOT's normalised frame (object scale
    ~0.2 m); in metres the hand term (~5e-3 m^2) is drowned by the others. The cpu preset
    measures in half_extent units."""
    vote_radius: float = 0.08
    """Points within this distance (m) of a keypoint are supervised on their offset to it by
    the vote loss (loss weight ``vote``)."""
    hand_lr_scale: float = 1.0
    """Learning-rate multiplier of the hand decoder: its mean offsets are output biases that
    Adam moves by ~lr per step, i.e. a few thousand steps to reach the ~70 mm from the cloud's
    centroid to the joints at lr 5e-4."""
    lr: float = 1e-4
    """Adam learning rate (paper: 1e-4)."""
    batch_size: int = 6
    """Training batch (paper: 6)."""

    def __post_init__(self) -> None:
        if isinstance(self.loss, dict):
            self.loss = LossWeights(**self.loss)
        for name in ("sa_npoints", "sa_k", "sa_radius", "sa_dims"):
            setattr(self, name, tuple(getattr(self, name)))
        self.validate()

    def validate(self) -> "NetConfig":
        """Check every field (ValueError with one line naming it); returns self."""
        ints = ("n_points", "feat_dim", "disp_dim", "grid", "flow_k", "flow_level", "heads",
                "fusion_layers", "unet_depth", "decoder_hidden", "decoder_layers", "n_keypoints",
                "sdf_samples", "ik_iterations", "batch_size", "plane_dim", "sample_pool",
                "mesh_resolution")
        for name in ints:
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < (0 if name in ("ik_iterations", "plane_dim",
                                                                       "mesh_resolution") else 1):
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        for name in ("half_extent", "contact_lc", "lr", "force_scale", "loss_unit",
                     "hand_lr_scale", "vote_radius"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not 0 < v < float("inf"):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
        if not 0 <= self.contact_threshold < float("inf"):
            raise ValueError("contact_threshold must be finite and >= 0")
        if self.planes not in PLANES:
            raise ValueError(f"planes must be one of {PLANES}, got {self.planes!r}")
        levels = (self.sa_npoints, self.sa_k, self.sa_radius, self.sa_dims)
        if len({len(x) for x in levels}) != 1 or not self.sa_npoints:
            raise ValueError("sa_npoints, sa_k, sa_radius and sa_dims need one entry per level")
        n = self.n_points
        for m in self.sa_npoints:
            if not isinstance(m, int) or not 1 <= m <= n:
                raise ValueError("sa_npoints must decrease from <= n_points, each >= 1")
            n = m
        if min(self.sa_k) < 1 or min(self.sa_radius) <= 0 or min(self.sa_dims) < 1:
            raise ValueError("sa_k >= 1, sa_radius > 0 and sa_dims >= 1 required")
        if not 1 <= self.flow_level <= len(self.sa_npoints):
            raise ValueError(f"flow_level must be within 1..{len(self.sa_npoints)}")
        if self.feat_dim % self.heads:
            raise ValueError("feat_dim must be divisible by heads")
        if self.grid % (2 ** self.unet_depth):
            raise ValueError("grid must be divisible by 2**unet_depth")
        if self.mesh_resolution == 1:
            raise ValueError("mesh_resolution must be 0 (grid + 1) or >= 2")
        if self.decoder_layers < 2:
            raise ValueError("decoder_layers must be >= 2")
        return self

    def same_model(self, other: "NetConfig") -> bool:
        """The same network (every field but the training-only and inference-only ones,
        ``TRAINING_ONLY``, ``INFERENCE_ONLY``): a checkpoint of one can be trained on under the
        other."""
        a, b = self.to_dict(), other.to_dict()
        free = TRAINING_ONLY + INFERENCE_ONLY
        return all(a[k] == b[k] for k in a if k not in free)

    # presets -------------------------------------------------------------------------------
    @classmethod
    def paper(cls, **kw) -> "NetConfig":
        """The paper's sizes (N 1024, D 64, d 128, d' 64, batch 6, lr 1e-4); needs a GPU."""
        return replace(cls(), **kw)

    @classmethod
    def cpu(cls, **kw) -> "NetConfig":
        """The shipped CPU default: N 512, tri-plane D 32 with 16 channels, d 64, d' 32, a 30 cm
        decoder cube, 15 IK iterations (warm-started from the previous frame)."""
        base = cls(n_points=512, feat_dim=64, disp_dim=32, grid=32, sa_npoints=(256, 64, 16),
                   sa_k=(16, 16, 8), sa_dims=(32, 64, 128), flow_k=8, heads=4,
                   decoder_hidden=64, unet_depth=2, sdf_samples=1024, batch_size=4, lr=5e-4,
                   half_extent=0.15, plane_dim=16, ik_iterations=15, mesh_resolution=33,
                   loss_unit=0.15, hand_lr_scale=10.0)
        return replace(base, **kw)

    @classmethod
    def tiny(cls, **kw) -> "NetConfig":
        """For tests: a few hundred points, D 8, d 16."""
        base = cls(n_points=128, feat_dim=16, disp_dim=8, grid=8, sa_npoints=(64, 32, 8),
                   sa_k=(8, 8, 4), sa_dims=(16, 16, 32), flow_k=4, heads=2, decoder_hidden=16,
                   unet_depth=1, sdf_samples=64, batch_size=2, ik_iterations=5)
        return replace(base, **kw)

    @classmethod
    def preset(cls, name: str) -> "NetConfig":
        """'paper', 'cpu' or 'tiny'."""
        if name not in ("paper", "cpu", "tiny"):
            raise ValueError(f"unknown net config {name!r} (use 'paper' or 'cpu')")
        return getattr(cls, name)()

    # serialisation ------------------------------------------------------------------------
    def to_dict(self) -> dict:
        """Every field as plain values (JSON-ready)."""
        d = asdict(self)
        for k, v in d.items():
            if isinstance(v, tuple):
                d[k] = list(v)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "NetConfig":
        """The config ``to_dict`` (or its JSON round trip) describes; unknown keys are an error."""
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"unknown net setting(s): {', '.join(unknown)}")
        kw = dict(d)
        if isinstance(kw.get("loss"), dict):
            lw = {f.name for f in fields(LossWeights)}
            bad = sorted(set(kw["loss"]) - lw)
            if bad:
                raise ValueError(f"unknown loss weight(s): {', '.join(bad)}")
        return cls(**kw)
