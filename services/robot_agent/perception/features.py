"""Feature mapping (the reference paper's Algorithm 1): grayscale -> FAST keypoints -> ORB
descriptors -> world coordinates -> a map of merged feature points.

Where a keypoint is in the world: a single camera gives a ray, not a point. We assume the
keypoint lies on the floor (z = 0) and intersect its ray with the floor using the camera
geometry of shared.robot_model, in the *robot* frame (pose (0, 0, 0)). That gives the
paper's relative position (dx, dy) from kinematics alone, i.e. a range/bearing measurement
the estimator may use without circularity; the world position is then exactly Algorithm 1:
x = x_k + dx cos(theta) - dy sin(theta), y = y_k + dx sin(theta) + dy cos(theta).
The assumption holds for floor texture, rug and tile corners and the bases of walls and
furniture; corners higher up project too far. Those are rejected by the range limit and by
the merge step: a point on a wall 0.5 m high projects to different floor points from
different distances, so it never gathers ``confirm_sightings`` consistent sightings.

Merging: an observation joins the nearest map point within ``merge_radius_m`` whose
descriptor is within ``merge_hamming`` bits; it updates a running mean of the position and
keeps the first descriptor. A point is announced ("New feature detected at (x, y)") when
it is confirmed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from shared.codec import check
from shared.robot_model import Intrinsics, camera_in_base


@dataclass(frozen=True)
class FeatureConfig:
    fast_threshold: int = 20  # FAST intensity threshold (8-bit); 20 finds 50-200 on sim textures
    max_keypoints: int = 150  # strongest kept per frame: bounds ORB and map cost
    max_range_m: float = 3.0  # floor points farther than this are too sensitive to head pitch
    min_range_m: float = 0.2  # nearer than the feet is the robot itself
    merge_radius_m: float = 0.12  # position gate for "same point" (projection error at ~2 m)
    merge_hamming: int = 48  # descriptor gate, bits out of 256 (ORB; same point from new views)
    confirm_sightings: int = 2  # sightings before a point is announced and used as landmark
    max_points: int = 3000  # map size cap; the least seen unconfirmed points go first

    def __post_init__(self) -> None:
        check(self.fast_threshold >= 1, "fast_threshold", "must be >= 1")
        check(self.max_keypoints >= 1, "max_keypoints", "must be >= 1")
        check(0 <= self.min_range_m < self.max_range_m, "max_range_m", "must exceed min_range_m")
        check(0 <= self.merge_hamming <= 256, "merge_hamming", "must be within 0..256")


class FeatureExtractor:
    def __init__(self, cfg: FeatureConfig | None = None):
        self.cfg = cfg or FeatureConfig()
        self._fast = cv2.FastFeatureDetector_create(self.cfg.fast_threshold, True)
        self._orb = cv2.ORB_create(nfeatures=self.cfg.max_keypoints, edgeThreshold=15, patchSize=15)

    def extract(self, rgb_or_gray: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(uv (N, 2) float32, descriptors (N, 32) uint8) of the strongest FAST corners."""
        gray = rgb_or_gray if rgb_or_gray.ndim == 2 else cv2.cvtColor(rgb_or_gray, cv2.COLOR_RGB2GRAY)
        kps = self._fast.detect(gray, None)
        kps = sorted(kps, key=lambda k: -k.response)[: self.cfg.max_keypoints]
        kps, desc = self._orb.compute(gray, kps)
        if desc is None or not kps:
            return np.zeros((0, 2), np.float32), np.zeros((0, 32), np.uint8)
        return np.array([k.pt for k in kps], np.float32), desc


def pixels_to_robot_floor(uv: np.ndarray, head_yaw: float, head_pitch: float, intr: Intrinsics
                          ) -> tuple[np.ndarray, np.ndarray]:
    """Robot-frame floor points (N, 2) of pixels (N, 2) and a mask of those below the horizon.
    Vectorised form of shared.robot_model.pixel_to_floor at pose (0, 0, 0)."""
    r_bc, t_bc = camera_in_base(head_yaw, head_pitch)
    uv = np.asarray(uv, float).reshape(-1, 2)
    d_c = np.stack([(uv[:, 0] - intr.cx) / intr.fx, (uv[:, 1] - intr.cy) / intr.fy,
                    np.ones(len(uv))], axis=1)
    d_b = d_c @ r_bc.T
    ok = d_b[:, 2] < -1e-6
    s = np.where(ok, -t_bc[2] / np.where(ok, d_b[:, 2], -1.0), 0.0)
    return t_bc[None, :2] + s[:, None] * d_b[:, :2], ok


