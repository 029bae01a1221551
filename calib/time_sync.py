"""Glove <-> camera time offset (and linear clock drift) from tap or press events seen in both
streams.

The glove sees a press as total force; the camera as hand points reaching the table/object.
Both are turned into a soft *contact indicator* in [0, 1] (``force_activity``,
``proximity_signal``) - onsets and releases of contact happen at the same instant in both, so the
indicators align without the bias a raw force-vs-height correlation has (the hand approaches
before the force rises). The offset is the lag maximising their normalised cross-correlation on
a common uniform grid (default 1 kHz, parabolic peak refinement). With several events spread over
the recording, a per-event lag is fitted against time, giving the offset and drift (ppm).

Convention (``calib.files.TimeOffset``): offset_s is *added to glove timestamps* to put them on
the camera timeline: t_camera = t_glove + offset + drift * (t_glove - t_ref).
Times are seconds here (float64), nanoseconds in files.

Everything here takes arrays; reading them from a session file (and storing the result in it)
is ``sessions.calibrate.run_time_sync``'s job - calib never imports sessions.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from typing import Iterable

import numpy as np

from drivers.errors import CalibrationError

from .extrinsics import plane_extrinsics
from .files import Extrinsics


class SyncError(CalibrationError):
    """Streams from which no offset can be estimated (no event, no overlap)."""


@dataclass
class SyncResult:
    offset_s: float               # at t_ref_s (glove clock)
    drift_ppm: float
    t_ref_s: float
    peak: float                   # normalised correlation at the best lag (1 = identical shapes)
    events: list = field(default_factory=list)   # [(t_glove_s, lag_s, peak)] per event
    n_glove_events: int = 0
    t_ref_ns: int = 0             # host time (ns) of t_ref_s = 0 where known (sessions)

    @property
    def score(self) -> float:
        return self.peak

    @property
    def n_events(self) -> int:
        return self.n_glove_events

    @property
    def offset_ns(self) -> int:
        return int(round(self.offset_s * 1e9))

    def at(self, t_glove_s) -> np.ndarray:
        """Offset (s) at glove times."""
        return self.offset_s + self.drift_ppm * 1e-6 * (np.asarray(t_glove_s) - self.t_ref_s)


def force_activity(total_force: np.ndarray, threshold: float | None = None) -> np.ndarray:
    """Soft contact indicator from total force: clip(F / threshold, 0, 1); ``threshold``
    defaults to 10 % of the 99th-percentile force above the resting (median) level."""
    f = np.asarray(total_force, dtype=np.float64)
    f = f - np.median(f)        # the hand rests most of the time: the median is the zero
    if threshold is None:
        threshold = 0.1 * np.percentile(f, 99)
    if not threshold > 0:
        raise SyncError("no press in the glove stream (total force never rises)")
    return np.clip(f / threshold, 0.0, 1.0)


def proximity_signal(distance_m: np.ndarray, contact_m: float = 0.005) -> np.ndarray:
    """Soft contact indicator from the hand's distance to the touched surface (m):
    1 at contact, 0 beyond ``contact_m``; NaN (hand not seen) -> 0."""
    d = np.nan_to_num(np.asarray(distance_m, dtype=np.float64), nan=np.inf)
    return np.clip(1.0 - np.maximum(d, 0.0) / contact_m, 0.0, 1.0)


def hand_height_above_table(points_world: Iterable[np.ndarray], roi_xy: tuple | None = None,
                            table_band_m: float = 0.003, max_height_m: float = 0.25,
                            percentile: float = 2.0, min_points: int = 20) -> np.ndarray:
    """Per frame, the height (m) of the lowest hand points above the table (world z = 0): the
    ``percentile`` of the heights of points between ``table_band_m`` (above the table's own
    noise) and ``max_height_m``, within the optional ROI (xmin, xmax, ymin, ymax). Frames with
    fewer than ``min_points`` such points give NaN. A fingertip tapping the table reaches ~0.
    ``points_world`` may be any iterable (a generator reading frames from a file): each cloud is
    reduced to its height as it comes, so memory does not grow with the number of frames."""
    return np.fromiter((frame_height_above_table(p, roi_xy, table_band_m, max_height_m,
                                                 percentile, min_points) for p in points_world),
                       dtype=np.float64)


def frame_height_above_table(p: np.ndarray, roi_xy: tuple | None = None,
                             table_band_m: float = 0.003, max_height_m: float = 0.25,
                             percentile: float = 2.0, min_points: int = 20) -> float:
    """``hand_height_above_table`` of one cloud (world frame, m): a height or NaN."""
    p = np.asarray(p, dtype=np.float64).reshape(-1, 3)
    sel = (p[:, 2] > table_band_m) & (p[:, 2] < max_height_m)
    if roi_xy is not None:
        x0, x1, y0, y1 = roi_xy
        sel &= (p[:, 0] >= x0) & (p[:, 0] <= x1) & (p[:, 1] >= y0) & (p[:, 1] <= y1)
    if sel.sum() >= min_points:
        return float(np.percentile(p[sel, 2], percentile) - table_band_m)
    return float("nan")


def _uniform(t: np.ndarray, x: np.ndarray, t0: float, n: int, dt: float) -> np.ndarray:
    order = np.argsort(t)
    return np.interp(t0 + dt * np.arange(n), t[order], x[order], left=np.nan, right=np.nan)


def _xcorr_lag(a: np.ndarray, b: np.ndarray, dt: float, max_lag_s: float) -> tuple[float, float]:
    """Lag (s) maximising corr(a(t - lag), b(t)) for uniformly sampled a, b (NaN = no data)."""
    va, vb = np.isfinite(a), np.isfinite(b)
    a = np.where(va, a, 0.0)
    b = np.where(vb, b, 0.0)
    n = len(a)
    m = int(np.ceil(max_lag_s / dt))
    size = 1 << int(np.ceil(np.log2(2 * n + 1)))
    fa, fb = np.fft.rfft(a, size), np.fft.rfft(b, size)
    fva, fvb = np.fft.rfft(va.astype(float), size), np.fft.rfft(vb.astype(float), size)
    # c[L] = sum_t a[t - L] b[t]  (L > 0: a delayed)
    def xc(x, y):
        r = np.fft.irfft(np.conj(x) * y, size)
        return np.concatenate([r[-m:], r[:m + 1]])
    sab = xc(fa, fb)
    sa, sb = xc(fa, fvb), xc(fva, fb)
    saa, sbb = xc(np.fft.rfft(a * a, size), fvb), xc(fva, np.fft.rfft(b * b, size))
    cnt = np.rint(xc(fva, fvb))
    with np.errstate(invalid="ignore", divide="ignore"):
        cov = sab - sa * sb / cnt
        var_a = saa - sa * sa / cnt
        var_b = sbb - sb * sb / cnt
        r = cov / np.sqrt(var_a * var_b)
    r = np.where((cnt > 0.25 * n) & np.isfinite(r), r, -np.inf)
    i = int(np.argmax(r))
    if not np.isfinite(r[i]):
        raise SyncError("the glove and camera streams do not overlap in time")
    # A contact indicator seen wider in one stream (the camera's proximity band is crossed before
    # the touch and after the release) gives a flat-topped correlation; its top's centroid is
    # the symmetric (unbiased) lag where the argmax would wander over the plateau.
    top = r[i] - 0.02 * max(abs(r[i]), 1e-9)
    lo = i
    while lo > 0 and r[lo - 1] >= top:
        lo -= 1
    hi = i
    while hi < len(r) - 1 and r[hi + 1] >= top:
        hi += 1
    w = r[lo:hi + 1] - top + 1e-12
    centre = float((np.arange(lo, hi + 1) * w).sum() / w.sum())
    return (centre - m) * dt, float(r[i])


def estimate_offset(t_glove_s, glove_signal, t_cam_s, cam_signal, max_lag_s: float = 1.0,
                    rate_hz: float = 1000.0) -> tuple[float, float]:
    """Constant offset (s, added to glove times) and peak correlation between a glove signal
    and a camera signal of the same events (both e.g. contact indicators)."""
    tg = np.asarray(t_glove_s, dtype=np.float64)
    tc = np.asarray(t_cam_s, dtype=np.float64)
    g = np.asarray(glove_signal, dtype=np.float64)
    c = np.asarray(cam_signal, dtype=np.float64)
    if len(tg) < 4 or len(tc) < 4 or len(tg) != len(g) or len(tc) != len(c):
        raise SyncError("sync needs at least 4 samples in each stream, with one time per sample")
    if np.nanstd(g) == 0:
        raise SyncError("no press in the glove stream (its signal is constant)")
    if np.nanstd(c) == 0:
        raise SyncError("no press seen by the camera (its signal is constant)")
    dt = 1.0 / rate_hz
    # a lag beyond the streams' span leaves them no overlap: searching further only pads
    max_lag_s = min(float(max_lag_s), max(tg.max(), tc.max()) - min(tg.min(), tc.min()))
    t0 = min(tg.min(), tc.min()) - max_lag_s
    t1 = max(tg.max(), tc.max()) + max_lag_s
    n = int(np.ceil((t1 - t0) / dt)) + 1
    a = _uniform(tg, g, t0, n, dt)
    b = _uniform(tc, c, t0, n, dt)
    return _xcorr_lag(a, b, dt, max_lag_s)


def find_events(t_s: np.ndarray, activity: np.ndarray, level: float = 0.5,
                min_gap_s: float = 0.3, min_len_s: float = 0.05) -> list[tuple[float, float]]:
    """Intervals (start, end) s where ``activity`` is above ``level`` (gaps < min_gap merged,
    intervals shorter than ``min_len_s`` - noise spikes - dropped)."""
    t = np.asarray(t_s, dtype=np.float64)
    on = np.asarray(activity) > level
    edges = np.flatnonzero(np.diff(on.astype(np.int8)))
    starts = list(t[edges[on[edges + 1]] + 1]) if len(edges) else []
    ends = list(t[edges[~on[edges + 1]]]) if len(edges) else []
    if on[0]:
        starts.insert(0, t[0])
    if on[-1]:
        ends.append(t[-1])
    ev: list[tuple[float, float]] = []
    for s, e in zip(starts, ends):
        if ev and s - ev[-1][1] < min_gap_s:
            ev[-1] = (ev[-1][0], e)
        else:
            ev.append((s, e))
    return [(s, e) for s, e in ev if e - s >= min_len_s]


def estimate_sync(t_glove_s, glove_activity, t_cam_s, cam_activity, max_lag_s: float = 1.0,
                  rate_hz: float = 1000.0, window_s: float = 1.5,
                  min_span_s: float = 20.0) -> SyncResult:
    """Offset and drift from contact indicators of both streams.

    A global cross-correlation gives the offset; when the events span at least ``min_span_s``,
    each event (a window of +-``window_s`` around it) is re-correlated with the global lag as
    prior and a line lag(t) = offset + drift (t - t_ref) is fitted, kept only when the slope is
    resolved (> 3 standard errors from 3 or more events); otherwise drift is 0.
    t_ref is the first glove time.
    """
    tg = np.asarray(t_glove_s, dtype=np.float64)
    tc = np.asarray(t_cam_s, dtype=np.float64)
    g = np.asarray(glove_activity, dtype=np.float64)
    c = np.asarray(cam_activity, dtype=np.float64)
    lag0, peak0 = estimate_offset(tg, g, tc, c, max_lag_s, rate_hz)
    if peak0 < 0.3:
        raise SyncError(f"the glove and camera events do not match (best correlation "
                        f"{peak0:.2f} < 0.3): were the taps in view of the camera?")
    t_ref = float(tg.min())
    events = find_events(tg, g)
    per_event = []
    if events and events[-1][0] - events[0][0] >= min_span_s:
        for s, e in events:
            wg = (tg >= s - window_s) & (tg <= e + window_s)
            wc = (tc >= s + lag0 - window_s) & (tc <= e + lag0 + window_s)
            if wg.sum() < 4 or wc.sum() < 4 or np.std(c[wc]) == 0:
                continue
            try:
                lag, pk = estimate_offset(tg[wg], g[wg], tc[wc], c[wc],
                                          min(max_lag_s, window_s / 2), rate_hz)
            except SyncError:
                continue
            # Windowed lags search around 0 relative to the window shift; keep plausible ones.
            if pk > 0.5 and abs(lag - lag0) < window_s / 2:
                per_event.append((0.5 * (s + e), lag, pk))
    drift_ppm = 0.0
    offset = lag0
    if len(per_event) >= 3:
        te, le, _ = (np.array(x) for x in zip(*per_event))
        A = np.stack([np.ones_like(te), te - t_ref], axis=1)
        coef, *_ = np.linalg.lstsq(A, le, rcond=None)
        res = le - A @ coef
        s2 = float(res @ res) / max(len(le) - 2, 1)
        se_slope = np.sqrt(s2 * np.linalg.inv(A.T @ A)[1, 1])
        # Both streams carry host timestamps, so real drift is small: keep a slope only when it
        # is clearly resolved (per-event lags scatter by a good part of a frame period).
        if abs(coef[1]) > 3 * se_slope:
            offset, drift_ppm = float(coef[0]), float(coef[1] * 1e6)
    return SyncResult(float(offset), drift_ppm, t_ref, peak0,
                      [tuple(float(v) for v in x) for x in per_event], len(events))


# ---- both streams of a recording -----------------------------------------------------------------
def camera_contact(clouds_camera: Iterable[np.ndarray], extrinsics: Extrinsics | None = None,
                   contact_m: float = 0.005) -> tuple[np.ndarray, Extrinsics]:
    """Per camera frame, the proximity indicator (``proximity_signal``) of the hand to the
    table, from point clouds (camera frame, metres) taken to the world (table) frame with
    ``extrinsics`` (a ``calib.files.Extrinsics``; None: a table-plane fit of the first cloud).
    ``clouds_camera`` may be any iterable, read once: each cloud is reduced to one height as it
    comes (a long session's clouds are never all in memory). Returns (indicator, extrinsics
    used)."""
    it = iter(clouds_camera)
    first = next(it, None)
    if first is None:
        raise SyncError("the session has no camera frames")
    if extrinsics is None:
        extrinsics = plane_extrinsics(first, source="calibrate sync: table plane of frame 0")
    ext = extrinsics
    heights = hand_height_above_table(ext.to_world(p) for p in itertools.chain((first,), it))
    return proximity_signal(heights, contact_m), extrinsics


def sync_streams(t_glove_s, total_force, t_cam_s, clouds_camera: Iterable[np.ndarray],
                 extrinsics: Extrinsics | None = None, contact_m: float = 0.005, max_lag_s: float = 1.0) -> SyncResult:
    """Offset and drift of a recording from its arrays: glove times (s) and total force per
    glove frame, camera times (s, same clock and origin) and point clouds (camera frame, m), one
    per camera time: a list, or any iterable read once (``sessions.calibrate`` streams them from
    the file). ``extrinsics``: see ``camera_contact``. Reading them from a session file is
    ``sessions.calibrate``'s job."""
    if len(total_force) == 0:
        raise SyncError("the session has no glove frames")
    if len(t_cam_s) == 0 or (hasattr(clouds_camera, "__len__") and len(clouds_camera) == 0):
        raise SyncError("the session has no camera frames")
    glove_activity = force_activity(total_force)
    cam_activity, _ = camera_contact(clouds_camera, extrinsics, contact_m)
    if len(cam_activity) != len(t_cam_s):
        raise SyncError(f"{len(cam_activity)} camera clouds for {len(t_cam_s)} camera times")
    if np.nanmax(cam_activity) <= 0:
        raise SyncError("the camera never sees the hand touch the table (no point within "
                        f"{1000 * contact_m:.0f} mm of it): were the taps in view?")
    return estimate_sync(t_glove_s, glove_activity, t_cam_s, cam_activity, max_lag_s=max_lag_s)
