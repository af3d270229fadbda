"""Turns decoded nao-home messages into Rerun log calls on one RecordingStream.

No Zenoh here: the service's main module calls these methods from Zenoh's callback threads.
Rerun's time context is thread-local, so every method sets ``tick``/``sim_time`` just before
it logs; per-robot buffers (trajectory segments, IMU/sonar columns) sit under one lock each.
Wall time is Rerun's own ``log_time`` timeline (when the viewer logged a row); the columns
sent with ``send_columns`` carry it explicitly.

Camera frames are JPEG-encoded with OpenCV (much faster here than Rerun's ``Image.compress``),
Laplacian edge images are computed from the frame with the agent's own pure function and
stored as PNG; both are sent as columns, ten rows a call. Measurements:
docs/experiments-viewer.md.
"""

from __future__ import annotations

import math
import threading
import time
from abc import ABC, abstractmethod
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
import rerun as rr

from services.viewer import entities as ent
from services.viewer.blueprint import build_blueprint
from services.viewer.config import ViewerConfig
from services.viewer.home import home_geometry
from shared.messages import (
    GRID_UNKNOWN,
    Alert,
    CameraFrame,
    ClockTick,
    FeatureMap,
    FrameDetections,
    Hazard,
    ImuBatch,
    LogLine,
    MergedMap,
    OccupancyGrid,
    OdometryIncrement,
    PoseEstimate,
    SonarReading,
    TruthObjects,
    TruthPose,
    cov_matrix,
)
from shared.scenario import Scenario
from shared.vision import laplacian_edges

BLUE_SHADES = [(30, 90, 230), (0, 160, 210), (90, 60, 200), (20, 40, 140)]
GREEN = (20, 170, 40)
RED = (220, 30, 30)
GREY = (140, 140, 140)
HAZARD_COLOURS = {
    "fire": (255, 80, 0),
    "bottle": (0, 150, 150),
    "plate": (180, 120, 0),
    "misplaced_object": (200, 0, 200),
    "misaligned_furniture": (120, 70, 20),
}
DETECTION_COLOURS = {
    "fire": (255, 60, 0),
    "red_object": (255, 120, 200),
    "bottle": (0, 200, 200),
    "plate": (240, 170, 0),
    "toy": (180, 80, 255),
}
LEVELS = {
    "DEBUG": rr.TextLogLevel.DEBUG,
    "INFO": rr.TextLogLevel.INFO,
    "WARNING": rr.TextLogLevel.WARN,
    "ERROR": rr.TextLogLevel.ERROR,
}


@dataclass
class _Path:
    """A trajectory logged in segments: each row holds the new points plus the previous
    row's last point, so the rows join up without re-sending the whole strip."""

    entity: str
    colour: tuple[int, int, int]
    radius_m: float
    batch: int
    pending: list[tuple[float, float]] = field(default_factory=list)
    last: tuple[float, float] | None = None
    rows: int = 0
    when: tuple[int, float] = (0, 0.0)  # tick and sim time of the newest point

    def add(self, x: float, y: float, tick: int, t_s: float) -> list[tuple[float, float]] | None:
        self.pending.append((x, y))
        self.when = (tick, t_s)
        if len(self.pending) < self.batch:
            return None
        return self.take()

    def take(self) -> list[tuple[float, float]] | None:
        pts = ([self.last] if self.last is not None else []) + self.pending
        self.pending = []
        if len(pts) < 2:
            self.last = pts[-1] if pts else self.last
            return None
        self.last = pts[-1]
        self.rows += 1
        return pts


@dataclass
class _Stamps:
    """The three timelines of buffered rows: tick, sim time (s) and the wall time (s) each
    row was added (Rerun's ``log_time``, which ``send_columns`` does not fill in)."""

    ticks: list[int] = field(default_factory=list)
    times: list[float] = field(default_factory=list)
    walls: list[float] = field(default_factory=list)

    def add(self, tick: int, t_s: float) -> None:
        self.ticks.append(tick)
        self.times.append(t_s)
        self.walls.append(time.time())

    def __len__(self) -> int:
        return len(self.ticks)

    def columns(self, keep: np.ndarray | None = None) -> list:
        """The index columns of every row, or of the rows where ``keep`` is true."""
        cols = (
            np.asarray(self.ticks, dtype=np.int64),
            np.asarray(self.times, dtype=np.float64),
            np.asarray(self.walls, dtype=np.float64),
        )
        ticks, times, walls = cols if keep is None else (c[keep] for c in cols)
        return [
            rr.TimeColumn("tick", sequence=ticks),
            rr.TimeColumn("sim_time", duration=times),
            rr.TimeColumn("log_time", timestamp=walls),
        ]


