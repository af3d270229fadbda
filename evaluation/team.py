"""Whole-home team metrics (metrics.json ``team``), for EVALUATION only: they read ground
truth (the scenario, the sim's truth trajectories and statistics) and the team map's snapshots
(``team_map/map_<t>.npz``, written by services/team_map).

Definitions (also written into metrics.json under ``team.definitions``):

- *home free floor*: the union over rooms of each room's true free floor
  (:func:`evaluation.coverage.room_truth_mask`: room minus walls, furniture and objects,
  eroded by one cell), on the team map's lattice.
- *covered by robot r at t*: a free-floor cell that robot r's own grid held as known free
  (log-odds <= -known_logodds) at or before t (the snapshot's ``first_free_s``, known at the
  agents' grid rate, ~2 s). *Covered* = covered by any robot.
- ``time_to_95_coverage_s``: the first t at which 95 % of the home free floor is covered.
- ``share_of_covered``: per robot, the fraction of the covered cells it covered itself (the
  shares add up to more than 1 where robots overlap); ``first_share``: the fraction it
  covered first (ties split evenly; adds up to 1).
- ``redundant_coverage``: of the cells covered by the time 95 % was reached (the run's end if
  never), the fraction covered by more than one robot by then.
- *room seen*: a room is seen at t when some robot's true position is inside it (bins of
  ``ROOM_SEEN_BIN_S``); ``longest_room_unseen_s`` is the longest gap without a robot in some
  room during patrol, i.e. from ``time_to_95_coverage_s`` to the run's end (the whole run
  when 95 % was never reached), a gap reaching the window's ends included. Robots listed in
  ``lost`` (killed) stop counting at their loss time.
- collisions: the sim's per-robot counts, split into robot-robot (``robot_collisions``; a
  contact counts for both robots, so the team's count is half the sum) and the rest.
- hazards: for each true hazard the ``first_seen_t_s`` of the registry hazard matched to it
  (evaluation.metrics.hazard_metrics), and found/total per room.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np

from evaluation.coverage import room_truth_mask
from shared.scenario import Scenario

COVERAGE_TARGET = 0.95
ROOM_SEEN_BIN_S = 0.5
_SNAP_RE = re.compile(r"^map_(\d+(?:\.\d+)?)\.npz$")


def snapshot_paths(run_dir: Path) -> list[Path]:
    """The team map's snapshots, oldest first, the final one last."""
    d = Path(run_dir) / "team_map"
    if not d.is_dir():
        return []
    timed = sorted(
        ((float(m.group(1)), p) for p in d.iterdir() if (m := _SNAP_RE.match(p.name))),
    )
    out = [p for _, p in timed]
    if (d / "map_final.npz").is_file():
        out.append(d / "map_final.npz")
    return out


def load_snapshot(path: Path) -> dict:
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


def lattice_centres(snap: dict) -> tuple[np.ndarray, np.ndarray]:
    h, w = snap["logodds"].shape
    res = float(snap["resolution"])
    ox, oy = (float(v) for v in snap["origin"])
    xs = ox + (np.arange(w) + 0.5) * res
    ys = oy + (np.arange(h) + 0.5) * res
    return np.meshgrid(xs, ys)


def home_floor(scenario: Scenario, xx: np.ndarray, yy: np.ndarray) -> dict[str, np.ndarray]:
    """Each room's true free floor (eroded by one cell) on the lattice."""
    return {r.name: room_truth_mask(scenario, r.name, xx, yy) for r in scenario.rooms}


def _t_at_fraction(times: np.ndarray, n: int, frac: float) -> float | None:
    t = np.sort(times[np.isfinite(times)])
    need = math.ceil(frac * n)
    if n == 0 or len(t) < need or need == 0:
        return None
    return float(t[need - 1])


