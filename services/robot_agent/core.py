"""The agent's brain without transport: sensors in, command, pose, alerts and console lines out.

:class:`AgentCore` owns the EKF, the perception pipeline, the hazard tracker, the motion
controller and the knowledge of other robots' hazards. The service module feeds it decoded
messages and publishes what it returns; tests drive it directly with synthetic messages.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from services.robot_agent.config import AgentConfig
from services.robot_agent.estimator import compose_odometry
from services.robot_agent.estimator.agent import AgentEstimator
from services.robot_agent.estimator.sonar_map import SonarMap
from services.robot_agent.exploration import Explorer
from services.robot_agent.mapping import FloorObjects, OccupancyGrid
from services.robot_agent.motion import MotionController
from services.robot_agent.perception import (
    AbsenceMonitor,
    FeatureExtractor,
    FeatureMap,
    HazardDetector,
    HazardTracker,
    PlacementEvent,
    PlacementValidator,
    SeenBox,
    WatchedHazard,
    console_level,
    floor_boundary,
    laplacian_edges,
    locate_full,
)
from services.robot_agent.perception.obstacles import ObstacleDetector
from services.robot_agent.perception.teammates import TeammateMask
from shared.geometry import relative_pose, wrap
from shared.messages import (
    HAZARD_TYPES,
    Alert,
    CameraFrame,
    ClockTick,
    Hazard,
    ImuBatch,
    MapPoint,
    MotionCommand,
    OdometryIncrement,
    PoseEstimate,
    SonarReading,
    cov_list,
)
from shared.robot_model import NAO, Intrinsics
from shared.scenario import Plan


@dataclass
class TickOutput:
    command: MotionCommand
    pose: PoseEstimate | None
    logs: list[tuple[str, str]] = field(default_factory=list)  # (level, text)
    datalog: list[dict] = field(default_factory=list)


class TickSync:
    """Which sensors of which tick have arrived; a tick is ready when all listed ones have."""

    def __init__(self) -> None:
        self._seen: dict[int, set[str]] = {}

    def mark(self, tick: int, kind: str) -> None:
        self._seen.setdefault(tick, set()).add(kind)
        for old in [t for t in self._seen if t < tick - 50]:
            del self._seen[old]

    def ready(self, clock: ClockTick) -> bool:
        return set(clock.sensors) <= self._seen.get(clock.tick, set())


class AgentCore:
    def __init__(
        self,
        robot_id: str,
        cfg: AgentConfig,
        start_xy: tuple[float, float],
        start_yaw_rad: float,
        plan: Plan | None = None,
    ):
        self.robot_id = robot_id
        self.plan = plan
        self.cfg = cfg
        # EKF-SLAM: odometry + inertial yaw + camera floor features as landmarks.
        self.ekf = AgentEstimator(cfg.ekf, start_xy[0], start_xy[1], start_yaw_rad)
        # The plan's walls and furniture faces: what the sonar cones should echo from.
        self.sonar_map = SonarMap.from_plan(plan) if plan is not None else None
        self.motion = MotionController(cfg.motion, NAO.sonar_max_range_m)
        # Occupancy grid over the plan (seeded with its layout) and the frontier explorer of
        # this robot's own room above Algorithm 3; without a plan the agent only wanders.
        self.grid = OccupancyGrid.for_plan(plan, cfg.grid) if plan is not None else None
        self.explorer = None
        self.room_name: str | None = None
        mine = [r for r in plan.robots if r.id == robot_id] if plan is not None else []
        if mine:
            self.room_name = mine[0].room
            room = next(r for r in plan.rooms if r.name == mine[0].room)
            self.explorer = Explorer(cfg.explorer, room.bounds_m)
        # Low floor objects located by the camera (the sonar cannot see them): keep-out discs
        # for the planner and virtual sonar echoes for the safety layer.
        self.floor_objects = FloorObjects(cfg.explorer.floor_objects)
        # Unplanned low obstacles (a book): not-floor blobs that neither the plan nor a hazard
        # class nor a teammate explains, kept as floor objects of kind "obstacle".
        self.obstacles = ObstacleDetector(plan, cfg.obstacles, cfg.perception)
        self._confirmed_objects = 0
        self.last_boundary: tuple[np.ndarray, np.ndarray] | None = None
        self._obstacle_stops = 0
        self.detector = HazardDetector(cfg.perception)
        self.tracker = HazardTracker(cfg.perception, robot_id)
        # The other robots' published poses: their coloured bodies are not hazards.
        self.teammates = TeammateMask(robot_id, cfg.teammates)
        self.teammate_detections = 0
        self._teammate_logged: dict[str, float] = {}
        self.features = FeatureExtractor()
        self.feature_map = FeatureMap()
        self.placement = PlacementValidator(plan) if plan is not None else None
        self._placement_alerts = 0
        # Toy track id -> [alert id, seq, last publication t_s, observations then, info].
        self._misplaced: dict[int, list] = {}
        # Known hazards in view but not detected: "gone" reports (the registry's "cleared").
        self.absence = AbsenceMonitor(plan, cfg.absence)
        self._gone_reports = 0
        self.last_edges: np.ndarray | None = None
        self.last_detections: list = []
        self.sync = TickSync()
        self.start_yaw_rad = start_yaw_rad
        self.dead_reckoning = (float(start_xy[0]), float(start_xy[1]), float(start_yaw_rad))
        self.last_odometry: tuple[float, float, float] | None = None  # walking engine's own pose
        self._resume_odometry: tuple[float, float, float] | None = None
        self._imu_yaw_offset: float | None = None
        self.sonar: tuple[float | None, float | None] = (None, None)
        self.imu_rpy = (0.0, 0.0, 0.0)
        self.known_hazards: dict[str, Hazard] = {}
        self.distance_m = 0.0
        self.trajectory: list[tuple[float, float, float, float]] = []
        self._next_position_log = 0.0
        self._next_datalog = 0.0
        self._pending_info: list[str] = []
        self._pending_logs: list[tuple[str, str]] = []
        self.last_cmd = MotionCommand(robot_id, 0, "Stop")
        self.frames = 0

    # --- sensors ------------------------------------------------------------------------------
    def on_odometry(self, msg: OdometryIncrement) -> None:
        dx, dy, dth = msg.dx_m, msg.dy_m, msg.dtheta_rad
        if self._resume_odometry is not None:
            # First increment after a restart: bridge the gap since the checkpoint with the
            # walking engine's own integrated odometry (the increments in between were lost).
            dx, dy, dth = relative_pose(self._resume_odometry, (msg.x_m, msg.y_m, msg.theta_rad))
            self._resume_odometry = None
        self.ekf.predict_odometry(dx, dy, dth, t_s=msg.t_s)
        # Dead reckoning on the same increments: the baseline every metric is compared with.
        self.dead_reckoning = compose_odometry(*self.dead_reckoning, dx, dy, dth)
        self.distance_m += math.hypot(dx, dy)
        self.last_odometry = (msg.x_m, msg.y_m, msg.theta_rad)
        self.sync.mark(msg.tick, "odometry")

    def on_imu(self, msg: ImuBatch) -> None:
        # The inertial unit's yaw starts at an arbitrary zero: anchor it to the known start heading.
        if self._imu_yaw_offset is None:
            self._imu_yaw_offset = wrap(self.ekf.theta_rad - msg.yaw_rad)
        self.ekf.update_yaw(wrap(msg.yaw_rad + self._imu_yaw_offset), self.cfg.imu_yaw_std_rad)
        self.imu_rpy = (msg.roll_rad, msg.pitch_rad, msg.yaw_rad)
        self.sync.mark(msg.tick, "imu")

    def on_sonar(self, msg: SonarReading) -> None:
        self.sonar = (msg.left_m, msg.right_m)
        self.ekf.update_sonar(msg.t_s, msg.left_m, msg.right_m, self.sonar_map)
        if self.grid is not None:
            pose = tuple(float(v) for v in self.ekf.pose)
            self.grid.update_sonar(pose, msg.left_m, msg.right_m, msg.t_s)
        self.sync.mark(msg.tick, "sonar")

    def on_camera(self, frame: CameraFrame) -> list[Alert]:
        """One frame: hazards (Algorithm 2), features (Algorithm 1), Laplacian edges and the
        placement checks against the plan. Returns the alerts to publish."""
        self.sync.mark(frame.tick, "camera")
        self.frames += 1
        h, w = frame.image.shape[:2]
        intr = Intrinsics.from_fovy(w, h, frame.fovy_deg)
        pose = tuple(float(v) for v in self.ekf.pose)
        yaw, pitch = frame.head_yaw_rad, frame.head_pitch_rad
        observations = []
        seen = []
        mates = self.teammates.boxes(frame.t_s, pose, yaw, pitch, intr)
        self.last_detections = []
        for det in self.detector.detect(frame.image, frame.t_s):
            loc = locate_full(det, pose, yaw, pitch, intr, self.ekf.cov)
            mate = self.teammates.explains(
                det.bbox, None if loc is None else tuple(loc.xy), frame.t_s, mates
            )
            if mate is not None:
                self._teammate_seen(mate, det.kind, frame.t_s)
                continue
            self.last_detections.append(det)
            if loc is not None:
                observations.append((det.kind, loc))  # split covariance: see the tracker
            seen.append(SeenBox(det.kind, det.bbox, None if loc is None else tuple(loc.xy)))
        self.floor_objects.observe(frame.t_s, [(k, loc.xy) for k, loc in observations])
        alerts = self._gone_alerts(frame, pose, intr, seen)
        events = self.tracker.update(frame.t_s, observations)
        # The tracker's console holds every line of this update, the red-object one included.
        for line in self.tracker.console:
            self._pending_logs.append((console_level(line), line))
            self._pending_info.append(line)
        for ev in events:
            if ev.hazard_type not in HAZARD_TYPES:
                continue  # e.g. a red object that texture analysis says is not fire
            if ev.retract:  # the registry clears the hazard this track fed
                alerts.append(
                    replace(
                        self._alert(
                            frame,
                            ev.alert_id,
                            ev.seq,
                            ev.hazard_type,
                            ev.xy,
                            ev.cov,
                            0.0,
                            ev.observations,
                            info=ev.console[0],
                        ),
                        status="gone",
                    )
                )
                continue
            alerts.append(
                self._alert(
                    frame,
                    ev.alert_id,
                    ev.seq,
                    ev.hazard_type,
                    ev.xy,
                    ev.cov,
                    ev.confidence,
                    ev.observations,
                )
            )
        gray = cv2.cvtColor(frame.image, cv2.COLOR_RGB2GRAY)
        uv, desc = self.features.extract(gray)
        if len(uv):
            feats = self.feature_map.update(frame.t_s, uv, desc, pose, yaw, pitch, intr)
            self._pending_info.extend(self.feature_map.console)
            self.ekf.observe_features(frame.t_s, feats)
        self.last_edges = laplacian_edges(gray)
        self.last_boundary = floor_boundary(
            self.last_edges, yaw, pitch, intr, image=frame.image, floor=self.detector.floor
        )
        if self.grid is not None:
            self.grid.update_camera(pose, *self.last_boundary, frame.t_s)
        if self.cfg.obstacles.enabled:
            self._observe_obstacles(frame, pose, intr, mates, observations)
        if self.placement is not None:
            alerts += self._placement(frame, pose, intr)
        return alerts

    def _observe_obstacles(self, frame: CameraFrame, pose, intr: Intrinsics, mates, obs) -> None:
        """Unplanned low obstacles of this frame (after floor_boundary learnt its floor colours)
        become floor objects; hazard detections, known objects and teammates are excluded."""
        known = [tuple(loc.xy) for _, loc in obs]
        known += [(o.x_m, o.y_m) for o in self.floor_objects.objects() if o.kind != "obstacle"]
        known += [(h.x_m, h.y_m) for h in self.known_hazards.values()]
        boxes = [d.bbox for d in self.last_detections] + list(mates.values())
        floor = self.detector.floor
        yaw, pitch = frame.head_yaw_rad, frame.head_pitch_rad
        blobs = self.obstacles.find(
            frame.image, floor.lut, pose, yaw, pitch, intr, boxes, known, floor.rows_px
        )
        mate = self.teammates.explains
        blobs = [b for b in blobs if mate(b.bbox, b.xy, frame.t_s, mates) is None]
        found = self.obstacles.update(frame.t_s, blobs)
        self.floor_objects.observe(frame.t_s, [("obstacle", xy) for xy in found])
        for x, y in self.obstacles.new_obstacles:
            line = f"Unplanned obstacle on the floor at ({x:.2f}, {y:.2f}): keeping clear of it"
            self._pending_logs.append(("INFO", line))
            self._pending_info.append(line)

    def on_teammate_pose(self, msg: PoseEstimate) -> None:
        """Another robot's own pose estimate (home/robot/<id>/pose)."""
        c = msg.cov
        self.teammates.update(msg.robot_id, msg.t_s, msg.x_m, msg.y_m, [c[0], c[1], c[3], c[4]])

    def _teammate_seen(self, mate: str, kind: str, t_s: float) -> None:
        self.teammate_detections += 1
        if t_s - self._teammate_logged.get(mate, -1e9) >= 30.0:  # a line, not one per frame
            self._teammate_logged[mate] = t_s
            line = f"Teammate {mate} in view: a {kind} detection on its body is not a hazard"
            self._pending_logs.append(("INFO", line))
            self._pending_info.append(line)

    def _gone_alerts(self, frame: CameraFrame, pose, intr: Intrinsics, seen) -> list[Alert]:
        """Known hazards in view and not detected for many frames: "gone" alerts."""
        watched = [
            WatchedHazard(h.hazard_id, h.hazard_type, (h.x_m, h.y_m), h.last_seen_t_s)
            for h in self.known_hazards.values()
        ]
        reports = self.absence.update(
            frame.t_s,
            pose,
            frame.head_yaw_rad,
            frame.head_pitch_rad,
            intr,
            watched,
            seen,
            self.sonar,
            occluders=list(self.teammates.discs(frame.t_s).values()),
        )
        alerts = []
        for r in reports:
            self._gone_reports += 1
            hz = self.known_hazards[r.hazard_id]
            line = (
                f"{r.hazard_type.capitalize()} hazard {r.hazard_id} at ({r.xy[0]:.2f}, "
                f"{r.xy[1]:.2f}) not seen in {r.missed_frames} frames: reported gone"
            )
            self._pending_logs.append(("INFO", line))
            self._pending_info.append(line)
            alerts.append(
                Alert(
                    robot_id=self.robot_id,
                    alert_id=f"{self.robot_id}-g{self._gone_reports}",
                    seq=0,
                    tick=frame.tick,
                    t_s=frame.t_s,
                    hazard_type=r.hazard_type,
                    x_m=float(r.xy[0]),
                    y_m=float(r.xy[1]),
                    cov=list(hz.cov),
                    confidence=1.0,
                    observations=r.missed_frames,
                    status="gone",
                    info=line,
                    hazard_id=r.hazard_id,
                    missed_since_t_s=r.missed_since_t_s,
                )
            )
        return alerts

    def _placement(self, frame: CameraFrame, pose, intr: Intrinsics) -> list[Alert]:
        """Misplaced objects (tracked toys far from their planned place) and misaligned
        furniture (obstacle outlines from the edge image fitted against the plan)."""
        events: list[PlacementEvent] = []
        alerts = []
        for tr in self.tracker.tracks("toy", confirmed_only=True):
            pub = self._misplaced.get(tr.track_id)
            if pub is None:
                ev = self.placement.check_object("toy", tr.xy)
                if ev is not None:
                    events.append(ev)
                    self._placement_alerts += 1
                    pub = [f"{self.robot_id}-p{self._placement_alerts}", -1, -math.inf, 0, ev.info]
                    self._misplaced[tr.track_id] = pub
            # Like a hazard track: re-published (seq + 1) with the track's fused position and
            # covariance as evidence grows, at most every track_republish_s.
            if (
                pub is not None
                and tr.observations > pub[3]
                and (pub[1] < 0 or frame.t_s - pub[2] >= self.cfg.perception.track_republish_s)
            ):
                pub[1] += 1
                pub[2], pub[3] = frame.t_s, tr.observations
                alerts.append(
                    self._alert(
                        frame,
                        pub[0],
                        pub[1],
                        "misplaced_object",
                        tr.xy,
                        tr.cov,
                        0.7,
                        tr.observations,
                        info=pub[4],
                    )
                )
        obst, _free = self.last_boundary
        if len(obst):
            x, y, th = pose
            c, s = math.cos(th), math.sin(th)
            world = np.column_stack(
                [x + c * obst[:, 0] - s * obst[:, 1], y + s * obst[:, 0] + c * obst[:, 1]]
            )
            events += self.placement.add_obstacle_points(world)
        for ev in events:
            self._pending_logs.append((console_level(ev.console), ev.console))
            self._pending_info.append(ev.info)
            if ev.hazard_type == "misplaced_object":
                continue  # its alert is the toy track's (above)
            self._placement_alerts += 1
            cov = np.diag([0.15**2, 0.15**2]) + self.ekf.cov[:2, :2]
            alerts.append(
                self._alert(
                    frame,
                    f"{self.robot_id}-p{self._placement_alerts}",
                    0,
                    ev.hazard_type,
                    ev.xy,
                    cov,
                    0.7,
                    1,
                    info=ev.info,
                )
            )
        return alerts

    def _alert(
        self, frame, alert_id, seq, hazard_type, xy, cov, confidence, observations, info=""
    ) -> Alert:
        return Alert(
            robot_id=self.robot_id,
            alert_id=alert_id,
            seq=int(seq),
            tick=frame.tick,
            t_s=frame.t_s,
            hazard_type=hazard_type,
            x_m=float(xy[0]),
            y_m=float(xy[1]),
            cov=cov_list(cov),
            confidence=float(confidence),
            observations=int(observations),
            info=info,
        )

    def on_hazard(self, hz: Hazard) -> str | None:
        """A merged hazard from the registry (any robot's): keep it in the map, steer clear."""
        new = hz.hazard_id not in self.known_hazards
        if hz.state == "cleared":
            self.known_hazards.pop(hz.hazard_id, None)
            return None
        self.known_hazards[hz.hazard_id] = hz
        if new and self.robot_id not in hz.robots:
            return (
                f"Received {hz.hazard_type} hazard from {', '.join(hz.robots)} "
                f"at ({hz.x_m:.2f}, {hz.y_m:.2f})"
            )
        return None

    # --- control ------------------------------------------------------------------------------
    def _hazard_virtual_sonar(self) -> tuple[float | None, float | None]:
        """Known hazards inside the margin act as obstacles in the sonar cone they fall in."""
        left, right = self.sonar
        x, y, th = (float(v) for v in self.ekf.pose)
        obstacle = self.cfg.motion.obstacle_distance_m
        for hz in self.known_hazards.values():
            margin = (
                self.cfg.fire_margin_m if hz.hazard_type == "fire" else 0.5 * self.cfg.fire_margin_m
            )
            if hz.hazard_type in ("misaligned_furniture", "misplaced_object"):
                continue
            dx, dy = hz.x_m - x, hz.y_m - y
            d = math.hypot(dx, dy)
            bearing = wrap(math.atan2(dy, dx) - th)
            if d > margin + obstacle or abs(bearing) > math.radians(55):
                continue
            virtual = max(0.0, d - margin + obstacle)
            if bearing >= 0:
                left = virtual if left is None else min(left, virtual)
            else:
                right = virtual if right is None else min(right, virtual)
        return left, right

    def keep_out_discs(self) -> list[tuple[float, float, float]]:
        """(x, y, radius) zones the planner keeps the robot's centre out of: known hazards
        (fire with the fire margin) and this robot's own tracked floor objects, which the
        sonar (0.3 m up) cannot see."""
        ecfg = self.explorer.cfg
        discs = []
        for hz in self.known_hazards.values():
            if hz.hazard_type == "misaligned_furniture":
                continue  # its position is the furniture's centre: the grid has the furniture
            margin = self.cfg.fire_margin_m if hz.hazard_type == "fire" else ecfg.hazard_margin_m
            discs.append((hz.x_m, hz.y_m, margin))
        objs = self.floor_objects.objects(confirmed_only=True)
        if len(objs) != self._confirmed_objects:
            self._confirmed_objects = len(objs)
            self.explorer.request_replan()  # a new object may be on the planned path
        for o in objs:
            margin = self.cfg.fire_margin_m if o.kind == "fire" else ecfg.object_margin_m
            margin = max(margin, self.floor_objects.contact_radius_m(o) + 0.03)
            discs.append((o.x_m, o.y_m, margin))
        return discs

    def _object_virtual_sonar(self, left, right, driven: bool):
        """Every located floor object (tentative ones too) as a virtual echo in the corridor
        the body sweeps walking on, merged with the (real or hazard-virtual) readings."""
        objs = [
            (o.x_m, o.y_m, self.floor_objects.contact_radius_m(o))
            for o in self.floor_objects.objects()
        ]
        # The tracker's fused positions too: either position being right must stop the walk.
        fo = self.floor_objects.cfg
        for tr in self.tracker.tracks(confirmed_only=True):
            r = fo.red_radius_m if tr.kind in ("fire", "red_object") else fo.object_radius_m
            objs.append(
                (float(tr.xy[0]), float(tr.xy[1]), NAO.body_radius_m + r + fo.safety_margin_m)
            )
        if not objs:
            return left, right
        pose = tuple(float(v) for v in self.ekf.pose)
        vl, vr = self.motion.object_ranges(pose, objs, driven)
        left = vl if left is None else (left if vl is None else min(left, vl))
        right = vr if right is None else (right if vr is None else min(right, vr))
        return left, right

    def _plan_drive(self, t: float) -> tuple[float, float, float] | None:
        """The explorer's wanted (vx, wz, head yaw); the motion layer may override it."""
        if self.explorer is None or self.grid is None:
            return None
        pose = tuple(float(v) for v in self.ekf.pose)
        self.grid.update_footprint(pose[0], pose[1], t)
        if self.motion.obstacle_stops != self._obstacle_stops:
            self._obstacle_stops = self.motion.obstacle_stops
            self.explorer.request_replan()  # the sonar saw something the plan did not know
        d = self.explorer.step(t, pose, self.grid, self.keep_out_discs())
        self._pending_logs.extend(("INFO", e) for e in self.explorer.events)
        return (d.vx_mps, d.wz_radps, d.head_yaw_rad)

    def tick(self, clock: ClockTick) -> TickOutput:
        t = clock.t_s
        left, right = self._hazard_virtual_sonar()
        drive = self._plan_drive(t)
        left, right = self._object_virtual_sonar(left, right, drive is not None)
        cmd = self.motion.step(t, left, right, drive=drive)
        logs = list(self._pending_logs)
        self._pending_logs.clear()
        logs.extend(("INFO", e) for e in self.motion.events)
        x, y, th = (float(v) for v in self.ekf.pose)
        self.trajectory.append((t, x, y, th))
        if t >= self._next_position_log:
            self._next_position_log = t + self.cfg.position_log_period_s
            logs.append(
                ("INFO", f"Current position: X={x:.2f}, Y={y:.2f}, Heading={math.degrees(th):.2f}°")
            )
        datalog = []
        if t >= self._next_datalog or self._pending_info:
            if t >= self._next_datalog:
                self._next_datalog = t + self.cfg.datalog_period_s
            roll, pitch, yaw = self.imu_rpy
            datalog.append(
                {
                    "t_s": round(t, 3),
                    "x_m": round(x, 3),
                    "y_m": round(y, 3),
                    "heading_deg": round(math.degrees(th), 2),
                    "imu_roll_deg": round(math.degrees(roll), 2),
                    "imu_pitch_deg": round(math.degrees(pitch), 2),
                    "imu_yaw_deg": round(math.degrees(yaw), 2),
                    "sonar_left_m": "" if self.sonar[0] is None else round(self.sonar[0], 2),
                    "sonar_right_m": "" if self.sonar[1] is None else round(self.sonar[1], 2),
                    "info": "; ".join(self._pending_info) or "-",
                }
            )
            self._pending_info.clear()
        self.last_cmd = MotionCommand(
            self.robot_id,
            clock.tick,
            cmd.action,
            cmd.vx_mps,
            0.0,
            cmd.wz_radps,
            cmd.head_yaw_rad,
            cmd.head_pitch_rad,
        )
        pose = None
        if clock.tick % self.cfg.pose_every_ticks == 0:
            pose = PoseEstimate(
                self.robot_id,
                clock.tick,
                t,
                x,
                y,
                th,
                cov_list(self.ekf.cov),
                round(self.distance_m, 4),
            )
        return TickOutput(self.last_cmd, pose, logs, datalog)

    # --- crash recovery --------------------------------------------------------------------
    def checkpoint(self) -> dict:
        """The agent's own state worth keeping across a crash (never ground truth)."""
        return {
            "pose": [float(v) for v in self.ekf.pose],
            "cov": cov_list(self.ekf.cov),
            "imu_yaw_offset": self._imu_yaw_offset,
            "dead_reckoning": list(self.dead_reckoning),
            "distance_m": self.distance_m,
            "odometry": list(self.last_odometry) if self.last_odometry is not None else None,
            "known_hazards": [h.to_json_dict() for h in self.known_hazards.values()],
            "estimator": self.ekf.report(),  # counters, cost, pose/cov history (evaluation)
        }

    def restore(self, state: dict) -> None:
        x, y, th = state["pose"]
        std = np.sqrt(np.maximum(np.diag(np.asarray(state["cov"], float).reshape(3, 3)), 1e-12))
        self.ekf = AgentEstimator(self.cfg.ekf, x, y, th, pose_std=tuple(std))
        self._imu_yaw_offset = state.get("imu_yaw_offset")
        self.dead_reckoning = tuple(state.get("dead_reckoning", (x, y, th)))
        self.distance_m = float(state.get("distance_m", 0.0))
        odo = state.get("odometry")
        self._resume_odometry = tuple(odo) if odo is not None else None
        for h in state.get("known_hazards", []):
            hz = Hazard.from_json_dict(h)
            self.known_hazards[hz.hazard_id] = hz

    def map_points(self) -> list[MapPoint]:
        """The feature map's confirmed points (Algorithm 1), as published on the map key."""
        return [
            MapPoint(p.id, float(p.xy[0]), float(p.xy[1]), p.sightings)
            for p in self.feature_map.confirmed()
        ]

    def pose_array(self) -> np.ndarray:
        return np.asarray(self.ekf.pose, dtype=float)