@dataclass
class _Series:
    """Scalar rows buffered for one ``send_columns`` call per entity."""

    when: _Stamps = field(default_factory=_Stamps)
    values: dict[str, list[float]] = field(default_factory=dict)

    def add(self, tick: int, t_s: float, **vals: float | None) -> None:
        self.when.add(tick, t_s)
        for k, v in vals.items():
            self.values.setdefault(k, []).append(math.nan if v is None else float(v))

    def __len__(self) -> int:
        return len(self.when)


@dataclass
class _Rows(ABC):
    """Rows buffered on one entity for one ``send_columns`` call: Rerun's ``log()`` costs
    ~0.5-1 ms of Python per row, a column call of ten rows about as much as one row.
    Subclasses hold the rows' values and turn them into columns."""

    entity: str
    when: _Stamps = field(default_factory=_Stamps, init=False)

    def __len__(self) -> int:
        return len(self.when)

    def send(self, rec: rr.RecordingStream) -> None:
        if not self.when:
            return
        rec.send_columns(self.entity, indexes=self.when.columns(), columns=self._columns())
        self.when = _Stamps()
        self._clear()

    @abstractmethod
    def _columns(self) -> Any:
        """The buffered rows' component columns."""

    @abstractmethod
    def _clear(self) -> None:
        """Forget the buffered rows' values (they were sent)."""


@dataclass
class _StripRows(_Rows):
    """Line strips (trajectory segments, pose shapes)."""

    strips: list = field(default_factory=list)  # every row's strips, one after another
    lengths: list[int] = field(default_factory=list)  # strips per row

    def add(self, tick: int, t_s: float, strips: list) -> None:
        self.when.add(tick, t_s)
        self.strips.extend(strips)
        self.lengths.append(len(strips))

    def _columns(self) -> Any:
        return rr.LineStrips2D.columns(strips=self.strips).partition(self.lengths)

    def _clear(self) -> None:
        self.strips, self.lengths = [], []


@dataclass
class _BoxRows(_Rows):
    """Detection boxes (a ``Boxes2D`` row cost ~0.6 ms of Python); a row without boxes clears
    the previous ones."""

    centers: list[tuple[float, float]] = field(default_factory=list)
    half_sizes: list[tuple[float, float]] = field(default_factory=list)
    labels: list[str] = field(default_factory=list)
    colours: list[tuple[int, int, int]] = field(default_factory=list)
    lengths: list[int] = field(default_factory=list)  # boxes per row

    def add(self, tick: int, t_s: float, boxes) -> None:
        self.when.add(tick, t_s)
        for d in boxes:
            self.centers.append((d.x_px + 0.5 * d.w_px, d.y_px + 0.5 * d.h_px))
            self.half_sizes.append((0.5 * d.w_px, 0.5 * d.h_px))
            self.labels.append(f"{d.kind} {d.score:.2f}")
            self.colours.append(DETECTION_COLOURS.get(d.kind, (255, 255, 255)))
        self.lengths.append(len(boxes))

    def _columns(self) -> Any:
        return rr.Boxes2D.columns(
            centers=np.asarray(self.centers, dtype=np.float32).reshape(-1, 2),
            half_sizes=np.asarray(self.half_sizes, dtype=np.float32).reshape(-1, 2),
            labels=self.labels,
            colors=np.asarray(self.colours, dtype=np.uint8).reshape(-1, 3),
        ).partition(self.lengths)

    def _clear(self) -> None:
        self.lengths = []
        self.centers, self.half_sizes, self.labels, self.colours = [], [], [], []


@dataclass
class _ImageRows(_Rows):
    """Encoded images (JPEG, PNG): an ``EncodedImage`` row through ``log()`` cost ~1.1 ms of
    Python, ten rows as columns ~0.8 ms in all (the blobs are numpy views of the encoder's
    output, not copied)."""

    media_type: str
    blobs: list[np.ndarray] = field(default_factory=list)

    def add(self, tick: int, t_s: float, blob: np.ndarray) -> None:
        self.when.add(tick, t_s)
        self.blobs.append(blob.reshape(-1))

    def _columns(self) -> Any:
        return rr.EncodedImage.columns(
            blob=self.blobs, media_type=[self.media_type] * len(self.blobs)
        )

    def _clear(self) -> None:
        self.blobs = []


