"""Merging the robots' occupancy grids in the world frame: pure code (arrays, no Zenoh).

Each agent publishes its grid already in the world (plan) frame, placed by its own pose
estimate, as uint8 P(occupied) (``shared.messages.OccupancyGrid``: round(254 p), 255 = never
observed). The merge:

1. puts every grid on one lattice: the union of the grids' extents at the finest resolution,
   anchored at the lowest origin (a grid whose origin or resolution differs is sampled at the
   merged cells' centres, nearest cell);
2. turns each robot's cells into log-odds ``l_r = log(p / (1 - p))`` (p clipped to
   [0.5/254, 253.5/254], so |l| <= 6.2);
3. adds them up, each weighted by how well that robot knows where it is::

       L = sum over robots r that observed the cell of  w_r * l_r
       w_r = 1 / (1 + trace(P_xy,r) / sigma0^2)

   with ``P_xy,r`` the 2x2 position block of the robot's latest pose covariance (m^2) and
   ``sigma0`` the position spread at which a robot counts half (``sigma0_m``). Independent
   evidence adds in log-odds; a robot unsure of its position brings less of it, so on a cell
   where two robots disagree with equal confidence the better-localized one wins. A robot
   whose pose was never heard gets ``missing_pose_weight``.
4. keeps per robot the cells it observed (any value but 255) and the cells it holds as known
   free (``l_r <= -known_logodds``, the agents' own threshold), for evaluation.

``MapMerger`` also remembers, per robot and cell, the first sim time that cell was known free
in that robot's grid (``first_free_s``, inf = never): coverage over time from one snapshot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

UNKNOWN = 255  # shared.messages.GRID_UNKNOWN
P_CLIP = (0.5 / 254.0, 253.5 / 254.0)


@dataclass(frozen=True)
class RobotGrid:
    """One robot's latest grid, as received (cells as on the wire)."""

    robot_id: str
    t_s: float
    origin_m: tuple[float, float]
    resolution_m: float
    cells: np.ndarray  # (h, w) uint8, row 0 south, 255 = never observed
    pos_trace_m2: float | None = None  # trace of the 2x2 position covariance; None: unknown


def pose_weight(pos_trace_m2: float | None, sigma0_m: float, missing: float = 0.5) -> float:
    """w = 1 / (1 + trace(P_xy) / sigma0^2); ``missing`` when no pose was heard."""
    if pos_trace_m2 is None or not math.isfinite(pos_trace_m2):
        return missing
    return 1.0 / (1.0 + max(0.0, pos_trace_m2) / (sigma0_m * sigma0_m))


