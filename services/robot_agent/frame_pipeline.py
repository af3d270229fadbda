"""One camera frame of the agent as a pipeline of named stages.

:meth:`services.robot_agent.core.AgentCore.on_camera` runs them in this order (the order is
part of the result: each stage may learn what a later one uses):

1. :class:`HazardStage`: hazard detections (Algorithm 2), located on the floor with the pose
   covariance; what a teammate's body explains is dropped (:class:`TeammateStage`).
2. :class:`AbsenceStage`: known hazards in view and not detected for many frames: "gone".
3. :class:`TrackStage`: the hazard tracker's update; its events become alerts (a retraction
   as status "gone").
4. :class:`FeatureStage`: ORB features, the feature map (Algorithm 1) and the estimator's
   feature update.
5. :class:`FloorStage`: Laplacian edges, the floor boundary (which learns the floor's
   colours) and the occupancy grid's camera rays.
6. :class:`ObstacleStage`: unplanned low obstacles (uses the floor colours just learnt), on
   every ``ObstacleConfig.every_frames``-th frame.
7. :class:`PlacementStage`: misplaced objects and misaligned furniture against the plan (the
   furniture evidence of ``AgentConfig.furniture_batch_frames`` frames fed at once).

Per-frame CPU of each stage: benchmarks/frame_budget.py.

Every stage takes a :class:`FrameContext` (the frame, the pose and covariance at its start,
the head angles and intrinsics) and returns a frozen result with its alerts and its console
lines (:class:`Console`); the stages own their bookkeeping (counters, republish cadence),
the perception components they wrap are shared with the core. No transport here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import cast

import cv2
import msgspec
import numpy as np

from services.robot_agent.estimator.agent import AgentEstimator
from services.robot_agent.mapping import FloorObjects, OccupancyGrid
from services.robot_agent.perception import (
    AbsenceMonitor,
    Detection,
    FeatureExtractor,
    FeatureMap,
    FloorColours,
    HazardDetector,
    HazardTracker,
    Location,
    PlacementEvent,
    PlacementValidator,
    SeenBox,
    TrackEvent,
    WatchedHazard,
    console_level,
    floor_boundary,
    laplacian_edges,
    locate_full,
)
from services.robot_agent.perception.obstacles import ObstacleDetector
from services.robot_agent.perception.teammates import TeammateMask
from shared.messages import HAZARD_TYPES, Alert, CameraFrame, Hazard, HazardType, cov_list
from shared.robot_model import Intrinsics

Box = tuple[int, int, int, int]  # x, y, w, h in pixels
Line = tuple[str, str]  # (level, text) of a console line
Observation = tuple[str, Location]  # (detection kind, its floor location)


@dataclass(frozen=True)
class Console:
    """A stage's console lines (level, text) and its lines of the data log's info column."""

    logs: tuple[Line, ...] = ()
    info: tuple[str, ...] = ()

    @staticmethod
    def both(lines: list[Line]) -> Console:
        """Lines that go to the console and, as text, to the data log."""
        return Console(tuple(lines), tuple(text for _, text in lines))


@dataclass(frozen=True, eq=False)
class FrameContext:
    """What every stage of one frame knows: the frame and the estimate at its start."""

    frame: CameraFrame
    pose: tuple[float, float, float]  # the EKF's pose when the frame arrived
    cov: np.ndarray  # (3, 3) its covariance then
    intr: Intrinsics
    gray: np.ndarray  # the image in grey levels (features and edges)

    @classmethod
    def of(cls, frame: CameraFrame, pose: np.ndarray, cov: np.ndarray) -> FrameContext:
        h, w = frame.image.shape[:2]
        x, y, th = (float(v) for v in pose)
        gray = cv2.cvtColor(frame.image, cv2.COLOR_RGB2GRAY)
        return cls(frame, (x, y, th), cov, Intrinsics.from_fovy(w, h, frame.fovy_deg), gray)

    @property
    def t_s(self) -> float:
        return self.frame.t_s

    @property
    def head_yaw(self) -> float:
        return self.frame.head_yaw_rad

    @property
    def head_pitch(self) -> float:
        return self.frame.head_pitch_rad


@dataclass(frozen=True)
class AlertResult:
    """A stage's alerts to publish and its console lines."""

    alerts: tuple[Alert, ...] = ()
    console: Console = Console()