@dataclass
class _Robot:
    index: int
    lock: threading.Lock = field(default_factory=threading.Lock)
    paths: dict[str, _Path] = field(default_factory=dict)
    rows: dict[str, _StripRows] = field(default_factory=dict)  # entity -> unsent rows
    boxes: _BoxRows | None = None  # unsent detection rows
    images: dict[str, _ImageRows] = field(default_factory=dict)  # entity -> unsent frames
    imu: _Series = field(default_factory=_Series)
    sonar: _Series = field(default_factory=_Series)
    camera_frames: int = 0
    poses: int = 0
    unlogged_pose: PoseEstimate | None = None  # the newest pose, if its triangle was skipped
    logged_frames: int = 0
    # ticks whose frame was logged: detection boxes are drawn only on those (boxes arrive
    # after their frame, on another key)
    logged_ticks: deque = field(default_factory=lambda: deque(maxlen=64))
    boxes_shown: bool = False
    # newest feature map / grid not logged yet (rate limit), and when each was last logged
    pending_map: FeatureMap | None = None
    pending_grid: OccupancyGrid | None = None
    map_logged_t_s: float = -math.inf
    map_full_t_s: float = -math.inf
    # feature id -> position as drawn (last full map plus the deltas since)
    map_drawn: dict[int, tuple[float, float]] = field(default_factory=dict)
    grid_logged_t_s: float = -math.inf
    alerts: dict[str, Alert] = field(default_factory=dict)


def _triangle(x: float, y: float, theta: float, size_m: float = 0.25) -> np.ndarray:
    """A closed triangle pointing along the heading (the paper's green current pose)."""
    c, s = math.cos(theta), math.sin(theta)
    local = np.array(
        [
            [size_m, 0.0],
            [-0.5 * size_m, 0.45 * size_m],
            [-0.5 * size_m, -0.45 * size_m],
            [size_m, 0.0],
        ]
    )
    return local @ np.array([[c, s], [-s, c]]) + (x, y)


def _ellipse(x: float, y: float, cov2: np.ndarray, sigma: float = 2.0, n: int = 24) -> np.ndarray:
    """The ``sigma`` ellipse of a 2x2 covariance, closed with ``n`` + 1 points. The eigen
    decomposition of a symmetric 2x2 in closed form: ``eigh`` cost ~0.3 ms per pose here."""
    a, b, d = float(cov2[0][0]), 0.5 * (float(cov2[0][1]) + float(cov2[1][0])), float(cov2[1][1])
    mid, half = 0.5 * (a + d), math.hypot(0.5 * (a - d), b)
    l1, l2 = mid + half, mid - half  # l1 >= l2
    phi = 0.5 * math.atan2(2.0 * b, a - d)  # direction of l1's eigenvector
    r1, r2 = sigma * math.sqrt(max(l1, 0.0)), sigma * math.sqrt(max(l2, 0.0))
    ang = _CIRCLE_ANGLES if n == 24 else np.linspace(0.0, 2 * math.pi, n + 1)
    c, s = math.cos(phi), math.sin(phi)
    u, v = r1 * np.cos(ang), r2 * np.sin(ang)
    return np.stack([x + c * u - s * v, y + s * u + c * v], axis=1)


_CIRCLE_ANGLES = np.linspace(0.0, 2 * math.pi, 25)


def _crosses(xy: np.ndarray, half_m: float = 0.035) -> np.ndarray:
    """Two strokes per point, as one (2n, 2, 2) array: Rerun converts it ~90x faster than a
    list of 2n small arrays (66 ms -> 0.7 ms for a 1000-point map)."""
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    d = np.array([[[-1.0, -1.0], [1.0, 1.0]], [[-1.0, 1.0], [1.0, -1.0]]]) * half_m
    return (xy[:, None, None, :] + d[None]).reshape(-1, 2, 2)


