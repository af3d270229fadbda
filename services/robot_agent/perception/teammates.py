"""Teammates in view: the other robots' own pose estimates, projected into this robot's camera,
so that a teammate's coloured body is not reported as a hazard.

NAO bodies carry coloured plates (orange, blue, ...), and those colours are the hazard
detector's classes: orange is a flame's colour and blue a bottle's. In a 30-minute two-robot
run every false hazard but one was the other robot (an orange torso called fire, a blue one
called a bottle). Each agent publishes its pose estimate with its covariance; this module
keeps the latest one per teammate and answers, for a detection box, whether a teammate's body
explains it: the box overlaps the image of the teammate's body cylinder (radius inflated by
the pose's 2-sigma extent and by how far it can have walked since), or the detection's floor
position lies inside that inflated disc. Pure geometry: arrays and timestamps, no transport.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shared.codec import check
from shared.robot_model import NAO, Intrinsics, NaoGeometry, base_to_world, camera_in_base

Box = tuple[int, int, int, int]  # x, y, w, h in pixels


@dataclass(frozen=True)
class TeammateConfig:
    """How a teammate's body is masked out of the hazard detections."""

    margin_m: float = 0.05  # beyond the body radius: the elbows stand out a little
    sigma_k: float = 2.0  # the pose's position std, times this, widens the body disc
    max_speed_mps: float = 0.3  # a pose this old has moved at most this fast (NAO walks ~0.1)
    max_age_s: float = 2.0  # an older teammate pose says nothing about where it is now
    min_overlap: float = 0.3  # share of a detection box inside a teammate's image to drop it
    ring_points: int = 12  # points on the body cylinder's rims that are projected

    def __post_init__(self) -> None:
        for name in ("margin_m", "sigma_k", "max_speed_mps", "max_age_s", "min_overlap"):
            check(getattr(self, name) >= 0, name, "must be >= 0")
        check(self.min_overlap <= 1.0, "min_overlap", "must be <= 1")
        check(self.ring_points >= 4, "ring_points", "must be >= 4")


@dataclass(frozen=True)
class _Seen:
    t_s: float
    xy: tuple[float, float]
    std_m: float  # the larger axis of the position covariance, 1 sigma


