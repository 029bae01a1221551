"""Tactile sensor models of the simulated glove: ``ideal`` (the original near-oracle) and
``realistic`` (a resistive row-column matrix on a glove that sits imperfectly on the hand).

Units: pressures and forces in HOT normalised-pressure units ("HOT units", pressure / 17 MPa,
``contact.HOT_PRESSURE_REF_PA``) unless stated; raw values in 12-bit ADC counts; lengths in
metres in the hand model's rest frame (the flat hand: wrist at the origin, fingers -x, palm
normal -y, thumb +z; ``grasp.HandRig``). Arrays over taxels are (..., T) in the glove layout's
order (``drivers.glove_layout``); arrays over the electrode matrix are (..., ROWS, COLS).

The realistic chain, one sequence at a time (``measure``), each step a small pure function:

1. ``misregister`` (geometry, before the contact model): the glove sits on the skin with a
   per-sequence offset and twist per region group (thumb, each finger, palm), so the skin patch
   a taxel presses on is not the one the hand model binds it to; ``thickness_mm`` of fabric
   (``palm_thickness_mm`` on the palm, whose soft tissue the model's flat palm lacks) makes the
   sensing layer touch before the model's skin does (``standoff``,
   ``contact.taxel_pressures(extra_margin)``): pressed taxels of the model lie off the surface.
2. ``gain``: per-taxel sensitivity (log-normal spread around ``gain``).
3. ``hysteresis``: unloading reads higher than loading at the same pressure.
4. ``lag``: first-order response with time constant ``lag_frames``.
5. ``crosstalk``: a pressed cell leaks into the cells of its row and column (the shared
   electrodes), decaying with the distance in cells.
6. ``drift``: a slow per-taxel baseline drift.
7. ``noise_floor``: additive Gaussian noise and the tare dead band ``floor`` subtracted
   (readings below it are exactly 0, as in the real data): noise peaks above it are false
   positives.
8. ``saturate``: the response saturates at ``saturation`` (per taxel, +-``saturation_spread``).
9. ``faults``: dead taxels read 0, stuck taxels a constant.
10. ``to_raw`` / ``from_raw``: through the inverse calibration to raw ADC counts with ADC noise
    (``force_raw``), and back through the calibration with the ADC dead band, so that ``force``
    is what a recording gives (``calibration.force(raw)``), not the clean array.

The parameters' fitted values and how they were fitted: docs/simulator.md ("Tactile sensor").
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from drivers.glove_spec import ADC_MAX, COLS, ROWS
from drivers.hot import FORCE_UNITS_PER_HOT

SENSORS = ("realistic", "ideal")

GROUPS = ("thumb", "index_finger", "middle_finger", "ring_finger", "little_finger", "palm")
"""Region groups that move together on the skin (by region-name prefix)."""
SKIN_NORMAL_REST = np.array([0.0, -1.0, 0.0])
"""Palm-side skin normal of the flat rest hand: offsets lie in the plane orthogonal to it."""


@dataclass(frozen=True)
class SensorConfig:
    """Tactile sensor model and its parameters (defaults: fitted to the real HOT sample,
    benchmarks/fit_sim_sensor.py). ``model="ideal"`` ignores every other field and gives the
    original output (5 % multiplicative noise, 2e-4 threshold) bit for bit."""

    model: str = "realistic"
    offset_mm: float = 9.0         # std per tangential axis of a group's glove offset (mm)
    twist_deg: float = 9.6         # std of a group's twist about the skin normal (deg)
    thickness_mm: float = 0.6      # fabric thickness on the fingers: the sensing layer touches
                                   # this much before the model's skin does (mm)
    palm_thickness_mm: float = 7.0  # the same on the palm: fabric plus the soft palm the
                                   # hand model's flat palm does not have (mm)
    gain: float = 0.32                        # sensitivity: reading / true HOT pressure
    gain_spread: float = 0.3       # per-taxel log-normal sigma of the sensitivity
    hysteresis: float = 0.185       # fraction of (recent peak - now) added while unloading
    hysteresis_relax: float = 0.2  # per-frame decay of the remembered peak towards the input
    lag_frames: float = 0.9        # first-order time constant of the response (frames)
    row_crosstalk: float = 0.023    # leak to the adjacent cell along the row (fraction)
    col_crosstalk: float = 0.023    # leak to the adjacent cell along the column (fraction)
    crosstalk_decay: float = 0.7   # leak factor per further cell
    drift: float = 2e-6            # std of a taxel's baseline drift rate (HOT units / frame)
    noise: float = 1e-5            # additive noise std (HOT units)
    floor: float = 6.5e-4            # tare dead band subtracted from every reading (HOT units)
    saturation: float = 0.0118     # saturation level (HOT units; the real sample's top ~0.0116-0.0124)
    saturation_spread: float = 0.03  # per-taxel relative spread of the saturation level
    dead: float = 0.01             # fraction of dead taxels (read 0)
    stuck: float = 0.0             # fraction of stuck taxels (read ``stuck_level``)
    stuck_level: float = 1e-3      # reading of a stuck taxel (HOT units)
    adc_noise: float = 1.5         # ADC noise std (counts)
    adc_deadband: int = 6          # counts above the zero-load count that still read 0

    def __post_init__(self) -> None:
        if self.model not in SENSORS:
            raise ValueError(f"--sensor must be one of {', '.join(SENSORS)}, got {self.model!r}")
        for name in ("offset_mm", "twist_deg", "thickness_mm", "palm_thickness_mm", "gain_spread", "hysteresis",
                     "lag_frames", "row_crosstalk", "col_crosstalk", "crosstalk_decay", "drift",
                     "noise", "floor", "saturation_spread", "stuck_level", "adc_noise",
                     "adc_deadband"):
            v = getattr(self, name)
            if not np.isfinite(v) or v < 0:
                raise ValueError(f"sensor {name} must be finite and >= 0, got {v}")
        if not (self.gain > 0 and np.isfinite(self.gain)):
            raise ValueError(f"sensor gain must be > 0, got {self.gain}")
        if not 0 <= self.hysteresis < 1 or not 0 < self.hysteresis_relax <= 1:
            raise ValueError("sensor hysteresis must be in [0, 1) and hysteresis_relax in (0, 1]")
        if self.crosstalk_decay >= 1 or self.row_crosstalk + self.col_crosstalk >= 0.5:
            raise ValueError("sensor crosstalk_decay must be < 1 and row + col crosstalk < 0.5")
        if not self.saturation > 0:
            raise ValueError(f"sensor saturation must be > 0, got {self.saturation}")
        if not (0 <= self.dead <= 1 and 0 <= self.stuck <= 1 and self.dead + self.stuck <= 1):
            raise ValueError("sensor dead and stuck fractions must be in [0, 1] (sum <= 1)")

    @property
    def ideal(self) -> bool:
        return self.model == "ideal"

    def to_dict(self) -> dict:
        return asdict(self)


IDEAL = SensorConfig(model="ideal")


# ---- per-sequence glove state --------------------------------------------------------------
@dataclass
class GloveState:
    """The glove of one sequence: where it sits and which taxels are faulty."""

    offsets: np.ndarray            # (G, 3) m, tangential offset of each group (rest frame)
    twists: np.ndarray             # (G,) rad about the skin normal
    gain: np.ndarray               # (T,) sensitivity
    saturation: np.ndarray         # (T,) HOT units
    drift_rate: np.ndarray         # (T,) HOT units / frame
    dead: np.ndarray               # (T,) bool
    stuck: np.ndarray              # (T,) bool
    extra: dict = field(default_factory=dict)


def region_groups(layout) -> np.ndarray:
    """(T,) group index (``GROUPS``) of each taxel, from its region's name."""
    gi = []
    for name in layout.region_names:
        gi.append(next(i for i, g in enumerate(GROUPS) if name.startswith(g)))
    return np.asarray(gi)[layout.region]


