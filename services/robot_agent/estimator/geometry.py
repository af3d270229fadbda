"""Planar geometry of the estimators: the odometry and range-bearing observation models' Jacobians
(angle wrapping and odometry composition are shared.geometry's, re-exported here).

Conventions (shared/messages.py): world x east, y north, yaw counter-clockwise from +x;
robot frame x forward, y left. An odometry increment (dx, dy, dtheta) is expressed in the
robot frame at the start of the step.
"""

from __future__ import annotations

import math

import numpy as np

from shared.geometry import compose_odometry, wrap, wrap_angle

__all__ = [
    "compose_odometry",
    "landmark_from_range_bearing",
    "odometry_jacobians",
    "range_bearing",
    "wrap",
    "wrap_angle",
]


def odometry_jacobians(th: float, dx: float, dy: float) -> tuple[np.ndarray, np.ndarray]:
    """(F, G): d(pose')/d(pose) and d(pose')/d(increment) of :func:`compose_odometry`."""
    c, s = math.cos(th), math.sin(th)
    F = np.array([[1.0, 0.0, -s * dx - c * dy], [0.0, 1.0, c * dx - s * dy], [0.0, 0.0, 1.0]])
    G = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return F, G


def range_bearing(pose: np.ndarray, lm_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Predicted (range, bearing) of a landmark and the Jacobians H_pose (2x3), H_lm (2x2)."""
    ddx, ddy = float(lm_xy[0] - pose[0]), float(lm_xy[1] - pose[1])
    q = max(ddx * ddx + ddy * ddy, 1e-12)
    r = math.sqrt(q)
    z = np.array([r, wrap(math.atan2(ddy, ddx) - float(pose[2]))])
    H_lm = np.array([[ddx / r, ddy / r], [-ddy / q, ddx / q]])
    H_pose = np.array([[-ddx / r, -ddy / r, 0.0], [ddy / q, -ddx / q, -1.0]])
    return z, H_pose, H_lm


def landmark_from_range_bearing(pose: np.ndarray, r: float, b: float):
    """World position of a range-bearing sighting and its Jacobians (d/d pose, d/d (r, b))."""
    a = float(pose[2]) + b
    c, s = math.cos(a), math.sin(a)
    xy = np.array([pose[0] + r * c, pose[1] + r * s])
    J_pose = np.array([[1.0, 0.0, -r * s], [0.0, 1.0, r * c]])
    J_z = np.array([[c, -r * s], [s, r * c]])
    return xy, J_pose, J_z
