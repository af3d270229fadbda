"""The agent's brain without transport: sensors in, command, pose, alerts and console lines out.

:class:`AgentCore` owns the EKF, the perception components, the hazard tracker, the motion
controller and the knowledge of other robots' hazards, and wires them: a camera frame runs
through the stages of :mod:`services.robot_agent.frame_pipeline`, the virtual sonar echoes and
keep-out discs are :mod:`services.robot_agent.safety`'s. The service module feeds it decoded
messages and publishes what it returns; tests drive it directly with synthetic messages.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import numpy as np

from services.robot_agent import safety
from services.robot_agent import team as teamlib
from services.robot_agent.config import AgentConfig
from services.robot_agent.estimator import compose_odometry
from services.robot_agent.estimator.agent import AgentEstimator
from services.robot_agent.estimator.sonar_map import SonarMap
from services.robot_agent.estimator.start_fix import PlanField, StartLocalizer
from services.robot_agent.exploration import Explorer, plan_bounds, room_at
from services.robot_agent.frame_pipeline import (
    AbsenceStage,
    Console,
    FeatureStage,
    FloorStage,
    FrameContext,
    FrameStages,
    HazardStage,
    ObstacleStage,
    PlacementStage,
    TeammateStage,
    TrackStage,
)
from services.robot_agent.mapping import FloorObjects, OccupancyGrid
from services.robot_agent.motion import MotionController
from services.robot_agent.perception import (
    AbsenceMonitor,
    Detection,
    FeatureExtractor,
    FeatureMap,
    HazardDetector,
    HazardTracker,
    PlacementValidator,
)
from services.robot_agent.perception.obstacles import ObstacleDetector
from services.robot_agent.perception.teammates import TeammateMask
from services.robot_agent.perception.undistort import Undistorter
from shared.geometry import relative_pose, wrap
from shared.messages import (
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
    TeamClaim,
    TeamCoverage,
    cov_list,
)
from shared.robot_model import NAO
from shared.scenario import Plan


@dataclass
class TickOutput:
    command: MotionCommand
    pose: PoseEstimate | None
    logs: list[tuple[str, str]] = field(default_factory=list)  # (level, text)
    datalog: list[dict] = field(default_factory=list)
    claim: TeamClaim | None = None  # to publish on home/robot/<id>/team/claim
    coverage: TeamCoverage | None = None  # to publish on home/robot/<id>/team/coverage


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
        # This robot's entry in the plan (None without a plan or when it is not listed).
        start = (
            next((r for r in plan.robots if r.id == robot_id), None) if plan is not None else None
        )
        fc = cfg.estimator
        # Put down by hand (the plan says so): the agent's own wide start prior.
        pose_std = (
            (fc.rough_start_std_m, fc.rough_start_std_m, fc.rough_start_yaw_std_rad)
            if start is not None and start.start_rough
            else (fc.start_std_m, fc.start_std_m, fc.start_yaw_std_rad)
        )
        self.ekf = AgentEstimator(
            cfg.ekf, start_xy[0], start_xy[1], start_yaw_rad, pose_std=pose_std, features=fc
        )
        # Put down by hand: the first seconds' floor boundary is matched against the plan.
        self.start_fix = (
            StartLocalizer(
                PlanField.from_plan(plan, cfg.start_fix.res_m),
                (start_xy[0], start_xy[1], start_yaw_rad),
                pose_std,
                cfg.start_fix,
            )
            if plan is not None
            and start is not None
            and start.start_rough
            and cfg.start_fix.enabled
            else None
        )
        # Diagnostics only: a folder to dump each match attempt's input to (off by default).
        self._start_fix_dump = os.environ.get("NAO_START_FIX_DUMP", "")
        # The match's own trajectory: the odometry's steps turned by the inertial yaw, from
        # the prior start. Not the filter's pose: the filter may jump while its prior is wide
        # (a wall echo taken for another), and points collected across a jump fit no pose.
        self._start_track: tuple[float, float, float] | None = (
            (start_xy[0], start_xy[1], start_yaw_rad) if self.start_fix is not None else None
        )
        # The robot's camera calibration file (plan): frames are undistorted with it.
        self.undistort = (
            Undistorter(start.camera_k1, start.camera_k2)
            if start is not None and (start.camera_k1 or start.camera_k2)
            else None
        )
        # The plan's walls and furniture faces: what the sonar cones should echo from.
        self.sonar_map = SonarMap.from_plan(plan) if plan is not None else None
        self.motion = MotionController(cfg.motion, NAO.sonar_max_range_m)
        # Occupancy grid over the plan (seeded with its layout) and the frontier explorer of
        # the whole home above Algorithm 3; without a plan the agent only wanders.
        self.grid = OccupancyGrid.for_plan(plan, cfg.grid) if plan is not None else None
        self.explorer = None
        self.room_name: str | None = None
        # The team: teammates' claims, coverage and poses (team.py); doors for yielding.
        self.team = teamlib.TeamState(
            robot_id, cfg.team, [r.name for r in plan.rooms] if plan is not None else []
        )
        self.doors: list[tuple[float, float]] = (
            [(d.center_m[0], d.center_m[1]) for d in plan.doors] if plan is not None else []
        )
        if start is not None and plan is not None:
            self.room_name = start.room
            self.explorer = Explorer(cfg.explorer, plan_bounds(plan.rooms), plan.rooms)
            if cfg.team.enabled:
                self.explorer.team = self.team
        self._last_claim: TeamClaim | None = None
        self._next_claim_s = 0.0
        self._next_coverage_s = 0.0
        # Yielding in doors: to whom, since when, the route wanted before it, statistics.
        self._yield_to: str | None = None
        self._yield_t0 = 0.0
        self._yield_path: list[tuple[float, float]] = []
        self._yield_goal: tuple[str, tuple[float, float]] | None = None
        self._yield_cooldown: dict[str, float] = {}
        self._yield_ref = (0.0, 0.0, 0.0)  # (t, x, y): the teammate's last progress
        self.yield_stats = {"yields": 0, "wait_total_s": 0.0, "wait_max_s": 0.0, "timeouts": 0}
        self.yield_stats["in_room_ends"] = 0  # yields ended early: the teammate works in its room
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
        self.features = FeatureExtractor()
        self.feature_map = FeatureMap()
        self.placement = PlacementValidator(plan) if plan is not None else None
        if self.explorer is not None and self.placement is not None:
            # The furniture the placement check judges is worth a look from a viewpoint.
            gap = cfg.explorer.inspect_distance_m
            self.explorer.inspect = [
                (f.name, (f.center_m[0], f.center_m[1]), gap + 0.5 * math.hypot(*f.size_m[:2]))
                for f in self.placement.free_standing()
            ]
        # Known hazards in view but not detected: "gone" reports (the registry's "cleared").
        self.absence = AbsenceMonitor(plan, cfg.absence)
        # The camera frame's stages over these components (frame_pipeline: the order there).
        mates = TeammateStage(self.teammates)
        self.stages = FrameStages(
            teammates=mates,
            hazards=HazardStage(self.detector, mates, plan.rooms if plan is not None else ()),
            absence=AbsenceStage(robot_id, self.absence, self.teammates),
            tracks=TrackStage(robot_id, self.tracker),
            features=FeatureStage(self.features, self.feature_map),
            floor=FloorStage(self.detector, self.grid, plan.rooms if plan is not None else ()),
            obstacles=ObstacleStage(
                self.obstacles, self.floor_objects, self.detector, self.teammates
            ),
            placement=None
            if self.placement is None
            else PlacementStage(
                robot_id,
                self.placement,
                self.tracker,
                cfg.perception.track_republish_s,
                teammates=self.teammates,
                floor=self.detector.floor,
                batch_frames=cfg.furniture_batch_frames,
            ),
        )
        self.last_edges: np.ndarray | None = None
        self.last_detections: list[Detection] = []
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
        self._next_position_log = 0.0
        self._next_datalog = 0.0
        self._pending_info: list[str] = []
        self._pending_logs: list[tuple[str, str]] = []
        self.last_cmd = MotionCommand(robot_id, 0, "Stop")
        self.frames = 0
        self._now = 0.0
        self.sonar_teammate_skips = 0  # sonar readings a teammate explained (not fused)

    # --- sensors ------------------------------------------------------------------------------
    def on_odometry(self, msg: OdometryIncrement) -> None:
        dx, dy, dth = msg.dx_m, msg.dy_m, msg.dtheta_rad
        if self._resume_odometry is not None:
            # First increment after a restart: bridge the gap since the checkpoint with the
            # walking engine's own integrated odometry (the increments in between were lost).
            dx, dy, dth = relative_pose(self._resume_odometry, (msg.x_m, msg.y_m, msg.theta_rad))
            self._resume_odometry = None
        self.ekf.predict_odometry(dx, dy, dth, t_s=msg.t_s)
        if self._start_track is not None:
            self._start_track = compose_odometry(*self._start_track, dx, dy, dth)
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
        if self._start_track is not None:  # its heading: the inertial yaw, not the steps'
            x, y, _ = self._start_track
            self._start_track = (x, y, wrap(msg.yaw_rad + self._imu_yaw_offset))
        self.imu_rpy = (msg.roll_rad, msg.pitch_rad, msg.yaw_rad)
        self.sync.mark(msg.tick, "imu")

    def on_sonar(self, msg: SonarReading) -> None:
        self.sonar = (msg.left_m, msg.right_m)
        # An echo a teammate's body may explain is neither a wall for the pose estimate nor
        # an obstacle for the grid (the safety layer still gets it, in self.sonar).
        pose = (float(self.ekf.pose[0]), float(self.ekf.pose[1]), float(self.ekf.pose[2]))
        mates = [(x, y) for _, x, y in self.team.mate_poses(msg.t_s)]
        left, right = (
            safety.teammate_explained(self.sonar, pose, mates, NAO.body_radius_m)
            if mates
            else self.sonar
        )
        masked = (left, right) != self.sonar
        if masked:
            self.sonar_teammate_skips += 1
        self.ekf.update_sonar(msg.t_s, left, right, self.sonar_map)
        # (a masked side would read "no echo": free cone; the grid skips the whole reading)
        if self.grid is not None and not masked:
            updated = tuple(float(v) for v in self.ekf.pose)  # after the sonar update
            self.grid.update_sonar(updated, left, right, msg.t_s)
        self.sync.mark(msg.tick, "sonar")

    def on_camera(self, frame: CameraFrame) -> list[Alert]:
        """One frame through the stages of :mod:`services.robot_agent.frame_pipeline`, in
        their order: hazards (Algorithm 2), absence, tracks, features (Algorithm 1), floor
        edges, obstacles and the placement checks against the plan. Returns the alerts to
        publish."""
        self.sync.mark(frame.tick, "camera")
        self.frames += 1
        if self.undistort is not None:
            frame = self.undistort.frame(frame)
        st = self.stages
        ctx = FrameContext.of(frame, self.ekf.pose, self.ekf.cov)
        hazards = st.hazards.run(ctx)
        self.last_detections = list(hazards.detections)
        self._say(hazards.console)
        self.floor_objects.observe(frame.t_s, hazards.sightings())
        gone = st.absence.run(ctx, hazards.seen, self.known_hazards, self.sonar)
        self._say(gone.console)
        tracked = st.tracks.run(ctx, hazards.observations)
        self._say(tracked.console)
        alerts = [*gone.alerts, *tracked.alerts]
        self._say(st.features.run(ctx, self.ekf))
        held = self._hold_teammate_cells(frame.t_s)
        floor = st.floor.run(ctx)
        self._restore_cells(held)
        self.last_edges, self.last_boundary = floor.edges, floor.boundary
        if self.start_fix is not None and not self.start_fix.done:
            self._match_start(frame.t_s, floor.obstacles)
        if self.cfg.obstacles.enabled:
            self._say(st.obstacles.run(ctx, hazards, self.known_hazards))
        if st.placement is not None:
            placed = st.placement.run(ctx, floor.obstacles, self.ekf.cov)
            self._say(placed.console)
            alerts += placed.alerts
        return alerts

    def _match_start(self, t_s: float, obstacles: np.ndarray) -> None:
        """Collect the frame's boundary (under the match's own trajectory) for the rough
        start's match; fuse a fix once one is accepted (or say that none was)."""
        sf, pose = self.start_fix, self._start_track
        assert sf is not None and pose is not None
        sf.add(t_s, pose, obstacles)
        due = sf.due(t_s)
        fix = sf.step(t_s)
        dump = self._start_fix_dump
        if due and dump and sf._pts:
            np.savez(
                os.path.join(dump, f"start_fix_{self.robot_id}_{sf.attempts}.npz"),
                points=np.vstack(sf._pts), start=sf.start, std=np.asarray(sf.std),
                pose=np.asarray(pose), t_s=t_s,
            )  # fmt: skip
        if fix is not None:
            cfg = self.cfg.start_fix
            z = fix.apply((sf.start[0], sf.start[1], 0.0), pose)
            resets = self.ekf.resets
            self.ekf.update_pose_fix(z, (cfg.fix_std_m, cfg.fix_std_m, cfg.fix_yaw_std_rad))
            lines = [
                (
                    "INFO",
                    f"Start pose found against the plan after {sf.attempts} attempt(s): "
                    f"moved {math.hypot(fix.dx_m, fix.dy_m):.2f} m, turned "
                    f"{math.degrees(fix.dtheta_rad):+.1f}° ({fix.points} boundary points, "
                    f"{fix.inlier_fraction:.0%} on the plan)",
                )
            ]
            if self.ekf.resets > resets:
                lines.append(("WARNING", "The start fix contradicts the estimate: pose reset"))
            self._say(Console.both(lines))
        elif sf.done:
            text = f"Start pose not matched against the plan: {sf.last_reason}"
            self._say(Console.both([("WARNING", text)]))
        if sf.done:
            self._start_track = None

    def _hold_teammate_cells(self, t_s: float) -> list:
        """The grid cells under teammates' bodies, as they are before a camera frame: the
        frame's evidence there is undone (a teammate's feet read as an obstacle base, and
        painted into a door they blocked it for good after the teammate had gone)."""
        g = self.grid
        if g is None:
            return []
        r = NAO.body_radius_m + 0.15
        held = []
        for _, x, y in self.team.mate_poses(t_s):
            ix0, iy0 = g.cell_of(x - r, y - r)
            ix1, iy1 = g.cell_of(x + r, y + r)
            sl = (slice(max(iy0, 0), max(iy1 + 1, 0)), slice(max(ix0, 0), max(ix1 + 1, 0)))
            held.append((sl, g.logodds[sl].copy(), g.observed[sl].copy()))
        return held

    def _restore_cells(self, held: list) -> None:
        g = self.grid
        if g is None:
            return
        for sl, lo, obs in held:
            g.logodds[sl] = lo
            g.observed[sl] = obs

    def _say(self, console: Console) -> None:
        """A stage's lines, for the next tick's console and data log."""
        self._pending_logs.extend(console.logs)
        self._pending_info.extend(console.info)

    @property
    def teammate_detections(self) -> int:
        """Hazard detections a teammate's body explained, so far."""
        return self.stages.teammates.detections

    def on_teammate_pose(self, msg: PoseEstimate) -> None:
        """Another robot's own pose estimate (home/robot/<id>/pose)."""
        c = msg.cov
        self.teammates.update(msg.robot_id, msg.t_s, msg.x_m, msg.y_m, [c[0], c[1], c[3], c[4]])
        self.team.on_pose(msg.robot_id, msg.t_s, msg.x_m, msg.y_m)
        if self.plan is not None:
            here = room_at(self.plan.rooms, msg.x_m, msg.y_m)
            if here is not None:
                self.team.saw_room(here, msg.t_s)

    # --- team ---------------------------------------------------------------------------------
    def on_team_claim(self, msg: TeamClaim) -> str | None:
        """A teammate's claim: re-plan when it moved, or when it beats mine. Returns a
        console line the first time this teammate is heard of (or heard again)."""
        if not self.cfg.team.enabled or self.explorer is None:
            return None
        m = self.team.mates.get(msg.robot_id)
        first = m is None or m.claim is None
        changed = self.team.on_claim(msg)
        if self.team.my_claim_loses(msg.t_s, self._last_claim) == msg.robot_id or changed:
            self.explorer.request_replan()
        if first and msg.robot_id != self.robot_id:
            return f"Teammate {msg.robot_id} claims: {msg.mode} ({msg.goal_x_m:.2f}, {msg.goal_y_m:.2f})"
        return None

    def on_team_coverage(self, msg: TeamCoverage) -> None:
        if self.cfg.team.enabled:
            self.team.on_coverage(msg)

    def on_teammate_alive(self, robot_id: str, alive: bool) -> str | None:
        """A teammate's liveliness token came or went; its claim is released at once."""
        had = robot_id in self.team.mates and self.team.mates[robot_id].claim is not None
        self.team.on_alive(robot_id, alive)
        if not alive and self.explorer is not None:
            self.explorer.request_replan()
            if self._yield_to == robot_id:
                self._end_yield(self._yield_t0, timed_out=False)
            if had:
                return f"Teammate {robot_id} lost (liveliness) - its claim is released"
        return None

    def _claim(self, tick: int, t: float) -> TeamClaim:
        ex = self.explorer
        assert ex is not None
        goal = ex.goal
        if goal is None or goal.kind == "yield":
            if self._last_claim is not None and self._yield_to is not None:
                # Giving way: the goal is only pending; keep claiming it.
                c = self._last_claim
                return teamlib.make_claim(
                    self.robot_id,
                    tick,
                    t,
                    c.mode,
                    (c.goal_x_m, c.goal_y_m),
                    c.goal_room,
                    c.cost_m,
                    [(p[0], p[1]) for p in c.path],
                )
            return teamlib.make_claim(self.robot_id, tick, t, "idle", None, "", 0.0, [])
        pose = (float(self.ekf.pose[0]), float(self.ekf.pose[1]))
        path = goal.path[_nearest_index(goal.path, pose) :]
        return teamlib.make_claim(
            self.robot_id, tick, t, ex.mode, goal.xy, goal.room, goal.cost_m, path
        )

    def _team_outputs(self, clock: ClockTick) -> tuple[TeamClaim | None, TeamCoverage | None]:
        if not self.cfg.team.enabled or self.explorer is None or self.grid is None:
            return None, None
        t, cfg = clock.t_s, self.cfg.team
        claim = self._claim(clock.tick, t)
        last = self._last_claim
        changed = (
            last is None
            or last.mode != claim.mode
            or last.goal_room != claim.goal_room
            or math.dist((last.goal_x_m, last.goal_y_m), (claim.goal_x_m, claim.goal_y_m)) > 0.3
        )
        out_claim = None
        if changed or t >= self._next_claim_s:
            self._next_claim_s = t + cfg.claim_period_s
            self._last_claim = out_claim = claim
        cov = None
        if t >= self._next_coverage_s:
            self._next_coverage_s = t + cfg.coverage_period_s
            g = self.grid
            cov = teamlib.coverage_message(
                self.robot_id,
                clock.tick,
                t,
                g.origin,
                g.res,
                g.observed_known(),
                cfg.coverage_resolution_m,
                self.explorer.room_seen,
            )
        return out_claim, cov

    def _teammate_discs(self, t: float, radius: float) -> list[tuple[float, float, float]]:
        if self.plan is None:
            return []
        return [(x, y, radius) for _, x, y in self.team.mate_poses(t)]

    def _update_yield(self, t: float) -> None:
        """The door rule (team.must_yield): give way to a higher-priority teammate."""
        ex = self.explorer
        if ex is None or not self.cfg.team.enabled:
            return
        cfg = self.cfg.team
        me = (float(self.ekf.pose[0]), float(self.ekf.pose[1]))
        if self._yield_to is None:
            path = ex.goal.path if ex.goal is not None and ex.goal.kind != "yield" else []
            path = path[_nearest_index(path, me) :] if path else []
            for rid, x, y in self.team.mate_poses(t):
                if t < self._yield_cooldown.get(rid, -1.0):
                    continue
                door = teamlib.must_yield(
                    self.robot_id,
                    me,
                    path,
                    rid,
                    (x, y),
                    self.team.mate_path(rid, t),
                    self.doors,
                    cfg,
                )
                if door is not None:
                    self._yield_to, self._yield_t0, self._yield_path = rid, t, list(path)
                    self._yield_ref = (t, x, y)
                    g = ex.goal
                    self._yield_goal = None if g is None else (g.kind, g.xy)
                    self.yield_stats["yields"] += 1
                    self._pending_logs.append(
                        (
                            "INFO",
                            f"Yielding to {rid} at the door ({door[0]:.2f}, {door[1]:.2f})",
                        )
                    )
                    break
        if self._yield_to is None:
            return
        rid = self._yield_to
        mate = next(((x, y) for r, x, y in self.team.mate_poses(t) if r == rid), None)
        waited = t - self._yield_t0
        if mate is None:
            self._end_yield(t, timed_out=False)
            return
        path = self._yield_path[_nearest_index(self._yield_path, me) :] if self._yield_path else []
        still = teamlib.must_yield(
            self.robot_id, me, path, rid, mate, self.team.mate_path(rid, t), self.doors, cfg
        )
        self._yield_ref, stalled = teamlib.mate_stalled(self._yield_ref, t, mate, cfg)
        rooms = self.plan.rooms if self.plan is not None else ()
        limit = teamlib.yield_limit_s(
            cfg, self.team.mate_claim(rid, t), room_at(rooms, *mate) if rooms else None
        )
        if limit < cfg.yield_timeout_s and waited > limit:
            # It explores the room it stands in: it is not passing the door, go on.
            self._end_yield(t, timed_out=True, keep_goal=True)
            return
        if waited > cfg.yield_timeout_s or stalled:
            self._end_yield(t, timed_out=True)
            return
        if still is None and waited > 1.0:
            self._end_yield(t, timed_out=False)
            return
        ex.set_yield(teamlib.yield_discs(mate, self.team.mate_path(rid, t), cfg))

    def _end_yield(self, t: float, timed_out: bool, keep_goal: bool = False) -> None:
        ex = self.explorer
        rid = self._yield_to
        waited = max(0.0, t - self._yield_t0)
        st = self.yield_stats
        st["wait_total_s"] = round(st["wait_total_s"] + waited, 2)
        st["wait_max_s"] = round(max(st["wait_max_s"], waited), 2)
        if keep_goal:
            # Not waited for again for a while (no chain of short waits), the goal is kept.
            st["in_room_ends"] += 1
            if rid is not None:
                self._yield_cooldown[rid] = t + self.cfg.team.yield_cooldown_s
            self._pending_logs.append(
                ("INFO", f"Gave way to {rid} for {waited:.0f} s - it works in its room, going on")
            )
        elif timed_out:
            st["timeouts"] += 1
            if rid is not None:
                self._yield_cooldown[rid] = t + self.cfg.team.yield_cooldown_s
            if (
                ex is not None
                and self._yield_goal is not None
                and self._yield_goal[0] == "frontier"
            ):
                ex.blacklist.append(self._yield_goal[1])
            self._pending_logs.append(
                ("INFO", f"Gave way to {rid} for {waited:.0f} s - re-planning elsewhere")
            )
        self._yield_to, self._yield_goal, self._yield_path = None, None, []
        if ex is not None:
            ex.set_yield(None)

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
        x, y, th = (float(v) for v in self.ekf.pose)
        return safety.hazard_virtual_sonar(
            self.sonar,
            (x, y, th),
            self.known_hazards.values(),
            self.cfg.motion.obstacle_distance_m,
            self.cfg.fire_margin_m,
        )

    def keep_out_discs(self, relaxed: bool = False) -> list[tuple[float, float, float]]:
        """(x, y, radius) zones the planner keeps the robot's centre out of: known hazards
        (fire with the fire margin) and this robot's own tracked floor objects, which the
        sonar (0.3 m up) cannot see. ``relaxed``: the discs of the relaxed grid (a planned
        room out of reach), where a non-fire object's disc shrinks to its contact radius
        (the body's, the object's and the safety margin) plus ``relaxed_contact_pad_m``:
        the virtual sonar still stops the walk at that contact disc."""
        explorer = self.explorer
        assert explorer is not None, "keep-out discs are the planner's (a plan's robot)"
        objs = self.floor_objects.objects(confirmed_only=True)
        if not relaxed and len(objs) != self._confirmed_objects:
            self._confirmed_objects = len(objs)
            explorer.request_replan()  # a new object may be on the planned path
        ecfg = explorer.cfg
        discs = safety.keep_out_discs(
            self.known_hazards.values(),
            [(o.kind, o.x_m, o.y_m, self.floor_objects.contact_radius_m(o)) for o in objs],
            self.cfg.fire_margin_m,
            ecfg.hazard_margin_m,
            0.0 if relaxed else ecfg.object_margin_m,
            ecfg.relaxed_contact_pad_m if relaxed else 0.03,
        )
        # Teammates' bodies (fresh poses) are keep-out discs too.
        return discs + self._teammate_discs(self._now, self.cfg.team.body_keepout_m)

    def _object_virtual_sonar(
        self, left: float | None, right: float | None, driven: bool
    ) -> tuple[float | None, float | None]:
        """Every located floor object (tentative ones too) and confirmed hazard track as a
        virtual echo in the corridor the body sweeps walking on, merged with the (real or
        hazard-virtual) readings."""
        fo = self.floor_objects
        objs = safety.object_discs(
            [(o.x_m, o.y_m, fo.contact_radius_m(o)) for o in fo.objects()],
            [
                (tr.kind, float(tr.xy[0]), float(tr.xy[1]))
                for tr in self.tracker.tracks(confirmed_only=True)
            ],
            fo.cfg,
        )
        # Teammates are virtual sonar obstacles too (their published poses).
        objs += self._teammate_discs(self._now, self.cfg.team.body_contact_m)
        if not objs:
            return left, right
        x, y, th = (float(v) for v in self.ekf.pose)
        return safety.nearer_ranges(
            (left, right), self.motion.object_ranges((x, y, th), objs, driven)
        )

    def _plan_drive(self, t: float) -> tuple[float, float, float] | None:
        """The explorer's wanted (vx, wz, head yaw); the motion layer may override it."""
        if self.explorer is None or self.grid is None:
            return None
        pose = tuple(float(v) for v in self.ekf.pose)
        self.grid.update_footprint(pose[0], pose[1], t)
        if self.motion.obstacle_stops != self._obstacle_stops:
            self._obstacle_stops = self.motion.obstacle_stops
            self.explorer.request_replan()  # the sonar saw something the plan did not know
            self.explorer.obstacle_stop(t, pose[:2])  # repeated stops here: a stuck spot
        self._update_yield(t)
        d = self.explorer.step(
            t, pose, self.grid, self.keep_out_discs(), self.keep_out_discs(relaxed=True)
        )
        self._pending_logs.extend(("INFO", e) for e in self.explorer.events)
        return (d.vx_mps, d.wz_radps, d.head_yaw_rad)

    def tick(self, clock: ClockTick) -> TickOutput:
        t = clock.t_s
        self._now = t
        left, right = self._hazard_virtual_sonar()
        drive = self._plan_drive(t)
        left, right = self._object_virtual_sonar(left, right, drive is not None)
        cmd = self.motion.step(t, left, right, drive=drive)
        logs = list(self._pending_logs)
        self._pending_logs.clear()
        logs.extend(("INFO", e) for e in self.motion.events)
        x, y, th = (float(v) for v in self.ekf.pose)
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
        claim, coverage = self._team_outputs(clock)
        return TickOutput(self.last_cmd, pose, logs, datalog, claim, coverage)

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
        self.ekf = AgentEstimator(
            self.cfg.ekf, x, y, th, pose_std=tuple(std), features=self.cfg.estimator
        )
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

    def team_stats(self) -> dict:
        """Yields and waits (for the benchmark's "no robot waits > 30 s") and rooms entered."""
        ex = self.explorer
        st = dict(self.yield_stats)
        if self._yield_to is not None:  # a yield still in progress at the end counts too
            st["wait_max_s"] = round(max(st["wait_max_s"], self._now - self._yield_t0), 2)
        return {
            **st,
            "rooms_entered": sorted(ex.rooms_entered) if ex is not None else [],
            "room_visits": ex.room_visits if ex is not None else 0,
            "claims_released": list(self.team.released),
            "received": dict(self.team.received),
            "sonar_teammate_skips": self.sonar_teammate_skips,
        }

    def pose_array(self) -> np.ndarray:
        return np.asarray(self.ekf.pose, dtype=float)


def _nearest_index(path, xy) -> int:
    """Index of the path point nearest to ``xy`` (0 for an empty path)."""
    if not path:
        return 0
    return min(
        range(len(path)), key=lambda i: (path[i][0] - xy[0]) ** 2 + (path[i][1] - xy[1]) ** 2
    )