def make_alert(
    robot_id: str,
    frame: CameraFrame,
    alert_id: str,
    seq: int,
    hazard_type: str,
    xy: tuple[float, float] | np.ndarray,
    cov: np.ndarray,
    confidence: float,
    observations: int,
    info: str = "",
) -> Alert:
    """An alert of this frame (status "seen") for one tracked object."""
    return Alert(
        robot_id=robot_id,
        alert_id=alert_id,
        seq=int(seq),
        tick=frame.tick,
        t_s=frame.t_s,
        hazard_type=cast(HazardType, hazard_type),  # the callers pass HazardType values
        x_m=float(xy[0]),
        y_m=float(xy[1]),
        cov=cov_list(cov),
        confidence=float(confidence),
        observations=int(observations),
        info=info,
    )


# --- 1. hazards ---------------------------------------------------------------------------
class TeammateStage:
    """The other robots' bodies in this frame: their image boxes, and the console line (one
    per teammate every ``log_period_s``) when a detection on a body is dropped."""

    log_period_s = 30.0  # a line, not one per frame

    def __init__(self, mask: TeammateMask) -> None:
        self.mask = mask
        self.detections = 0  # detections a teammate explained, so far
        self._logged: dict[str, float] = {}

    def boxes(self, ctx: FrameContext) -> dict[str, Box]:
        return self.mask.boxes(ctx.t_s, ctx.pose, ctx.head_yaw, ctx.head_pitch, ctx.intr)

    def seen(self, mate: str, kind: str, t_s: float) -> list[Line]:
        """A ``kind`` detection on teammate ``mate``'s body: counted, logged now and then."""
        self.detections += 1
        if t_s - self._logged.get(mate, -1e9) >= self.log_period_s:
            self._logged[mate] = t_s
            return [
                ("INFO", f"Teammate {mate} in view: a {kind} detection on its body is not a hazard")
            ]
        return []


@dataclass(frozen=True)
class HazardResult:
    """This frame's hazard detections that no teammate explains."""

    detections: tuple[Detection, ...]
    observations: tuple[Observation, ...]  # the located ones (split covariance: the tracker)
    seen: tuple[SeenBox, ...]  # every one, located or not (for the absence monitor)
    mates: dict[str, Box]  # teammate id -> its body's image box
    console: Console = Console()

    def sightings(self) -> list[tuple[str, np.ndarray]]:
        """(kind, floor xy) of the located detections, as FloorObjects.observe takes them."""
        return [(k, loc.xy) for k, loc in self.observations]


class HazardStage:
    """Detect (Algorithm 2), locate with the pose covariance, drop the teammates' bodies."""

    def __init__(self, detector: HazardDetector, teammates: TeammateStage, rooms=()) -> None:
        self.detector = detector
        self.teammates = teammates
        self.rooms = tuple(rooms)  # the plan's rooms: a floor object lies on their floor

    def run(self, ctx: FrameContext) -> HazardResult:
        t_s, mask = ctx.t_s, self.teammates.mask
        mates = self.teammates.boxes(ctx)
        detections: list[Detection] = []
        observations: list[Observation] = []
        seen: list[SeenBox] = []
        lines: list[Line] = []
        for det in self.detector.detect(ctx.frame.image, t_s):
            loc = locate_full(det, ctx.pose, ctx.head_yaw, ctx.head_pitch, ctx.intr, ctx.cov)
            xy = None if loc is None else (loc.xy[0], loc.xy[1])
            mate = mask.explains(det.bbox, xy, t_s, mates)
            if mate is not None:
                lines += self.teammates.seen(mate, det.kind, t_s)
                continue
            detections.append(det)
            if loc is not None and not on_the_floor(self.rooms, loc.xy):
                loc = None  # located beyond the plan's floor: a wall's pattern, not an object
            if loc is not None:
                observations.append((det.kind, loc))
            seen.append(SeenBox(det.kind, det.bbox, xy))
        return HazardResult(
            tuple(detections), tuple(observations), tuple(seen), mates, Console.both(lines)
        )


