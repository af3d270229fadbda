"""Image primitives that more than one service needs: the agent's perception and the
viewer's edge panel both draw Laplacian edges, and the floor/obstacle colour tests of the
agent index their lookup tables with the same coarse colour keys. Pure numpy/OpenCV.

``laplacian_edges``: Gaussian blur (suppresses pixel noise and fine texture) then the
absolute Laplacian, thresholded: 255 on edges, 0 elsewhere (the paper's edge images).

``colour_keys``: the coarse colour of each pixel, 4 bits per channel packed into 0..4095.
"""

from __future__ import annotations

import cv2
import numpy as np


def laplacian_edges(gray: np.ndarray, threshold: int = 30, blur_px: int = 5) -> np.ndarray:
    if gray.ndim == 3:
        gray = cv2.cvtColor(gray, cv2.COLOR_RGB2GRAY)
    g = cv2.GaussianBlur(gray, (blur_px, blur_px), 0) if blur_px > 1 else gray
    lap = cv2.convertScaleAbs(cv2.Laplacian(g, cv2.CV_16S, ksize=3))
    # lap >= threshold -> 255 (uint8 values: "> threshold - 1" is the same test)
    return cv2.threshold(lap, threshold - 1, 255, cv2.THRESH_BINARY)[1]


def colour_keys(rgb: np.ndarray) -> np.ndarray:
    """Coarse colour (4 bits per channel) of each pixel, 0..4095: the index of the floor's
    colour lookup table (uint16: 4x less to move than int32, and a strided view needs no
    copy)."""
    q = rgb >> 4
    return (q[..., 0].astype(np.uint16) << 8) | (q[..., 1].astype(np.uint16) << 4) | q[..., 2]