def draw_glove(cfg: SensorConfig, rng: np.random.Generator, n_taxels: int) -> GloveState:
    """Draw one sequence's glove state from ``cfg`` (all draws come from ``rng``)."""
    G = len(GROUPS)
    off = rng.normal(0.0, cfg.offset_mm * 1e-3, (G, 3))
    off -= np.outer(off @ SKIN_NORMAL_REST, SKIN_NORMAL_REST)       # tangential only
    tw = rng.normal(0.0, np.radians(cfg.twist_deg), G)
    gain = cfg.gain * np.exp(cfg.gain_spread * rng.normal(size=n_taxels))
    sat = cfg.saturation * (1.0 + cfg.saturation_spread * rng.normal(size=n_taxels))
    drift = rng.normal(0.0, cfg.drift, n_taxels)
    u = rng.random(n_taxels)
    dead = u < cfg.dead
    stuck = (u >= cfg.dead) & (u < cfg.dead + cfg.stuck)
    return GloveState(off, tw, gain, np.maximum(sat, 1e-6), drift, dead, stuck)


# ---- 1. misregistration --------------------------------------------------------------------
def misregister(rest_taxels: np.ndarray, groups: np.ndarray, offsets: np.ndarray,
                twists: np.ndarray, normal: np.ndarray = SKIN_NORMAL_REST) -> np.ndarray:
    """Where each taxel really sits on the rest hand (T, 3) m: each group ``g`` twisted by
    ``twists[g]`` rad about ``normal`` through its centroid, then shifted by ``offsets[g]``."""
    from .grasp import axis_angle_to_matrix

    out = np.array(rest_taxels, dtype=np.float64, copy=True)
    n = np.asarray(normal, np.float64) / np.linalg.norm(normal)
    for g in np.unique(groups):
        ix = groups == g
        c = out[ix].mean(0)
        R = axis_angle_to_matrix(twists[g] * n)
        out[ix] = (out[ix] - c) @ R.T + c + offsets[g]
    return out