def coverage_metrics(
    first_free_s: np.ndarray,
    robots: list[str],
    floor: np.ndarray,
    duration_s: float,
    room_floors: dict[str, np.ndarray] | None = None,
    step_s: float = 10.0,
) -> dict:
    """Whole-home coverage from per-robot first-free times ``(k, h, w)`` (inf = never)."""
    ff = np.where(floor[None], first_free_s, np.inf)
    n = int(floor.sum())
    t_any = ff.min(axis=0) if len(robots) else np.full(floor.shape, np.inf)
    covered = np.isfinite(t_any) & floor
    n_cov = int(covered.sum())
    t95 = _t_at_fraction(t_any[floor], n, COVERAGE_TARGET)
    end = float(duration_s)
    steps = max(1, math.ceil(end / step_s)) if end > 0 else 0
    sorted_t = np.sort(t_any[floor][np.isfinite(t_any[floor])])
    over_time = [
        [round(t, 1), round(float(np.searchsorted(sorted_t, t, "right")) / n, 4) if n else None]
        for t in (min(end, step_s * (i + 1)) for i in range(steps))
    ]
    share, first_share = {}, {}
    tied = np.isfinite(ff) & (ff == t_any[None])
    n_tied = np.maximum(tied.sum(axis=0), 1)
    for k, rid in enumerate(robots):
        mine = np.isfinite(ff[k])
        share[rid] = round(float(mine.sum()) / n_cov, 4) if n_cov else None
        first_share[rid] = round(float((tied[k] / n_tied).sum()) / n_cov, 4) if n_cov else None
    t_ref = t95 if t95 is not None else end
    by_then = ff <= t_ref
    seen_by_then = by_then.any(axis=0)
    multi = by_then.sum(axis=0) >= 2
    redundant = float(multi.sum()) / float(seen_by_then.sum()) if seen_by_then.any() else None
    rooms = {}
    for name, rf in (room_floors or {}).items():
        m = int(rf.sum())
        rooms[name] = {
            "free_floor_cells": m,
            "coverage": round(float((covered & rf).sum()) / m, 4) if m else None,
            "time_to_95_coverage_s": _t_at_fraction(t_any[rf], m, COVERAGE_TARGET),
        }
    return {
        "free_floor_cells": n,
        "coverage": round(n_cov / n, 4) if n else None,
        "time_to_95_coverage_s": None if t95 is None else round(t95, 2),
        "coverage_over_time": over_time,
        "share_of_covered": share,
        "first_share": first_share,
        "redundant_coverage": None if redundant is None else round(redundant, 4),
        "redundant_until_s": round(t_ref, 2),
        "rooms": rooms,
    }


def room_unseen_metrics(
    tracks: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]],
    scenario: Scenario,
    t_start_s: float,
    t_end_s: float,
    lost: dict[str, float] | None = None,
    bin_s: float = ROOM_SEEN_BIN_S,
) -> dict:
    """Longest time each room went without a robot inside, over [t_start_s, t_end_s].

    ``tracks``: robot id -> (t, x, y) true positions; ``lost``: robot id -> time from which
    that robot no longer counts (killed)."""
    lost = lost or {}
    nb = max(1, math.ceil((t_end_s - t_start_s) / bin_s))
    names = [r.name for r in scenario.rooms]
    seen = np.zeros((len(names), nb), bool)
    for rid, (t, x, y) in tracks.items():
        keep = (t >= t_start_s) & (t <= t_end_s) & (t < lost.get(rid, math.inf))
        for ti, xi, yi in zip(t[keep], x[keep], y[keep], strict=True):
            room = scenario.room_at(float(xi), float(yi))
            if room is not None:
                b = min(nb - 1, int((ti - t_start_s) / bin_s))
                seen[names.index(room.name), b] = True
    per_room = {}
    for i, name in enumerate(names):
        longest = run = 0
        for s in seen[i]:
            run = 0 if s else run + 1
            longest = max(longest, run)
        per_room[name] = round(longest * bin_s, 2)
    worst = max(per_room, key=lambda name: per_room[name]) if per_room else None
    return {
        "window_s": [round(t_start_s, 2), round(t_end_s, 2)],
        "longest_room_unseen_s": per_room[worst] if worst else None,
        "worst_room": worst,
        "room_unseen_s": per_room,
    }


