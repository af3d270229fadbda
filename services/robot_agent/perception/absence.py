"""Absence of known hazards: the evidence for a "gone" report (the registry's "cleared").

A robot that knows a hazard (its own or another robot's, from the registry) and has it in
its camera's view, in range and not hidden, but does not detect its class near it in many
consecutive frames, reports it gone. Per frame and known hazard:

- *in view*: its floor point projects inside the image, ``border_px`` away from every edge
  (the detector drops blobs cut by the bottom border), in front of the camera, within the
  class's reliable detection range (the limits stay below the measured ranges:
  docs/experiments-robot_agent.md) and beyond ``min_range_m``;
- *not hidden*: the sight line (camera to hazard, minus the object's own radius) crosses no
  planned wall and no planned furniture footprint grown by ``occluder_margin_m`` (the plan
  is what the agent knows; a moved piece may stand a little off), and no sonar echo in the
  cone the hazard lies in is shorter than the hazard (something unplanned in front: the
  other robot);
- *seen*: a detection of its class family (a fire misread as a red object still counts)
  whose located centre is within ``match_radius_m``, or whose box (grown by ``border_px``)
  holds the hazard's pixel (a detection that could not be located).

A frame in view and not seen is a miss; a frame seen resets the count; a frame not in view
(or hidden) leaves the count, unless the hazard has been out of view for longer than
``max_gap_s`` (the misses must be a consecutive look, not scattered glances). After
``min_missed_frames`` misses spanning ``min_missed_s``, begun at least ``after_seen_s``
after the registry's last sighting of it (the registry's own rule), a :class:`GoneReport` is
produced and the count restarts (a report the registry ignores is followed by another only
after a new full look; a cleared hazard leaves the known list and is no longer watched).

Pure: pose, head angles, intrinsics, detections and hazards in, reports out. No zenoh.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from shared.codec import check
from shared.robot_model import NAO, Intrinsics, NaoGeometry, project_world_point
from shared.scenario import Plan

# Hazard type -> detection kinds that show it.
DETECTED_BY = {
    "fire": ("fire", "red_object"),
    "bottle": ("bottle",),
    "plate": ("plate",),
    "misplaced_object": ("toy",),
}


@dataclass(frozen=True)
class AbsenceConfig:
    min_missed_frames: int = 20  # consecutive in-view frames without it (2 s at 10 Hz)
    min_missed_s: float = 1.5  # ...spanning at least this long (a guard for faster cameras)
    max_gap_s: float = 0.5  # out of view longer than this restarts the count
    min_range_m: float = 0.6  # nearer, a floor object leaves the view at the bottom
    # Reliable detection ranges per class (replay of the default home: plates found up to
    # 2.9 m, bottles and the fire up to 3.8 m, the toy up to 4.5 m; 95th percentiles 2.6,
    # 3.3, 3.6, 4.1 m).
    max_range_fire_m: float = 3.5
    max_range_bottle_m: float = 3.0
    max_range_plate_m: float = 2.2
    max_range_object_m: float = 3.0
    border_px: int = 20  # the hazard's pixel this far inside the image
    match_radius_m: float = 0.6  # a detection this close to the hazard is a sighting
    occluder_margin_m: float = 0.15  # planned furniture grown by this for occlusion
    object_radius_m: float = 0.2  # the sight line stops this short of the hazard's centre
    sonar_margin_m: float = 0.3  # an echo this much shorter than the hazard hides it
    # The misses must begin this long after the registry's last sighting (the registry's
    # gone_after_seen_s: it ignores earlier ones).
    after_seen_s: float = 1.0

    def __post_init__(self) -> None:
        check(self.min_missed_frames >= 1, "min_missed_frames", "must be >= 1")
        check(self.min_missed_s >= 0 and self.max_gap_s >= 0, "min_missed_s", "must be >= 0")
        check(
            0
            <= self.min_range_m
            < min(
                self.max_range_fire_m,
                self.max_range_bottle_m,
                self.max_range_plate_m,
                self.max_range_object_m,
            ),
            "min_range_m",
            "must be >= 0 and below every max range",
        )
        check(self.border_px >= 0 and self.match_radius_m > 0, "match_radius_m", "must be > 0")

    def max_range_m(self, hazard_type: str) -> float:
        return {
            "fire": self.max_range_fire_m,
            "bottle": self.max_range_bottle_m,
            "plate": self.max_range_plate_m,
        }.get(hazard_type, self.max_range_object_m)


@dataclass(frozen=True)
class WatchedHazard:
    """What the agent knows of a hazard (from the registry)."""

    hazard_id: str
    hazard_type: str
    xy: tuple[float, float]
    last_seen_t_s: float  # the registry's latest sighting


@dataclass(frozen=True)
class SeenBox:
    """One detection of this frame: its kind, box (x, y, w, h px) and located centre."""

    kind: str
    bbox: tuple[int, int, int, int]
    xy: tuple[float, float] | None = None


@dataclass(frozen=True)
class GoneReport:
    hazard_id: str
    hazard_type: str
    xy: tuple[float, float]
    missed_since_t_s: float  # first frame of the consecutive misses
    missed_frames: int
    t_s: float


@dataclass
class _Watch:
    misses: int = 0
    since_t_s: float = 0.0
    last_in_view_t_s: float = -math.inf


@dataclass
class FrameView:
    """Why each known hazard was or was not counted in the last frame (tests, logging)."""

    # id -> seen / miss / out (of the image) / far / hidden (plan, teammate) / echo (sonar)
    status: dict[str, str] = field(default_factory=dict)


def _hidden_by_discs(a, b, discs) -> bool:
    """Does a disc (a teammate's body) stand on the sight line from ``a`` to ``b``?"""
    a, d = np.asarray(a, float), np.subtract(b, a)
    n2 = float(d @ d)
    for c, r in discs:
        if n2 <= 0:
            return False
        s = float(np.clip((np.asarray(c, float) - a) @ d / n2, 0.0, 1.0))
        if s * math.sqrt(n2) < math.sqrt(n2) - r and np.hypot(*(a + s * d - c)) <= r:
            return True
    return False


def _segment_hits_rect(a, b, centre, half, yaw: float) -> bool:
    """Does the segment a-b cross the rectangle (centre, half sizes, yaw)?"""
    return _segment_rect_entry(a, b, centre, half, yaw) is not None


def _segment_rect_entry(a, b, centre, half, yaw: float) -> float | None:
    """Where (0..1 along a-b) the segment enters the rectangle (centre, half sizes, yaw);
    None if it misses it (Liang-Barsky clipping)."""
    c, s = math.cos(yaw), math.sin(yaw)
    pa = (
        (a[0] - centre[0]) * c + (a[1] - centre[1]) * s,
        -(a[0] - centre[0]) * s + (a[1] - centre[1]) * c,
    )
    pb = (
        (b[0] - centre[0]) * c + (b[1] - centre[1]) * s,
        -(b[0] - centre[0]) * s + (b[1] - centre[1]) * c,
    )
    t0, t1 = 0.0, 1.0
    for k in range(2):
        d = pb[k] - pa[k]
        for p, q in ((-d, pa[k] + half[k]), (d, half[k] - pa[k])):
            if abs(p) < 1e-12:
                if q < 0:
                    return None
                continue
            r = q / p
            if p < 0:
                t0 = max(t0, r)
            else:
                t1 = min(t1, r)
            if t0 > t1:
                return None
    return t0


class AbsenceMonitor:
    def __init__(
        self, plan: Plan | None, cfg: AbsenceConfig | None = None, geom: NaoGeometry = NAO
    ):
        self.cfg = cfg or AbsenceConfig()
        self.geom = geom
        m = self.cfg.occluder_margin_m
        # Occluders as rectangles (centre, half sizes, yaw): walls and furniture of the plan.
        self._rects: list[tuple[tuple[float, float], tuple[float, float], float]] = []
        if plan is not None:
            for w in plan.walls:
                (x0, y0), (x1, y1) = w.start_m, w.end_m
                length = math.dist(w.start_m, w.end_m)
                self._rects.append(
                    (
                        ((x0 + x1) / 2, (y0 + y1) / 2),
                        (length / 2, w.thickness_m / 2),
                        math.atan2(y1 - y0, x1 - x0),
                    )
                )
            walls = list(self._rects)
            for f in plan.furniture:
                self._rects.append(
                    (
                        (f.center_m[0], f.center_m[1]),
                        (f.size_m[0] / 2 + m, f.size_m[1] / 2 + m),
                        math.radians(f.yaw_deg),
                    )
                )
        else:
            walls = []
        # The same without the margin: what the sonar should echo from in the planned home.
        self._solid = walls + [
            (tuple(f.center_m), (f.size_m[0] / 2, f.size_m[1] / 2), math.radians(f.yaw_deg))
            for f in (plan.furniture if plan is not None else [])
        ]
        self._watch: dict[str, _Watch] = {}
        self.last_view = FrameView()

    def hidden_by_plan(self, from_xy, to_xy) -> bool:
        """Is the sight line hidden by a planned wall or piece of furniture? It stops
        ``object_radius_m`` short of the target (an object may stand against furniture)."""
        d = np.subtract(to_xy, from_xy)
        n = float(np.hypot(*d))
        if n <= self.cfg.object_radius_m:
            return False
        end = np.asarray(from_xy, float) + d * (1.0 - self.cfg.object_radius_m / n)
        return any(_segment_hits_rect(from_xy, end, c, h, y) for c, h, y in self._rects)

    def planned_echo_m(self, pose, axis_rad: float) -> float:
        """The nearest planned wall or furniture in a sonar cone (fan of rays about the
        robot-relative ``axis_rad``): the range its echo would have in the home as planned."""
        g = self.geom
        x, y, th = pose
        half = math.radians(g.sonar_cone_deg) / 2
        best = g.sonar_max_range_m
        for k in range(7):
            a = th + axis_rad + half * (k / 3.0 - 1.0)
            end = (x + g.sonar_max_range_m * math.cos(a), y + g.sonar_max_range_m * math.sin(a))
            for c, h, yaw in self._solid:
                t = _segment_rect_entry((x, y), end, c, h, yaw)
                if t is not None:
                    best = min(best, t * g.sonar_max_range_m)
        return best

    def _hidden_by_sonar(self, pose, bearing: float, dist: float, sonar) -> bool:
        """An echo in the hazard's cone, shorter than the hazard and than anything planned
        in that cone: something unplanned stands in front (planned things are the sight
        line test's)."""
        g, half = self.geom, math.radians(self.geom.sonar_cone_deg) / 2
        m = self.cfg.sonar_margin_m
        for side, reading in zip((1.0, -1.0), sonar, strict=True):
            if reading is None:
                continue
            axis = side * math.radians(g.sonar_yaw_deg)
            off = abs((bearing - axis + math.pi) % (2 * math.pi) - math.pi)
            if off <= half and reading < dist - m and reading < self.planned_echo_m(pose, axis) - m:
                return True
        return False

    def _in_view(
        self, hz: WatchedHazard, pose, head_yaw, head_pitch, intr: Intrinsics, sonar, occluders=()
    ) -> tuple[str, tuple[float, float] | None]:
        cfg = self.cfg
        x, y, th = pose
        dx, dy = hz.xy[0] - x, hz.xy[1] - y
        dist = math.hypot(dx, dy)
        if not cfg.min_range_m <= dist <= cfg.max_range_m(hz.hazard_type):
            return "far", None
        u, v, depth = project_world_point(
            np.array([hz.xy[0], hz.xy[1], 0.0]), pose, head_yaw, head_pitch, intr, self.geom
        )
        b = cfg.border_px
        if depth <= 0 or not (b <= u <= intr.width - b and b <= v <= intr.height - b):
            return "out", None
        if self.hidden_by_plan((x, y), hz.xy) or _hidden_by_discs((x, y), hz.xy, occluders):
            return "hidden", (u, v)
        bearing = math.atan2(dy, dx) - th
        if self._hidden_by_sonar(pose, bearing, dist, sonar):
            return "echo", (u, v)
        return "view", (u, v)

    def update(
        self,
        t_s: float,
        pose,
        head_yaw: float,
        head_pitch: float,
        intr: Intrinsics,
        hazards: list[WatchedHazard],
        detections: list[SeenBox],
        sonar: tuple[float | None, float | None] = (None, None),
        occluders: Sequence[tuple[tuple[float, float], float]] = (),
    ) -> list[GoneReport]:
        """``occluders``: floor discs (centre, radius) that block the view, e.g. teammates."""
        cfg = self.cfg
        pose = tuple(float(v) for v in pose)
        view = FrameView()
        reports = []
        known = set()
        for hz in hazards:
            kinds = DETECTED_BY.get(hz.hazard_type)
            if kinds is None:
                continue  # e.g. misaligned furniture: not a per-frame detection
            known.add(hz.hazard_id)
            w = self._watch.setdefault(hz.hazard_id, _Watch())
            state, px = self._in_view(hz, pose, head_yaw, head_pitch, intr, sonar, occluders)
            seen = any(d.kind in kinds and self._matches(d, hz, px) for d in detections)
            if seen:  # even when not "in view" by our margins: it is there
                w.misses = 0
                w.last_in_view_t_s = t_s
                view.status[hz.hazard_id] = "seen"
                continue
            view.status[hz.hazard_id] = "miss" if state == "view" else state
            if state != "view":
                if t_s - w.last_in_view_t_s > cfg.max_gap_s:
                    w.misses = 0
                continue
            if w.misses == 0 or t_s - w.last_in_view_t_s > cfg.max_gap_s:
                w.misses, w.since_t_s = 0, t_s
            w.misses += 1
            w.last_in_view_t_s = t_s
            if (
                w.misses >= cfg.min_missed_frames
                and t_s - w.since_t_s >= cfg.min_missed_s
                and w.since_t_s >= hz.last_seen_t_s + cfg.after_seen_s
            ):
                reports.append(
                    GoneReport(hz.hazard_id, hz.hazard_type, hz.xy, w.since_t_s, w.misses, t_s)
                )
                w.misses = 0
        for hid in [h for h in self._watch if h not in known]:
            del self._watch[hid]  # cleared or forgotten
        self.last_view = view
        return reports

    def _matches(self, d: SeenBox, hz: WatchedHazard, px) -> bool:
        if d.xy is not None and math.dist(d.xy, hz.xy) <= self.cfg.match_radius_m:
            return True
        if px is None:
            return False
        x, y, w, h = d.bbox
        b = self.cfg.border_px
        return x - b <= px[0] <= x + w + b and y - b <= px[1] <= y + h + b