def on_the_floor(rooms, xy) -> bool:
    """Whether ``xy`` is on a planned room's floor (no rooms known: anywhere). Issue #19: a
    wall's bricks or a poster's picture seen above the floor project beyond the wall."""
    return not rooms or any(r.contains(float(xy[0]), float(xy[1])) for r in rooms)


# --- 2. absence ---------------------------------------------------------------------------
class AbsenceStage:
    """Known hazards in view and not detected for many frames: "gone" alerts, one id each."""

    def __init__(self, robot_id: str, monitor: AbsenceMonitor, teammates: TeammateMask) -> None:
        self.robot_id = robot_id
        self.monitor = monitor
        self.teammates = teammates
        self.reports = 0  # gone reports so far (their alert ids count them)

    def run(
        self,
        ctx: FrameContext,
        seen: tuple[SeenBox, ...],
        known: dict[str, Hazard],
        sonar: tuple[float | None, float | None],
    ) -> AlertResult:
        watched = [
            WatchedHazard(h.hazard_id, h.hazard_type, (h.x_m, h.y_m), h.last_seen_t_s)
            for h in known.values()
        ]
        reports = self.monitor.update(
            ctx.t_s,
            ctx.pose,
            ctx.head_yaw,
            ctx.head_pitch,
            ctx.intr,
            watched,
            list(seen),
            sonar,
            occluders=list(self.teammates.discs(ctx.t_s).values()),
        )
        alerts, lines = [], []
        for r in reports:
            self.reports += 1
            line = (
                f"{r.hazard_type.capitalize()} hazard {r.hazard_id} at ({r.xy[0]:.2f}, "
                f"{r.xy[1]:.2f}) not seen in {r.missed_frames} frames: reported gone"
            )
            lines.append(("INFO", line))
            alerts.append(
                Alert(
                    robot_id=self.robot_id,
                    alert_id=f"{self.robot_id}-g{self.reports}",
                    seq=0,
                    tick=ctx.frame.tick,
                    t_s=ctx.t_s,
                    hazard_type=cast(HazardType, r.hazard_type),  # a known hazard's type
                    x_m=float(r.xy[0]),
                    y_m=float(r.xy[1]),
                    cov=list(known[r.hazard_id].cov),
                    confidence=1.0,
                    observations=r.missed_frames,
                    status="gone",
                    info=line,
                    hazard_id=r.hazard_id,
                    missed_since_t_s=r.missed_since_t_s,
                )
            )
        return AlertResult(tuple(alerts), Console.both(lines))


# --- 3. tracks ----------------------------------------------------------------------------
def track_alert(robot_id: str, frame: CameraFrame, ev: TrackEvent) -> Alert | None:
    """The alert of one tracker event: None for a class that is no hazard (a red object that
    texture analysis says is not fire); a retraction withdraws the track's alert (status
    "gone": the registry clears the hazard this track fed)."""
    if ev.hazard_type not in HAZARD_TYPES:
        return None
    if ev.retract:
        alert = make_alert(
            robot_id,
            frame,
            ev.alert_id,
            ev.seq,
            ev.hazard_type,
            ev.xy,
            ev.cov,
            0.0,
            ev.observations,
            info=ev.console[0],
        )
        return msgspec.structs.replace(alert, status="gone")
    return make_alert(
        robot_id,
        frame,
        ev.alert_id,
        ev.seq,
        ev.hazard_type,
        ev.xy,
        ev.cov,
        ev.confidence,
        ev.observations,
    )


class TrackStage:
    """The hazard tracker's update with this frame's located detections, and its alerts."""

    def __init__(self, robot_id: str, tracker: HazardTracker) -> None:
        self.robot_id = robot_id
        self.tracker = tracker

    def run(self, ctx: FrameContext, observations: tuple[Observation, ...]) -> AlertResult:
        events = self.tracker.update(ctx.t_s, list(observations))
        # The tracker's console holds every line of this update, the red-object one included.
        lines = [(console_level(line), line) for line in self.tracker.console]
        alerts = [track_alert(self.robot_id, ctx.frame, ev) for ev in events]
        return AlertResult(tuple(a for a in alerts if a is not None), Console.both(lines))


