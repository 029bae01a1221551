"""Force-curve fitting: (A, b, k, d) of V = A - (A - b) exp(-(k F)^d) from recordings of known
loads, per block of the calibration table or per taxel.

The fit works on voltages (the measured quantity; the loads are known) with
scipy.optimize.least_squares in a well-conditioned parameterisation:
    theta = (b, ln S, c, ln d),  S = A - b,  (k F)^d = exp(d (c + ln(F / F0)))
with F0 the geometric mean of the non-zero loads, so c = ln(k F0) is the curve's position at the
centre of the data and is nearly uncorrelated with the slope d (k and d are strongly correlated
in the raw parameterisation). A fit is refused (``FitError``) when the optimiser does not
converge, a parameter runs into its bound, the loads leave a parameter unidentified (relative
standard error above ``max_rel_stderr``) or the residual RMS exceeds ``max_rms_v``.

Load convention (docs/calibration-format.md): a load L (N) pressed uniformly over a region gives
every taxel under it the calibration force L, so the region mean M_j estimates the region's force.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from drivers.errors import CalibrationError, first_line
from drivers.fileio import atomic_write
from drivers.glove_convert import Block, GloveCalibration, force_to_voltage, raw_to_voltage
from drivers.glove_layout import GloveLayout, default_layout
from drivers.glove_spec import ADC_MAX, V_FULL_SCALE

from .tare import compute_tare

V_RAIL = V_FULL_SCALE * (ADC_MAX - 1) / ADC_MAX
"""Voltages at or above this are the ADC's top rail: censored, left out of the fit."""


class FitError(CalibrationError):
    """A force curve that cannot be fitted from the given loads."""


@dataclass
class FitConfig:
    max_rms_v: float = 0.03           # refuse a fit whose residual RMS is above this (volts)
    max_rel_stderr: float = 0.1       # refuse when a parameter's relative std error is above this
    min_response_v: float = 0.012     # "no load": the largest load must move V by more (~10 counts)
    min_levels: int = 3               # distinct non-zero loads needed
    d_bounds: tuple[float, float] = (0.05, 5.0)
    span_bounds: tuple[float, float] = (1e-3, 50.0)


@dataclass
class CurveFit:
    """A fitted curve with its quality. Residuals are volts (measured - model), per sample."""

    A: float
    b: float
    k: float
    d: float
    rms_v: float
    residuals: np.ndarray
    rel_stderr: dict
    n_samples: int
    nfev: int
    message: str = ""
    fixed_b: bool = False

    @property
    def params(self) -> tuple[float, float, float, float]:
        return self.A, self.b, self.k, self.d

    def summary(self) -> str:
        se = ", ".join(f"{k} {100 * v:.1f}%" for k, v in self.rel_stderr.items())
        return (f"A={self.A:.5g} b={self.b:.5g} k={self.k:.5g} d={self.d:.5g}  "
                f"rms {1000 * self.rms_v:.2f} mV over {self.n_samples} samples  (std err: {se})")


def _model(theta: np.ndarray, F: np.ndarray, lnF: np.ndarray, pos: np.ndarray,
           b_fixed: float | None) -> np.ndarray:
    if b_fixed is None:
        b, lnS, c, lnd = theta
    else:
        b, (lnS, c, lnd) = b_fixed, theta
    d = math.exp(lnd)
    x = np.zeros_like(F)
    x[pos] = np.exp(np.clip(d * (c + lnF[pos]), -700, 700))
    return b + math.exp(lnS) * (1.0 - np.exp(-x))