def standoff(cfg: SensorConfig, groups: np.ndarray) -> np.ndarray:
    """(T,) m: how far outside the model's skin each taxel's sensing layer is (fabric; palm:
    fabric and soft tissue)."""
    palm = groups == GROUPS.index("palm")
    return np.where(palm, cfg.palm_thickness_mm, cfg.thickness_mm) * 1e-3


def skin_anchors(rest_vertices: np.ndarray, positions: np.ndarray, k: int = 3,
                 tree=None) -> np.ndarray:
    """(T, k) indices of the rest skin vertices nearest to each taxel position: the patch the
    taxel presses on."""
    from scipy.spatial import cKDTree

    tree = tree or cKDTree(rest_vertices)
    _, idx = tree.query(positions, k=k)
    return np.asarray(idx).reshape(len(positions), -1)


# ---- 3-9. time series and electrical effects ------------------------------------------------
def hysteresis(x: np.ndarray, h: float, relax: float) -> np.ndarray:
    """(F, ...) input over frames -> response with hysteresis: a remembered peak m follows the
    input up at once and relaxes down by ``relax`` per frame; the reading is x + h (m - x), so
    loading (m = x) reads x and unloading reads more at the same input."""
    x = np.asarray(x, np.float64)
    out = np.empty_like(x)
    m = np.zeros(x.shape[1:])
    for t in range(len(x)):
        m = np.maximum(x[t], m + relax * (x[t] - m))
        out[t] = x[t] + h * (m - x[t])
    return out


def lag(x: np.ndarray, tau_frames: float) -> np.ndarray:
    """First-order response y_t = y_{t-1} + a (x_t - y_{t-1}), a = 1 - exp(-1 / tau), from
    y = 0 before the first frame (F, ...). ``tau_frames`` = 0: no lag."""
    x = np.asarray(x, np.float64)
    if tau_frames <= 0:
        return x.copy()
    a = 1.0 - np.exp(-1.0 / tau_frames)
    out = np.empty_like(x)
    y = np.zeros(x.shape[1:])
    for t in range(len(x)):
        y = y + a * (x[t] - y)
        out[t] = y
    return out


def _leak_kernel(n: int, first: float, decay: float) -> np.ndarray:
    """(2n - 1,) kernel over cell offsets -(n-1) .. n-1: 0 at 0, first * decay^(|d|-1)."""
    d = np.abs(np.arange(-(n - 1), n))
    k = first * decay ** np.maximum(d - 1, 0).astype(np.float64)
    k[d == 0] = 0.0
    return k


def crosstalk(cells: np.ndarray, row: float, col: float, decay: float) -> np.ndarray:
    """(..., ROWS, COLS) signals -> the signals plus their leak into the other cells of the same
    row (``row`` to the adjacent column, x ``decay`` per further cell) and of the same column
    (``col``, likewise): the shared electrodes of a row-column matrix."""
    x = np.asarray(cells, np.float64)
    R, C = x.shape[-2:]
    kc = _leak_kernel(C, row, decay)          # along a row: over columns
    kr = _leak_kernel(R, col, decay)          # along a column: over rows
    # leak[r, c] = sum_c' kc[c - c'] x[r, c'] (+ the same over rows): Toeplitz products
    ic = np.arange(C)
    Tc = kc[(ic[:, None] - ic[None, :]) + C - 1]      # (C, C)
    ir = np.arange(R)
    Tr = kr[(ir[:, None] - ir[None, :]) + R - 1]      # (R, R)
    return x + x @ Tc.T + np.swapaxes(np.swapaxes(x, -1, -2) @ Tr.T, -1, -2)


