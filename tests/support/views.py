"""Views of a generated home's objects for image-level perception checks.

For each object, camera poses at a few distances from which the robot sees it with a clear
line of sight (no wall, furniture or other object on the floor segment between them), the
frames the sim renders there (the flame flickering between them), and the detections
located on the floor. The robot is placed at its true pose (Simulation.place): this checks
the image side of perception (detection, shape, size, location), not localization.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from services.robot_agent.perception import HazardDetector, locate
from shared.geometry import inside_polygon, point_segment_distance
from shared.robot_model import NAO, Intrinsics
from shared.scenario import Scenario, SceneObject

INTR = Intrinsics.from_fovy(320, 240, NAO.fovy_deg(320, 240))
PITCH = 0.38  # the walking head pitch of the motion controller
HAZARD_OF = {"fire": "fire", "bottle": "bottle", "plate": "plate"}


@dataclass(frozen=True)
class Located:
    kind: str  # detection kind
    xy: tuple[float, float]


def clear_views(sc: Scenario, o: SceneObject, dists=(1.2, 2.2), n_dir: int = 24):
    """Up to one robot position per distance with a free line of sight to ``o``."""
    out = []
    for dist in dists:
        for a in np.linspace(-math.pi, math.pi, n_dir, endpoint=False):
            xy = (o.center_m[0] + dist * math.cos(a), o.center_m[1] + dist * math.sin(a))
            room = sc.room_at(*xy)
            if room is None or not room.contains(*xy, margin=0.35):
                continue
            if _blocked(sc, o, xy):
                continue
            out.append(xy)
            break
    return out


def _blocked(sc: Scenario, o: SceneObject, xy) -> bool:
    for t in np.linspace(0.0, 1.0, 40)[:-3]:  # stop short of the object itself
        p = (xy[0] + t * (o.center_m[0] - xy[0]), xy[1] + t * (o.center_m[1] - xy[1]))
        if any(inside_polygon(p, f.footprint()) for f in sc.furniture):
            return True
        if any(point_segment_distance(p, w.start_m, w.end_m) < w.thickness_m for w in sc.walls):
            return True
        for q in sc.objects:
            flat = q.kind in ("rug", "poster")  # seen over (a rug) or off the floor (a poster)
            if q.name != o.name and not flat and math.dist(p, q.center_m) < q.radius_m + 0.1:
                return True
    return any(math.dist(xy, q.center_m) < 0.4 + q.radius_m for q in sc.objects)


def look(sim, xy, target, frames: int = 3) -> list[Located]:
    """Detections of the last of ``frames`` frames from ``xy`` looking at ``target``."""
    yaw = math.atan2(target[1] - xy[1], target[0] - xy[0])
    sim.place("nao1", xy[0], xy[1], yaw, 0.0, PITCH)
    det, dets = HazardDetector(), []
    for k in range(frames):  # camera frames are 2 ticks apart: the flame changes between
        sim.tick += 2
        sim._flicker()
        dets = det.detect(sim.render("nao1").copy(), 0.1 * k)
    out = []
    for d in dets:
        loc = locate(d, (xy[0], xy[1], yaw), 0.0, PITCH, INTR)
        if loc is not None:
            out.append(Located(d.kind, (float(loc[0][0]), float(loc[0][1]))))
    return out


def score_views(sc: Scenario, sim, match_m: float = 0.35) -> dict[str, dict[str, int]]:
    """Per hazard class: views of a true object of the class (``truth``), views where it was
    found (``found``), located detections of the class (``reported``) and those within
    ``match_m`` of a true object of the class (``correct``)."""
    stats = {c: {"truth": 0, "found": 0, "reported": 0, "correct": 0} for c in HAZARD_OF}
    for o in sc.objects:
        for xy in clear_views(sc, o):
            seen = look(sim, xy, o.center_m)
            cls = HAZARD_OF.get(o.kind)
            if cls is not None:
                stats[cls]["truth"] += 1
                if any(s.kind == cls and math.dist(s.xy, o.center_m) <= match_m for s in seen):
                    stats[cls]["found"] += 1
            for s in seen:
                if s.kind not in stats:
                    continue
                stats[s.kind]["reported"] += 1
                if any(
                    HAZARD_OF.get(q.kind) == s.kind and math.dist(s.xy, q.center_m) <= match_m
                    for q in sc.objects
                ):
                    stats[s.kind]["correct"] += 1
    return stats
