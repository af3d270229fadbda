"""Where was I put down? The start pose of a robot placed by hand, found against the plan.

A robot put down by hand (the plan says ``start_rough``) knows its start only to decimetres
and degrees. Nothing in the SLAM filter corrects that afterwards: camera landmarks carry no
absolute heading, and the sonar update refuses most readings while the prior is wide (they
are ambiguous). So the first seconds' floor-boundary points (where the floor ends at a wall
or a piece of furniture, robot frame, from the camera) are kept with the filter's pose at
each frame, and matched against the plan's outlines: a likelihood-field match (each point
scored by its distance to the nearest planned outline, truncated so that clutter and moved
furniture cost a constant), searched over the whole prior (``search_sigmas`` of it) on a
grid, then refined. The match is accepted only when it is unambiguous: every hypothesis
clearly apart from the best (``distinct_m``, ``distinct_rad``) must cost ``min_margin``
more, and most points must fit. The result is a pose measurement of the current pose for
the filter (:meth:`AgentEstimator.update_pose_fix`), whose correlations then carry the
correction to the inertial offset.

Pure: arrays and timestamps in, a fix out; no transport.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shared.codec import check
from shared.geometry import polygon_mask, segment_distance


@dataclass(frozen=True)
class StartFixConfig:
    """When and how a rough start is matched against the plan (``[agent.start_fix]``)."""

    # Match the rough start at all (only when the plan says start_rough).
    enabled: bool = True
    # First attempt after this long of frames; again every solve_every_s until a fix is
    # accepted or give_up_s has passed (the mapping hold's own limit is 30 s).
    first_solve_s: float = 6.0
    solve_every_s: float = 2.0
    give_up_s: float = 30.0
    # Points: at most per_frame_points of each frame (evenly spread), at least min_points in
    # all before a match, at most max_points (the newest are kept).
    per_frame_points: int = 40
    min_points: int = 150
    max_points: int = 800
    # Likelihood field: raster of the plan's outlines, and the distance beyond which a point
    # is clutter (an object, a teammate, moved furniture) and costs the same however far.
    res_m: float = 0.025
    clutter_m: float = 0.20
    # The search covers the prior to this many standard deviations; coarse grid steps
    # (the refinement then looks between them at an eighth of the step).
    search_sigmas: float = 2.5
    xy_step_m: float = 0.05
    yaw_step_rad: float = 0.02
    # Acceptance: the best hypothesis's points within clutter_m at least this fraction;
    # every hypothesis farther than distinct_m / distinct_rad from it costs min_margin
    # (as a fraction) more.
    min_inlier_fraction: float = 0.5
    min_margin: float = 0.2
    distinct_m: float = 0.2
    distinct_rad: float = 0.06
    # ...and the best lies within this Mahalanobis distance squared of the prior (chi-square
    # 95 % for 3 dof): the robot was put down within its prior, and a match at the edge of
    # the search is far more often a wrong one (a run of boundary that fits another wall).
    max_prior_chi2: float = 7.81
    # Points are collected only over the first this many metres walked: the match's track
    # is dead reckoning, whose slips would bend the collected outline.
    max_track_m: float = 1.5
    # The fix enters the filter as a pose measurement with these stds (the match's
    # resolution and the odometry drift of the collection window, not its curvature, which
    # correlated points make overconfident).
    fix_std_m: float = 0.04
    fix_yaw_std_rad: float = 0.015

    def __post_init__(self) -> None:
        for name in ("first_solve_s", "solve_every_s", "give_up_s", "res_m", "clutter_m"):
            check(getattr(self, name) > 0, name, "must be > 0")
        for name in ("search_sigmas", "xy_step_m", "yaw_step_rad", "distinct_m", "distinct_rad"):
            check(getattr(self, name) > 0, name, "must be > 0")
        check(self.fix_std_m > 0 and self.fix_yaw_std_rad > 0, "fix_std_m", "must be > 0")
        check(self.per_frame_points >= 1, "per_frame_points", "must be >= 1")
        check(1 <= self.min_points <= self.max_points, "min_points", "need 1 <= min <= max")
        check(0 < self.min_inlier_fraction <= 1, "min_inlier_fraction", "must be in (0, 1]")
        check(self.min_margin >= 0, "min_margin", "must be >= 0")
        check(self.max_prior_chi2 > 0, "max_prior_chi2", "must be > 0")
        check(self.max_track_m > 0, "max_track_m", "must be > 0")


class PlanField:
    """Distance (m) from any floor point to the nearest planned outline: wall faces and the
    planned footprints of furniture, on a raster of ``res_m``."""

    def __init__(self, walls, furniture, res_m: float, margin_m: float = 1.0) -> None:
        from scipy import ndimage

        pts = [w.start_m for w in walls] + [w.end_m for w in walls]
        pts += [tuple(f.center_m) for f in furniture]
        if not pts:
            raise ValueError("a plan without walls or furniture has nothing to match")
        p = np.asarray(pts, float)
        self.res = res_m
        self.origin = p.min(axis=0) - margin_m
        size = np.ceil((p.max(axis=0) + margin_m - self.origin) / res_m).astype(int)
        xs = self.origin[0] + (np.arange(size[0]) + 0.5) * res_m
        ys = self.origin[1] + (np.arange(size[1]) + 0.5) * res_m
        xx, yy = np.meshgrid(xs, ys)  # rows: y
        occ = np.zeros(xx.shape, bool)
        for w in walls:
            occ |= segment_distance(xx, yy, w.start_m, w.end_m) <= w.thickness_m / 2 + 1e-6
        for f in furniture:  # planned footprints
            occ |= polygon_mask(xx, yy, f.footprint())
        # The outline (occupied cells next to free ones): a point inside a wall is as wrong
        # as one in the middle of the floor.
        outline = occ & ~ndimage.binary_erosion(occ, border_value=1)
        self.dist = (ndimage.distance_transform_edt(~outline) * res_m).astype(np.float32)

    @classmethod
    def from_plan(cls, plan, res_m: float = 0.05) -> PlanField:
        return cls(plan.walls, plan.furniture, res_m)

    def lookup(self, xy: np.ndarray, far_m: float) -> np.ndarray:
        """Distances at world points ``xy`` (N, 2); ``far_m`` outside the raster."""
        ij = np.floor((np.asarray(xy, float) - self.origin) / self.res).astype(np.int64)
        h, w = self.dist.shape
        ok = (ij[:, 0] >= 0) & (ij[:, 0] < w) & (ij[:, 1] >= 0) & (ij[:, 1] < h)
        out = np.full(len(ij), far_m, np.float32)
        out[ok] = self.dist[ij[ok, 1], ij[ok, 0]]
        return out


@dataclass(frozen=True)
class StartFix:
    """An accepted match: the start moved by (dx, dy, dtheta) about the prior start."""

    dx_m: float
    dy_m: float
    dtheta_rad: float
    points: int
    inlier_fraction: float
    margin: float  # how much more (fraction) the best distinct rival costs

    def apply(self, prior_start, pose) -> tuple[float, float, float]:
        """The corrected ``pose`` (any pose of the collection, e.g. the current one): the
        rigid correction rotates about the prior start, then shifts."""
        sx, sy = prior_start[0], prior_start[1]
        c, s = math.cos(self.dtheta_rad), math.sin(self.dtheta_rad)
        rx, ry = pose[0] - sx, pose[1] - sy
        return (
            sx + self.dx_m + c * rx - s * ry,
            sy + self.dy_m + s * rx + c * ry,
            math.atan2(math.sin(pose[2] + self.dtheta_rad), math.cos(pose[2] + self.dtheta_rad)),
        )


class StartLocalizer:
    """Collects the first seconds' boundary points and matches them against the plan."""

    def __init__(self, field: PlanField, prior_start, prior_std, cfg: StartFixConfig) -> None:
        self.field = field
        self.cfg = cfg
        self.start = np.asarray(prior_start[:2], float)
        self.std = (float(prior_std[0]), float(prior_std[1]), float(prior_std[2]))
        self._pts: list[np.ndarray] = []  # world points under the filter's pose
        self._n = 0
        self._t0: float | None = None
        self._next_t = 0.0
        self.fix: StartFix | None = None
        self.done = False  # a fix accepted, or given up
        self.attempts = 0
        self.last_reason = ""
        self._walked_m = 0.0
        self._last_xy: tuple[float, float] | None = None

    def add(self, t_s: float, pose, points_robot: np.ndarray) -> None:
        """One frame: its boundary points (robot frame) and the filter's pose at the frame."""
        if self.done:
            return
        if self._t0 is None:
            self._t0 = t_s
            self._next_t = t_s + self.cfg.first_solve_s
        if self._last_xy is not None:
            self._walked_m += math.hypot(pose[0] - self._last_xy[0], pose[1] - self._last_xy[1])
        self._last_xy = (float(pose[0]), float(pose[1]))
        p = np.asarray(points_robot, float).reshape(-1, 2)
        if len(p) == 0 or self._walked_m > self.cfg.max_track_m:
            return
        if len(p) > self.cfg.per_frame_points:
            p = p[np.linspace(0, len(p) - 1, self.cfg.per_frame_points).astype(int)]
        x, y, th = float(pose[0]), float(pose[1]), float(pose[2])
        c, s = math.cos(th), math.sin(th)
        w = np.column_stack([x + c * p[:, 0] - s * p[:, 1], y + s * p[:, 0] + c * p[:, 1]])
        self._pts.append(w)
        self._n += len(w)
        while self._n - len(self._pts[0]) >= self.cfg.max_points:
            self._n -= len(self._pts.pop(0))

    def due(self, t_s: float) -> bool:
        return not self.done and self._t0 is not None and t_s >= self._next_t

    def step(self, t_s: float) -> StartFix | None:
        """Try a match if one is due; returns the fix when one is accepted now."""
        if not self.due(t_s):
            return None
        assert self._t0 is not None
        self._next_t = t_s + self.cfg.solve_every_s
        self.attempts += 1
        fix = self.solve()
        if fix is not None:
            self.fix, self.done = fix, True
        elif t_s - self._t0 >= self.cfg.give_up_s:
            self.done = True
        return fix

    # --- the match ------------------------------------------------------------------------
    def _costs(self, w: np.ndarray, yaws: np.ndarray, shifts: np.ndarray):
        """Per (yaw, shift) the truncated squared distance summed over points, and the inlier
        counts: the points rotated about the prior start by each yaw, then shifted."""
        cfg = self.cfg
        rel = w - self.start
        cost = np.empty((len(yaws), len(shifts)))
        inl = np.empty((len(yaws), len(shifts)), np.int64)
        for k, a in enumerate(yaws):
            c, s = math.cos(a), math.sin(a)
            r = np.column_stack([c * rel[:, 0] - s * rel[:, 1], s * rel[:, 0] + c * rel[:, 1]])
            r += self.start
            moved = (r[None, :, :] + shifts[:, None, :]).reshape(-1, 2)
            d = self.field.lookup(moved, cfg.clutter_m).reshape(len(shifts), len(r))
            dc = np.minimum(d, cfg.clutter_m)
            cost[k] = (dc * dc).sum(axis=1)
            inl[k] = (d < cfg.clutter_m).sum(axis=1)
        return cost, inl

    def _prior(self, yaws: np.ndarray, shifts: np.ndarray) -> np.ndarray:
        """The prior's Mahalanobis term, in the cost's units (a point's variance: a search
        step's, so a few points outweigh it: it only breaks near-ties)."""
        sx, sy, st = self.std
        m = (shifts[None, :, 0] / sx) ** 2 + (shifts[None, :, 1] / sy) ** 2
        m = m + (yaws[:, None] / st) ** 2
        return m * (self.cfg.xy_step_m**2) * 0.5

    def solve(self) -> StartFix | None:
        cfg = self.cfg
        if self._n < cfg.min_points:
            self.last_reason = f"{self._n} boundary points (need {cfg.min_points})"
            return None
        w = np.vstack(self._pts)
        res = cfg.xy_step_m
        sx, sy, st = self.std
        kx = max(1, math.ceil(cfg.search_sigmas * sx / res))
        ky = max(1, math.ceil(cfg.search_sigmas * sy / res))
        gx, gy = np.meshgrid(np.arange(-kx, kx + 1) * res, np.arange(-ky, ky + 1) * res)
        shifts = np.column_stack([gx.ravel(), gy.ravel()])
        ky_n = max(1, math.ceil(cfg.search_sigmas * st / cfg.yaw_step_rad))
        yaws = np.arange(-ky_n, ky_n + 1) * cfg.yaw_step_rad
        cost, inl = self._costs(w, yaws, shifts)
        total = cost + self._prior(yaws, shifts)
        k, j = np.unravel_index(int(np.argmin(total)), total.shape)
        best = float(total[k, j])
        # Rivals: everything clearly apart from the best, in position or in heading.
        apart = (np.hypot(*(shifts - shifts[j]).T)[None, :] > cfg.distinct_m) | (
            np.abs(yaws - yaws[k])[:, None] > cfg.distinct_rad
        )
        rival = float(total[apart].min()) if apart.any() else math.inf
        margin = (rival - best) / max(best, 1e-9)
        frac = float(inl[k, j]) / len(w)
        if frac < cfg.min_inlier_fraction:
            self.last_reason = f"{frac:.0%} of the points fit the plan"
            return None
        if margin < cfg.min_margin:
            self.last_reason = f"ambiguous: the best rival costs only {margin:.0%} more"
            return None
        chi2 = (shifts[j, 0] / sx) ** 2 + (shifts[j, 1] / sy) ** 2 + (yaws[k] / st) ** 2
        if chi2 > cfg.max_prior_chi2:
            self.last_reason = f"the best match lies far out in the prior (chi2 {chi2:.1f})"
            return None
        # Refine: an eighth of the coarse steps around the best.
        fy = yaws[k] + np.linspace(-cfg.yaw_step_rad, cfg.yaw_step_rad, 9)
        hx, hy = np.meshgrid(np.linspace(-res, res, 9), np.linspace(-res, res, 9))
        fs = shifts[j] + np.column_stack([hx.ravel(), hy.ravel()])
        fc, finl = self._costs(w, fy, fs)
        ftot = fc + self._prior(fy, fs)
        k2, j2 = np.unravel_index(int(np.argmin(ftot)), ftot.shape)
        self.last_reason = "fixed"
        return StartFix(
            float(fs[j2, 0]),
            float(fs[j2, 1]),
            float(fy[k2]),
            len(w),
            float(finl[k2, j2]) / len(w),
            float(margin),
        )