# --- 4. features --------------------------------------------------------------------------
class FeatureStage:
    """ORB features of the frame into the feature map (Algorithm 1), then the estimator's
    update with the map's observations."""

    def __init__(self, extractor: FeatureExtractor, feature_map: FeatureMap) -> None:
        self.extractor = extractor
        self.feature_map = feature_map

    def run(self, ctx: FrameContext, estimator: AgentEstimator) -> Console:
        uv, desc = self.extractor.extract(ctx.gray)
        if not len(uv):
            return Console()
        fm = self.feature_map
        feats = fm.update(ctx.t_s, uv, desc, ctx.pose, ctx.head_yaw, ctx.head_pitch, ctx.intr)
        info = tuple(fm.console)
        estimator.observe_features(ctx.t_s, feats)
        return Console(info=info)


# --- 5. floor -----------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class FloorResult:
    edges: np.ndarray  # the Laplacian edge image
    obstacles: np.ndarray  # (M, 2) robot-frame floor points where something rises
    free_ends: np.ndarray  # (K, 2) robot-frame ends of the free floor rays

    @property
    def boundary(self) -> tuple[np.ndarray, np.ndarray]:
        return self.obstacles, self.free_ends


def other_floor_mask(rooms, pose_xy, pts: np.ndarray) -> np.ndarray:
    """Which world points lie in a room whose planned floor material differs from the floor
    the robot stands on. The floor colours are learnt under the robot: a tiled kitchen seen
    from a wooden hallway is all "not floor", and its obstacle evidence closed the kitchen's
    door to the planner for good (nobody entered it to learn the tiles)."""
    out = np.zeros(len(pts), bool)
    here = next((r for r in rooms if r.contains(*pose_xy)), None)
    if here is None or len(pts) == 0:
        return out
    xs, ys = pts[:, 0], pts[:, 1]
    for r in rooms:
        if r.floor_texture != here.floor_texture:
            out |= np.asarray(r.mask(xs, ys), bool)
    return out


class FloorStage:
    """Laplacian edges and the floor boundary; the boundary learns the floor's colours (in
    the hazard detector's FloorColours) and feeds the occupancy grid's camera rays (no
    obstacle evidence in rooms of another floor material: :func:`other_floor_mask`)."""

    def __init__(self, detector: HazardDetector, grid: OccupancyGrid | None, rooms=()) -> None:
        self.detector = detector
        self.grid = grid
        self.rooms = list(rooms)
        self.other_floor_points = 0  # obstacle points not painted (another floor material)

    def run(self, ctx: FrameContext) -> FloorResult:
        edges = laplacian_edges(ctx.gray)
        obst, free = floor_boundary(
            edges,
            ctx.head_yaw,
            ctx.head_pitch,
            ctx.intr,
            image=ctx.frame.image,
            floor=self.detector.floor,
        )
        if self.grid is not None:
            painted = obst
            if self.rooms and len(obst):
                x, y, th = ctx.pose
                c, s_ = math.cos(th), math.sin(th)
                o = np.asarray(obst, float).reshape(-1, 2)
                w = np.column_stack(
                    [x + c * o[:, 0] - s_ * o[:, 1], y + s_ * o[:, 0] + c * o[:, 1]]
                )
                other = other_floor_mask(self.rooms, (x, y), w)
                self.other_floor_points += int(other.sum())
                painted = o[~other]
            self.grid.update_camera(ctx.pose, painted, free, ctx.t_s)
        return FloorResult(edges, obst, free)