@dataclass
class MapPoint:
    id: int
    xy: np.ndarray
    descriptor: np.ndarray
    sightings: int = 1
    last_t_s: float = 0.0


@dataclass(frozen=True)
class FeatureObservation:
    """One keypoint of this frame matched to (or creating) a map point."""

    point_id: int
    range_m: float  # robot frame, from the camera geometry only
    bearing_rad: float
    descriptor: np.ndarray = field(repr=False)
    confirmed: bool = False


class FeatureMap:
    def __init__(self, cfg: FeatureConfig | None = None):
        self.cfg = cfg or FeatureConfig()
        self.points: dict[int, MapPoint] = {}
        self._next = 1
        self.console: list[str] = []  # "New feature detected at (x, y)" lines of the last update

    def update(self, t_s: float, uv: np.ndarray, desc: np.ndarray, pose_xyt, head_yaw: float,
               head_pitch: float, intr: Intrinsics) -> list[FeatureObservation]:
        cfg = self.cfg
        self.console = []
        rel, ok = pixels_to_robot_floor(uv, head_yaw, head_pitch, intr)
        rng = np.hypot(rel[:, 0], rel[:, 1])
        ok &= (rng >= cfg.min_range_m) & (rng <= cfg.max_range_m)
        x, y, th = (float(v) for v in pose_xyt)
        c, s = math.cos(th), math.sin(th)
        world = np.stack([x + rel[:, 0] * c - rel[:, 1] * s, y + rel[:, 0] * s + rel[:, 1] * c], 1)
        sel = np.nonzero(ok)[0]
        match = self._match(world[sel], desc[sel], (x, y))
        out: list[FeatureObservation] = []
        for k, pid in zip(sel, match, strict=True):
            if pid < 0:
                pid = self._next
                self._next += 1
                self.points[pid] = MapPoint(pid, world[k].copy(), desc[k].copy(), 1, t_s)
            else:
                p = self.points[pid]
                p.sightings += 1
                p.xy += (world[k] - p.xy) / p.sightings
                p.last_t_s = t_s
                if p.sightings == cfg.confirm_sightings:
                    self.console.append(f"New feature detected at ({p.xy[0]:.2f}, {p.xy[1]:.2f})")
            p = self.points[int(pid)]
            out.append(FeatureObservation(int(pid), float(rng[k]), float(math.atan2(rel[k, 1], rel[k, 0])),
                                          desc[k], p.sightings >= cfg.confirm_sightings))
        self._prune()
        return out

    def _match(self, world: np.ndarray, desc: np.ndarray, robot_xy) -> np.ndarray:
        """Map point id per observation (-1: new), vectorised: position gate, then the smallest
        Hamming distance under the descriptor gate, each map point used at most once."""
        cfg = self.cfg
        out = np.full(len(world), -1, np.int64)
        if not self.points or not len(world):
            return out
        ids = np.fromiter(self.points, np.int64, len(self.points))
        pos = np.array([self.points[i].xy for i in ids])
        near_robot = np.hypot(*(pos - np.asarray(robot_xy)).T) <= cfg.max_range_m + cfg.merge_radius_m
        ids, pos = ids[near_robot], pos[near_robot]
        if not len(ids):
            return out
        d2 = ((world[:, None, :] - pos[None, :, :]) ** 2).sum(-1)
        oi, mi = np.nonzero(d2 <= cfg.merge_radius_m ** 2)
        if not len(oi):
            return out
        dsc = np.array([self.points[i].descriptor for i in ids[mi]])
        ham = np.unpackbits(dsc ^ desc[oi], axis=1).sum(1)
        keep = ham <= cfg.merge_hamming
        oi, mi, ham = oi[keep], mi[keep], ham[keep]
        used: set[int] = set()
        for j in np.argsort(ham, kind="stable"):
            if out[oi[j]] < 0 and mi[j] not in used:
                out[oi[j]] = ids[mi[j]]
                used.add(int(mi[j]))
        return out

    def _prune(self) -> None:
        extra = len(self.points) - self.cfg.max_points
        if extra > 0:
            weak = sorted(self.points.values(), key=lambda p: (p.sightings, p.last_t_s))[:extra]
            for p in weak:
                del self.points[p.id]

    def confirmed(self) -> list[MapPoint]:
        return [p for p in self.points.values() if p.sightings >= self.cfg.confirm_sightings]