def fit_curve(forces, volts, b: float | None = None, config: FitConfig | None = None) -> CurveFit:
    """Fit (A, b, k, d) to samples of (force, voltage). ``b`` given: the zero-load voltage is
    fixed (e.g. tare-relative data), else it is fitted (then include zero-load samples)."""
    from scipy.optimize import least_squares

    cfg = config or FitConfig()
    F = np.asarray(forces, dtype=np.float64).ravel()
    V = np.asarray(volts, dtype=np.float64).ravel()
    if F.shape != V.shape or F.size == 0:
        raise FitError("force fit needs equal, non-empty arrays of loads and voltages")
    ok = np.isfinite(F) & np.isfinite(V) & (F >= 0) & (V < V_RAIL)
    F, V = F[ok], V[ok]
    levels = np.unique(F[F > 0])
    if len(levels) < cfg.min_levels:
        raise FitError(f"force fit needs at least {cfg.min_levels} distinct non-zero loads "
                       f"below saturation, got {len(levels)}")
    if b is None and not (F == 0).any():
        raise FitError("force fit without a tare needs zero-load samples")
    b0 = float(np.median(V[F == 0])) if b is None else float(b)
    top = max(float(V[F == levels[-1]].mean()), float(V.max()))
    if top - b0 < cfg.min_response_v:
        raise FitError(f"no response to the loads: the voltage rises {1000 * (top - b0):.1f} mV "
                       f"(< {1000 * cfg.min_response_v:.0f} mV) at the largest load; "
                       "was the load placed on the right region?")
    pos = F > 0
    F0 = float(np.exp(np.log(levels).mean()))
    lnF = np.zeros_like(F)
    lnF[pos] = np.log(F[pos] / F0)

    lo_S, hi_S = (math.log(x) for x in cfg.span_bounds)
    lo_d, hi_d = (math.log(x) for x in cfg.d_bounds)
    lo = [lo_S, -50.0, lo_d]
    hi = [hi_S, 50.0, hi_d]
    if b is None:
        lo, hi = [-1.0] + lo, [V_FULL_SCALE + 1.0] + hi

    def resid(theta):
        return _model(theta, F, lnF, pos, b) - V

    best = None
    span0 = max(top - b0, 1e-3)
    for d0 in (0.3, 0.7, 1.5):
        for s_mult in (1.1, 2.0, 5.0):
            S0 = min(max(span0 * s_mult, cfg.span_bounds[0] * 2), cfg.span_bounds[1] / 2)
            c0 = math.log(math.log(2.0)) / d0       # half the span at F0
            theta0 = [math.log(S0), c0, math.log(d0)]
            if b is None:
                theta0 = [b0] + theta0
            try:
                r = least_squares(resid, theta0, bounds=(lo, hi), method="trf",
                                  x_scale="jac", xtol=1e-12, ftol=1e-12, gtol=1e-12,
                                  max_nfev=2000)
            except ValueError:
                continue
            if best is None or r.cost < best.cost:
                best = r
    if best is None or not best.success or best.status <= 0 or not np.isfinite(best.x).all():
        raise FitError(f"force fit did not converge: {getattr(best, 'message', 'no start point')}")
    th = best.x
    at_bound = np.isclose(th, lo, atol=1e-6) | np.isclose(th, hi, atol=1e-6)
    names = (["b"] if b is None else []) + ["A-b", "k", "d"]
    if at_bound.any():
        which = ", ".join(n for n, a in zip(names, at_bound) if a)
        raise FitError(f"force fit ran into the parameter bounds ({which}): the loads do not "
                       "span the curve")
    res = best.fun
    n, p = res.size, th.size
    rms = float(np.sqrt(np.mean(res ** 2)))
    if rms > cfg.max_rms_v:
        raise FitError(f"force fit residual {1000 * rms:.1f} mV RMS exceeds "
                       f"{1000 * cfg.max_rms_v:.0f} mV: the data do not follow the curve")
    # Standard errors from the Jacobian (Gauss-Newton covariance); in this parameterisation the
    # std error of ln S, c (= ln k + const) and ln d is the relative error of S, k and d.
    J = best.jac
    s2 = float(res @ res) / max(n - p, 1)
    try:
        cov = np.linalg.pinv(J.T @ J) * s2
        se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    except np.linalg.LinAlgError:
        raise FitError("force fit is degenerate (singular Jacobian): add load levels") from None
    if b is None:
        bf, lnS, c, lnd = th
        se_b, se_S, se_c, se_d = se
    else:
        bf, (lnS, c, lnd) = float(b), th
        se_b, (se_S, se_c, se_d) = 0.0, se
    S, d = math.exp(lnS), math.exp(lnd)
    k = math.exp(c) / F0
    A = bf + S
    # b's error relative to the curve's span where b ~ 0 V (some blocks start at 0 V)
    rel = {"A": math.hypot(se_b, S * se_S) / abs(A), "b": se_b / max(abs(bf), S),
           "k": se_c, "d": se_d}
    worst = max(rel, key=rel.get)
    if not np.isfinite(list(rel.values())).all() or rel[worst] > cfg.max_rel_stderr:
        raise FitError(f"the loads do not identify the curve ({worst} uncertain by "
                       f"{100 * rel[worst]:.0f} %): use more load levels spanning the taxels' range")
    return CurveFit(A, bf, k, d, rms, res, rel, int(n), int(best.nfev), best.message,
                    b is not None)


