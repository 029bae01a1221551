"""Drift-corrected glove forces on read, with random access (used by GloveStream.force).

The drift tracker (calib.drift.DriftTracker) is causal: the baseline at frame i depends on every
frame before it. Reading force(i) of a 30-minute session must not re-run the whole recording each
time, so the tracker's state is checkpointed every ``every`` frames (a few kB each) the first
time the reader walks past, and a request restarts from the nearest checkpoint at or before it
(or continues from where the previous request stopped: chunked sequential reads cost one pass).
The result is identical to ``calib.drift.drift_corrected_force`` over the whole recording.

Times given to the tracker: seconds since the session's first glove frame (host clock).
"""
from __future__ import annotations

import numpy as np

from calib.drift import DriftTracker


class DriftedForce:
    """Drift-corrected force of one session's glove stream, for one DriftConfig."""

    def __init__(self, stream, config, every: int = 256) -> None:
        self._g = stream
        self.config = config
        self._every = max(1, int(every))
        self._ckpt = {0: DriftTracker(stream.calibration, config=config)}   # state before frame i
        self._cursor: tuple[int, object] | None = None                      # (next frame, tracker)

    def force(self, idx: np.ndarray) -> np.ndarray:
        """Forces (k, 24, 48) float64 at ``idx``: sorted, unique, in range."""
        idx = np.asarray(idx, dtype=np.int64)
        out = np.empty((len(idx), 24, 48), dtype=np.float64)
        j, k = 0, len(idx)
        while j < k:
            pos, tr = self._start_for(int(idx[j]))
            e = j        # one walk covers the requested frames that lie close together
            while e + 1 < k and idx[e + 1] - idx[e] <= self._every:
                e += 1
            for i, f in self._walk(pos, tr, int(idx[e]) + 1, idx[j:e + 1]):
                out[j] = f
                j += 1
        return out

    def _start_for(self, target: int):
        c = (target // self._every) * self._every
        while c not in self._ckpt:     # checkpoints are built from frame 0 upwards
            c -= self._every
        cur = self._cursor
        if cur is not None and c <= cur[0] <= target:
            self._cursor = None        # continue the previous walk (the tracker is handed over)
            return cur
        return c, self._ckpt[c].clone()

    def _walk(self, pos: int, tr, stop: int, wanted: np.ndarray):
        """Feed frames pos..stop-1 to ``tr``; yield (i, force) for the ``wanted`` ones."""
        g = self._g
        t = g.t_host_ns
        t0 = int(t[0])
        want = set(int(x) for x in wanted)
        chunk = 256
        for start in range(pos, stop, chunk):
            end = min(stop, start + chunk)
            raws = g.raw(slice(start, end))
            for i in range(start, end):
                if i % self._every == 0 and i not in self._ckpt:
                    self._ckpt[i] = tr.clone()
                t_s = (int(t[i]) - t0) / 1e9
                raw = raws[i - start]
                if i in want:
                    yield i, tr.force(raw, t_s)
                else:
                    tr.update(raw, t_s)
        self._cursor = (stop, tr)
