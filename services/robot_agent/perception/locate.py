"""Floor-plane location of a detection with its uncertainty (Algorithm 2, steps 10-11).

The paper turns a relative offset (dx, dy) into world coordinates with the robot pose. Here
the offset comes from the camera geometry: the ray through the contact pixel, from the
camera pose given by the estimated robot pose and the head angles (shared.robot_model, the
same model the sim renders with), meets the floor z = 0. The point is then pushed by the
object's radius along the horizontal viewing direction (the contact pixel is the object's
front edge, its centre is behind it). Some objects' lowest visible pixel is not on the floor:
a flame's bright base sits on dark embers, a plate's rim is its thickness above the floor, so
their contact pixel is intersected with a plane at that height (Detection.contact_height_m).

Covariance: first-order propagation through the Jacobians of the whole chain, split in two
parts because they behave differently over successive frames (see the tracker):

- ``cov_frame``, errors that change from frame to frame: contact pixel noise (u, v), the head
  pitch and yaw the encoders do not report (gait pitch), and the body's roll (gait sway),
  which rotates the image about its centre (a pixel at (u - cx, v - cy) moves by
  roll x (-(v - cy), u - cx)). Numerical Jacobian with respect to (u, v, pitch, yaw): the
  floor intersection's range derivative grows like r^2 / h, so this part grows with range.
- ``cov_pose`` = J_pose P J_pose^T, the robot pose estimate's error. J_pose is analytic: the
  located point is a rigid transform of a point fixed in the robot frame, so
  d(x, y)/d(x_r, y_r) = I and d(x, y)/d(theta) = (-(y - y_r), x - x_r). This error is shared
  by every frame seen from (nearly) the same pose: averaging frames does not reduce it.

The total ``cov = cov_frame + cov_pose`` is what one frame's location is worth alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shared.robot_model import Intrinsics, pixel_ray_world

from .config import PerceptionConfig
from .hazards import Detection

_EPS = np.array([0.5, 0.5, 1e-3, 1e-3])  # numerical Jacobian steps: u, v px; pitch, yaw rad


@dataclass(frozen=True)
class Location:
    """A detection's object centre on the floor with its split covariance (world frame)."""

    xy: np.ndarray  # (2,) metres
    cov: np.ndarray  # (2, 2) m^2: cov_frame + cov_pose
    cov_frame: np.ndarray  # (2, 2): pixel, head-angle and roll noise (independent per frame)
    jac_pose: np.ndarray  # (2, 3): d xy / d (x, y, theta) of the robot pose
    pose_cov: np.ndarray  # (3, 3): the pose covariance it was located with

    @property
    def cov_pose(self) -> np.ndarray:
        return self.jac_pose @ self.pose_cov @ self.jac_pose.T

    @property
    def range_m(self) -> float:
        """Distance from the robot (the pose Jacobian's theta column is the offset, rotated)."""
        return float(np.hypot(*self.jac_pose[:, 2]))


def floor_point(
    u: float,
    v: float,
    pose_xyt,
    head_yaw: float,
    head_pitch: float,
    intr: Intrinsics,
    offset_m: float = 0.0,
    height_m: float = 0.0,
) -> np.ndarray | None:
    """World (x, y) where the ray through pixel (u, v) meets the plane z = ``height_m`` (the
    floor by default), pushed ``offset_m`` away from the camera; None above that plane's horizon."""
    x, y, th = (float(a) for a in pose_xyt)
    o, d = pixel_ray_world(u, v, (x, y, th), head_yaw, head_pitch, intr)
    if d[2] >= -1e-6 or o[2] <= height_m:
        return None
    p = (o + (height_m - o[2]) / d[2] * d)[:2]
    if offset_m:
        d = p - np.asarray(pose_xyt[:2], dtype=float)
        n = float(np.hypot(*d))
        if n > 1e-9:
            p = p + offset_m * d / n
    return p