# ---- recordings of known loads --------------------------------------------------------------
@dataclass
class LoadStep:
    """Frames recorded while ``load`` (N; 0 = unloaded) was applied to ``region``."""

    load: float
    raw: np.ndarray          # (N, 24, 48) raw counts
    region: str = ""


@dataclass
class ForceCalibrationResult:
    calibration: GloveCalibration
    fits: dict = field(default_factory=dict)     # block name or (row, col) -> CurveFit
    mode: str = "block"
    failed: dict = field(default_factory=dict)   # skipped (skip_failed): key -> reason

    def report(self) -> str:
        lines = [f"{len(self.fits)} {self.mode} fit(s):"]
        for key, f in self.fits.items():
            lines.append(f"  {key}: {f.summary()}")
        for key, why in self.failed.items():
            lines.append(f"  {key}: NOT FITTED, kept the base parameters: {why}")
        return "\n".join(lines)


def load_steps_file(path) -> list[LoadStep]:
    """Read a load recording (.npz): steps ``raw_<i>`` (N, 24, 48) / ``load_<i>`` / optional
    ``region_<i>`` (a file-wide ``region`` is the default), or one step as ``raw`` / ``load``."""
    from drivers.fileio import ZIP_FILE, file_format
    try:
        open(path, "rb").close()
    except OSError as e:
        raise CalibrationError(f"cannot read load recording {path}: {first_line(e)}") from None
    what = file_format(path)
    if what != ZIP_FILE:
        raise CalibrationError(f"{path} is {what or 'not a NumPy archive'}, not a load recording (.npz)")
    try:
        with np.load(path, allow_pickle=False) as z:
            keys = set(z.files)
            region = str(z["region"]) if "region" in keys else ""
            if "raw" in keys and "load" in keys:
                return [LoadStep(float(z["load"]), np.asarray(z["raw"]), region)]
            steps = []
            i = 0
            while f"raw_{i}" in keys and f"load_{i}" in keys:
                reg = str(z[f"region_{i}"]) if f"region_{i}" in keys else region
                steps.append(LoadStep(float(z[f"load_{i}"]), np.asarray(z[f"raw_{i}"]), reg))
                i += 1
    except (OSError, ValueError, KeyError, EOFError) as e:
        raise CalibrationError(f"cannot read load recording {path}: "
                               f"{first_line(e)}") from None
    if not steps:
        raise CalibrationError(f"{path}: not a load recording (needs arrays 'raw' and 'load')")
    return steps


def save_steps_file(path, steps: list[LoadStep]) -> None:
    """Write load steps as one .npz (``raw_<i>``, ``load_<i>``, ``region_<i>``), atomically."""
    arrays = {}
    for i, s in enumerate(steps):
        arrays[f"raw_{i}"] = np.asarray(s.raw, dtype=np.uint16)
        arrays[f"load_{i}"] = np.array(float(s.load))
        arrays[f"region_{i}"] = np.array(s.region or "")
    atomic_write(path, lambda f: np.savez_compressed(f, **arrays))


