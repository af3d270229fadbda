"""Frontier exploration of the whole home, then a patrol that revisits every room.

Above Algorithm 3 (which stays the reactive safety layer in :mod:`motion`): every
``replan_s`` the occupancy grid is pooled to a coarse planning grid, each cell gets its
clearance from mapped obstacles (Euclidean distance transform) and from known hazards (fire
with the larger margin), and a Dijkstra wavefront runs from the robot over the room's
traversable cells. The planning grid spans the bounding box of all the plan's rooms; the grid
is seeded with the plan's walls, so doors are the only passages between rooms. Exploring:
the goal is the nearest frontier cluster (known-free cells next to unknown ones), weighed by
its size; cells a teammate has seen count as known (:mod:`team`), and a cluster a teammate
claimed with a better (cost, id) costs ``claim_penalty_m`` more; a goal reached or not
reached in time is blacklisted so that an unobservable gap cannot trap the robot. When no
frontier is left the home counts as covered and the robot patrols room by room: the next
room is the one unseen longest (by this robot or a teammate), less a travel-time weight, a
room overdue (unseen longer than ``patrol_overdue_s``) first, among the rooms no teammate
claimed with a better (cost, id); a visit walks that room's lattice waypoints (most
clearance per block), each leg re-planned on the current grid. A new frontier sends it back
to exploring. A pure-pursuit follower turns the path into NAO-like velocities (walk <= 0.2
m/s, turn <= 1 rad/s). Pure numpy/scipy.

Patrol bound: with rooms ``R`` (those this robot patrols), each visit takes at most ``V``
(travel from anywhere plus the room's waypoint tour), a room is unseen for at most
``patrol_overdue_s + 2 V``: once overdue it is the next room chosen (the most overdue
first), after the visit in progress. ``patrol_overdue_s`` must exceed ``(R - 1) V`` for the
cost weighting to matter (else the patrol is plain oldest-first round robin).
"""

from __future__ import annotations

import heapq
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from scipy import ndimage
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from services.robot_agent.mapping.objects import FloorObjectsConfig
from shared.codec import check
from shared.geometry import wrap
from shared.scenario import Room, home_bounds

if TYPE_CHECKING:
    from services.robot_agent.team import TeamState


