"""Region forces M_j from glove frames: the glove-side half of the layout (docs/glove-layout.md).

The glove's 2-D layout and region table are drivers.glove_layout; binding the taxels to a posed
hand mesh (taxel positions and region keypoints K_j in any frame, hand size) is hand-model
geometry and lives in recon.hand.taxels.
"""
from __future__ import annotations

import numpy as np

from drivers.glove_convert import GloveCalibration
from drivers.glove_layout import GloveLayout, default_layout


def region_forces(force: np.ndarray, mask: np.ndarray | None = None,
                  layout: GloveLayout | None = None) -> np.ndarray:
    """M_j: mean force of each region's live taxels from (..., ROWS, COLS) forces ->
    (..., N_REGIONS). Masked taxels (dead/stuck/noisy) do not count; a region with no live
    taxel gets 0. Units: those of ``force`` (the calibration's)."""
    layout = layout or default_layout()
    return layout.region_means(force, mask)


def frame_region_forces(calib: GloveCalibration, raw: np.ndarray,
                        layout: GloveLayout | None = None) -> np.ndarray:
    """M_j from raw glove frames (..., ROWS, COLS) through a calibration (tare, curves, mask)."""
    return region_forces(calib.force(raw), calib.mask, layout)
