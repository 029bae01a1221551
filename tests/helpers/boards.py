"""Synthetic images of calibration boards seen by a pinhole camera (extrinsics tests)."""
from __future__ import annotations

import cv2
import numpy as np

from calib.extrinsics import _FLIP

K = np.array([[900.0, 0, 640], [0, 900.0, 400], [0, 0, 1]])
"""Intrinsics (pixels) of the synthetic 1280 x 800 camera."""


def render_board(spec, rvec, tvec, ppm=4000.0, size=(1280, 800)):
    """Image of a flat board with pose (rvec, tvec) (board -> camera) seen through K: the
    board's image, slightly blurred (optics; also keeps the warp from aliasing), warped by the
    plane-induced homography H = K [r1 r2 t] S, S mapping board pixels to board metres (pixel
    centres)."""
    board = cv2.GaussianBlur(spec.render(ppm), (0, 0), 0.8)
    R, _ = cv2.Rodrigues(np.asarray(rvec, float))
    S = np.array([[1 / ppm, 0, 0.5 / ppm], [0, 1 / ppm, 0.5 / ppm], [0, 0, 1]])
    H = K @ np.column_stack([R[:, 0], R[:, 1], tvec]) @ S
    img = cv2.warpPerspective(board, H, size, flags=cv2.INTER_LINEAR, borderValue=128)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, tvec
    return img, _FLIP @ np.linalg.inv(T)