def locate_full(
    det: Detection,
    pose_xyt,
    head_yaw: float,
    head_pitch: float,
    intr: Intrinsics,
    pose_cov3x3: np.ndarray | None = None,
    cfg: PerceptionConfig | None = None,
) -> Location | None:
    """The :class:`Location` of a detection's object centre on the floor, or None when the
    contact pixel is above the horizon or farther than ``cfg.max_locate_range_m``, or when the
    blob is cut by the image's bottom border (its contact with the floor is not in view;
    plates are located by their ellipse centre and are never accepted cut, see HazardDetector)."""
    cfg = cfg or PerceptionConfig()
    pose = np.asarray(pose_xyt, dtype=float)
    if det.bbox[1] + det.bbox[3] >= intr.height - 1 and det.kind != "plate":
        return None  # cut by the bottom border: where it touches the floor is out of view
    u, v = det.contact_px
    off, hgt = det.centre_offset_m, det.contact_height_m
    xy = floor_point(u, v, pose, head_yaw, head_pitch, intr, off, hgt)
    if xy is None or math.dist(xy, pose[:2]) > cfg.max_locate_range_m:
        return None
    if not size_fits(det, math.dist(xy, pose[:2]), intr, cfg):
        return None
    # Frame-to-frame part: numerical Jacobian in (u, v, pitch, yaw).
    p0 = np.array([u, v, head_pitch, head_yaw])
    jac = np.zeros((2, 4))
    for i in range(4):
        p = p0.copy()
        p[i] += _EPS[i]
        q = floor_point(p[0], p[1], pose, p[3], p[2], intr, off, hgt)
        if q is None:  # the perturbation crossed the horizon: far too uncertain to map
            return None
        jac[:, i] = (q - xy) / _EPS[i]
    # Roll moves the pixel along the tangent of the circle about the image centre.
    j_roll = jac[:, :2] @ np.array([-(v - intr.cy), u - intr.cx])
    jac_n = np.column_stack([jac, j_roll])
    sig = np.array(
        [
            cfg.pixel_sigma_px,
            cfg.pixel_sigma_px,
            cfg.head_pitch_sigma_rad,
            cfg.head_yaw_sigma_rad,
            cfg.camera_roll_sigma_rad,
        ]
    )
    cov_frame = (jac_n * sig**2) @ jac_n.T
    # Pose part: analytic (rigid transform of a point fixed in the robot frame).
    dx, dy = xy[0] - pose[0], xy[1] - pose[1]
    jac_pose = np.array([[1.0, 0.0, -dy], [0.0, 1.0, dx]])
    pcov = np.zeros((3, 3)) if pose_cov3x3 is None else np.asarray(pose_cov3x3, dtype=float)
    pcov = 0.5 * (pcov + pcov.T)
    cov_frame = 0.5 * (cov_frame + cov_frame.T)
    cov = cov_frame + jac_pose @ pcov @ jac_pose.T
    return Location(xy, 0.5 * (cov + cov.T), cov_frame, jac_pose, pcov)


def size_fits(det: Detection, dist_m: float, intr: Intrinsics, cfg: PerceptionConfig) -> bool:
    """Whether a bottle's or plate's size on the floor, from its pixel size at the contact
    distance, is one a bottle or plate can have (other kinds: always). Lying bottles can be
    foreshortened along the view, so only their thickness and an upper length bound count."""
    if det.kind not in ("bottle", "plate") or det.rect_px == (0.0, 0.0):
        return True
    m_per_px = math.hypot(dist_m, cfg.size_camera_height_m) / intr.fx
    long_m, short_m = det.rect_px[0] * m_per_px, det.rect_px[1] * m_per_px
    if det.kind == "plate":
        if not cfg.plate_min_width_m <= long_m <= cfg.plate_max_width_m:
            return False
        # Not taller than a disc on the floor (with a low side) seen from here: see the config.
        h = cfg.size_camera_height_m
        disc = h / math.hypot(dist_m, h)
        max_aspect = disc + cfg.plate_max_side_height_m * dist_m / math.hypot(dist_m, h) / long_m
        return short_m / long_m <= max_aspect
    if not cfg.bottle_min_short_m <= short_m <= cfg.bottle_max_short_m:
        return False
    if long_m > cfg.bottle_max_long_m:
        return False
    return det.shape != "standing" or long_m >= cfg.bottle_min_long_m


def locate(
    det: Detection,
    pose_xyt,
    head_yaw: float,
    head_pitch: float,
    intr: Intrinsics,
    pose_cov3x3: np.ndarray | None = None,
    cfg: PerceptionConfig | None = None,
) -> tuple[np.ndarray, np.ndarray] | None:
    """(xy, 2x2 cov) of :func:`locate_full` (None in the same cases)."""
    loc = locate_full(det, pose_xyt, head_yaw, head_pitch, intr, pose_cov3x3, cfg)
    return None if loc is None else (loc.xy, loc.cov)