def cells_to_logodds(cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(log-odds float32, observed bool) of uint8 cells; unobserved cells get 0."""
    cells = np.asarray(cells, dtype=np.uint8)
    observed = cells != UNKNOWN
    p = np.clip(cells.astype(np.float32) / 254.0, *P_CLIP)
    lo = np.log(p / (1.0 - p)).astype(np.float32)
    lo[~observed] = 0.0
    return lo, observed


def logodds_to_cells(logodds: np.ndarray, observed: np.ndarray) -> np.ndarray:
    """uint8 wire cells: round(254 * sigmoid(L)), 255 where nobody observed."""
    p = 1.0 / (1.0 + np.exp(-np.clip(logodds, -30.0, 30.0)))
    out = np.rint(254.0 * p).astype(np.uint8)
    out[~observed] = UNKNOWN
    return out


@dataclass(frozen=True)
class Lattice:
    """The merged map's cells: origin (west, south corner), resolution, shape (h, w)."""

    origin_m: tuple[float, float]
    resolution_m: float
    shape: tuple[int, int]

    def centres(self) -> tuple[np.ndarray, np.ndarray]:
        h, w = self.shape
        xs = self.origin_m[0] + (np.arange(w) + 0.5) * self.resolution_m
        ys = self.origin_m[1] + (np.arange(h) + 0.5) * self.resolution_m
        return xs, ys


def union_lattice(grids: list[RobotGrid], resolution_m: float | None = None) -> Lattice:
    """The lattice covering every grid, at ``resolution_m`` (default: the finest grid's)."""
    if not grids:
        raise ValueError("no grids to merge")
    res = resolution_m or min(g.resolution_m for g in grids)
    x0 = min(g.origin_m[0] for g in grids)
    y0 = min(g.origin_m[1] for g in grids)
    x1 = max(g.origin_m[0] + g.cells.shape[1] * g.resolution_m for g in grids)
    y1 = max(g.origin_m[1] + g.cells.shape[0] * g.resolution_m for g in grids)
    w = max(1, math.ceil((x1 - x0) / res - 1e-6))
    h = max(1, math.ceil((y1 - y0) / res - 1e-6))
    return Lattice((x0, y0), res, (h, w))


def _index(lattice: Lattice, g: RobotGrid) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Merged rows/cols the grid covers and the grid's source rows/cols under their centres."""
    xs, ys = lattice.centres()
    gh, gw = g.cells.shape
    sc = np.floor((xs - g.origin_m[0]) / g.resolution_m + 1e-9).astype(np.int64)
    sr = np.floor((ys - g.origin_m[1]) / g.resolution_m + 1e-9).astype(np.int64)
    cols = np.nonzero((sc >= 0) & (sc < gw))[0]
    rows = np.nonzero((sr >= 0) & (sr < gh))[0]
    return rows, cols, sr[rows], sc[cols]


@dataclass
class Merged:
    """The merge of one set of grids (see the module docstring)."""

    lattice: Lattice
    logodds: np.ndarray  # (h, w) float32, 0 where unobserved
    observed: np.ndarray  # (h, w) bool: observed by any robot
    robots: list[str]
    weights: list[float]
    grid_t_s: list[float]
    observed_by: np.ndarray  # (k, h, w) bool, robots' order
    free_by: np.ndarray  # (k, h, w) bool: known free in that robot's grid

    @property
    def t_s(self) -> float:
        return max(self.grid_t_s) if self.grid_t_s else 0.0

    def cells(self) -> np.ndarray:
        return logodds_to_cells(self.logodds, self.observed)


def merge(
    grids: list[RobotGrid],
    sigma0_m: float = 0.1,
    known_logodds: float = 0.4,
    missing_pose_weight: float = 0.5,
    lattice: Lattice | None = None,
) -> Merged:
    """Merge grids (any origins, extents, resolutions) into one log-odds map."""
    grids = sorted(grids, key=lambda g: g.robot_id)
    lat = lattice or union_lattice(grids)
    h, w = lat.shape
    total = np.zeros((h, w), np.float32)
    observed_by = np.zeros((len(grids), h, w), bool)
    free_by = np.zeros((len(grids), h, w), bool)
    weights = []
    for k, g in enumerate(grids):
        wt = pose_weight(g.pos_trace_m2, sigma0_m, missing_pose_weight)
        weights.append(wt)
        rows, cols, sr, sc = _index(lat, g)
        if not len(rows) or not len(cols):
            continue
        lo, obs = cells_to_logodds(g.cells[np.ix_(sr, sc)])
        block = np.ix_(rows, cols)
        total[block] += np.float32(wt) * lo
        observed_by[k][block] = obs
        free_by[k][block] = obs & (lo <= -known_logodds)
    return Merged(
        lat,
        total,
        np.asarray(observed_by.any(axis=0)),
        [g.robot_id for g in grids],
        weights,
        [float(g.t_s) for g in grids],
        observed_by,
        free_by,
    )


@dataclass
class MapMerger:
    """Holds each robot's latest grid and position uncertainty; merges on demand and keeps,
    per robot and merged cell, the first sim time the cell was known free (``first_free_s``).

    The lattice grows to cover any new grid (first-free times are carried over)."""

    sigma0_m: float = 0.1
    known_logodds: float = 0.4
    missing_pose_weight: float = 0.5
    grids: dict[str, RobotGrid] = field(default_factory=dict)
    pos_trace_m2: dict[str, float] = field(default_factory=dict)
    lattice: Lattice | None = None
    first_free_s: dict[str, np.ndarray] = field(default_factory=dict)
    last: Merged | None = None

    def add_grid(self, g: RobotGrid) -> None:
        old = self.grids.get(g.robot_id)
        if old is not None and g.t_s < old.t_s:
            return  # an older grid arriving late
        self.grids[g.robot_id] = g

    def set_pose(self, robot_id: str, pos_trace_m2: float) -> None:
        self.pos_trace_m2[robot_id] = float(pos_trace_m2)

    def merge(self) -> Merged | None:
        if not self.grids:
            return None
        grids = [
            RobotGrid(
                g.robot_id,
                g.t_s,
                g.origin_m,
                g.resolution_m,
                g.cells,
                self.pos_trace_m2.get(g.robot_id, g.pos_trace_m2),
            )
            for g in self.grids.values()
        ]
        lat = union_lattice(grids)
        if self.lattice is not None and lat != self.lattice:
            lat = union_lattice(grids + [_frame_of(self.lattice)], self.lattice.resolution_m)
        if lat != self.lattice:
            self._regrid(lat)
        m = merge(grids, self.sigma0_m, self.known_logodds, self.missing_pose_weight, lat)
        for k, rid in enumerate(m.robots):
            ff = self.first_free_s.get(rid)
            if ff is None:
                ff = self.first_free_s[rid] = np.full(lat.shape, np.inf, np.float32)
            newly = m.free_by[k] & ~np.isfinite(ff)
            ff[newly] = m.grid_t_s[k]
        self.last = m
        return m

    def _regrid(self, lat: Lattice) -> None:
        old = self.lattice
        self.lattice = lat
        if old is None:
            return
        for rid, ff in self.first_free_s.items():
            new = np.full(lat.shape, np.inf, np.float32)
            r0 = round((old.origin_m[1] - lat.origin_m[1]) / lat.resolution_m)
            c0 = round((old.origin_m[0] - lat.origin_m[0]) / lat.resolution_m)
            h, w = ff.shape
            if old.resolution_m == lat.resolution_m and r0 >= 0 and c0 >= 0:
                new[r0 : r0 + h, c0 : c0 + w] = ff
            self.first_free_s[rid] = new

    def first_free_stack(self, robots: list[str]) -> np.ndarray:
        assert self.lattice is not None
        return np.stack(
            [
                self.first_free_s.get(r, np.full(self.lattice.shape, np.inf, np.float32))
                for r in robots
            ]
        )


def _frame_of(lat: Lattice) -> RobotGrid:
    """An empty grid spanning a lattice (so a grown lattice still covers the old one)."""
    h, w = lat.shape
    return RobotGrid("", 0.0, lat.origin_m, lat.resolution_m, np.full((h, w), UNKNOWN, np.uint8))


def snapshot_arrays(m: Merged, merger: MapMerger, known_logodds: float) -> dict[str, np.ndarray]:
    """What ``team_map/map_<t>.npz`` holds (see the service README)."""
    return {
        "t_s": np.asarray(m.t_s, float),
        "origin": np.asarray(m.lattice.origin_m, float),
        "resolution": np.asarray(m.lattice.resolution_m, float),
        "known_logodds": np.asarray(known_logodds, float),
        "logodds": m.logodds.astype(np.float32),
        "observed": m.observed,
        "robots": np.asarray(m.robots, dtype=str),
        "weights": np.asarray(m.weights, float),
        "grid_t_s": np.asarray(m.grid_t_s, float),
        "observed_by": m.observed_by,
        "free_by": m.free_by,
        "first_free_s": merger.first_free_stack(m.robots),
    }