@dataclass(frozen=True)
class ExplorerConfig:
    # Planning cell side (the occupancy grid is pooled to it).
    plan_resolution_m: float = 0.1
    # NAO's collision radius; a path never comes nearer than this plus a little to a wall.
    robot_radius_m: float = 0.16
    # Wanted clearance from mapped obstacles; cells below it cost much more.
    clearance_m: float = 0.32
    # Hard clearance: cells nearer than this to a mapped obstacle are impassable, so that
    # the planner keeps out of gaps narrower than about twice the sonar guard (0.32 m while
    # driven): in such a gap the sides read at the guard distance, every way out trips it,
    # and no heading reads the turn's clear distance (the seed-32 kitchen wedge). A robot
    # already inside one leaves by the cheapest way out (``escape_radius_m``).
    hard_clearance_m: float = 0.30
    # A cell below the hard clearance is in a gap (impassable) only if no cell with it is
    # within (hard clearance - its clearance) + this many planning cells: beside a single
    # wall a step off the wall is that near.
    gap_tolerance_cells: float = 1.5
    # A robot standing on cells below the hard clearance may cross those it stands in,
    # this far from it (its way out), never a goal.
    escape_radius_m: float = 1.5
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
    # A room visit walks the room's waypoints on this (coarser) lattice.
    patrol_room_spacing_m: float = 2.2
    # Room choice: age (s unseen) minus this weight x travel time (path cost / speed).
    patrol_travel_weight: float = 0.5
    # A room unseen longer than this is visited next (oldest first), whatever the travel.
    patrol_overdue_s: float = 240.0
    # Room claims: a frontier in the room this robot committed to (the room its last
    # frontier opened) costs this much less, so it finishes a room before it leaves it.
    room_commit_m: float = 4.0
    # Plan furniture standing free (not against a wall) is inspected once: the robot walks to
    # a viewpoint this far from its centre (plus half its diagonal) and faces it, so that its
    # outline is in the camera's view (a turned table is found without waiting for chance).
    inspect_distance_m: float = 0.9
    # An inspection competes with frontiers; it costs this much less than a frontier.
    inspect_bonus_m: float = 3.0
    # Views per piece (each from a side at least ``inspect_spread_deg`` around from the
    # others: one side's outline does not tell a turn), and how long each view lasts.
    inspect_views: int = 2
    inspect_spread_deg: float = 70.0
    inspect_dwell_s: float = 6.0
    # Relaxed planning, when a planned room is out of reach: obstacle evidence below this
    # log-odds that is not the plan's walls or furniture is passable, each cell costing
    # ``weak_cost`` times more (the robot goes to look; the sonar layer stays in charge).
    weak_solid_logodds: float = 2.0
    weak_cost: float = 6.0
    # On the relaxed grid a floor object's disc shrinks to its contact radius plus this (the
    # virtual sonar stops the walk at the contact radius: a 1.3 m hallway with a book in it
    # must not stay closed by the planner's wider ``object_margin_m``).
    relaxed_contact_pad_m: float = 0.01
    # A stuck spot: ``stuck_stops`` obstacle stops (the sonar guard) within ``stuck_radius_m``
    # of each other inside ``stuck_window_s`` (a gap narrower than the guarded distance,
    # which the planner's clearance allows): its cells cost ``stuck_cost`` times more for
    # ``stuck_hold_s``, and the goal is dropped, so that the robot goes another way.
    stuck_stops: int = 4
    stuck_radius_m: float = 0.5
    stuck_window_s: float = 90.0
    stuck_cost: float = 10.0
    stuck_hold_s: float = 240.0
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
        check(
            self.robot_radius_m <= self.hard_clearance_m <= self.clearance_m,
            "hard_clearance_m",
            "must be within [robot_radius_m, clearance_m]",
        )
        check(self.escape_radius_m > 0, "escape_radius_m", "must be > 0")
        check(self.gap_tolerance_cells >= 0, "gap_tolerance_cells", "must be >= 0")
        check(self.replan_s > 0, "replan_s", "must be > 0")
        check(self.frontier_min_cells >= 1, "frontier_min_cells", "must be >= 1")
        check(self.relaxed_contact_pad_m >= 0, "relaxed_contact_pad_m", "must be >= 0")
        check(self.stuck_stops >= 2, "stuck_stops", "must be >= 2")
        check(self.stuck_radius_m > 0, "stuck_radius_m", "must be > 0")
        check(self.stuck_cost >= 1.0, "stuck_cost", "must be >= 1")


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
    pocket: np.ndarray | None = None  # narrow cells passable only as the way out (no goal)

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
    weak: tuple[np.ndarray, float] | None = None,
    escape_from: tuple[float, float] | None = None,
) -> PlanGrid:
    """Pool the occupancy grid's cells inside ``room_bounds`` into planning cells.

    ``discs``: (x, y, radius) keep-out zones (hazards, tracked objects). ``soft_discs``: the
    zones the robot is already inside: passable at a cost rising towards their centre (the
    way out is the cheapest path), but never a goal. ``escape_from``: the robot's position;
    cells below the hard clearance are impassable except the narrow pocket it stands in
    (see :func:`narrow_pocket`)."""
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
    soft = np.zeros(occ.shape, bool)
    if weak is not None:
        # Relaxed: weak obstacle evidence (below ``solid``, not the plan's walls or furniture)
        # is passable at a cost: the camera's faint bands must not seal a room for good.
        prior, solid = weak
        psub = np.ones((ny * f, nx * f), bool)
        ppart = prior[iy0 : iy0 + ny * f, ix0 : ix0 + nx * f]
        psub[: ppart.shape[0], : ppart.shape[1]] = ppart
        pblk = psub.reshape(ny, f, nx, f).swapaxes(1, 2).reshape(ny, nx, f * f)
        hard = ((blocks >= solid) | (pblk & (blocks >= known))).any(axis=2)
        soft = occ & ~hard
        occ = np.asarray(hard)
    free = ~occ & ~soft & ((blocks <= -known).sum(axis=2) * 2 >= f * f)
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
    cost = np.where(soft, cost * cfg.weak_cost, cost)
    cost = np.where(clear < cfg.robot_radius_m + 0.02, np.inf, cost)
    # A gap, not the side of one wall: below the hard clearance and farther from a cell with
    # it than stepping straight off the wall would be (near one wall the sonar guard may
    # stop the walk, but turning away clears; only between two it never does).
    wide = clear >= cfg.hard_clearance_m
    to_wide = ndimage.distance_transform_edt(~wide) * pres if wide.any() else np.inf
    off_wall = cfg.hard_clearance_m - clear + cfg.gap_tolerance_cells * pres
    narrow = np.isfinite(cost) & ~wide & (to_wide > off_wall)
    pocket = np.zeros(occ.shape, bool)
    if escape_from is not None and narrow.any():
        ex, ey = escape_from
        near = np.hypot(xx - ex, yy - ey) <= cfg.escape_radius_m
        h, w = occ.shape
        cell = (
            min(max(int((ey - org[1]) / pres), 0), h - 1),
            min(max(int((ex - org[0]) / pres), 0), w - 1),
        )
        if narrow[cell] or not np.isfinite(cost[cell]):
            pocket = narrow_pocket(narrow & near, cell)
    cost = np.where(narrow & ~pocket, np.inf, cost)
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
    return PlanGrid(org, pres, occ, free, unknown, cost.astype(float), clear, keepout, pocket)


