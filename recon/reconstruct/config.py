"""``ReconstructConfig``: every setting of a reconstruction run, stored verbatim (``to_dict``)
in each result file (docs/reconstruction-format.md)."""
from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields

REFINE_MODES = ("tactile", "fixed", "off")


def refine_that_runs(requested: str, has_glove: bool) -> str:
    """The refinement a run performs: the requested mode, except that a session without a glove
    stream has no forces for ``tactile`` and runs ``fixed``."""
    return requested if has_glove or requested == "off" else "fixed"


def refine_ran(result) -> str:
    """The refinement a result's run performed (``result``: a ``sessions.reconstruction``
    Reconstruction): its summary's, written when the run finished, else, for a partial result,
    ``refine_that_runs`` of its config and glove."""
    return ((result.summary or {}).get("refine_mode")
            or refine_that_runs(result.config.get("refine"), result.has_forces))

PIPELINE_FORCE_OPT = {"w_o": 0.1}
"""The reconstruction's own overrides of ForceOptConfig's defaults (which were tuned for the
realistic protocol's start, docs/force-optimisation.md): here the optimisation starts from the
network's hand after the cloud fit, and a 10x stronger L_o (w_o 0.1) kept it from undoing the
fit (chosen on development data: docs/force-optimisation.md, "The prior after the cloud fit").
``ReconstructConfig.force_opt`` is merged on top of these."""


def _box(v, name: str) -> tuple:
    try:
        lo, hi = (tuple(float(x) for x in c) for c in v)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be ((x, y, z), (x, y, z)) in metres") from None
    if len(lo) != 3 or len(hi) != 3 or not all(a < b for a, b in zip(lo, hi)):
        raise ValueError(f"{name} must be ((xmin, ymin, zmin), (xmax, ymax, zmax)) with min < max")
    return lo, hi


