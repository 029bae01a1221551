"""Region forces M_j from raw glove frames (calib/layout.py): M_j honours the calibration's
mask, a fully masked region reads 0, batched frames work."""
from __future__ import annotations

import numpy as np
import pytest

from calib.layout import frame_region_forces
from drivers.glove_convert import default_calibration
from drivers.glove_layout import N_REGIONS, REGION_NAMES, default_layout
from drivers.glove_spec import COLS, ROWS

LAYOUT = default_layout()


def test_region_forces_honour_the_mask():
    cal = default_calibration()
    F = np.zeros((ROWS, COLS))
    j = REGION_NAMES.index("index_finger3")
    cells = LAYOUT.cells[LAYOUT.region_taxels("index_finger3")]
    F[cells[:, 0], cells[:, 1]] = 2.0
    raw = cal.raw_from_force(F)
    M = frame_region_forces(cal, raw)
    assert M.shape == (N_REGIONS,) and M[j] == pytest.approx(2.0, rel=0.02)
    assert np.delete(M, j).max() < 0.01      # (ADC quantisation of the zero-force level)
    # a stuck taxel reading full scale would dominate the region mean unless masked
    raw2 = raw.copy()
    raw2[cells[0, 0], cells[0, 1]] = 4095
    assert frame_region_forces(cal, raw2)[j] > 2.5
    cal.mask = np.zeros((24, 48), bool)
    cal.mask[cells[0, 0], cells[0, 1]] = True
    assert frame_region_forces(cal, raw2)[j] == pytest.approx(2.0, rel=0.02)
    cal.mask[cells[:, 0], cells[:, 1]] = True          # whole region masked: 0, not NaN
    assert frame_region_forces(cal, raw2)[j] == 0.0
    # batched frames
    assert frame_region_forces(cal, np.stack([raw, raw2])).shape == (2, N_REGIONS)
