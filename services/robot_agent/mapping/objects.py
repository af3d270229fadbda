"""Low floor objects the camera located (plates, bottles, toys, red objects, fire).

The sonar sits 0.3 m up and does not see them, so the camera's per-frame detections are the
only warning. :class:`FloorObjects` keeps one entry per object: its position is an
exponential average that weighs recent sightings most, because they were made from the
current pose estimate, while an average over a minute of sightings lags the drifting
estimate by tens of centimetres (the tracker's fused position is used as well, by the
agent's safety layer: one position that is off must not let the body through). An entry seen once
is tentative and is dropped when not seen again soon (one-frame noise); the safety layer uses
tentative entries too (better a needless stop than a contact), the planner only confirmed
ones. Pure numpy-free Python.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from shared.codec import check
from shared.robot_model import NAO

# Which kinds are one physical family (a red object may turn out to be fire).
# "obstacle": an unplanned low thing of no hazard class (perception.obstacles).
_FAMILY = {
    "fire": "red",
    "red_object": "red",
    "bottle": "bottle",
    "plate": "plate",
    "toy": "toy",
    "obstacle": "obstacle",
}


@dataclass(frozen=True)
class FloorObjectsConfig:
    # A sighting this near an entry of the same family is that entry.
    merge_m: float = 0.35
    # Sightings before an entry is confirmed (the planner's keep-out).
    confirm_observations: int = 2
    # A tentative entry not confirmed within this long is dropped.
    tentative_s: float = 3.0
    # Weight of a new sighting in the position's exponential average (1 = newest only).
    newest_weight: float = 0.35
    # Object radius assumed per family (plates 0.12 m, bottles lying 0.11 m, toys 0.11 m).
    object_radius_m: float = 0.13
    # Red objects (cushion boxes up to 0.24 m half-diagonal) and fires are larger.
    red_radius_m: float = 0.26
    # Extra distance the body keeps from an object's edge (pose and location errors).
    safety_margin_m: float = 0.09

    def __post_init__(self) -> None:
        check(self.merge_m > 0, "merge_m", "must be > 0")
        check(0.0 < self.newest_weight <= 1.0, "newest_weight", "must be in (0, 1]")
        check(self.confirm_observations >= 1, "confirm_observations", "must be >= 1")
        check(self.object_radius_m > 0 and self.red_radius_m > 0, "object_radius_m", "must be > 0")
        check(self.safety_margin_m >= 0, "safety_margin_m", "must be >= 0")


@dataclass
class FloorObject:
    kind: str
    x_m: float
    y_m: float
    first_t_s: float
    last_t_s: float
    observations: int = 1
    counts: dict[str, int] = field(default_factory=dict)

    @property
    def family(self) -> str:
        return _FAMILY.get(self.kind, self.kind)


class FloorObjects:
    def __init__(self, cfg: FloorObjectsConfig | None = None):
        self.cfg = cfg or FloorObjectsConfig()
        self._items: list[FloorObject] = []

    def observe(self, t_s: float, sightings) -> None:
        """sightings: iterable of (kind, (x, y)) located on the floor in the world frame."""
        cfg = self.cfg
        self._items = [
            o
            for o in self._items
            if o.observations >= cfg.confirm_observations or t_s - o.first_t_s <= cfg.tentative_s
        ]
        for kind, xy in sightings:
            if kind not in _FAMILY:
                continue
            x, y = float(xy[0]), float(xy[1])
            fam = _FAMILY[kind]
            near = [
                o
                for o in self._items
                if o.family == fam and math.hypot(o.x_m - x, o.y_m - y) < cfg.merge_m
            ]
            if near:
                o = min(near, key=lambda o: math.hypot(o.x_m - x, o.y_m - y))
                a = cfg.newest_weight
                o.x_m, o.y_m = (1 - a) * o.x_m + a * x, (1 - a) * o.y_m + a * y
                o.last_t_s = t_s
                o.observations += 1
                o.counts[kind] = o.counts.get(kind, 0) + 1
                # Majority class; fire wins ties (its margin is the larger one).
                o.kind = max(o.counts, key=lambda k: (o.counts[k], k == "fire"))
            else:
                self._items.append(FloorObject(kind, x, y, t_s, t_s, 1, {kind: 1}))

    def objects(self, confirmed_only: bool = False) -> list[FloorObject]:
        n = self.cfg.confirm_observations
        return [o for o in self._items if not confirmed_only or o.observations >= n]

    def radius_m(self, obj: FloorObject) -> float:
        return self.cfg.red_radius_m if obj.family == "red" else self.cfg.object_radius_m

    def contact_radius_m(self, obj: FloorObject) -> float:
        """Centre distance at which the body touches the object, plus the safety margin."""
        return NAO.body_radius_m + self.radius_m(obj) + self.cfg.safety_margin_m