class Recorder:
    """Logs every nao-home message kind to ``rec``; thread-safe; ``close()`` flushes."""

    def __init__(self, rec: rr.RecordingStream, cfg: ViewerConfig, scenario: Scenario | None):
        self.rec = rec
        self.cfg = cfg
        self._lock = threading.Lock()
        self._robots: dict[str, _Robot] = {}
        self._hazards: dict[str, Hazard] = {}
        # the team map: newest merged map not logged yet (rate limit) and when one was logged
        self._team_map_lock = threading.Lock()  # not self._lock: _count takes that one
        self._pending_team_map: MergedMap | None = None
        self._team_map_logged_t_s = -math.inf
        self._hazard_rev: dict[str, int] = {}
        self._last_objects: tuple | None = None
        self._closed = False
        self.counts: dict[str, int] = {}
        self._blueprint_robots = sorted(r.id for r in scenario.robots) if scenario else []
        self._bounds = home_geometry(scenario).bounds() if scenario else None
        self._scenario = scenario
        if scenario is not None:
            self.log_home(scenario)

    # --- bookkeeping ----------------------------------------------------------------------
    def _count(self, kind: str) -> None:
        with self._lock:
            self.counts[kind] = self.counts.get(kind, 0) + 1

    def _robot(self, robot_id: str) -> _Robot:
        with self._lock:
            r = self._robots.get(robot_id)
            if r is not None:
                return r
            r = _Robot(index=len(self._robots))
            colour = BLUE_SHADES[r.index % len(BLUE_SHADES)]
            b = self.cfg.trajectory_batch_poses
            r.paths = {
                "est": _Path(ent.est_path(robot_id), colour, 0.03, b),
                "truth": _Path(ent.truth_path(robot_id), GREY, 0.02, b),
                "odom": _Path(ent.odom_path(robot_id), (170, 170, 230), 0.01, b),
            }
            self._robots[robot_id] = r
            new_robot = robot_id not in self._blueprint_robots
            if new_robot:
                self._blueprint_robots = sorted([*self._blueprint_robots, robot_id])
            robots = list(self._blueprint_robots)
        self._log_robot_static(robot_id, r)
        if new_robot:  # a robot the scenario did not list: give it its views too
            self.rec.send_blueprint(
                build_blueprint(robots, self._bounds), make_active=True, make_default=True
            )
        return r

    def _at(self, tick: int, t_s: float) -> None:
        self.rec.set_time("tick", sequence=int(tick))
        self.rec.set_time("sim_time", duration=float(t_s))

    @property
    def blueprint_robots(self) -> list[str]:
        """The robots the blueprint shows (the scenario's and any other seen since)."""
        with self._lock:
            return list(self._blueprint_robots)

    @property
    def robot_ids(self) -> list[str]:
        with self._lock:
            return sorted(self._robots)

    # --- static ---------------------------------------------------------------------------
    def log_home(self, scenario: Scenario) -> None:
        g = home_geometry(scenario)
        rec = self.rec
        # Rerun's 2D views draw y down; the plan is y up (x right, y left of it, as the paper's
        # plots). Maps are views of "/" showing world/**, so this flip applies to them.
        rec.log(ent.WORLD, rr.Transform3D(scale=[1.0, -1.0, 1.0]), static=True)
        rec.log(
            f"{ent.HOME}/walls",
            rr.LineStrips2D(g.walls, colors=(60, 60, 60), radii=[w / 2 for w in g.wall_widths_m]),
            static=True,
        )
        if g.furniture:
            rec.log(
                f"{ent.HOME}/furniture",
                rr.LineStrips2D(
                    g.furniture, colors=(150, 100, 50), radii=0.015, labels=g.furniture_labels
                ),
                static=True,
            )
        rec.log(
            f"{ent.HOME}/rooms",
            rr.Boxes2D(
                mins=[b[:2] for _, b in g.rooms],
                sizes=[(b[2] - b[0], b[3] - b[1]) for _, b in g.rooms],
                labels=[n for n, _ in g.rooms],
                colors=(200, 200, 200),
                radii=0.005,
            ),
            static=True,
        )
        if g.doors:
            rec.log(
                f"{ent.HOME}/doors",
                rr.Points2D(
                    [c for _, c in g.doors],
                    radii=0.06,
                    colors=(90, 160, 90),
                    labels=[n for n, _ in g.doors],
                ),
                static=True,
            )

    def _log_robot_static(self, robot_id: str, r: _Robot) -> None:
        """Styles logged once as static components: a pose or segment row then carries only
        its points (Rerun's Python archetypes cost ~100 us per component per call)."""
        rec = self.rec
        rec.log(
            ent.pose(robot_id),
            rr.LineStrips2D.from_fields(
                colors=[GREEN, (120, 200, 120)], radii=[0.02, 0.008], labels=[robot_id, ""]
            ),
            static=True,
        )
        for p in r.paths.values():
            rec.log(
                p.entity,
                rr.LineStrips2D.from_fields(colors=p.colour, radii=p.radius_m),
                static=True,
            )
        for axis, colour in (
            ("roll", (220, 60, 60)),
            ("pitch", (60, 160, 60)),
            ("yaw", (60, 60, 220)),
        ):
            rec.log(ent.imu(robot_id, axis), rr.SeriesLines(colors=colour, names=axis), static=True)
        for side, colour in (("left", (30, 120, 220)), ("right", (230, 140, 20))):
            rec.log(
                ent.sonar(robot_id, side),
                rr.SeriesLines(colors=colour, names=f"Sonar/{side}"),
                static=True,
            )

    # --- agent outputs --------------------------------------------------------------------
    def pose(self, msg: PoseEstimate) -> None:
        r = self._robot(msg.robot_id)
        with r.lock:
            seg = r.paths["est"].add(msg.x_m, msg.y_m, msg.tick, msg.t_s)
            if seg is not None:
                self._strip_row(r, r.paths["est"].entity, msg.tick, msg.t_s, [seg])
            r.poses += 1
            # the trajectory has every pose; the triangle and ellipse every n-th (a third of
            # the viewer's CPU went into drawing them at 20 Hz)
            if (r.poses - 1) % self.cfg.pose_every_n == 0:
                self._log_pose(r, msg)
                r.unlogged_pose = None
            else:
                r.unlogged_pose = msg
        self._count("pose")

    def _log_pose(self, r: _Robot, msg: PoseEstimate) -> None:
        """Under ``r.lock``."""
        cov = cov_matrix(msg.cov)
        shapes = [
            _triangle(msg.x_m, msg.y_m, msg.theta_rad),
            _ellipse(msg.x_m, msg.y_m, cov[:2, :2]),
        ]
        self._strip_row(r, ent.pose(msg.robot_id), msg.tick, msg.t_s, shapes)

    def _strip_row(self, r: _Robot, entity: str, tick: int, t_s: float, strips: list) -> None:
        """One row of strips at (tick, t_s), sent with the next ``strip_rows_per_send`` -1
        rows of its entity (under ``r.lock``)."""
        rows = r.rows.get(entity)
        if rows is None:
            rows = r.rows[entity] = _StripRows(entity)
        rows.add(tick, t_s, strips)
        if len(rows) >= self.cfg.rows_per_send:
            rows.send(self.rec)

    def feature_map(self, msg: FeatureMap) -> None:
        """The agent sends its whole map each time (thousands of points after a few minutes).
        Logged at most every ``map_every_s``: a full map every ``map_full_every_s`` on
        ``features``, in between only the points that are new or moved on ``features_new``
        (the maps show that entity's last ``map_full_every_s`` of rows, see the blueprint)."""
        r = self._robot(msg.robot_id)
        self._count("map")
        with r.lock:
            if msg.t_s - r.map_logged_t_s < self.cfg.map_every_s:
                r.pending_map = msg
                return
            r.pending_map, r.map_logged_t_s = None, msg.t_s
            full = msg.t_s - r.map_full_t_s >= self.cfg.map_full_every_s
            self._log_feature_map(r, msg, full)

    def _log_feature_map(self, r: _Robot, msg: FeatureMap, full: bool) -> None:
        """Under ``r.lock``."""
        self._at(msg.tick, msg.t_s)
        if full:
            r.map_full_t_s = msg.t_s
            r.map_drawn = {p.id: (p.x_m, p.y_m) for p in msg.points}
            pts = list(r.map_drawn.values())
            entity = ent.features(msg.robot_id)
        else:
            tol2 = self.cfg.map_moved_m**2
            pts = []
            for p in msg.points:
                old = r.map_drawn.get(p.id)
                if old is None or (old[0] - p.x_m) ** 2 + (old[1] - p.y_m) ** 2 > tol2:
                    r.map_drawn[p.id] = (p.x_m, p.y_m)
                    pts.append((p.x_m, p.y_m))
            entity = ent.features_new(msg.robot_id)
        xy = np.array(pts, dtype=float).reshape(-1, 2)
        self.rec.log(entity, rr.LineStrips2D(_crosses(xy), colors=RED, radii=0.008))
        self._count("map_rows")

    def alert(self, msg: Alert) -> None:
        r = self._robot(msg.robot_id)
        with r.lock:
            if msg.status == "gone":
                r.alerts.pop(msg.alert_id, None)
            else:
                r.alerts[msg.alert_id] = msg
            alerts = sorted(r.alerts.values(), key=lambda a: a.alert_id)
            self._at(msg.tick, msg.t_s)
            self.rec.log(
                ent.alerts(msg.robot_id),
                rr.Points2D(
                    [(a.x_m, a.y_m) for a in alerts],
                    radii=0.08,
                    colors=[HAZARD_COLOURS[a.hazard_type] for a in alerts],
                    labels=[f"{a.hazard_type} ({msg.robot_id})" for a in alerts],
                ),
            )
        self._count("alert")

    def hazard(self, msg: Hazard) -> None:
        """The registry's merged hazards as one batch (cleared ones drop out)."""
        with self._lock:
            if self._hazard_rev.get(msg.hazard_id, -1) > msg.revision:
                return  # an older revision arriving late (also after the hazard was cleared)
            self._hazard_rev[msg.hazard_id] = msg.revision
            if msg.state == "cleared":
                self._hazards.pop(msg.hazard_id, None)
            else:
                self._hazards[msg.hazard_id] = msg
            hs = sorted(self._hazards.values(), key=lambda h: h.hazard_id)
            self._log_hazards(hs, msg.last_seen_t_s)
        self._count("hazard")

    def _log_hazards(self, hs: list[Hazard], t_s: float) -> None:
        # The registry has no tick of its own: place the batch at its sim time only.
        self.rec.reset_time()
        self.rec.set_time("sim_time", duration=t_s)
        self.rec.log(
            ent.HAZARDS,
            rr.Points2D(
                [(h.x_m, h.y_m) for h in hs],
                radii=[0.12 if h.state == "confirmed" else 0.08 for h in hs],
                colors=[HAZARD_COLOURS[h.hazard_type] for h in hs],
                labels=[f"{h.hazard_type} ({h.state})" for h in hs],
            ),
        )

    def log_line(self, entity: str, msg: LogLine) -> None:
        self._at(msg.tick, msg.t_s)
        self.rec.log(entity, rr.TextLog(f"[{msg.source}] {msg.text}", level=LEVELS[msg.level]))
        self._count("log")

    # --- ground truth -----------------------------------------------------------------------
    def truth_pose(self, msg: TruthPose) -> None:
        r = self._robot(msg.robot_id)
        with r.lock:
            seg = r.paths["truth"].add(msg.x_m, msg.y_m, msg.tick, msg.t_s)
            if seg is not None:
                self._strip_row(r, r.paths["truth"].entity, msg.tick, msg.t_s, [seg])
        self._count("truth_pose")

    def truth_objects(self, msg: TruthObjects) -> None:
        key = tuple((o.name, round(o.x_m, 3), round(o.y_m, 3)) for o in msg.objects)
        with self._lock:
            if key == self._last_objects:
                return  # objects rarely move: log changes only
            self._last_objects = key
        self._at(msg.tick, msg.t_s)
        self.rec.log(
            ent.TRUTH_OBJECTS,
            rr.Points2D(
                [(o.x_m, o.y_m) for o in msg.objects],
                radii=0.05,
                colors=GREY,
                labels=[f"{o.name} ({o.kind})" for o in msg.objects],
            ),
        )
        self._count("truth_objects")

    def clock(self, msg: ClockTick) -> None:
        self._at(msg.tick, msg.t_s)
        if msg.final:
            self.rec.log(
                f"{ent.LOGS}/sim",
                rr.TextLog(f"run finished at tick {msg.tick}", level=rr.TextLogLevel.INFO),
            )
        self._count("clock")

    # --- sensors ----------------------------------------------------------------------------
    def camera(self, msg: CameraFrame) -> None:
        r = self._robot(msg.robot_id)
        with r.lock:
            r.camera_frames += 1
            take = (r.camera_frames - 1) % self.cfg.camera_every_n == 0
            if take:
                r.logged_frames += 1
                r.logged_ticks.append(msg.tick)
                n = self.cfg.edges_every_n
                with_edges = n > 0 and (r.logged_frames - 1) % n == 0
        if not take:
            return
        ok, jpeg = cv2.imencode(
            ".jpg",
            cv2.cvtColor(msg.image, cv2.COLOR_RGB2BGR),  # OpenCV's SIMD: 6x numpy's [::-1] copy
            [cv2.IMWRITE_JPEG_QUALITY, self.cfg.jpeg_quality],
        )
        if not ok:
            return
        self._image_row(r, ent.camera(msg.robot_id), "image/jpeg", msg.tick, msg.t_s, jpeg)
        self._count("camera")
        if with_edges:
            self.edges(msg.robot_id, msg.tick, msg.t_s, laplacian_edges(msg.image))

    def edges(self, robot_id: str, tick: int, t_s: float, edges: np.ndarray) -> None:
        """A binary (0/255) edge image, stored as PNG."""
        # 1 bit, ~3 KB; zlib level 1: a quarter of level 3's CPU for 4 % more bytes
        ok, png = cv2.imencode(
            ".png", edges, [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_BILEVEL, 1]
        )
        if not ok:
            return
        self._image_row(self._robot(robot_id), ent.edges(robot_id), "image/png", tick, t_s, png)
        self._count("edges")

    def _image_row(
        self, r: _Robot, entity: str, media_type: str, tick: int, t_s: float, blob: np.ndarray
    ) -> None:
        with r.lock:
            rows = r.images.get(entity)
            if rows is None:
                rows = r.images[entity] = _ImageRows(entity, media_type)
            rows.add(tick, t_s, blob)
            if len(rows) >= self.cfg.rows_per_send:
                rows.send(self.rec)

    def detections(self, msg: FrameDetections) -> None:
        """Boxes (pixels) on the camera image of the same tick, labelled with kind and score;
        frames that were not logged get none, an empty frame clears the previous boxes."""
        r = self._robot(msg.robot_id)
        self._count("detections")
        with r.lock:
            if msg.tick not in r.logged_ticks:
                return
            if not msg.boxes and not r.boxes_shown:
                return  # nothing to clear: no row
            r.boxes_shown = bool(msg.boxes)
            if r.boxes is None:  # the first row: the boxes' style, once (as the paths')
                r.boxes = _BoxRows(ent.detections(msg.robot_id))
                self.rec.log(r.boxes.entity, rr.Boxes2D.from_fields(radii=1.0), static=True)
            r.boxes.add(msg.tick, msg.t_s, msg.boxes)
            if len(r.boxes) >= self.cfg.rows_per_send:
                r.boxes.send(self.rec)
        self._count("box_rows")

    def grid(self, msg: OccupancyGrid) -> None:
        """The agent's occupancy grid under its map, as an RGBA PNG placed in metres:
        free cells light, occupied dark, never observed transparent. Rate-limited as maps."""
        r = self._robot(msg.robot_id)
        self._count("grid")
        with r.lock:
            if msg.t_s - r.grid_logged_t_s < self.cfg.map_every_s:
                r.pending_grid = msg
                return
            r.pending_grid, r.grid_logged_t_s = None, msg.t_s
            self._log_grid(msg)

    def _log_grid(self, msg: OccupancyGrid) -> None:
        self._at(msg.tick, msg.t_s)
        if self._log_cells(
            ent.grid(msg.robot_id), msg.cells(), msg.origin_x_m, msg.origin_y_m, msg.resolution_m
        ):
            self._count("grid_rows")

    def _log_cells(
        self,
        path: str,
        cells: np.ndarray,
        origin_x_m: float,
        origin_y_m: float,
        resolution_m: float,
        opacity: float = 0.9,
        draw_order: float = -20.0,
    ) -> bool:
        """uint8 P(occupied) cells (255 unknown) as an RGBA PNG placed in metres: free cells
        light, occupied dark, never observed transparent (at the time set by the caller)."""
        p = cells.astype(np.float32) / 254.0
        grey = np.where(
            cells == GRID_UNKNOWN,
            250.0,  # the maps' background, if alpha is lost
            235.0 - 200.0 * np.clip(p, 0.0, 1.0),
        ).astype(np.uint8)
        alpha = np.where(cells == GRID_UNKNOWN, 0, 110 + 120 * np.clip(p, 0.0, 1.0))
        rgba = np.dstack([grey, grey, grey, alpha.astype(np.uint8)])
        ok, png = cv2.imencode(".png", cv2.cvtColor(rgba, cv2.COLOR_RGBA2BGRA))
        if not ok:
            return False
        # pixel (col, row) -> world (x0 + res*col, y0 + res*row); row 0 is south: y up after
        # the world's flip
        self.rec.log(
            path,
            rr.Transform3D(translation=[origin_x_m, origin_y_m, 0.0], scale=resolution_m),
        )
        # an explicit opacity: with one image in a view Rerun draws it opaque (alpha ignored)
        self.rec.log(
            path,
            rr.EncodedImage(
                contents=png.tobytes(),
                media_type="image/png",
                opacity=opacity,
                draw_order=draw_order,
            ),
        )
        return True

    def team_map(self, msg: MergedMap) -> None:
        """The team map service's merged map (``world/team_map``), under the robots' grids in
        the merged view. Rate-limited as the grids; the newest one is logged at stop."""
        self._count("team_map")
        with self._team_map_lock:
            if msg.t_s - self._team_map_logged_t_s < self.cfg.map_every_s:
                self._pending_team_map = msg
                return
            self._pending_team_map, self._team_map_logged_t_s = None, msg.t_s
            self._log_team_map(msg)

    def _log_team_map(self, msg: MergedMap) -> None:
        # The service has no tick of its own: the map is placed at its sim time only.
        self.rec.reset_time()
        self.rec.set_time("sim_time", duration=msg.t_s)
        if self._log_cells(
            ent.TEAM_MAP,
            msg.cells(),
            msg.origin_x_m,
            msg.origin_y_m,
            msg.resolution_m,
            opacity=0.8,
            draw_order=-25.0,
        ):
            self._count("team_map_rows")

    def imu(self, msg: ImuBatch) -> None:
        r = self._robot(msg.robot_id)
        with r.lock:
            r.imu.add(
                msg.tick,
                msg.t_s,
                roll=math.degrees(msg.roll_rad),
                pitch=math.degrees(msg.pitch_rad),
                yaw=math.degrees(msg.yaw_rad),
            )
            if len(r.imu) >= self.cfg.series_flush_rows:
                self._send_series(r.imu, lambda axis: ent.imu(msg.robot_id, axis))
                r.imu = _Series()
        self._count("imu")

    def sonar(self, msg: SonarReading) -> None:
        r = self._robot(msg.robot_id)
        with r.lock:
            r.sonar.add(msg.tick, msg.t_s, left=msg.left_m, right=msg.right_m)
            if len(r.sonar) >= self.cfg.series_flush_rows:
                self._send_series(r.sonar, lambda side: ent.sonar(msg.robot_id, side))
                r.sonar = _Series()
        self._count("sonar")

    def odometry(self, msg: OdometryIncrement) -> None:
        r = self._robot(msg.robot_id)
        with r.lock:
            seg = r.paths["odom"].add(msg.x_m, msg.y_m, msg.tick, msg.t_s)
            if seg is not None:
                self._strip_row(r, r.paths["odom"].entity, msg.tick, msg.t_s, [seg])
        self._count("odometry")

    def _send_series(self, s: _Series, entity_of) -> None:
        for name, vals in s.values.items():
            v = np.asarray(vals, dtype=np.float64)
            ok = np.isfinite(v)  # a sonar without echo is a gap, not a zero
            if not ok.any():
                continue
            self.rec.send_columns(
                entity_of(name),
                indexes=s.when.columns(ok),
                columns=rr.Scalars.columns(scalars=v[ok]),
            )

    # --- shutdown ---------------------------------------------------------------------------
    def flush_buffers(self) -> None:
        """Send what the per-robot buffers still hold (partial segments and columns)."""
        with self._lock:
            robots = dict(self._robots)
        with self._team_map_lock:
            if self._pending_team_map is not None:
                self._log_team_map(self._pending_team_map)
                self._pending_team_map = None
        for rid, r in robots.items():
            with r.lock:
                if r.unlogged_pose is not None:  # the run's last pose is drawn
                    self._log_pose(r, r.unlogged_pose)
                    r.unlogged_pose = None
                if r.pending_map is not None:  # the newest map, exactly: a full one
                    self._log_feature_map(r, r.pending_map, full=True)
                    r.pending_map = None
                if r.pending_grid is not None:
                    self._log_grid(r.pending_grid)
                    r.pending_grid = None
                for p in r.paths.values():
                    seg = p.take()
                    if seg is not None:
                        self._strip_row(r, p.entity, *p.when, [seg])
                for rows in r.rows.values():
                    rows.send(self.rec)
                if r.boxes is not None:
                    r.boxes.send(self.rec)
                for images in r.images.values():
                    images.send(self.rec)
                if len(r.imu):
                    self._send_series(r.imu, lambda axis, rid=rid: ent.imu(rid, axis))
                    r.imu = _Series()
                if len(r.sonar):
                    self._send_series(r.sonar, lambda side, rid=rid: ent.sonar(rid, side))
                    r.sonar = _Series()

    def end_stream(self) -> None:
        """End the current segment: buffers sent, the stream flushed and disconnected (its
        file is complete); :meth:`restart_on` gives the recorder its next stream."""
        self.flush_buffers()
        self.rec.flush(timeout_sec=self.cfg.flush_timeout_s)
        self.rec.disconnect()

    def restart_on(self, rec: rr.RecordingStream) -> None:
        """Go on recording on ``rec`` (a new segment's stream), which gets what makes it
        valid on its own: the home, each robot's styles, the hazards as they stand; the next
        feature map, grid and pose of each robot are drawn in full."""
        with self._lock:
            self.rec = rec
            robots = dict(self._robots)
            hazards = sorted(self._hazards.values(), key=lambda h: h.hazard_id)
        if self._scenario is not None:
            self.log_home(self._scenario)
        for rid, r in robots.items():
            self._log_robot_static(rid, r)
            with r.lock:
                if r.boxes is not None:
                    rec.log(r.boxes.entity, rr.Boxes2D.from_fields(radii=1.0), static=True)
                r.map_logged_t_s = r.map_full_t_s = r.grid_logged_t_s = -math.inf
                r.map_drawn = {}
        if hazards:
            self._log_hazards(hazards, max(h.last_seen_t_s for h in hazards))

    def close(self) -> None:
        """Flush buffers and the stream, then disconnect so the file gets its footer."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        self.flush_buffers()
        self.rec.flush(timeout_sec=self.cfg.flush_timeout_s)
        self.rec.disconnect()
