"""Frontier exploration of the robot's own room, then a patrol that revisits it.

Above Algorithm 3 (which stays the reactive safety layer in :mod:`motion`): every
``replan_s`` the occupancy grid is pooled to a coarse planning grid, each cell gets its
clearance from mapped obstacles (Euclidean distance transform) and from known hazards (fire
with the larger margin), and a Dijkstra wavefront runs from the robot over the room's
traversable cells. Exploring: the goal is the nearest frontier cluster (known-free cells
next to unknown ones in the room), weighed by its size; a goal reached or not reached in
time is blacklisted so that an unobservable gap cannot trap the robot. When no frontier is
left the room counts as covered and the robot patrols: waypoints with the most clearance on
a lattice through the free space, visited in a nearest-neighbour loop, each leg re-planned
on the current grid; a new frontier sends it back to exploring. A pure-pursuit follower turns
the path into NAO-like velocities (walk <= 0.2 m/s, turn <= 1 rad/s). Pure numpy/scipy.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from services.robot_agent.mapping.objects import FloorObjectsConfig
from shared.codec import check
from shared.geometry import wrap


@dataclass(frozen=True)
class ExplorerConfig:
    # Planning cell side (the occupancy grid is pooled to it).
    plan_resolution_m: float = 0.1
    # NAO's collision radius; a path never comes nearer than this plus a little to a wall.
    robot_radius_m: float = 0.16
    # Wanted clearance from mapped obstacles; cells below it cost much more.
    clearance_m: float = 0.32
    # Paths prefer this much room (a soft cost below it).
    comfort_m: float = 0.6
    # Margin around tracked floor objects the sonar cannot see (plates, bottles, toys).
    object_margin_m: float = 0.38
    # Margin around known non-fire hazards (fire takes the agent's fire_margin_m).
    hazard_margin_m: float = 0.45
    # Walking speed and turn rate (NAO: 0.1-0.2 m/s).
    speed_mps: float = 0.15
    turn_rate_radps: float = 0.7
    # Pure pursuit: look this far along the path; turn on the spot beyond this heading error.
    lookahead_m: float = 0.35
    turn_in_place_rad: float = 0.6
    # Re-plan period.
    replan_s: float = 1.5
    # A frontier goal is reached this far before it (the camera sees the floor 0.5-3 m ahead).
    frontier_reach_m: float = 0.7
    # At a frontier goal, turn until it is within this bearing (in the camera's view).
    face_tolerance_rad: float = 0.3
    # A patrol waypoint is reached this close.
    waypoint_reach_m: float = 0.3
    # Frontier clusters smaller than this many planning cells are ignored.
    frontier_min_cells: int = 3
    # Cells this near a reached or abandoned goal are not goals again.
    blacklist_radius_m: float = 0.35
    # A goal not reached in this long is abandoned.
    goal_timeout_s: float = 45.0
    # Patrol lattice spacing and the clearance a waypoint needs.
    patrol_spacing_m: float = 1.2
    patrol_clearance_m: float = 0.45
    # Head yaw sway while walking (widens the camera's sweep), amplitude and period.
    head_sway_rad: float = 0.35
    head_sway_period_s: float = 6.0
    # Inside a keep-out disc (an object found already close): disc cells cost this much more
    # at the rim, rising towards the centre, so the cheapest path leaves it outwards.
    escape_cost: float = 40.0
    # Floor objects the camera located (the agent keeps them; sizes and the safety margin).
    floor_objects: FloorObjectsConfig = field(default_factory=FloorObjectsConfig)

    def __post_init__(self) -> None:
        check(0.02 <= self.plan_resolution_m <= 0.5, "plan_resolution_m", "must be in [0.02, 0.5]")
        check(0.0 < self.speed_mps <= 0.2, "speed_mps", "must be in (0, 0.2] m/s (NAO walk)")
        check(0.0 < self.turn_rate_radps <= 1.0, "turn_rate_radps", "must be in (0, 1] rad/s")
        check(self.clearance_m >= self.robot_radius_m, "clearance_m", "must be >= robot_radius_m")
        check(self.replan_s > 0, "replan_s", "must be > 0")
        check(self.frontier_min_cells >= 1, "frontier_min_cells", "must be >= 1")


@dataclass(frozen=True)
class Drive:
    vx_mps: float
    wz_radps: float
    head_yaw_rad: float
    mode: str  # "explore", "patrol", "idle"
    goal: tuple[float, float] | None


@dataclass
class PlanGrid:
    """The pooled grid cropped to one room: free/occupied/unknown and clearance per cell."""

    origin: tuple[float, float]
    res: float
    occ: np.ndarray
    free: np.ndarray
    unknown: np.ndarray
    cost: np.ndarray  # step cost multiplier, inf = blocked
    clearance_m: np.ndarray
    keepout: np.ndarray | None = None  # cells inside a keep-out disc (never a goal)

    def cell(self, x: float, y: float) -> tuple[int, int]:
        h, w = self.occ.shape
        ix = min(max(int((x - self.origin[0]) / self.res), 0), w - 1)
        iy = min(max(int((y - self.origin[1]) / self.res), 0), h - 1)
        return iy, ix

    def center(self, iy: int | np.integer, ix: int | np.integer) -> tuple[float, float]:
        return (self.origin[0] + (ix + 0.5) * self.res, self.origin[1] + (iy + 0.5) * self.res)


def pool_grid(
    logodds: np.ndarray,
    origin,
    res: float,
    known: float,
    room_bounds,
    plan_res: float,
    cfg: ExplorerConfig,
    discs: Sequence[tuple[float, float, float]] = (),
    soft_discs: Sequence[tuple[float, float, float]] = (),
) -> PlanGrid:
    """Pool the occupancy grid's cells inside ``room_bounds`` into planning cells.

    ``discs``: (x, y, radius) keep-out zones (hazards, tracked objects). ``soft_discs``: the
    zones the robot is already inside: passable at a cost rising towards their centre (the
    way out is the cheapest path), but never a goal."""
    f = max(1, int(round(plan_res / res)))
    x0, y0, x1, y1 = room_bounds
    ix0 = max(int(math.floor((x0 - origin[0]) / res)), 0)
    iy0 = max(int(math.floor((y0 - origin[1]) / res)), 0)
    nx = int(math.ceil((x1 - x0) / res / f))
    ny = int(math.ceil((y1 - y0) / res / f))
    sub = np.full((ny * f, nx * f), np.float32(2 * known), np.float32)  # pad: occupied
    part = logodds[iy0 : iy0 + ny * f, ix0 : ix0 + nx * f]
    sub[: part.shape[0], : part.shape[1]] = part
    blocks = sub.reshape(ny, f, nx, f).swapaxes(1, 2).reshape(ny, nx, f * f)
    occ = np.asarray((blocks >= known).any(axis=2))  # an array (the stubs allow a scalar)
    free = ~occ & ((blocks <= -known).sum(axis=2) * 2 >= f * f)
    unknown = ~occ & ~free
    pres = res * f
    org = (origin[0] + ix0 * res, origin[1] + iy0 * res)
    # Clearance to the nearest occupied cell, walls of the room included (the crop's border).
    padded = np.pad(~occ, 1, constant_values=False)
    clear = ndimage.distance_transform_edt(padded)[1:-1, 1:-1] * pres - 0.5 * pres
    xs = org[0] + (np.arange(nx) + 0.5) * pres
    ys = org[1] + (np.arange(ny) + 0.5) * pres
    xx, yy = np.meshgrid(xs, ys)
    cost = 1.0 + 2.0 * np.clip((cfg.comfort_m - clear) / cfg.comfort_m, 0.0, 1.0)
    cost = np.where(clear < cfg.clearance_m, cost * 15.0, cost)
    cost = np.where(unknown, cost * 1.3, cost)
    cost = np.where(clear < cfg.robot_radius_m + 0.02, np.inf, cost)
    keepout = np.zeros(occ.shape, bool)
    for hx, hy, r in discs:
        inside = np.hypot(xx - hx, yy - hy) < r
        keepout |= inside
        cost = np.where(inside, np.inf, cost)  # hard keep-out
    for hx, hy, r in soft_discs:
        d = np.hypot(xx - hx, yy - hy)
        inside = d < r
        keepout |= inside
        escape = cfg.escape_cost * (1.0 + 4.0 * (1.0 - d / r))
        # A cell blocked only by clearance stays passable inside the zone: the way out of it
        # may lead past a wall the robot is already near.
        cost = np.where(inside & np.isfinite(cost), cost * escape, cost)
    return PlanGrid(org, pres, occ, free, unknown, cost.astype(float), clear, keepout)


_NEIGH = [
    (-1, 0, 1.0),
    (1, 0, 1.0),
    (0, -1, 1.0),
    (0, 1, 1.0),
    (-1, -1, math.sqrt(2)),
    (-1, 1, math.sqrt(2)),
    (1, -1, math.sqrt(2)),
    (1, 1, math.sqrt(2)),
]


def wavefront(cost: np.ndarray, start: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Dijkstra from ``start`` over 8-neighbours; step cost = length x mean of the two cells'
    cost multipliers. A blocked start may still be left (the robot can be where the map says
    it should not be). Returns (distance in cells, parent index or -1).

    The graph is built with numpy and solved by scipy's compiled Dijkstra: the same distances
    as a heap over the cells in Python (:func:`wavefront_reference`), ~13x cheaper here."""
    h, w = cost.shape
    c = cost.ravel().astype(float)
    s = start[0] * w + start[1]
    c_from = np.where(np.isfinite(c), c, np.inf)
    c_from[s] = c[s] if np.isfinite(c[s]) else 50.0  # only the start may be left when blocked
    iy, ix = np.divmod(np.arange(h * w), w)
    rows, cols, weights = [], [], []
    for dy, dx, ln in _NEIGH:
        vy, vx = iy + dy, ix + dx
        ok = (vy >= 0) & (vy < h) & (vx >= 0) & (vx < w)
        u = np.flatnonzero(ok)
        v = vy[ok] * w + vx[ok]
        keep = np.isfinite(c[v]) & np.isfinite(c_from[u])
        u, v = u[keep], v[keep]
        rows.append(u)
        cols.append(v)
        weights.append(ln * 0.5 * (c_from[u] + c[v]))
    graph = csr_matrix(
        (np.concatenate(weights), (np.concatenate(rows), np.concatenate(cols))), shape=(h * w,) * 2
    )
    dist, parent = dijkstra(graph, directed=True, indices=s, return_predecessors=True)
    parent = parent.astype(np.int64)
    parent[parent < 0] = -1  # scipy marks "none" with -9999
    return dist.reshape(h, w), parent