@dataclass
class ReconstructConfig:
    """Settings of ``reconstruct_session`` / ``Reconstructor``. Validated on construction
    (ValueError, one line naming the field). Lengths in metres."""

    refine: str = "tactile"
    """Force-aware refinement: ``tactile`` (the glove's forces), ``fixed`` (the fixed-M
    ablation: no forces needed) or ``off`` (the network alone). A session without a glove
    stream runs ``fixed`` (with a warning)."""
    frames: tuple | None = None
    """(start, stop) camera frames of the session to reconstruct (Python slice rules, stop None:
    to the end); None: all."""
    model: str | None = None
    """Tracking-net checkpoint (.safetensors); None: the shipped one."""
    max_skew_ms: float = 50.0
    """A camera frame is reconstructed only with a glove frame within this skew (sessions
    with a glove stream)."""
    chunk: int = 64
    """Frames tracked, then refined in one batch (the unit written between flushes). The
    batched refinement's result does not depend on the chunk beyond float rounding (Adam is
    per frame; bit-identical poses at 16, 32 and 64 on a 64-frame simulated sequence), its cost
    does: 31 / 20 / 13 ms per frame at 16 / 32 / 64 frames on the torch path (tactile, keypoint
    pairs, one thread; the numpy path: ~5 ms per frame at 64). 64 loses at most ~6 s of work
    to a crash, and a GUI batch run shows frames in steps of 64."""
    threads: int | None = None
    """Torch threads of the network (None: leave torch's setting; a Ray actor sets its CPUs)."""
    mesh_resolution: int | None = None
    """SDF grid resolution the object mesh is extracted at (None: the net's grid)."""
    ik_iterations: int | None = None
    """L-BFGS iterations of the network's hand IK (None: the net's setting)."""
    turns: int = 1
    """Test-time turns of the network (``recon.net.Tracker``'s ``turns``): each frame read
    turned about the vertical by k/turns of a full turn, the hand's votes and the object's SDF
    averaged over the turns. More accurate, about ``turns`` times the network's time
    (docs/network.md, "Test-time turns"); 1: the network once, as trained."""
    orientation: str = "auto"
    """Which axis the network reads as up (``recon.net.orientation.ORIENTATION_MODES``):
    ``auto`` takes +z in a world frame from the session's extrinsics and searches the six axes
    on the first frame otherwise (camera frame, HOT's world frame); ``fixed``: +z always;
    ``search``: always search."""
    workspace_world: tuple = ((-0.6, -0.6, 0.005), (0.6, 0.6, 0.8))
    """Crop box in the world frame (sessions with extrinsics; z up, table at z = 0: the lower
    z bound drops the table plane)."""
    workspace_camera: tuple = ((-1.0, -1.0, 0.1), (1.0, 1.0, 1.5))
    """Crop box in the camera frame (sessions without extrinsics; z forward)."""
    hot_normalisation: tuple | None = None
    """(centre (3,) m, scale m) of clouds stored in HOT's normalised frame when the session does
    not store its own (a live recording of a HOT replay): p_m = p_n * scale + centre."""
    min_points: int = 32
    """A frame with fewer points after the crop stops the session with a one-line reason (the
    frames before it are kept)."""
    force_opt: dict = field(default_factory=dict)
    """Overrides of recon.force_opt.ForceOptConfig (its ``mode`` comes from ``refine``), merged
    on top of ``PIPELINE_FORCE_OPT`` on construction (so the stored config says them all)."""
    cloud_fit: dict = field(default_factory=dict)
    """Overrides of recon.cloud_fit.CloudFitConfig: the hand fitted to the frame's cloud, the
    refinement's first step (``{"enabled": False}``: the force-aware optimisation alone)."""

    def __post_init__(self) -> None:
        if self.refine not in REFINE_MODES:
            raise ValueError(f"refine must be one of {', '.join(REFINE_MODES)}, got {self.refine!r}")
        if self.frames is not None:
            try:
                a, b = self.frames
                a = int(a)
                b = None if b is None else int(b)
            except (TypeError, ValueError):
                raise ValueError("frames must be (start, stop) with integers (stop may be None)") from None
            self.frames = (a, b)
        if not self.max_skew_ms > 0:
            raise ValueError("max_skew_ms must be > 0")
        if int(self.chunk) < 1:
            raise ValueError("chunk must be >= 1")
        self.chunk = int(self.chunk)
        if self.threads is not None and int(self.threads) < 1:
            raise ValueError("threads must be >= 1 (or None)")
        if self.mesh_resolution is not None and int(self.mesh_resolution) < 8:
            raise ValueError("mesh_resolution must be >= 8")
        if self.ik_iterations is not None and int(self.ik_iterations) < 0:
            raise ValueError("ik_iterations must be >= 0")
        from recon.net.orientation import ORIENTATION_MODES, check_turns
        self.turns = check_turns(self.turns)
        if self.orientation not in ORIENTATION_MODES:
            raise ValueError(f"orientation must be one of {', '.join(ORIENTATION_MODES)}, "
                             f"got {self.orientation!r}")
        self.workspace_world = _box(self.workspace_world, "workspace_world")
        self.workspace_camera = _box(self.workspace_camera, "workspace_camera")
        if self.hot_normalisation is not None:
            try:
                c, s = self.hot_normalisation
                c = tuple(float(x) for x in c)
                s = float(s)
            except (TypeError, ValueError):
                raise ValueError("hot_normalisation must be ((cx, cy, cz), scale)") from None
            if len(c) != 3 or not s > 0:
                raise ValueError("hot_normalisation must be ((cx, cy, cz), scale > 0)")
            self.hot_normalisation = (c, s)
        if int(self.min_points) < 1:
            raise ValueError("min_points must be >= 1")
        self.force_opt = {**PIPELINE_FORCE_OPT, **dict(self.force_opt or {})}
        if "mode" in self.force_opt:
            raise ValueError("force_opt must not set 'mode' (use refine)")
        self.force_opt_config()       # unknown or bad overrides fail here, not mid-run
        self.cloud_fit = dict(self.cloud_fit or {})
        self.cloud_fit_config()

    def fits_cloud(self) -> bool:
        """Whether the refinement starts with the cloud fit (on, and refining at all)."""
        return self.refine != "off" and self.cloud_fit_config().enabled

    def cloud_fit_config(self):
        """The CloudFitConfig of the refinement's cloud fit."""
        from dataclasses import fields as fields_of

        from recon.cloud_fit import CloudFitConfig
        bad = sorted(set(self.cloud_fit) - {f.name for f in fields_of(CloudFitConfig)})
        if bad:
            raise ValueError(f"unknown cloud_fit setting(s): {', '.join(bad)}")
        return CloudFitConfig(**self.cloud_fit)

    def force_opt_config(self, mode: str | None = None):
        """The ForceOptConfig of the refinement (``mode`` overrides ``refine``)."""
        from recon.force_opt import ForceOptConfig
        d = dict(self.force_opt)
        d["mode"] = mode or self.refine
        return ForceOptConfig.from_dict(d)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["model"] = None if self.model is None else str(self.model)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "ReconstructConfig":
        """The config ``to_dict`` (or its JSON round trip) describes; unknown keys are an error."""
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"unknown reconstruction setting(s): {', '.join(unknown)}")
        return cls(**d)

    def same_run(self, other: "ReconstructConfig") -> bool:
        """Whether a result made with ``other`` may be continued with this config (everything
        but the thread count equal)."""
        a, b = self.to_dict(), other.to_dict()
        a.pop("threads"), b.pop("threads")
        import json
        return json.dumps(a, sort_keys=True, default=list) == json.dumps(b, sort_keys=True, default=list)
