"""NAO v6 geometry and the head camera's projection model, shared by the sim (which builds
the body and renders from it) and the agent (which projects pixels to the floor with it).

Only kinematic knowledge a real NAO has lives here: link offsets, joint limits, camera
intrinsics. Frames: robot base on the floor under the torso, x forward, y left, z up.
Camera optical frame (OpenCV): x right, y down, z forward; pixel (u, v) with v=0 at the top.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np


@dataclass(frozen=True)
class NaoGeometry:
    height_m: float = 0.574  # NAO v6 standing height
    mass_kg: float = 5.4
    body_radius_m: float = 0.16  # collision cylinder around the body (shoulders are ~0.31 m wide)
    torso_height_m: float = 0.333  # torso centre above the floor when standing
    head_pivot_height_m: float = 0.459  # HeadYaw/HeadPitch axes above the floor
    camera_offset_m: tuple[float, float, float] = (
        0.0539,
        0.0,
        0.0679,
    )  # CameraTop in the head frame
    camera_fovx_deg: float = 60.9  # CameraTop horizontal field of view
    head_yaw_limit_rad: float = math.radians(119.5)
    head_pitch_min_rad: float = math.radians(-38.5)  # looking up
    head_pitch_max_rad: float = math.radians(29.5)  # looking down (positive pitch looks down)
    sonar_height_m: float = 0.30
    sonar_forward_m: float = 0.05
    sonar_yaw_deg: float = 25.0  # Sonar/Left at +25 deg, Sonar/Right at -25 deg
    sonar_cone_deg: float = 60.0
    sonar_min_range_m: float = 0.25
    sonar_max_range_m: float = 2.55

    def fovy_deg(self, width: int, height: int) -> float:
        """Vertical FOV for an image of this aspect with the NAO's horizontal FOV (4:3 → 47.6°)."""
        fx = (width / 2) / math.tan(math.radians(self.camera_fovx_deg) / 2)
        return math.degrees(2 * math.atan((height / 2) / fx))


NAO = NaoGeometry()


def head_rotation(head_yaw: float, head_pitch: float) -> np.ndarray:
    """Rotation base ← head: yaw about z, then pitch about the head's y (positive looks down)."""
    cy, sy = math.cos(head_yaw), math.sin(head_yaw)
    cp, sp = math.cos(head_pitch), math.sin(head_pitch)
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    return rz @ ry


# optical (x right, y down, z forward) → head (x forward, y left, z up)
R_HEAD_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def camera_in_base(
    head_yaw: float, head_pitch: float, geom: NaoGeometry = NAO
) -> tuple[np.ndarray, np.ndarray]:
    """(R, t): the optical frame's rotation and origin in the robot base frame (read-only
    arrays: one camera frame asks for the same head angles a dozen times, the result is
    cached). The key keeps the sign of a zero angle, which a product's zeros inherit."""
    yaw, pitch = float(head_yaw), float(head_pitch)
    return _camera_in_base(yaw, math.copysign(1.0, yaw), pitch, math.copysign(1.0, pitch), geom)


@lru_cache(maxsize=64)
def _camera_in_base(
    head_yaw: float, _ys: float, head_pitch: float, _ps: float, geom: NaoGeometry
) -> tuple[np.ndarray, np.ndarray]:
    r_head = head_rotation(head_yaw, head_pitch)
    t = np.array([0.0, 0.0, geom.head_pivot_height_m]) + r_head @ np.asarray(geom.camera_offset_m)
    r = r_head @ R_HEAD_OPTICAL
    r.flags.writeable = False
    t.flags.writeable = False
    return r, t


@dataclass(frozen=True)
class Intrinsics:
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def from_fovy(cls, width: int, height: int, fovy_deg: float) -> Intrinsics:
        f = (height / 2) / math.tan(math.radians(fovy_deg) / 2)
        return cls(width, height, f, f, width / 2, height / 2)


def base_to_world(x: float, y: float, theta: float) -> tuple[np.ndarray, np.ndarray]:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]), np.array([x, y, 0.0])


def project_world_point(
    p_world: np.ndarray,
    pose: tuple[float, float, float],
    head_yaw: float,
    head_pitch: float,
    intr: Intrinsics,
    geom: NaoGeometry = NAO,
) -> tuple[float, float, float]:
    """Pixel (u, v) and depth of a world point seen from a robot at ``pose`` (x, y, theta)."""
    r_wb, t_wb = base_to_world(*pose)
    r_bc, t_bc = camera_in_base(head_yaw, head_pitch, geom)
    r_wc, t_wc = r_wb @ r_bc, r_wb @ t_bc + t_wb
    pc = r_wc.T @ (np.asarray(p_world, dtype=float) - t_wc)
    return intr.fx * pc[0] / pc[2] + intr.cx, intr.fy * pc[1] / pc[2] + intr.cy, float(pc[2])


def pixel_ray_world(
    u: float,
    v: float,
    pose: tuple[float, float, float],
    head_yaw: float,
    head_pitch: float,
    intr: Intrinsics,
    geom: NaoGeometry = NAO,
) -> tuple[np.ndarray, np.ndarray]:
    """Origin and unit direction in the world frame of the ray through pixel (u, v)."""
    r_wb, t_wb = base_to_world(*pose)
    r_bc, t_bc = camera_in_base(head_yaw, head_pitch, geom)
    d_c = np.array([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, 1.0])
    d_w = r_wb @ r_bc @ d_c
    return r_wb @ t_bc + t_wb, d_w / np.linalg.norm(d_w)


def pixel_to_floor(
    u: float,
    v: float,
    pose: tuple[float, float, float],
    head_yaw: float,
    head_pitch: float,
    intr: Intrinsics,
    geom: NaoGeometry = NAO,
) -> np.ndarray | None:
    """World (x, y) where the ray through pixel (u, v) meets the floor z=0, or None above the horizon."""
    o, d = pixel_ray_world(u, v, pose, head_yaw, head_pitch, intr, geom)
    if d[2] >= -1e-6:
        return None
    s = -o[2] / d[2]
    return (o + s * d)[:2]
