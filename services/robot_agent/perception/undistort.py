"""The camera's calibration applied to each frame: radial undistortion back to the pinhole
model that the rest of perception assumes (floor projection, bearings).

The coefficients come from the robot's calibration file (the plan's start entry:
``camera_k1``, ``camera_k2``), as measured by a calibration, with its error: the agent
never learns the true lens. Model: a pinhole point at normalised radius r is imaged at
r (1 + k1 r^2 + k2 r^4); the principal point is the image centre, the focal length the one
of the frame's field of view.
"""

from __future__ import annotations

import math
from dataclasses import replace

import cv2
import numpy as np

from shared.messages import CameraFrame


def undistort_maps(
    width: int, height: int, fovy_deg: float, k1: float, k2: float
) -> tuple[np.ndarray, np.ndarray]:
    """cv2.remap maps: pinhole pixel (u, v) reads the distorted image at its distorted place."""
    f = (height / 2) / math.tan(math.radians(fovy_deg) / 2)
    cx, cy = (width - 1) / 2, (height - 1) / 2
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    xu, yu = (u - cx) / f, (v - cy) / f
    r2 = xu * xu + yu * yu
    s = 1.0 + k1 * r2 + k2 * r2 * r2
    return (xu * s * f + cx).astype(np.float32), (yu * s * f + cy).astype(np.float32)


class Undistorter:
    """Undistorts frames with fixed coefficients (maps cached per image size and FOV)."""

    def __init__(self, k1: float, k2: float = 0.0):
        self.k1, self.k2 = float(k1), float(k2)
        self._maps: dict[tuple[int, int, float], tuple[np.ndarray, np.ndarray]] = {}

    def image(self, img: np.ndarray, fovy_deg: float) -> np.ndarray:
        h, w = img.shape[:2]
        key = (w, h, round(float(fovy_deg), 6))
        maps = self._maps.get(key)
        if maps is None:
            maps = self._maps[key] = undistort_maps(w, h, fovy_deg, self.k1, self.k2)
        return cv2.remap(img, maps[0], maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)

    def frame(self, frame: CameraFrame) -> CameraFrame:
        return replace(frame, image=self.image(frame.image, frame.fovy_deg))