def wavefront_reference(cost: np.ndarray, start: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """The same Dijkstra with a heap in Python: the definition :func:`wavefront` is tested
    against."""
    h, w = cost.shape
    dist = np.full(h * w, np.inf)
    parent = np.full(h * w, -1, np.int64)
    c = cost.ravel()
    s = start[0] * w + start[1]
    dist[s] = 0.0
    heap = [(0.0, s)]
    while heap:
        d, u = heapq.heappop(heap)
        if d > dist[u]:
            continue
        uy, ux = divmod(u, w)
        cu = c[u] if np.isfinite(c[u]) else 50.0
        for dy, dx, ln in _NEIGH:
            vy, vx = uy + dy, ux + dx
            if vy < 0 or vy >= h or vx < 0 or vx >= w:
                continue
            v = vy * w + vx
            cv = c[v]
            if not np.isfinite(cv):
                continue
            nd = d + ln * 0.5 * (cu + cv)
            if nd < dist[v]:
                dist[v] = nd
                parent[v] = u
                heapq.heappush(heap, (nd, v))
    return dist.reshape(h, w), parent


def extract_path(parent: np.ndarray, shape, goal: tuple[int, int]) -> list[tuple[int, int]]:
    w = shape[1]
    v = goal[0] * w + goal[1]
    out = []
    while v >= 0:
        out.append(divmod(int(v), w))
        v = parent[v]
    return out[::-1]


def frontier_clusters(pg: PlanGrid, reachable: np.ndarray, min_cells: int) -> list[np.ndarray]:
    """Reachable free cells with an unknown 4-neighbour, grouped 8-connected; each cluster
    is an (N, 2) array of (iy, ix)."""
    unk = np.pad(pg.unknown, 1, constant_values=False)
    near_unknown = unk[:-2, 1:-1] | unk[2:, 1:-1] | unk[1:-1, :-2] | unk[1:-1, 2:]
    front = pg.free & near_unknown & reachable
    if pg.keepout is not None:
        front &= ~pg.keepout
    labels, n = ndimage.label(front, structure=np.ones((3, 3)))
    out = []
    for k in range(1, n + 1):
        cells = np.argwhere(labels == k)
        if len(cells) >= min_cells:
            out.append(cells)
    return out


def patrol_waypoints(
    pg: PlanGrid,
    reachable: np.ndarray,
    spacing_m: float,
    clearance_m: float,
    start_xy: tuple[float, float],
) -> list[tuple[float, float]]:
    """One waypoint per lattice block (the known-free reachable cell of most clearance, if it
    has ``clearance_m``), ordered as a nearest-neighbour loop from ``start_xy``."""
    ok = pg.free & reachable & (pg.clearance_m >= clearance_m)
    if pg.keepout is not None:
        ok &= ~pg.keepout
    k = max(1, int(round(spacing_m / pg.res)))
    pts = []
    h, w = ok.shape
    for by in range(0, h, k):
        for bx in range(0, w, k):
            blk = np.where(
                ok[by : by + k, bx : bx + k], pg.clearance_m[by : by + k, bx : bx + k], -1
            )
            if blk.max() < 0:
                continue
            iy, ix = np.unravel_index(int(np.argmax(blk)), blk.shape)
            pts.append(pg.center(by + iy, bx + ix))
    tour, cur = [], start_xy
    while pts:
        j = min(range(len(pts)), key=lambda i: math.dist(cur, pts[i]))
        cur = pts.pop(j)
        tour.append(cur)
    return tour


@dataclass
class _Goal:
    xy: tuple[float, float]
    kind: str  # "frontier" or "waypoint"
    t0_s: float
    path: list[tuple[float, float]] = field(default_factory=list)


class Explorer:
    """Call :meth:`step` every control tick; it re-plans on its own schedule."""

    def __init__(self, cfg: ExplorerConfig, room_bounds: tuple[float, float, float, float]):
        self.cfg = cfg
        self.room_bounds = room_bounds
        self.mode = "explore"
        self.goal: _Goal | None = None
        self.blacklist: list[tuple[float, float]] = []
        self.waypoints: list[tuple[float, float]] = []
        self.patrol_index = 0
        self.patrol_laps = 0
        self._next_plan_s = -1.0
        self._force = True
        self.events: list[str] = []
        self.covered_at_s: float | None = None
        self.plans = 0

    def request_replan(self) -> None:
        self._force = True

    def _blacklisted(self, xy) -> bool:
        r = self.cfg.blacklist_radius_m
        return any(math.dist(xy, b) < r for b in self.blacklist)

    def plan(self, t_s: float, pose, grid, discs) -> None:
        cfg = self.cfg
        self.plans += 1
        # A robot already inside a keep-out zone (an object found close by) walks out of it:
        # that zone is passable at a rising cost, never a goal (it does not shrink: a zone
        # that shrank to where the robot stands let it creep in further at every re-plan).
        inside = [d for d in discs if math.dist(pose[:2], d[:2]) < d[2]]
        hard = [d for d in discs if math.dist(pose[:2], d[:2]) >= d[2]]
        pg = pool_grid(
            grid.logodds,
            grid.origin,
            grid.res,
            grid.cfg.known_logodds,
            self.room_bounds,
            cfg.plan_resolution_m,
            cfg,
            hard,
            inside,
        )
        start = pg.cell(pose[0], pose[1])
        dist, parent = wavefront(pg.cost, start)
        reachable = np.isfinite(dist)
        goal_cell = None
        # Hysteresis: a patrolling robot goes back to exploring only for a real frontier.
        min_cells = cfg.frontier_min_cells * (2 if self.mode == "patrol" else 1)
        clusters = frontier_clusters(pg, reachable, min_cells)
        best = None
        for cells in clusters:
            d = dist[cells[:, 0], cells[:, 1]]
            order = np.argsort(d)
            for i in order[:10]:
                xy = pg.center(*cells[i])
                if self._blacklisted(xy):
                    continue
                score = d[i] * pg.res - 0.05 * len(cells) * pg.res / 0.1
                if best is None or score < best[0]:
                    best = (score, tuple(cells[i]), xy)
                break
        if best is not None:
            if self.mode != "explore":
                self.events.append("New frontier found - exploring again")
            self.mode = "explore"
            goal_cell = best[1]
            if (
                self.goal is None
                or self.goal.kind != "frontier"
                or math.dist(self.goal.xy, best[2]) > 0.3
            ):
                self.goal = _Goal(best[2], "frontier", t_s)
        else:
            if self.mode == "explore":
                self.covered_at_s = t_s if self.covered_at_s is None else self.covered_at_s
                self.events.append("Room covered - no frontier left, starting the patrol route")
                self.waypoints = patrol_waypoints(
                    pg, reachable, cfg.patrol_spacing_m, cfg.patrol_clearance_m, (pose[0], pose[1])
                )
                self.patrol_index = 0
                self.goal = None
            self.mode = "patrol"
            if not self.waypoints:
                self.waypoints = patrol_waypoints(
                    pg, reachable, cfg.patrol_spacing_m, cfg.patrol_clearance_m, (pose[0], pose[1])
                )
            # The next waypoint that is reachable and not where the robot already stands. A
            # robot boxed in at its only reachable waypoint (keep-out zones around it) used to
            # reach it again on every tick, re-plan at 20 Hz and count a patrol lap each time;
            # now it stands and scans until the next plan.
            n = len(self.waypoints)
            for j in range(n):
                wp = self.waypoints[(self.patrol_index + j) % n]
                cell = pg.cell(*wp)
                if np.isfinite(dist[cell]) and math.dist(wp, pose[:2]) > cfg.waypoint_reach_m:
                    for _ in range(j):
                        self._next_waypoint()
                    goal_cell = cell
                    if self.goal is None or self.goal.xy != wp:
                        self.goal = _Goal(wp, "waypoint", t_s)
                    break
            else:
                self.goal = None
        if goal_cell is not None and self.goal is not None:
            path_cells = extract_path(parent, dist.shape, goal_cell)
            self.goal.path = [pg.center(*c) for c in path_cells]

    def _next_waypoint(self) -> None:
        self.patrol_index += 1
        if self.waypoints and self.patrol_index % len(self.waypoints) == 0:
            self.patrol_laps += 1

    def step(self, t_s: float, pose, grid, discs=()) -> Drive:
        cfg = self.cfg
        self.events = []
        x, y, th = pose
        if self.goal is not None:
            remaining = _path_remaining(self.goal.path, (x, y))
            reach = cfg.frontier_reach_m if self.goal.kind == "frontier" else cfg.waypoint_reach_m
            timed_out = t_s - self.goal.t0_s > cfg.goal_timeout_s
            if remaining <= reach and self.goal.kind == "frontier" and not timed_out:
                # Near a frontier: face it so that the camera sees it, then it is done.
                err = wrap(math.atan2(self.goal.xy[1] - y, self.goal.xy[0] - x) - th)
                if abs(err) > cfg.face_tolerance_rad and math.dist((x, y), self.goal.xy) > 0.05:
                    wz = math.copysign(cfg.turn_rate_radps, err)
                    return Drive(0.0, wz, 0.0, self.mode, self.goal.xy)
            if remaining <= reach or timed_out:
                if self.goal.kind == "frontier":
                    self.blacklist.append(self.goal.xy)
                else:
                    self._next_waypoint()
                if timed_out:
                    self.events.append(
                        f"Goal ({self.goal.xy[0]:.2f}, {self.goal.xy[1]:.2f}) not reached - skipping it"
                    )
                self.goal = None
                self._force = True
        if self._force or t_s >= self._next_plan_s:
            self._force = False
            self._next_plan_s = t_s + cfg.replan_s
            self.plan(t_s, pose, grid, discs)
        sway = cfg.head_sway_rad * math.sin(2 * math.pi * t_s / cfg.head_sway_period_s)
        if self.goal is None or len(self.goal.path) < 2:
            return Drive(
                0.0,
                cfg.turn_rate_radps * 0.5,
                sway,
                "idle" if self.goal is None else self.mode,
                None if self.goal is None else self.goal.xy,
            )
        lx, ly = _lookahead(self.goal.path, (x, y), cfg.lookahead_m)
        err = wrap(math.atan2(ly - y, lx - x) - th)
        wz = max(-cfg.turn_rate_radps, min(cfg.turn_rate_radps, 2.0 * err))
        if abs(err) > cfg.turn_in_place_rad:
            return Drive(0.0, wz, 0.0, self.mode, self.goal.xy)
        vx = cfg.speed_mps * max(0.3, 1.0 - abs(err) / cfg.turn_in_place_rad)
        return Drive(vx, wz, sway, self.mode, self.goal.xy)


def _nearest_index(path, xy) -> int:
    return min(
        range(len(path)), key=lambda i: (path[i][0] - xy[0]) ** 2 + (path[i][1] - xy[1]) ** 2
    )


def _path_remaining(path, xy) -> float:
    if not path:
        return 0.0
    i = _nearest_index(path, xy)
    rest = math.dist(xy, path[i])
    for a, b in zip(path[i:], path[i + 1 :], strict=False):
        rest += math.dist(a, b)
    return rest


def _lookahead(path, xy, dist_m: float) -> tuple[float, float]:
    i = _nearest_index(path, xy)
    acc = 0.0
    for a, b in zip(path[i:], path[i + 1 :], strict=False):
        acc += math.dist(a, b)
        if acc >= dist_m:
            return b
    return path[-1]
