"""Planar geometry every package needs, written once: angle wrapping, relative pose and
odometry composition, point-segment distance and polygon inside tests.

Conventions (shared/messages.py): world x east, y north, yaw counter-clockwise from +x;
robot frame x forward, y left. An odometry increment (dx, dy, dtheta) is expressed in the
robot frame at the start of the step.

Scalar and array forms are separate functions on purpose: the scalar ones are hot-path
Python floats (no numpy overhead), the array ones work on grids of cell centres. Each keeps
the exact formula its call sites had, so results are bit-identical to the copies it replaced.
"""

from __future__ import annotations

import math

import numpy as np

Vec2 = tuple[float, float]
Pose2 = tuple[float, float, float]


def wrap(a: float) -> float:
    """Angle wrapped into [-pi, pi): ``(a + pi) % 2pi - pi`` (not atan2(sin, cos), which
    differs in the last bits and at +-pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def wrap_angle(a):
    """Angle(s) wrapped into [-pi, pi), as numpy: the same formula as :func:`wrap`."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def relative_pose(a: Pose2, b: Pose2) -> Pose2:
    """The motion from pose ``a`` to pose ``b`` in ``a``'s frame (an odometry increment)."""
    c, s = math.cos(a[2]), math.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    return c * dx + s * dy, -s * dx + c * dy, wrap(b[2] - a[2])


def compose_odometry(x: float, y: float, th: float, dx: float, dy: float, dth: float):
    """Pose after applying a robot-frame increment; returns (x, y, theta) with theta wrapped
    (the inverse of :func:`relative_pose`)."""
    c, s = math.cos(th), math.sin(th)
    return x + c * dx - s * dy, y + s * dx + c * dy, wrap(th + dth)


def point_segment_distance(p: Vec2, a: Vec2, b: Vec2) -> float:
    """Distance from point ``p`` to the segment ``a``-``b`` (scalar)."""
    ax, ay = a
    bx, by = b
    px, py = p
    dx, dy = bx - ax, by - ay
    t = max(0.0, min(1.0, ((px - ax) * dx + (py - ay) * dy) / (dx * dx + dy * dy)))
    return math.hypot(px - ax - t * dx, py - ay - t * dy)


def box_corners(center, size_xy, yaw_rad: float) -> list[tuple[float, float]]:
    """The four corners of a box of ``size_xy`` at ``center`` turned by ``yaw_rad`` (the
    footprint of a piece of furniture), counter-clockwise from its front-left."""
    cx, cy = center
    hx, hy = size_xy[0] / 2, size_xy[1] / 2
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return [
        (cx + c * dx - s * dy, cy + s * dx + c * dy)
        for dx, dy in ((hx, hy), (-hx, hy), (-hx, -hy), (hx, -hy))
    ]


def segment_distance(xx: np.ndarray, yy: np.ndarray, a, b) -> np.ndarray:
    """Distance from each point (xx, yy) to the segment ``a``-``b`` (arrays)."""
    ax, ay = a
    bx, by = b
    dx, dy = bx - ax, by - ay
    t = np.clip(((xx - ax) * dx + (yy - ay) * dy) / (dx * dx + dy * dy), 0.0, 1.0)
    return np.hypot(xx - ax - t * dx, yy - ay - t * dy)


def inside_polygon(p: Vec2, poly: list[Vec2]) -> bool:
    """Whether point ``p`` is inside a simple polygon (even-odd rule, scalar)."""
    x, y = p
    inside = False
    for (x1, y1), (x2, y2) in zip(poly, poly[1:] + poly[:1], strict=True):
        if (y1 > y) != (y2 > y) and x < x1 + (y - y1) * (x2 - x1) / (y2 - y1):
            inside = not inside
    return inside


def polygon_mask(xx: np.ndarray, yy: np.ndarray, poly) -> np.ndarray:
    """Cells whose centre is inside a convex/simple polygon (even-odd rule, arrays)."""
    inside = np.zeros(xx.shape, bool)
    pts = list(poly)
    for (x1, y1), (x2, y2) in zip(pts, pts[1:] + pts[:1], strict=True):
        if y1 == y2:
            continue
        cross = ((y1 > yy) != (y2 > yy)) & (xx < x1 + (yy - y1) * (x2 - x1) / (y2 - y1))
        inside ^= cross
    return inside