class TeammateMask:
    def __init__(
        self, own_id: str, cfg: TeammateConfig | None = None, geom: NaoGeometry = NAO
    ) -> None:
        self.own_id = own_id
        self.cfg = cfg or TeammateConfig()
        self.geom = geom
        self._latest: dict[str, _Seen] = {}

    def update(self, robot_id: str, t_s: float, x_m: float, y_m: float, cov_xy) -> None:
        """A teammate's published pose estimate (its 2x2 position covariance)."""
        if robot_id == self.own_id:
            return
        prev = self._latest.get(robot_id)
        if prev is not None and prev.t_s > t_s:
            return  # samples on different keys can overtake each other
        a, b, _, d = (float(v) for v in np.ravel(cov_xy))
        # larger eigenvalue of [[a, b], [b, d]] in closed form (numpy's eigvalsh cost ~40 us,
        # at 20 Hz per teammate)
        big = 0.5 * (a + d) + math.sqrt(0.25 * (a - d) ** 2 + b * b)
        self._latest[robot_id] = _Seen(
            float(t_s), (float(x_m), float(y_m)), math.sqrt(max(big, 0.0))
        )

    def discs(self, t_s: float) -> dict[str, tuple[tuple[float, float], float]]:
        """Teammate id -> (centre, radius) of the floor disc its body can occupy at ``t_s``."""
        cfg, out = self.cfg, {}
        for rid, s in self._latest.items():
            age = t_s - s.t_s
            if age > cfg.max_age_s:
                continue
            r = (
                self.geom.body_radius_m
                + cfg.margin_m
                + cfg.sigma_k * s.std_m
                + cfg.max_speed_mps * max(age, 0.0)
            )
            out[rid] = (s.xy, r)
        return out

    def boxes(
        self,
        t_s: float,
        pose: tuple[float, float, float],
        head_yaw: float,
        head_pitch: float,
        intr: Intrinsics,
    ) -> dict[str, Box]:
        """Image box of each teammate's inflated body cylinder in view (clipped to the image)."""
        out: dict[str, Box] = {}
        discs = self.discs(t_s)
        if not discs:
            return out
        n = self.cfg.ring_points
        ang = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
        # Ring directions with math.cos/sin (not np.cos): the same floats as per point.
        ring = np.array([[math.cos(a), math.sin(a)] for a in ang])
        # The camera pose once per frame, every rim point in one product (project_world_point
        # per point, same arithmetic: this was most of an 8-robot agent's camera time).
        r_wb, t_wb = base_to_world(*pose)
        r_bc, t_bc = camera_in_base(head_yaw, head_pitch, self.geom)
        r_wc, t_wc = r_wb @ r_bc, r_wb @ t_bc + t_wb
        z = np.repeat([0.0, self.geom.height_m], n)
        for rid, ((cx, cy), r) in self._in_view(discs, r_wc, t_wc, intr).items():
            p = np.column_stack(
                [np.tile(cx + r * ring[:, 0], 2), np.tile(cy + r * ring[:, 1], 2), z]
            )
            pc = (p - t_wc) @ r_wc
            vis = pc[:, 2] > 0.05
            if vis.sum() < 2:
                continue  # behind the camera
            pc = pc[vis]
            u = intr.fx * pc[:, 0] / pc[:, 2] + intr.cx
            v = intr.fy * pc[:, 1] / pc[:, 2] + intr.cy
            x0, y0 = max(u.min(), 0.0), max(v.min(), 0.0)
            x1, y1 = min(u.max(), intr.width - 1.0), min(v.max(), intr.height - 1.0)
            if x1 <= x0 or y1 <= y0:
                continue  # outside the image
            out[rid] = (int(x0), int(y0), int(math.ceil(x1 - x0)), int(math.ceil(y1 - y0)))
        return out

    def _in_view(self, discs, r_wc: np.ndarray, t_wc: np.ndarray, intr: Intrinsics) -> dict:
        """The discs whose body cylinder may reach into the image: a cylinder whose bounding
        sphere lies wholly behind the camera or beyond one of the image's four side planes
        would give no box (all its points fail the tests in ``boxes``), so it is skipped
        without projecting its rim. With a whole fleet in the home most teammates are out of
        view: this keeps the per-frame cost of the others to one small product."""
        if len(discs) < 2:
            return discs
        h = self.geom.height_m
        ids = list(discs)
        c = np.array([[discs[i][0][0], discs[i][0][1], 0.5 * h] for i in ids])
        rad = np.array([math.hypot(discs[i][1], 0.5 * h) for i in ids]) * (1 + 1e-9) + 1e-6
        pc = (c - t_wc) @ r_wc  # centres in the optical frame
        keep = pc[:, 2] + rad > 0.05
        # Side planes through the optical centre at the image's edge pixels (u = 0, u = W - 1,
        # v = 0, v = H - 1): outside beyond the sphere's radius means every point is outside.
        for k, edge, f, cen in (
            (0, 0.0, intr.fx, intr.cx),
            (0, intr.width - 1.0, intr.fx, intr.cx),
            (1, 0.0, intr.fy, intr.cy),
            (1, intr.height - 1.0, intr.fy, intr.cy),
        ):
            a = (edge - cen) / f  # x/z (or y/z) of the edge
            sign = 1.0 if edge > cen else -1.0  # outside: beyond the edge, away from the centre
            dist = sign * (pc[:, k] - a * pc[:, 2]) / math.sqrt(1.0 + a * a)
            keep &= dist <= rad
        return {i: discs[i] for i, ok in zip(ids, keep.tolist(), strict=True) if ok}

    def explains(
        self,
        bbox: Box,
        xy: tuple[float, float] | None,
        t_s: float,
        boxes: dict[str, Box],
    ) -> str | None:
        """The teammate that explains a detection (its box, or its floor position), or None."""
        x, y, w, h = bbox
        area = max(w * h, 1)
        for rid, (bx, by, bw, bh) in boxes.items():
            ix = max(0, min(x + w, bx + bw) - max(x, bx))
            iy = max(0, min(y + h, by + bh) - max(y, by))
            if ix * iy >= self.cfg.min_overlap * area:
                return rid
        if xy is not None:
            for rid, (c, r) in self.discs(t_s).items():
                if math.dist(c, xy) <= r:
                    return rid
        return None