# --- 6. obstacles -------------------------------------------------------------------------
class ObstacleStage:
    """Unplanned low obstacles of this frame (after the floor stage learnt its floor colours)
    become floor objects; hazard detections, known objects and teammates are excluded."""

    def __init__(
        self,
        obstacles: ObstacleDetector,
        floor_objects: FloorObjects,
        detector: HazardDetector,
        teammates: TeammateMask,
    ) -> None:
        self.obstacles = obstacles
        self.frames = 0  # frames seen (the detector runs on every cfg.every_frames-th)
        self.floor_objects = floor_objects
        self.detector = detector
        self.teammates = teammates

    def run(self, ctx: FrameContext, hazards: HazardResult, known: dict[str, Hazard]) -> Console:
        self.frames += 1
        if self.frames % self.obstacles.cfg.every_frames:
            # A skipped frame still teaches the room's floor memory (the warm-up counts views).
            floor = self.detector.floor
            self.obstacles.learn_floor(
                ctx.frame.image, ctx.pose, ctx.head_yaw, ctx.head_pitch, ctx.intr, floor.rows_px
            )
            return Console()
        known_xy = [(loc.xy[0], loc.xy[1]) for _, loc in hazards.observations]
        known_xy += [(o.x_m, o.y_m) for o in self.floor_objects.objects() if o.kind != "obstacle"]
        known_xy += [(h.x_m, h.y_m) for h in known.values()]
        boxes = [d.bbox for d in hazards.detections] + list(hazards.mates.values())
        floor = self.detector.floor
        blobs = self.obstacles.find(
            ctx.frame.image,
            floor.lut,
            ctx.pose,
            ctx.head_yaw,
            ctx.head_pitch,
            ctx.intr,
            boxes,
            known_xy,
            floor.rows_px,
        )
        explains = self.teammates.explains
        blobs = [b for b in blobs if explains(b.bbox, b.xy, ctx.t_s, hazards.mates) is None]
        found = self.obstacles.update(ctx.t_s, blobs)
        self.floor_objects.observe(ctx.t_s, [("obstacle", xy) for xy in found])
        return Console.both(
            [
                (
                    "INFO",
                    f"Unplanned obstacle on the floor at ({x:.2f}, {y:.2f}): keeping clear of it",
                )
                for x, y in self.obstacles.new_obstacles
            ]
        )


# --- 7. placement -------------------------------------------------------------------------
@dataclass
class MisplacedPublication:
    """A misplaced toy's alert: re-published (seq + 1) with the track's fused position and
    covariance as its evidence grows, at most every ``period_s`` (like a hazard track)."""

    alert_id: str
    info: str  # the placement event's text, on every publication
    seq: int = -1  # the last published seq (-1: none yet)
    last_t_s: float = -math.inf  # when it was last published
    observations: int = 0  # the track's observations then

    def due(self, t_s: float, observations: int, period_s: float) -> bool:
        return observations > self.observations and (
            self.seq < 0 or t_s - self.last_t_s >= period_s
        )

    def publish(self, t_s: float, observations: int) -> int:
        """Book a publication now; its seq."""
        self.seq += 1
        self.last_t_s, self.observations = t_s, observations
        return self.seq


def robot_to_world(pose: tuple[float, float, float], pts: np.ndarray) -> np.ndarray:
    """(N, 2) robot-frame floor points in the world frame."""
    x, y, th = pose
    c, s = math.cos(th), math.sin(th)
    return np.column_stack([x + c * pts[:, 0] - s * pts[:, 1], y + s * pts[:, 0] + c * pts[:, 1]])