def narrow_pocket(narrow: np.ndarray, cell: tuple[int, int]) -> np.ndarray:
    """The 8-connected region of ``narrow`` cells the robot at ``cell`` stands in (or
    touches: the caller asks only when its own cell is narrow or blocked outright): its way
    out of a gap."""
    labels, _ = ndimage.label(narrow, structure=np.ones((3, 3), bool))
    iy, ix = cell
    around = labels[max(iy - 1, 0) : iy + 2, max(ix - 1, 0) : ix + 2]
    ids = np.unique(around[around > 0]) if not labels[iy, ix] else [labels[iy, ix]]
    return np.isin(labels, ids) if len(ids) else np.zeros(narrow.shape, bool)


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


def cluster_room(cells: np.ndarray, unknown: np.ndarray, room_ids: np.ndarray) -> int:
    """The room a frontier cluster opens: the room holding most of the unknown cells next to
    it (a door's frontier opens the room behind the door), else the cluster's own room."""
    h, w = unknown.shape
    votes: list[np.ndarray] = []
    for dy, dx in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        ny = np.clip(cells[:, 0] + dy, 0, h - 1)
        nx = np.clip(cells[:, 1] + dx, 0, w - 1)
        votes.append(room_ids[ny, nx][unknown[ny, nx]])
    v = np.concatenate(votes)
    v = v[v >= 0]
    if len(v) == 0:
        own = room_ids[cells[:, 0], cells[:, 1]]
        own = own[own >= 0]
        return int(np.bincount(own).argmax()) if len(own) else -1
    return int(np.bincount(v).argmax())


def room_entry_costs(
    dist: np.ndarray, room_ids: np.ndarray, names: Sequence[str], res: float
) -> dict[str, float]:
    """Path cost (m) to the nearest reachable cell of each room (0 inside it); unreachable
    rooms are left out. The cost a room claim carries."""
    out = {}
    finite = np.isfinite(dist)
    for k, name in enumerate(names):
        m = (room_ids == k) & finite
        if m.any():
            out[name] = float(dist[m].min() * res)
    return out


def patrol_waypoints(
    pg: PlanGrid,
    reachable: np.ndarray,
    spacing_m: float,
    clearance_m: float,
    start_xy: tuple[float, float],
    known_free: bool = True,
) -> list[tuple[float, float]]:
    """One waypoint per lattice block (the known-free reachable cell of most clearance, if it
    has ``clearance_m``), ordered as a nearest-neighbour loop from ``start_xy``.
    ``known_free=False``: any reachable cell not occupied will do (a room only a teammate
    has seen is unknown in this robot's grid)."""
    ok = (pg.free if known_free else ~pg.occ) & reachable & (pg.clearance_m >= clearance_m)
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
    kind: str  # "frontier", "inspect", "waypoint" or "yield" (out of a teammate's way)
    t0_s: float
    path: list[tuple[float, float]] = field(default_factory=list)
    cost_m: float = 0.0  # planner's path cost (metres, weighted by clearance)
    room: str = ""  # explore: the room the frontier opens; patrol: the room visited
    target: tuple[float, float] | None = None  # inspect: the point to face on arrival
    item: str = ""  # inspect: the piece of furniture
    dwell_t0_s: float | None = None  # inspect: when the robot faced it


def room_mask(room: Room, xx: np.ndarray, yy: np.ndarray) -> np.ndarray:
    """Which points (arrays of x, y) lie in ``room`` (the union of its rectangles: L-shaped
    rooms included); the one place the explorer asks a room's shape."""
    return room.mask(xx, yy)


def room_at(rooms: Sequence[Room], x: float, y: float) -> str | None:
    """The name of the room (x, y) lies in, or None (a wall, a door's gap)."""
    for r in rooms:
        if bool(room_mask(r, np.asarray(x), np.asarray(y))):
            return r.name
    return None


def plan_bounds(rooms: Sequence[Room]) -> tuple[float, float, float, float]:
    """The bounding box of all the rooms: the explorer's planning area."""
    return home_bounds(list(rooms))