def collision_metrics(sim_stats: dict | None) -> dict:
    if not sim_stats:
        return {}
    allc = sim_stats.get("collisions", {}) or {}
    rr = sim_stats.get("robot_collisions")
    other = sim_stats.get("other_collisions")
    out: dict = {"collisions_total": int(sum(allc.values()))}
    if rr is not None:
        out["robot_robot_collisions"] = math.ceil(sum(rr.values()) / 2)
        out["robot_robot_collisions_per_robot"] = rr
    if other is not None:
        out["other_collisions"] = int(sum(other.values()))
        out["other_collisions_per_robot"] = other
    return out


def hazard_timing_metrics(hazards: list[dict], scenario: Scenario, matches: list[dict]) -> dict:
    """First detection time of each true hazard and found/total per room."""
    by_id = {h["hazard_id"]: h for h in hazards}
    found = {m["truth_id"]: by_id.get(m["hazard_id"], {}) for m in matches}
    per_hazard: list[dict] = []
    per_room: dict[str, dict] = {}
    for t in scenario.hazards:
        room = scenario.room_at(*t.position_m)
        rname = room.name if room is not None else "(outside)"
        h = found.get(t.id)
        first = h.get("first_seen_t_s") if h is not None else None
        per_hazard.append(
            {
                "truth_id": t.id,
                "type": t.type,
                "room": rname,
                "found": h is not None,
                "first_detection_s": None if first is None else round(float(first), 2),
                "robots": h.get("robots", []) if h else [],
            }
        )
        r = per_room.setdefault(rname, {"truth": 0, "found": 0})
        r["truth"] += 1
        r["found"] += int(h is not None)
    times = [p["first_detection_s"] for p in per_hazard if p["first_detection_s"] is not None]
    return {
        "first_detection": per_hazard,
        "max_time_to_first_detection_s": max(times) if times else None,
        "per_room": per_room,
    }


def _tracks(run_dir: Path, robot_ids: list[str]) -> dict:
    from shared.tum import read_tum

    out = {}
    for rid in robot_ids:
        p = Path(run_dir) / f"truth_{rid}.tum"
        if p.is_file() and p.stat().st_size:
            try:
                t, x, y, _ = read_tum(p)
            except (OSError, ValueError):
                continue
            out[rid] = (t, x, y)
    return out


def compute(
    run_dir: Path,
    scenario: Scenario,
    robot_ids: list[str],
    sim_stats: dict | None,
    hazards: list[dict],
    hazard_matches: list[dict],
    lost: dict[str, float] | None = None,
) -> dict:
    """The ``team`` section of metrics.json."""
    run_dir = Path(run_dir)
    out: dict = {"definitions": __doc__.split("Definitions", 1)[1].strip()}
    duration = float((sim_stats or {}).get("sim_time_s") or 0.0)
    snaps = snapshot_paths(run_dir)
    t95 = None
    if snaps:
        snap = load_snapshot(snaps[-1])
        xx, yy = lattice_centres(snap)
        rooms = home_floor(scenario, xx, yy)
        floor = np.zeros(xx.shape, bool)
        for m in rooms.values():
            floor |= m
        robots = [str(r) for r in snap["robots"]]
        duration = duration or float(snap["t_s"])
        cov = coverage_metrics(snap["first_free_s"], robots, floor, duration, rooms)
        cov["snapshots"] = len(snaps)
        cov["snapshot_t_s"] = float(snap["t_s"])
        out.update(cov)
        t95 = cov["time_to_95_coverage_s"]
    else:
        out["error"] = "no team_map snapshots"
    tracks = _tracks(run_dir, robot_ids)
    if tracks and duration > 0:
        start = t95 if t95 is not None else 0.0
        out["patrol"] = room_unseen_metrics(tracks, scenario, start, duration, lost)
        out["patrol"]["window"] = "after 95 % coverage" if t95 is not None else "whole run"
    out["collisions"] = collision_metrics(sim_stats)
    out["hazards"] = hazard_timing_metrics(hazards, scenario, hazard_matches)
    if lost:
        out["lost_robots"] = lost
    return out