class PlacementStage:
    """Misplaced objects (tracked toys far from their planned place) and misaligned
    furniture (obstacle outlines from the edge image fitted against the plan).

    Not furniture evidence: boundary points near a confirmed track of any class (a floor
    object's own outline, ``PlacementConfig.object_clear_m``), inside a teammate's body disc (a robot standing
    beside a table adds an outline that rotates the fit), and the boundary of frames taken
    before the floor's colours are learnt (``FloorColours.learnt``): on the kitchen's tiles
    the first frames' dark inset squares are "not floor", and in the e2e run of #17 42 of the
    dining table's 65 points came from nao2's first five frames, 0.4 m in front of the table,
    and were fitted as a table turned by 35-40 deg."""

    furniture_std_m = 0.15  # a fitted outline's centre error, on top of the pose's

    def __init__(
        self,
        robot_id: str,
        validator: PlacementValidator,
        tracker: HazardTracker,
        republish_s: float,
        teammates: TeammateMask | None = None,
        floor: FloorColours | None = None,
        batch_frames: int = 1,
    ) -> None:
        self.robot_id = robot_id
        # Furniture points are fed to the validator every ``batch_frames`` frames, together.
        self.batch_frames = batch_frames
        self._pending: list[np.ndarray] = []
        self._pending_frames = 0
        self.validator = validator
        self.tracker = tracker
        self.republish_s = republish_s
        self.teammates = teammates
        self.floor = floor
        self.dropped_points = 0  # boundary points kept out of the furniture evidence
        self.alerts = 0  # placement alert ids so far
        self.misplaced: dict[int, MisplacedPublication] = {}  # by toy track id

    def _next_id(self) -> str:
        self.alerts += 1
        return f"{self.robot_id}-p{self.alerts}"

    def furniture_points(self, ctx: FrameContext, obstacles_robot: np.ndarray) -> np.ndarray:
        """The frame's boundary points (robot frame) that are furniture evidence, in the world
        frame: none before the floor is learnt, none inside a teammate's body disc."""
        if not len(obstacles_robot):
            return np.zeros((0, 2))
        if self.floor is not None and not self.floor.learnt:
            self.dropped_points += len(obstacles_robot)
            return np.zeros((0, 2))
        pts = robot_to_world(ctx.pose, obstacles_robot)
        # A tracked floor object's outline (a bottle, a plate, a toy, a red thing) is not a
        # piece of furniture's: near a table it would turn the table's fit onto it.
        objects = [tr.xy for tr in self.tracker.tracks(None, confirmed_only=True)]
        clear_m = self.validator.cfg.object_clear_m
        if objects and len(pts):
            keep = np.ones(len(pts), bool)
            for ox, oy in objects:
                keep &= np.hypot(pts[:, 0] - ox, pts[:, 1] - oy) > clear_m
            self.dropped_points += int((~keep).sum())
            pts = pts[keep]
        if self.teammates is not None:
            keep = np.ones(len(pts), bool)
            for (cx, cy), r in self.teammates.discs(ctx.t_s).values():
                keep &= np.hypot(pts[:, 0] - cx, pts[:, 1] - cy) > r
            self.dropped_points += int((~keep).sum())
            pts = pts[keep]
        return pts

    def run(
        self, ctx: FrameContext, obstacles_robot: np.ndarray, pose_cov: np.ndarray
    ) -> AlertResult:
        """``obstacles_robot``: the floor boundary's obstacle points of this frame;
        ``pose_cov``: the pose covariance now (after the frame's feature update)."""
        events: list[PlacementEvent] = []
        alerts: list[Alert] = []
        for tr in self.tracker.tracks("toy", confirmed_only=True):
            pub = self.misplaced.get(tr.track_id)
            if pub is None:
                ev = self.validator.check_object("toy", tr.xy)
                if ev is not None:
                    events.append(ev)
                    pub = self.misplaced[tr.track_id] = MisplacedPublication(
                        self._next_id(), ev.info
                    )
            if pub is not None and pub.due(ctx.t_s, tr.observations, self.republish_s):
                seq = pub.publish(ctx.t_s, tr.observations)
                alerts.append(
                    make_alert(
                        self.robot_id,
                        ctx.frame,
                        pub.alert_id,
                        seq,
                        "misplaced_object",
                        tr.xy,
                        tr.cov,
                        0.7,
                        tr.observations,
                        info=pub.info,
                    )
                )
        pts = self.furniture_points(ctx, obstacles_robot)
        if len(pts):
            self._pending.append(pts)
        self._pending_frames += 1
        if self._pending_frames >= self.batch_frames:
            if self._pending:
                events += self.validator.add_obstacle_points(np.vstack(self._pending))
            self._pending, self._pending_frames = [], 0
        logs: list[Line] = []
        info: list[str] = []
        for ev in events:
            logs.append((console_level(ev.console), ev.console))
            info.append(ev.info)
            if ev.hazard_type == "misplaced_object":
                continue  # its alert is the toy track's (above)
            cov = np.diag([self.furniture_std_m**2, self.furniture_std_m**2]) + pose_cov[:2, :2]
            alerts.append(
                make_alert(
                    self.robot_id,
                    ctx.frame,
                    self._next_id(),
                    0,
                    ev.hazard_type,
                    ev.xy,
                    cov,
                    0.7,
                    1,
                    info=ev.info,
                )
            )
        return AlertResult(tuple(alerts), Console(tuple(logs), tuple(info)))


@dataclass
class FrameStages:
    """The stages of one agent, built over its perception components (shared with the core)."""

    teammates: TeammateStage
    hazards: HazardStage
    absence: AbsenceStage
    tracks: TrackStage
    features: FeatureStage
    floor: FloorStage
    obstacles: ObstacleStage
    placement: PlacementStage | None = field(default=None)
