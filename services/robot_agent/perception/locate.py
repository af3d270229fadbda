"""Floor-plane location of a detection with its uncertainty (Algorithm 2, steps 10-11).

The paper turns a relative offset (dx, dy) into world coordinates with the robot pose. Here
the offset comes from the camera geometry: the ray through the contact pixel, from the
camera pose given by the estimated robot pose and the head angles (shared.robot_model, the
same model the sim renders with), meets the floor z = 0. The point is then pushed by the
object's radius along the horizontal viewing direction (the contact pixel is the object's
front edge, its centre is behind it). Some objects' lowest visible pixel is not on the floor:
a flame's bright base sits on dark embers, a plate's rim is its thickness above the floor, so
their contact pixel is intersected with a plane at that height (Detection.contact_height_m).

Covariance: first-order propagation of independent Gaussian noise on (u, v, head pitch,
head yaw) plus the 3x3 pose covariance, through a numerical Jacobian of the whole chain
(8 evaluations of the projection, a few tens of microseconds).
"""

from __future__ import annotations

import math

import numpy as np

from shared.robot_model import Intrinsics, pixel_ray_world

from .config import PerceptionConfig
from .hazards import Detection

_EPS = np.array([0.5, 0.5, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3])  # u, v px; pitch, yaw rad; x, y m; theta


def floor_point(u: float, v: float, pose_xyt, head_yaw: float, head_pitch: float,
                intr: Intrinsics, offset_m: float = 0.0, height_m: float = 0.0) -> np.ndarray | None:
    """World (x, y) where the ray through pixel (u, v) meets the plane z = ``height_m`` (the
    floor by default), pushed ``offset_m`` away from the camera; None above that plane's horizon."""
    o, d = pixel_ray_world(u, v, tuple(float(a) for a in pose_xyt), head_yaw, head_pitch, intr)
    if d[2] >= -1e-6 or o[2] <= height_m:
        return None
    p = (o + (height_m - o[2]) / d[2] * d)[:2]
    if offset_m:
        d = p - np.asarray(pose_xyt[:2], dtype=float)
        n = float(np.hypot(*d))
        if n > 1e-9:
            p = p + offset_m * d / n
    return p


def locate(det: Detection, pose_xyt, head_yaw: float, head_pitch: float, intr: Intrinsics,
           pose_cov3x3: np.ndarray | None = None, cfg: PerceptionConfig | None = None,
           ) -> tuple[np.ndarray, np.ndarray] | None:
    """(xy, 2x2 cov) of a detection's object centre on the floor, or None when the contact
    pixel is above the horizon or farther than ``cfg.max_locate_range_m``, or when the blob
    is cut by the image's bottom border (its contact with the floor is not in view; plates are
    located by their ellipse centre and are never accepted cut, see HazardDetector)."""
    cfg = cfg or PerceptionConfig()
    pose = np.asarray(pose_xyt, dtype=float)
    if det.bbox[1] + det.bbox[3] >= intr.height - 1 and det.kind != "plate":
        return None  # cut by the bottom border: where it touches the floor is out of view
    u, v = det.contact_px
    off, hgt = det.centre_offset_m, det.contact_height_m
    xy = floor_point(u, v, pose, head_yaw, head_pitch, intr, off, hgt)
    if xy is None or math.dist(xy, pose[:2]) > cfg.max_locate_range_m:
        return None
    p0 = np.array([u, v, head_pitch, head_yaw, *pose])
    jac = np.zeros((2, 7))
    for i in range(7):
        p = p0.copy()
        p[i] += _EPS[i]
        q = floor_point(p[0], p[1], p[4:7], p[3], p[2], intr, off, hgt)
        if q is None:  # the perturbation crossed the horizon: far too uncertain to map
            return None
        jac[:, i] = (q - xy) / _EPS[i]
    noise = np.zeros((7, 7))
    noise[0, 0] = noise[1, 1] = cfg.pixel_sigma_px ** 2
    noise[2, 2] = cfg.head_pitch_sigma_rad ** 2
    noise[3, 3] = cfg.head_yaw_sigma_rad ** 2
    if pose_cov3x3 is not None:
        noise[4:, 4:] = np.asarray(pose_cov3x3, dtype=float)
    cov = jac @ noise @ jac.T
    return xy, 0.5 * (cov + cov.T)