def drift(n_frames: int, rates: np.ndarray) -> np.ndarray:
    """(F, T) baseline drift: rate x frame index (a slow linear creep of the zero point)."""
    return np.arange(n_frames)[:, None] * np.asarray(rates)[None, :]


def noise_floor(x: np.ndarray, rng: np.random.Generator, sigma: float, floor: float
                ) -> np.ndarray:
    """Additive Gaussian noise (std ``sigma``), then the tare dead band ``floor`` subtracted and
    clipped at 0: readings below the floor are exactly 0, noise above it is a false positive."""
    x = np.asarray(x, np.float64)
    return np.maximum(x + sigma * rng.normal(size=x.shape) - floor, 0.0)


def saturate(x: np.ndarray, level: np.ndarray) -> np.ndarray:
    """Clip the response at its saturation ``level`` (broadcast)."""
    return np.minimum(np.asarray(x, np.float64), level)


def faults(x: np.ndarray, dead: np.ndarray, stuck: np.ndarray, stuck_level: float) -> np.ndarray:
    """Dead taxels read 0, stuck ones ``stuck_level``, in every frame (x (..., T))."""
    out = np.where(dead, 0.0, np.asarray(x, np.float64))
    return np.where(stuck, stuck_level, out)


# ---- 10. ADC and calibration ---------------------------------------------------------------
def to_raw(force_cells: np.ndarray, rng: np.random.Generator | None, calibration, scale: float,
           adc_noise: float) -> np.ndarray:
    """(..., ROWS, COLS) HOT units -> raw ADC counts (uint16) through the inverse calibration
    (calibration force = HOT x ``scale``), with Gaussian ADC noise (counts; none without rng)."""
    raw = calibration.raw_from_force(np.asarray(force_cells, np.float64) * scale).astype(np.float64)
    if rng is not None and adc_noise > 0:
        raw = raw + adc_noise * rng.normal(size=raw.shape)
    return np.clip(np.rint(raw), 0, ADC_MAX).astype(np.uint16)


def from_raw(raw: np.ndarray, calibration, scale: float, deadband: int, connected: np.ndarray
             ) -> np.ndarray:
    """Raw counts -> HOT units as a recording reads them: ``calibration.force(raw) / scale``,
    0 within ``deadband`` counts of the zero-load count (the ADC noise) and off the layout."""
    raw = np.asarray(raw)
    zero = calibration.raw_from_force(np.zeros((ROWS, COLS))).astype(np.int64)
    f = calibration.force(raw) / scale
    on = (raw.astype(np.int64) > zero + deadband) & connected
    return np.where(on, f, 0.0)


def measure(pressure_hot: np.ndarray, glove: GloveState, cfg: SensorConfig,
            rng: np.random.Generator, layout, calibration=None, scale: float = FORCE_UNITS_PER_HOT
            ) -> tuple[np.ndarray, np.ndarray]:
    """The realistic sensor on one sequence: true HOT pressures (F, T) at the (misregistered)
    taxels -> (force (F, T) HOT units as read back through the calibration, raw (F, ROWS, COLS)
    uint16 counts). Steps 2-10 of the module docstring."""
    from drivers.glove_convert import default_calibration

    cal = calibration or default_calibration()
    x = np.asarray(pressure_hot, np.float64) * glove.gain[None]
    x = hysteresis(x, cfg.hysteresis, cfg.hysteresis_relax)
    x = lag(x, cfg.lag_frames)
    x = layout.gather(crosstalk(layout.scatter(x), cfg.row_crosstalk, cfg.col_crosstalk,
                                cfg.crosstalk_decay))
    x = x + drift(len(x), glove.drift_rate)
    x = noise_floor(x, rng, cfg.noise, cfg.floor)
    x = saturate(x, glove.saturation[None])
    x = faults(x, glove.dead, glove.stuck, cfg.stuck_level)
    raw = to_raw(layout.scatter(x), rng, cal, scale, cfg.adc_noise)
    # a dead taxel's line is open: the ADC reads the zero-load count, without noise
    zero = cal.raw_from_force(np.zeros((ROWS, COLS))).astype(np.uint16)
    dead_cells = layout.scatter(glove.dead.astype(np.uint8)).astype(bool)
    raw[:, dead_cells] = zero[dead_cells]
    force = layout.gather(from_raw(raw, cal, scale, cfg.adc_deadband, layout.connected))
    return force, raw