def fit_calibration(steps: list[LoadStep], base: GloveCalibration, region: str | None = None,
                    mode: str = "block", layout: GloveLayout | None = None,
                    config: FitConfig | None = None,
                    skip_failed: bool = False) -> ForceCalibrationResult:
    """Fit force curves from load steps and return a complete calibration.

    The zero-load step(s) (load 0) give the tare and mask (``calib.tare.compute_tare``); each
    fit is tare-relative (b fixed at the block's b for ``mode='block'``, at the taxel's rest
    voltage for ``mode='taxel'``), matching how ``GloveCalibration.voltage`` applies the tare.
    Loaded taxels: those of the step's region (or ``region``). Block mode replaces the
    parameters of every block with loaded taxels; taxel mode sets per-taxel parameters.
    ``skip_failed``: a block/taxel whose fit is refused keeps its base parameters (listed in
    ``failed`` and ``meta.force_fit.failed``) instead of failing the whole calibration.
    Steps may come from several regions (each step names its own).
    """
    layout = layout or default_layout()
    if mode not in ("block", "taxel"):
        raise ValueError(f"fit mode must be 'block' or 'taxel', not {mode!r}")
    if not steps:
        raise FitError("no load recordings")
    rest = [s for s in steps if s.load == 0]
    loaded = [s for s in steps if s.load > 0]
    if any(s.load < 0 or not np.isfinite(s.load) for s in steps):
        raise FitError("loads must be finite and >= 0")
    if not rest:
        raise FitError("force calibration needs a zero-load recording (load 0) for the tare")
    if not loaded:
        raise FitError("no load: every recording has load 0")
    tare = compute_tare(np.concatenate([np.asarray(s.raw) for s in rest]), layout, calib=base)
    calib = tare.apply(base)
    if region:
        clash = sorted({s.region for s in loaded if s.region and s.region != region})
        if clash:
            raise FitError(f"the recording was made on {', '.join(clash)}, not on {region}")
    names = {s.region or region for s in loaded}
    if None in names or "" in names:
        raise FitError("which region was loaded? give --region NAME")
    taxels_by_region = {}
    for name in names:
        if name not in layout.region_names:
            raise FitError(f"unknown region {name!r}; regions: {', '.join(layout.region_names)}")
        taxels_by_region[name] = layout.region_taxels(name)

    v_rest = raw_to_voltage(np.rint(calib.tare))          # (24, 48) tare voltage
    cells = layout.cells
    # Per loaded taxel: (force, delta V) samples, one per load step (mean over its frames, which
    # averages the ADC noise; the fit weights every step equally).
    samples: dict[tuple[int, int], list[tuple[float, float]]] = {}
    for s in loaded:
        raw = np.asarray(s.raw)
        if raw.ndim != 3 or raw.shape[0] == 0:
            raise FitError(f"load {s.load}: no frames")
        v = raw_to_voltage(raw)
        valid = v < V_RAIL
        for t in taxels_by_region[s.region or region]:
            r, c = (int(x) for x in cells[t])
            if calib.mask[r, c]:
                continue
            ok = valid[:, r, c]
            if ok.mean() < 0.5:         # saturated at this load: censored
                continue
            samples.setdefault((r, c), []).append((s.load, float(v[ok, r, c].mean() - v_rest[r, c])))
    if not samples:
        raise FitError("no usable taxel under the load (all masked or saturated)")

    fits: dict = {}
    failed: dict = {}
    if mode == "block":
        bidx = calib.block_index()
        groups: dict[int, list] = {}
        for (r, c), smp in samples.items():
            groups.setdefault(int(bidx[r, c]), []).extend(smp)
        blocks = list(calib.blocks)
        for i, smp in sorted(groups.items()):
            blk = blocks[i]
            F, dV = np.array(smp).T
            try:
                fit = fit_curve(F, dV + blk.b, b=blk.b, config=config)
            except FitError as e:
                if not skip_failed:
                    raise FitError(f"block {blk.name}: {e}") from None
                failed[blk.name] = str(e)
                continue
            blocks[i] = Block(blk.name, blk.rows, blk.cols, fit.A, fit.b, fit.k, fit.d)
            fits[blk.name] = fit
        calib.blocks = blocks
    else:
        tp = (np.full((4,) + calib.tare.shape, np.nan) if calib.taxel_params is None
              else calib.taxel_params.copy())
        for (r, c), smp in sorted(samples.items()):
            F, dV = np.array(smp).T
            try:
                fit = fit_curve(F, dV + v_rest[r, c], b=float(v_rest[r, c]), config=config)
            except FitError as e:
                if not skip_failed:
                    raise FitError(f"taxel ({r}, {c}): {e}") from None
                failed[(r, c)] = str(e)
                continue
            tp[:, r, c] = fit.params
            fits[(r, c)] = fit
        calib.taxel_params = tp
    if not fits:
        first = next(iter(failed.items()))
        raise FitError(f"no curve could be fitted ({first[0]}: {first[1]})")
    meta = dict(calib.meta)
    meta["force_fit"] = {
        "mode": mode, "regions": sorted(names), "loads": sorted({s.load for s in loaded}),
        "fits": {str(k): {"A": f.A, "b": f.b, "k": f.k, "d": f.d, "rms_mV": 1000 * f.rms_v,
                          "rel_stderr": f.rel_stderr, "samples": f.n_samples}
                 for k, f in fits.items()},
        "failed": {str(k): msg for k, msg in failed.items()}}
    # a fresh object validates the new blocks / per-taxel parameters
    calib = GloveCalibration(calib.blocks, calib.tare, calib.mask, calib.source, meta,
                             calib.taxel_params, calib.drift)
    return ForceCalibrationResult(calib, fits, mode, failed)


def simulate_load_voltage(F, A, b, k, d) -> np.ndarray:
    """The curve's voltage for loads F (the forward model the fit inverts)."""
    return force_to_voltage(F, A, b, k, d)
