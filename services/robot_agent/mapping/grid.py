"""A 2-D log-odds occupancy grid over the home's plan (x east, y north, metres).

Cell (iy, ix) covers ``[ox + ix*res, ox + (ix+1)*res) x [oy + iy*res, oy + (iy+1)*res)``;
arrays are indexed ``[iy, ix]`` (row = y). Log-odds l > 0 means occupied.

Evidence:

- **sonar** (inverse sensor model of one 60-degree cone): cells of the cone nearer than the
  echo minus a tolerance get free evidence, cells on the arc at the echo range get occupied
  evidence spread over the arc (the echo comes from *somewhere* on it: a long arc is weak
  evidence for each of its cells). No echo clears the cone to the maximum range, weakly.
  The sonar sits 0.3 m up: it does not see low floor objects, so its free weight is small.
- **camera** (:func:`perception.floor_boundary`): free rays from where the camera starts to
  see the floor to each free-ray end, occupied evidence at each obstacle point.
- **footprint**: the floor under the robot's body is free (the robot stands on it).
- **plan prior**: walls strongly occupied, planned furniture weakly occupied (it may be
  misaligned); prior cells do not count as observed.

``observed`` counts sensor updates per cell and ``free_since_s`` the first time a cell
became observed free: evaluation derives coverage over time from them.
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass

import numpy as np

from shared.codec import check
from shared.geometry import polygon_mask, segment_distance
from shared.robot_model import NAO


@dataclass(frozen=True)
class GridConfig:
    # Cell side.
    resolution_m: float = 0.05
    # The grid extends this far beyond the plan's rooms (walls have a thickness).
    margin_m: float = 0.3
    # Log-odds clamp: keeps the grid able to change its mind.
    l_min: float = -3.0
    l_max: float = 3.5
    # |log-odds| above this and at least one sensor update: the cell is known.
    known_logodds: float = 0.4
    # Sonar: free evidence inside the cone, occupied evidence on the echo arc.
    sonar_free: float = -0.2
    sonar_occ: float = 0.7
    # The arc evidence is sonar_occ * min(1, sonar_arc_ref_m / arc length).
    sonar_arc_ref_m: float = 0.35
    # Sonar evidence alone stops at this log-odds.
    sonar_occ_cap: float = 1.5
    # An echo whose arc holds a cell already known occupied (a wall, furniture) is explained
    # by it: no evidence for the arc's other cells (it built a false band in front of walls).
    sonar_explained: bool = True
    # Half thickness of the echo arc.
    sonar_hit_tol_m: float = 0.07
    # No echo: the cone is free to this range, with this weight.
    sonar_noecho_range_m: float = 2.0
    sonar_noecho_free: float = -0.06
    # Camera: free along each floor ray, occupied at each obstacle point.
    camera_free: float = -0.35
    # Weak: the edge image's obstacle bases are often floor texture (tile grout), which sits
    # at fixed places and would accumulate; true bases outvote free rays only when repeated.
    camera_occ: float = 0.15
    # ...scaled by this on a cell already known free.
    camera_occ_on_free: float = 0.25
    # Camera rays start this far from the robot (the floor nearer is out of view).
    camera_near_m: float = 0.45
    # The robot's own footprint is free floor.
    footprint_radius_m: float = 0.16
    footprint_free: float = -0.8
    # Plan prior.
    prior_wall: float = 2.5
    prior_furniture: float = 0.6

    def __post_init__(self) -> None:
        check(0.01 <= self.resolution_m <= 0.5, "resolution_m", "must be within [0.01, 0.5] m")
        check(self.l_min < 0 < self.l_max, "l_min", "must be < 0 < l_max")
        check(self.known_logodds > 0, "known_logodds", "must be > 0")
        check(self.sonar_free <= 0 and self.camera_free <= 0, "sonar_free", "free must be <= 0")
        check(self.sonar_occ >= 0 and self.camera_occ >= 0, "sonar_occ", "occ must be >= 0")


def grid_bounds_for_plan(plan, margin_m: float) -> tuple[float, float, float, float]:
    xs0, ys0, xs1, ys1 = zip(*(b for r in plan.rooms for b in r.rects), strict=True)
    return min(xs0) - margin_m, min(ys0) - margin_m, max(xs1) + margin_m, max(ys1) + margin_m


_HALF_DIAG = 0.7072  # a cell's half diagonal in cells, rounded up (sqrt(2) / 2 = 0.70711)


class OccupancyGrid:
    def __init__(self, bounds: tuple[float, float, float, float], cfg: GridConfig | None = None):
        self.cfg = cfg or GridConfig()
        res = self.cfg.resolution_m
        x0, y0, x1, y1 = bounds
        self.origin = (float(x0), float(y0))
        self.width = int(math.ceil((x1 - x0) / res))
        self.height = int(math.ceil((y1 - y0) / res))
        self.res = res
        self.logodds = np.zeros((self.height, self.width), np.float32)
        self.observed = np.zeros((self.height, self.width), np.uint16)
        self.free_since_s = np.full((self.height, self.width), np.inf, np.float32)
        self.prior_occ = np.zeros((self.height, self.width), bool)  # planned walls/furniture
        self._mark = np.zeros(self.height * self.width, bool)  # _apply's scratch (all False)
        self.t_s = 0.0
        xs = self.origin[0] + (np.arange(self.width) + 0.5) * res
        ys = self.origin[1] + (np.arange(self.height) + 0.5) * res
        self.xx, self.yy = np.meshgrid(xs, ys)
        # Cell offsets of a disc that holds a whole sonar cone (relative to the sensor cell).
        r = int(math.ceil((NAO.sonar_max_range_m + 2 * self.cfg.sonar_hit_tol_m) / res)) + 1
        oy, ox = np.mgrid[-r : r + 1, -r : r + 1]
        self._off = np.stack([ox.ravel(), oy.ravel()], 1)
        # The same offsets sorted by distance, with their direction and how far the direction
        # to a cell's centre can differ from it (the sensor lies anywhere in its own cell):
        # update_sonar takes the cells that can be in range and in a cone from these before
        # computing exact ranges and bearings (which then decide, as over the full square).
        d_off = np.hypot(self._off[:, 0], self._off[:, 1])
        order = np.argsort(d_off, kind="stable")
        self._soff = self._off[order]
        self._soff_r = d_off[order] * res - _HALF_DIAG * res  # lower bound of a cell's range
        self._soff_ang = np.arctan2(self._soff[:, 1], self._soff[:, 0])
        with np.errstate(divide="ignore"):
            self._soff_slack = np.where(
                d_off[order] > _HALF_DIAG,
                np.arcsin(np.minimum(1.0, _HALF_DIAG / np.maximum(d_off[order], 1e-9))),
                np.pi,
            )
        fr = int(math.ceil(self.cfg.footprint_radius_m / res))
        fy, fx = np.mgrid[-fr : fr + 1, -fr : fr + 1]
        keep = np.hypot(fx, fy) * res <= self.cfg.footprint_radius_m
        self._foot = np.stack([fx[keep], fy[keep]], 1)

    @classmethod
    def for_plan(cls, plan, cfg: GridConfig | None = None) -> OccupancyGrid:
        cfg = cfg or GridConfig()
        g = cls(grid_bounds_for_plan(plan, cfg.margin_m), cfg)
        g.seed_plan(plan)
        return g

    # --- geometry -------------------------------------------------------------------------
    def cell_of(self, x: float, y: float) -> tuple[int, int]:
        """(ix, iy) of a world point (may be outside the grid)."""
        return (
            int(math.floor((x - self.origin[0]) / self.res)),
            int(math.floor((y - self.origin[1]) / self.res)),
        )

    def inside(self, ix: np.ndarray, iy: np.ndarray) -> np.ndarray:
        return (ix >= 0) & (ix < self.width) & (iy >= 0) & (iy < self.height)

    def _apply(self, ix: np.ndarray, iy: np.ndarray, delta, count: bool = True) -> None:
        """Add log-odds once per distinct cell (a cell hit by many rays of one reading is one
        observation, not many)."""
        ok = self.inside(ix, iy)
        if not ok.any():
            return
        lin = iy[ok] * self.width + ix[ok]
        if np.ndim(delta) == 0:
            # One value for all: which duplicate of a cell counts does not matter. The distinct
            # cells, sorted as np.unique gives them, from a scratch mask over the grid: ~10x
            # cheaper than np.unique's hashing for the few thousand cells of a camera frame.
            mark = self._mark
            mark[lin] = True
            lin = np.flatnonzero(mark)
            mark[lin] = False
            d = np.float32(delta)
        else:
            lin, first = np.unique(lin, return_index=True)
            d = np.broadcast_to(np.asarray(delta, np.float32), ok.shape)[ok][first]
        # Flat views of the (contiguous) arrays: one index instead of (row, column) pairs.
        lo = self.logodds.reshape(-1, copy=False)  # raises rather than write into a copy
        lo[lin] = np.clip(lo[lin] + d, self.cfg.l_min, self.cfg.l_max)
        if count:
            obs = self.observed.reshape(-1, copy=False)
            obs[lin] = np.minimum(obs[lin] + 1, 65000)
            since = self.free_since_s.reshape(-1, copy=False)
            newly = lin[(lo[lin] < -self.cfg.known_logodds) & ~np.isfinite(since[lin])]
            since[newly] = self.t_s

    # --- evidence -------------------------------------------------------------------------
    def seed_plan(self, plan) -> None:
        """The plan's walls (strong) and furniture (weak, it may have moved) as a prior."""
        c = self.cfg
        prior = np.zeros_like(self.logodds)
        for w in plan.walls:
            d = segment_distance(self.xx, self.yy, w.start_m, w.end_m)
            prior[d <= w.thickness_m / 2 + 1e-6] = c.prior_wall
        for f in plan.furniture:
            m = polygon_mask(self.xx, self.yy, f.footprint()) & (prior == 0)
            prior[m] = c.prior_furniture
        # Outside every room (behind the outer walls) is not floor.
        in_room = np.zeros(self.logodds.shape, bool)
        for r in plan.rooms:
            for x0, y0, x1, y1 in r.rects:  # an L-shaped room is two rectangles
                in_room |= (self.xx >= x0) & (self.xx <= x1) & (self.yy >= y0) & (self.yy <= y1)
        prior[~in_room] = c.prior_wall
        self.logodds += prior
        self.prior_occ |= prior > 0

    def update_footprint(self, x: float, y: float, t_s: float) -> None:
        self.t_s = t_s
        cx, cy = self.cell_of(x, y)
        self._apply(cx + self._foot[:, 0], cy + self._foot[:, 1], self.cfg.footprint_free)

    def update_sonar(
        self,
        pose,
        left_m: float | None,
        right_m: float | None,
        t_s: float,
        max_range_m: float = NAO.sonar_max_range_m,
    ) -> None:
        self.t_s = t_s
        x, y, th = pose
        sx = x + NAO.sonar_forward_m * math.cos(th)
        sy = y + NAO.sonar_forward_m * math.sin(th)
        cx, cy = self.cell_of(sx, sy)
        half = math.radians(NAO.sonar_cone_deg) / 2
        c = self.cfg
        for side, reading in ((1.0, left_m), (-1.0, right_m)):
            # Candidates: cells that can lie within the reach of this reading's tests and
            # within the cone (bounds with slack); the exact tests below decide.
            reach = (
                c.sonar_noecho_range_m if reading is None else float(reading) + c.sonar_hit_tol_m
            )
            n = int(np.searchsorted(self._soff_r, reach + 1e-9, "right"))
            axis = th + side * math.radians(NAO.sonar_yaw_deg)
            dang = np.abs((self._soff_ang[:n] - axis + math.pi) % (2 * math.pi) - math.pi)
            cand = np.nonzero(dang <= half + self._soff_slack[:n] + 1e-6)[0]
            ix, iy = cx + self._soff[cand, 0], cy + self._soff[cand, 1]
            dx = self.origin[0] + (ix + 0.5) * self.res - sx
            dy = self.origin[1] + (iy + 0.5) * self.res - sy
            rng = np.hypot(dx, dy)
            bearing = np.arctan2(dy, dx) - th
            rel = (bearing - side * math.radians(NAO.sonar_yaw_deg) + math.pi) % (2 * math.pi)
            in_cone = np.abs(rel - math.pi) <= half
            if reading is None:
                free = in_cone & (rng <= c.sonar_noecho_range_m)
                self._apply(ix[free], iy[free], c.sonar_noecho_free)
                continue
            r = float(reading)
            free = in_cone & (rng < r - c.sonar_hit_tol_m)
            arc = in_cone & (np.abs(rng - r) <= c.sonar_hit_tol_m)
            if r >= max_range_m - 1e-3:
                arc[:] = False  # a reading at the limit is no echo
            self._apply(ix[free], iy[free], c.sonar_free)
            # The echo comes from somewhere on the arc, most likely not from a cell already
            # known free: the evidence goes to the arc's other cells, and sonar alone never
            # pushes a cell beyond sonar_occ_cap (a cone is too wide to be sure of one cell).
            ok = arc & self.inside(ix, iy)
            aix, aiy = ix[ok], iy[ok]
            if c.sonar_explained:
                lo_arc = self.logodds[aiy, aix]
                # Explained: a planned wall/furniture cell still held occupied, or a cell
                # beyond what sonar alone can reach (camera-confirmed). Sonar-only cells do
                # not explain (an unmapped obstacle must still build up).
                if (
                    (lo_arc > c.sonar_occ_cap)
                    | (self.prior_occ[aiy, aix] & (lo_arc >= c.known_logodds))
                ).any():
                    continue
            cand = self.logodds[aiy, aix] > -c.known_logodds
            if not cand.any():
                continue
            aix, aiy = aix[cand], aiy[cand]
            arc_len = max(len(aix) * c.resolution_m**2 / (2 * c.sonar_hit_tol_m), c.resolution_m)
            occ = c.sonar_occ * min(1.0, c.sonar_arc_ref_m / arc_len)
            room = np.clip(c.sonar_occ_cap - self.logodds[aiy, aix], 0.0, occ)
            self._apply(aix, aiy, room)

    def update_camera(
        self, pose, obstacles_robot: np.ndarray, free_ends_robot: np.ndarray, t_s: float
    ) -> None:
        """``obstacles_robot`` (M, 2) and ``free_ends_robot`` (K, 2): robot-frame floor points
        from :func:`perception.floor_boundary`."""
        self.t_s = t_s
        x, y, th = pose
        cs, sn = math.cos(th), math.sin(th)

        def world(p: np.ndarray) -> np.ndarray:
            p = np.asarray(p, float).reshape(-1, 2)
            return np.column_stack(
                [x + cs * p[:, 0] - sn * p[:, 1], y + sn * p[:, 0] + cs * p[:, 1]]
            )

        c = self.cfg
        ends = world(free_ends_robot)
        if len(ends):
            d = np.hypot(ends[:, 0] - x, ends[:, 1] - y)
            ok = d > c.camera_near_m
            ends, d = ends[ok], d[ok]
        if len(ends):
            step = 0.5 * self.res
            n = np.maximum(np.ceil((d - c.camera_near_m) / step).astype(int), 1)
            ray = np.repeat(np.arange(len(ends)), n)
            k = np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)
            # Stop one cell short of the end: the end itself may be the obstacle's base.
            s = (c.camera_near_m + k * step) / d[ray]
            keep = s * d[ray] < d[ray] - self.res
            ray, s = ray[keep], s[keep]
            px = x + s * (ends[ray, 0] - x)
            py = y + s * (ends[ray, 1] - y)
            ix = np.floor((px - self.origin[0]) / self.res).astype(int)
            iy = np.floor((py - self.origin[1]) / self.res).astype(int)
            # A ray ends at the first cell the grid already holds occupied (a wall or furniture
            # whose base the edge image missed would otherwise be seen through).
            ok = self.inside(ix, iy)
            blocked = np.ones(ix.shape, bool)
            blocked[ok] = self.logodds[iy[ok], ix[ok]] >= c.known_logodds
            nb = np.cumsum(blocked)
            kept = np.bincount(ray, minlength=len(ends))  # samples per ray after `keep`
            first = np.cumsum(kept) - kept
            before = np.where(first > 0, nb[np.maximum(first - 1, 0)], 0)
            visible = (nb - np.repeat(before, kept)) == 0
            self._apply(ix[visible], iy[visible], c.camera_free)
        obs = world(obstacles_robot)
        if len(obs):
            ix = np.floor((obs[:, 0] - self.origin[0]) / self.res).astype(int)
            iy = np.floor((obs[:, 1] - self.origin[1]) / self.res).astype(int)
            # A cell already known free takes only a fraction of it: most of these points are
            # floor texture or an edge a few cm off (pose error), and over a long patrol they
            # would wear the free floor near furniture down to unknown.
            ok = self.inside(ix, iy)
            ix, iy = ix[ok], iy[ok]
            known_free = self.logodds[iy, ix] <= -c.known_logodds
            self._apply(
                ix, iy, np.where(known_free, c.camera_occ * c.camera_occ_on_free, c.camera_occ)
            )

    def mark_disc(self, x: float, y: float, radius_m: float, delta: float, t_s: float) -> None:
        """Evidence on a disc (e.g. a tracked object on the floor the sonar cannot see)."""
        self.t_s = t_s
        r = int(math.ceil(radius_m / self.res))
        oy, ox = np.mgrid[-r : r + 1, -r : r + 1]
        keep = np.hypot(ox, oy) * self.res <= radius_m
        cx, cy = self.cell_of(x, y)
        self._apply(cx + ox[keep], cy + oy[keep], delta)

    # --- views ----------------------------------------------------------------------------
    def probabilities(self) -> np.ndarray:
        return 1.0 / (1.0 + np.exp(-self.logodds))

    def known(self) -> np.ndarray:
        """Cells with a confident value (sensor-observed, or a strong plan prior)."""
        return np.abs(self.logodds) >= self.cfg.known_logodds

    def observed_known(self) -> np.ndarray:
        return self.known() & (self.observed > 0)

    def free(self) -> np.ndarray:
        return self.logodds <= -self.cfg.known_logodds

    def occupied(self) -> np.ndarray:
        return self.logodds >= self.cfg.known_logodds

    def cells_uint8(self) -> np.ndarray:
        """P(occupied) scaled to 0..254 and 255 for never observed (no sensor evidence)."""
        p = np.round(self.probabilities() * 254).astype(np.uint8)
        p[(self.observed == 0) & ~self.known()] = 255
        return p

    def room_mask(self, bounds) -> np.ndarray:
        x0, y0, x1, y1 = bounds
        return (self.xx >= x0) & (self.xx <= x1) & (self.yy >= y0) & (self.yy <= y1)

    def to_npz_bytes(self) -> bytes:
        buf = io.BytesIO()
        np.savez_compressed(
            buf,
            logodds=self.logodds,
            observed=self.observed,
            free_since_s=self.free_since_s,
            origin=np.asarray(self.origin, float),
            resolution=np.asarray(self.res, float),
            known_logodds=np.asarray(self.cfg.known_logodds, float),
        )
        return buf.getvalue()
