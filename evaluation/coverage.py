"""Ground-truth rasters of a scenario and grid scores, for EVALUATION only (evaluation/metrics.py
and benchmarks): the agent never calls this (it never sees the scenario, only the plan).

Definitions (documented in metrics.json as well):

- *true occupancy*: a cell is occupied when its centre lies in a wall (segment dilated by
  half its thickness), in an actual furniture footprint, within an object's radius, or
  outside every room.
- *free floor of a room*: the room's cells that are not truly occupied, eroded by one cell
  (a cell straddling a boundary is not counted either way).
- *coverage*: the fraction of the room's free floor that the grid holds as observed free
  (log-odds <= -known_logodds after at least one sensor update, footprint included).
- *occupancy accuracy*: over the grid's observed known cells inside the room (bounds grown
  by 0.1 m to include the wall faces), the fraction whose occupied/free call matches the
  true occupancy; free cells touching a true obstacle are skipped (half-covered).
"""

from __future__ import annotations

import math

import numpy as np
from scipy import ndimage

from shared.geometry import polygon_mask, segment_distance


def truth_occupancy(scenario, xx: np.ndarray, yy: np.ndarray) -> np.ndarray:
    occ = np.zeros(xx.shape, bool)
    for w in scenario.walls:
        occ |= segment_distance(xx, yy, w.start_m, w.end_m) <= w.thickness_m / 2
    for f in scenario.furniture:
        occ |= polygon_mask(xx, yy, f.footprint())
    for o in scenario.objects:
        occ |= np.hypot(xx - o.center_m[0], yy - o.center_m[1]) <= o.radius_m
    in_room = np.zeros(xx.shape, bool)
    for r in scenario.rooms:
        in_room |= r.mask(xx, yy)
    return occ | ~in_room


def room_truth_mask(scenario, room_name: str, xx: np.ndarray, yy: np.ndarray) -> np.ndarray:
    """The room's free floor (eroded by one cell)."""
    room = scenario.room(room_name).mask(xx, yy)
    free = room & ~truth_occupancy(scenario, xx, yy)
    return ndimage.binary_erosion(free, iterations=1)


def grid_scores(
    scenario,
    room_name: str,
    logodds: np.ndarray,
    observed: np.ndarray,
    free_since_s: np.ndarray,
    origin,
    res: float,
    known_logodds: float,
    duration_s: float | None = None,
    samples: int = 20,
) -> dict:
    h, w = logodds.shape
    xs = origin[0] + (np.arange(w) + 0.5) * res
    ys = origin[1] + (np.arange(h) + 0.5) * res
    xx, yy = np.meshgrid(xs, ys)
    truth_occ = truth_occupancy(scenario, xx, yy)
    floor = room_truth_mask(scenario, room_name, xx, yy)
    seen = observed > 0
    free = seen & (logodds <= -known_logodds)
    occ = seen & (logodds >= known_logodds)
    n_floor = int(floor.sum())
    coverage = float((free & floor).sum() / n_floor) if n_floor else None
    near = np.zeros(xx.shape, bool)
    for x0, y0, x1, y1 in scenario.room(room_name).rects:
        near |= (xx >= x0 - 0.1) & (xx <= x1 + 0.1) & (yy >= y0 - 0.1) & (yy <= y1 + 0.1)
    edge = ndimage.binary_dilation(truth_occ) & ~truth_occ  # free cells touching an obstacle
    judged = near & (free | occ) & ~edge
    correct = judged & (occ == truth_occ)
    accuracy = float(correct.sum() / judged.sum()) if judged.any() else None
    occ_judged = judged & truth_occ
    t_first = np.where(floor, free_since_s, np.inf)[floor]
    t_first = np.sort(t_first[np.isfinite(t_first)])
    t90 = None
    if n_floor and len(t_first) >= math.ceil(0.9 * n_floor):
        t90 = float(t_first[math.ceil(0.9 * n_floor) - 1])
    end = duration_s if duration_s is not None else (float(t_first[-1]) if len(t_first) else 0.0)
    over_time = []
    if n_floor and end > 0:
        for k in range(1, samples + 1):
            t = end * k / samples
            over_time.append(
                [round(t, 1), round(float(np.searchsorted(t_first, t, "right")) / n_floor, 4)]
            )
    return {
        "coverage": None if coverage is None else round(coverage, 4),
        "time_to_90_coverage_s": None if t90 is None else round(t90, 2),
        "occupancy_accuracy": None if accuracy is None else round(accuracy, 4),
        "occupancy_cells_judged": int(judged.sum()),
        "obstacle_recall": round(float((occ & occ_judged).sum() / occ_judged.sum()), 4)
        if occ_judged.any()
        else None,
        "free_floor_cells": n_floor,
        "coverage_over_time": over_time,
    }