class Explorer:
    """Call :meth:`step` every control tick; it re-plans on its own schedule.

    ``bounds``: the planning area (the bounding box of all rooms for a whole-home robot);
    ``rooms``: the plan's rooms, for the room-by-room patrol (none: one lattice loop)."""

    def __init__(
        self,
        cfg: ExplorerConfig,
        bounds: tuple[float, float, float, float],
        rooms: Sequence[Room] = (),
    ):
        self.cfg = cfg
        self.room_bounds = bounds  # the planning area (name kept: tests and tools read it)
        self.rooms = list(rooms)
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
        self.plan_time_s = 0.0  # wall time spent planning (perf_counter)
        self.plan_time_max_s = 0.0
        # Room patrol: each room's waypoints, the visit in progress, last-seen times.
        self.room_points: dict[str, list[tuple[float, float]]] = {}
        self.visit_room: str | None = None
        self.visit_points: list[tuple[float, float]] = []
        self.room_visits = 0
        self.room_seen: dict[str, float] = {r.name: -1.0 for r in self.rooms}
        self.rooms_entered: set[str] = set()
        self.team: TeamState | None = None
        # Yielding: keep-out discs of a teammate's corridor (None: not yielding).
        self.yield_discs: list[tuple[float, float, float]] | None = None
        # Room claims: the room this robot's exploration committed to, room labels per cell.
        self.explore_room: str | None = None
        self._room_ids: tuple | None = None  # (lattice key, ids, xx, yy)
        self.room_cost_m: dict[str, float] = {}  # path cost to enter each room, last plan
        # Plan furniture to inspect: (name, centre, reach radius); done ones are removed.
        self.inspect: list[tuple[str, tuple[float, float], float]] = []
        self.inspected: list[str] = []
        self._views: dict[str, list[float]] = {}  # bearings (from the piece) of its views
        self.relaxed_plans = 0  # plans made on the relaxed grid (a room out of reach)
        self.escape_plans = 0  # plans made standing in a gap below the hard clearance
        self._stops: list[tuple[float, float, float]] = []  # recent obstacle stops (t, x, y)
        self.stuck_spots: list[tuple[float, float, float]] = []  # (x, y, until t_s)
        self.stuck_found = 0
        self._early_events: list[str] = []  # events between two steps (obstacle_stop)

    def request_replan(self) -> None:
        self._force = True

    def _inspect_done(self, name: str, view: float | None = None) -> None:
        """One view of ``name`` taken (its bearing from the piece, or None: give it up)."""
        views = self._views.setdefault(name, [])
        if view is not None:
            views.append(view)
        done = view is None or len(views) >= self.cfg.inspect_views
        if done and any(n == name for n, _, _ in self.inspect):
            self.inspect = [t for t in self.inspect if t[0] != name]
            self.inspected.append(name)

    def abandon_goal(self) -> None:
        """Drop the current goal (blacklisted if a frontier) and re-plan."""
        if self.goal is not None and self.goal.kind == "frontier":
            self.blacklist.append(self.goal.xy)
        if self.goal is not None and self.goal.kind == "inspect":
            self._inspect_done(self.goal.item)
        if self.goal is not None and self.goal.kind == "waypoint":
            self.visit_points = self.visit_points[1:]
        self.goal = None
        self._force = True

    def obstacle_stop(self, t_s: float, xy) -> None:
        """The sonar guard stopped the walk at ``xy``. Enough stops near each other in a
        short time make the spot a stuck spot (see ``stuck_stops``)."""
        cfg = self.cfg
        self._stops = [s for s in self._stops if t_s - s[0] <= cfg.stuck_window_s]
        self._stops.append((t_s, float(xy[0]), float(xy[1])))
        near = [s for s in self._stops if math.dist(s[1:], xy) < cfg.stuck_radius_m]
        if len(near) < cfg.stuck_stops:
            return
        cx = sum(s[1] for s in near) / len(near)
        cy = sum(s[2] for s in near) / len(near)
        self.stuck_spots = [p for p in self.stuck_spots if p[2] > t_s]
        self.stuck_spots.append((cx, cy, t_s + cfg.stuck_hold_s))
        self.stuck_found += 1
        self._stops = [s for s in self._stops if s not in near]
        self._early_events.append(
            f"Stuck near ({cx:.2f}, {cy:.2f}) after {len(near)} obstacle stops - going another way"
        )
        self.abandon_goal()

    def _pool(self, t_s: float, args: tuple, hard, inside, weak=None, xy=None) -> PlanGrid:
        """The planning grid (the robot at ``xy`` may leave the narrow pocket it stands
        in), with the live stuck spots' cells costing more."""
        cfg = self.cfg
        logodds, origin, res, known, bounds = args
        pg = pool_grid(
            logodds, origin, res, known, bounds, cfg.plan_resolution_m, cfg, hard, inside, weak, xy
        )
        spots = [p for p in self.stuck_spots if p[2] > t_s]
        if spots:
            h, w = pg.cost.shape
            xx, yy = np.meshgrid(
                pg.origin[0] + (np.arange(w) + 0.5) * pg.res,
                pg.origin[1] + (np.arange(h) + 0.5) * pg.res,
            )
            for sx, sy, _ in spots:
                near = np.hypot(xx - sx, yy - sy) < cfg.stuck_radius_m
                pg.cost = np.where(near, pg.cost * cfg.stuck_cost, pg.cost)
        return pg

    def set_yield(self, discs: list[tuple[float, float, float]] | None) -> None:
        if (discs is None) != (self.yield_discs is None):
            self._force = True
            if discs is not None and self.goal is not None and self.goal.kind != "yield":
                self.goal = None
        self.yield_discs = discs

    def _blacklist_mask(self, pg: PlanGrid, cells: np.ndarray) -> np.ndarray:
        """Which of ``cells`` lie within ``blacklist_radius_m`` of a blacklisted goal."""
        out = np.zeros(len(cells), bool)
        if not self.blacklist:
            return out
        x = pg.origin[0] + (cells[:, 1] + 0.5) * pg.res
        y = pg.origin[1] + (cells[:, 0] + 0.5) * pg.res
        r = self.cfg.blacklist_radius_m
        for bx, by in self.blacklist:
            out |= np.hypot(x - bx, y - by) < r
        return out

    def _blacklisted(self, xy) -> bool:
        r = self.cfg.blacklist_radius_m
        return any(math.dist(xy, b) < r for b in self.blacklist)

    def _room_id_grid(self, pg: PlanGrid) -> np.ndarray:
        """Each planning cell's room index (-1: none), cached for the grid's lattice."""
        key = (pg.origin, pg.res, pg.occ.shape)
        if self._room_ids is None or self._room_ids[0] != key:
            xs = pg.origin[0] + (np.arange(pg.occ.shape[1]) + 0.5) * pg.res
            ys = pg.origin[1] + (np.arange(pg.occ.shape[0]) + 0.5) * pg.res
            xx, yy = np.meshgrid(xs, ys)
            ids = np.full(pg.occ.shape, -1, np.int32)
            for k, room in enumerate(self.rooms):
                ids[(ids < 0) & room_mask(room, xx, yy)] = k
            self._room_ids = (key, ids, xx, yy)
        return self._room_ids[1]

    def _room_name(self, k: int) -> str:
        return self.rooms[k].name if 0 <= k < len(self.rooms) else ""

    def _room_score(self, t_s: float, room: str, penalty: float, xy) -> float:
        """A candidate's score change for its room: the committed room costs less, a room (or
        a goal) a teammate claimed better costs ``penalty`` more."""
        out = -self.cfg.room_commit_m if room and room == self.explore_room else 0.0
        if self.team is not None:
            mine = self.room_cost_m.get(room, 0.0)
            if (
                self.team.room_taken(t_s, room, mine, "explore") is not None
                or self.team.goal_taken(t_s, xy, mine) is not None
            ):
                out += penalty
        return out

    def _viewpoint(self, pg: PlanGrid, dist, centre, reach: float, views=()):
        """The cheapest reachable cell with clearance about ``reach`` from ``centre``: where
        the camera has the whole piece of furniture in view, at least ``inspect_spread_deg``
        around from the earlier ``views`` (bearings from the centre). None when none."""
        assert self._room_ids is not None
        xx, yy = self._room_ids[2], self._room_ids[3]
        r = np.hypot(xx - centre[0], yy - centre[1])
        ok = (r >= reach) & (r <= reach + 0.6) & np.isfinite(dist) & ~pg.occ
        if len(views):
            bearing = np.arctan2(yy - centre[1], xx - centre[0])
            spread = math.radians(self.cfg.inspect_spread_deg)
            for v in views:
                ok &= np.abs(np.angle(np.exp(1j * (bearing - v)))) >= spread
        ok &= pg.clearance_m >= self.cfg.clearance_m
        if pg.keepout is not None:
            ok &= ~pg.keepout
        if not ok.any():
            return None
        d = np.where(ok, dist, np.inf)
        iy, ix = np.unravel_index(int(np.argmin(d)), d.shape)
        return (int(iy), int(ix)), float(d[iy, ix] * pg.res)

    def _seen_age(self, name: str, t_s: float) -> float:
        seen = self.room_seen.get(name, -1.0)
        if self.team is not None:
            seen = max(seen, self.team.room_seen.get(name, -1.0))
        return t_s - seen if seen >= 0 else 1e6

    def plan(self, t_s: float, pose, grid, discs, relaxed_discs=None) -> None:
        t0 = time.perf_counter()
        try:
            self._plan(t_s, pose, grid, discs, relaxed_discs)
        finally:
            dt = time.perf_counter() - t0
            self.plan_time_s += dt
            self.plan_time_max_s = max(self.plan_time_max_s, dt)

    def _plan(self, t_s: float, pose, grid, discs, relaxed_discs=None) -> None:
        cfg = self.cfg
        self.plans += 1
        discs = list(discs)
        yielding = self.yield_discs is not None
        if yielding:
            discs += self.yield_discs or []
        # A robot already inside a keep-out zone (an object found close by) walks out of it:
        # that zone is passable at a rising cost, never a goal (it does not shrink: a zone
        # that shrank to where the robot stands let it creep in further at every re-plan).
        inside = [d for d in discs if math.dist(pose[:2], d[:2]) < d[2]]
        hard = [d for d in discs if math.dist(pose[:2], d[:2]) >= d[2]]
        args = (grid.logodds, grid.origin, grid.res, grid.cfg.known_logodds, self.room_bounds)
        xy = (float(pose[0]), float(pose[1]))
        pg = self._pool(t_s, args, hard, inside, xy=xy)
        start = pg.cell(pose[0], pose[1])
        dist, parent = wavefront(pg.cost, start)
        if self.rooms and not yielding:
            ids = self._room_id_grid(pg)
            costs = room_entry_costs(dist, ids, [r.name for r in self.rooms], pg.res)
            prior = getattr(grid, "prior_occ", None)
            if len(costs) < len(self.rooms) and prior is not None:
                # A planned room is out of reach (the plan says every room is reachable):
                # plan on the relaxed grid, where faint obstacle evidence is passable.
                # Floor objects' discs shrink to their contact discs there (``relaxed_discs``).
                weak = (prior, cfg.weak_solid_logodds)
                if relaxed_discs is not None:
                    rd = list(relaxed_discs)
                    inside = [d for d in rd if math.dist(pose[:2], d[:2]) < d[2]]
                    hard = [d for d in rd if math.dist(pose[:2], d[:2]) >= d[2]]
                pg = self._pool(t_s, args, hard, inside, weak, xy)
                dist, parent = wavefront(pg.cost, start)
                self.relaxed_plans += 1
        # The narrow pocket the robot stands in is its way out, never a goal.
        reachable = np.isfinite(dist)
        if pg.pocket is not None and pg.pocket.any():
            reachable &= ~pg.pocket
            self.escape_plans += 1
        if yielding:
            self._plan_yield(t_s, pose, pg, dist, parent, inside)
            return
        goal_cell = None
        # Cells a teammate has seen are known for the frontier search: not unknown, and free
        # where this robot's grid has no obstacle (the frontier of the team's knowledge runs
        # through cells only the teammate has seen).
        search = pg
        if self.team is not None:
            seen = self.team.seen_on(pg.origin, pg.res, pg.occ.shape)
            if seen is not None:
                search = PlanGrid(
                    pg.origin,
                    pg.res,
                    pg.occ,
                    pg.free | (seen & ~pg.occ),
                    pg.unknown & ~seen,
                    pg.cost,
                    pg.clearance_m,
                    pg.keepout,
                )
        # Hysteresis: a patrolling robot goes back to exploring only for a real frontier.
        min_cells = cfg.frontier_min_cells * (2 if self.mode == "patrol" else 1)
        clusters = frontier_clusters(search, reachable, min_cells)
        ids = self._room_id_grid(pg)
        self.room_cost_m = room_entry_costs(dist, ids, [r.name for r in self.rooms], pg.res)
        # (score, cell, goal xy, room, kind, point to face, furniture name)
        best: tuple[float, tuple, tuple[float, float], str, str, tuple | None, str] | None
        best = None
        penalty = self.team.cfg.claim_penalty_m if self.team is not None else 0.0
        for cells in clusters:
            room = self._room_name(cluster_room(cells, search.unknown, ids))
            d = dist[cells[:, 0], cells[:, 1]]
            # The nearest cell of the cluster that is not blacklisted (all of them: a door's
            # frontier keeps many cells near the goal reached at its middle, and the cells
            # beyond them are the way into the room).
            d = np.where(self._blacklist_mask(pg, cells), np.inf, d)
            i = int(np.argmin(d))
            if not np.isfinite(d[i]):
                continue
            xy = pg.center(*cells[i])
            cost_m = float(d[i] * pg.res)
            score = cost_m - 0.05 * len(cells) * pg.res / 0.1
            score += self._room_score(t_s, room, penalty, xy)
            if best is None or score < best[0]:
                best = (score, tuple(cells[i]), xy, room, "frontier", None, "")
        if clusters:
            # Plan furniture to inspect competes with the frontiers (explore mode only: an
            # inspection alone does not keep the robot from patrolling).
            for name, centre, reach in self.inspect:
                vp = self._viewpoint(pg, dist, centre, reach, self._views.get(name, []))
                if vp is None:
                    continue
                cell, cost_m = vp
                room = self._room_name(int(ids[pg.cell(*centre)]))
                score = cost_m - cfg.inspect_bonus_m
                score += self._room_score(t_s, room, penalty, pg.center(*cell))
                if best is None or score < best[0]:
                    best = (score, cell, pg.center(*cell), room, "inspect", centre, name)
        if best is not None:
            if self.mode != "explore":
                self.events.append("New frontier found - exploring again")
            self.mode = "explore"
            self.visit_room, self.visit_points = None, []
            goal_cell = best[1]
            kind, room = best[4], best[3]
            if (
                self.goal is None
                or self.goal.kind != kind
                or math.dist(self.goal.xy, best[2]) > 0.3
            ):
                self.goal = _Goal(best[2], kind, t_s, target=best[5], item=best[6])
            self.explore_room = room or self.explore_room
            self.goal.room = room
            # The claim's cost is the cost to enter the room (0 inside it): room claims.
            self.goal.cost_m = self.room_cost_m.get(room, float(dist[goal_cell] * pg.res))
        else:
            if self.mode == "explore":
                self.covered_at_s = t_s if self.covered_at_s is None else self.covered_at_s
                self.events.append("Home covered - no frontier left, starting the patrol route")
                self.room_points = {}
                self.visit_room, self.visit_points = None, []
                self.goal = None
            self.mode = "patrol"
            goal_cell = self._plan_patrol(t_s, pose, pg, dist, reachable)
        if goal_cell is not None and self.goal is not None:
            path_cells = extract_path(parent, dist.shape, goal_cell)
            self.goal.path = [pg.center(*c) for c in path_cells]

    def _plan_yield(self, t_s, pose, pg: PlanGrid, dist, parent, inside) -> None:
        """Back out of the teammate's corridor: to the nearest reachable cell outside every
        yield disc with the wanted clearance; already outside, stand and wait."""
        if not inside:
            self.goal = None
            return
        ok = np.isfinite(dist) & (pg.clearance_m >= self.cfg.clearance_m)
        if pg.keepout is not None:
            ok &= ~pg.keepout
        if not ok.any():
            self.goal = None
            return
        d = np.where(ok, dist, np.inf)
        iy, ix = np.unravel_index(int(np.argmin(d)), d.shape)
        cell = (int(iy), int(ix))
        xy = pg.center(*cell)
        self.goal = _Goal(xy, "yield", t_s, cost_m=float(d[cell] * pg.res))
        self.goal.path = [pg.center(*c) for c in extract_path(parent, dist.shape, cell)]

    def _room_waypoints(self, pg: PlanGrid, reachable, pose) -> None:
        cfg = self.cfg
        xs = pg.origin[0] + (np.arange(pg.occ.shape[1]) + 0.5) * pg.res
        ys = pg.origin[1] + (np.arange(pg.occ.shape[0]) + 0.5) * pg.res
        xx, yy = np.meshgrid(xs, ys)
        for room in self.rooms:
            inroom = reachable & room_mask(room, xx, yy)
            pts = patrol_waypoints(
                pg,
                inroom,
                cfg.patrol_room_spacing_m,
                cfg.patrol_clearance_m,
                (pose[0], pose[1]),
                known_free=False,
            )
            if pts:
                self.room_points[room.name] = pts

    def _plan_patrol(self, t_s, pose, pg: PlanGrid, dist, reachable):
        cfg = self.cfg
        if not self.rooms:
            return self._plan_loop(t_s, pose, pg, dist, reachable)
        if not self.room_points:
            self._room_waypoints(pg, reachable, pose)
        # Drop the visit's waypoints that are reached or unreachable now.
        while self.visit_points and (
            not np.isfinite(dist[pg.cell(*self.visit_points[0])])
            or math.dist(self.visit_points[0], pose[:2]) <= cfg.waypoint_reach_m
        ):
            self.visit_points.pop(0)
        if not self.visit_points:
            if self.visit_room is not None:
                self.room_visits += 1
                self.patrol_laps = self.room_visits // max(1, len(self.room_points))
            # The rooms' waypoints anew for each choice: the grid has changed since.
            self.room_points = {}
            self._room_waypoints(pg, reachable, pose)
            self.visit_room = self._next_room(t_s, pose, pg, dist)
            if self.visit_room is None:
                self.goal = None
                return None
            self.visit_points = list(self.room_points[self.visit_room])
            # Start the tour at the room's waypoint nearest to the robot.
            j = min(
                range(len(self.visit_points)),
                key=lambda i: dist[pg.cell(*self.visit_points[i])],
            )
            self.visit_points = self.visit_points[j:] + self.visit_points[:j]
            self.events.append(f"Patrol: visiting the {self.visit_room}")
        wp = self.visit_points[0]
        cell = pg.cell(*wp)
        if not np.isfinite(dist[cell]):
            self.goal = None
            return None
        if self.goal is None or self.goal.xy != wp:
            self.goal = _Goal(wp, "waypoint", t_s)
        self.goal.cost_m = float(dist[cell] * pg.res)
        self.goal.room = self.visit_room or ""
        return cell

    def _next_room(self, t_s, pose, pg: PlanGrid, dist) -> str | None:
        cfg = self.cfg
        cands: list[tuple[bool, bool, float, str]] = []
        for name, pts in self.room_points.items():
            c = min(float(dist[pg.cell(*p)]) for p in pts)
            if not math.isfinite(c):
                continue
            cost_m = c * pg.res
            age = self._seen_age(name, t_s)
            # A room a teammate patrols or still explores (with a better claim) is its.
            taken = self.team is not None and (
                self.team.room_taken(t_s, name, cost_m) is not None
                or self.team.room_taken(t_s, name, cost_m, "explore") is not None
            )
            overdue = age > cfg.patrol_overdue_s
            score = age if overdue else age - cfg.patrol_travel_weight * cost_m / cfg.speed_mps
            cands.append((taken, not overdue, -score, name))
        if not cands:
            return None
        cands.sort()
        # The room the robot stands in is seen already: not the next one when another exists.
        here = room_at(self.rooms, pose[0], pose[1])
        for cand in cands:
            if cand[3] != here or len(cands) == 1:
                return cand[3]
        return cands[0][3]

    def _plan_loop(self, t_s, pose, pg: PlanGrid, dist, reachable):
        """No rooms known: one lattice loop through the whole area (the old patrol)."""
        cfg = self.cfg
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
                if self.goal is None or self.goal.xy != wp:
                    self.goal = _Goal(wp, "waypoint", t_s)
                self.goal.cost_m = float(dist[cell] * pg.res)
                return cell
        self.goal = None
        return None

    def _next_waypoint(self) -> None:
        if self.rooms:
            if self.visit_points:
                self.visit_points.pop(0)
            return
        self.patrol_index += 1
        if self.waypoints and self.patrol_index % len(self.waypoints) == 0:
            self.patrol_laps += 1

    def step(self, t_s: float, pose, grid, discs=(), relaxed_discs=None) -> Drive:
        """One control step. ``relaxed_discs``: the keep-out discs for the relaxed grid
        (floor objects' discs shrunk to contact; None: ``discs``)."""
        cfg = self.cfg
        self.events, self._early_events = self._early_events, []
        x, y, th = pose
        here = room_at(self.rooms, x, y) if self.rooms else None
        if here is not None:
            self.room_seen[here] = t_s
            if here not in self.rooms_entered:
                self.rooms_entered.add(here)
        if self.goal is not None:
            remaining = _path_remaining(self.goal.path, (x, y))
            reach = {"frontier": cfg.frontier_reach_m, "yield": 0.1}.get(
                self.goal.kind, cfg.waypoint_reach_m
            )
            timed_out = t_s - self.goal.t0_s > cfg.goal_timeout_s
            facing = self.goal.kind in ("frontier", "inspect")
            if remaining <= reach and facing and not timed_out:
                # Near a frontier (or a viewpoint): face it (the furniture) so that the camera
                # sees it, then it is done.
                tx, ty = self.goal.target or self.goal.xy
                err = wrap(math.atan2(ty - y, tx - x) - th)
                if abs(err) > cfg.face_tolerance_rad and math.dist((x, y), (tx, ty)) > 0.05:
                    wz = math.copysign(cfg.turn_rate_radps, err)
                    return Drive(0.0, wz, 0.0, self.mode, self.goal.xy)
                if self.goal.kind == "inspect":
                    # Facing the piece: stand and look (the head sways over it) a while.
                    if self.goal.dwell_t0_s is None:
                        self.goal.dwell_t0_s = t_s
                    if t_s - self.goal.dwell_t0_s < cfg.inspect_dwell_s:
                        sway = cfg.head_sway_rad * math.sin(
                            2 * math.pi * t_s / cfg.head_sway_period_s
                        )
                        return Drive(0.0, 0.0, sway, self.mode, self.goal.xy)
            if remaining <= reach or timed_out:
                if self.goal.kind == "frontier":
                    self.blacklist.append(self.goal.xy)
                elif self.goal.kind == "inspect":
                    tx, ty = self.goal.target or self.goal.xy
                    view = None if timed_out else math.atan2(y - ty, x - tx)
                    self._inspect_done(self.goal.item, view)
                elif self.goal.kind == "waypoint":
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
            self.plan(t_s, pose, grid, discs, relaxed_discs)
        sway = cfg.head_sway_rad * math.sin(2 * math.pi * t_s / cfg.head_sway_period_s)
        if self.yield_discs is not None and (self.goal is None or len(self.goal.path) < 2):
            return Drive(0.0, 0.0, sway, self.mode, None)  # give way: stand still, look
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
