"""The simulation engine: physics, motion commands, gait, sensors and the fire's flicker,
one control tick at a time. No Zenoh here: the service wires it to keys.

Tick k: :meth:`Simulation.sense` returns the sensors of the state at t_k = k * dt (the IMU
batch holds the samples taken while stepping from t_{k-1} to t_k; at tick 0 samples of the
resting robot), :meth:`Simulation.apply` stores each robot's command and
:meth:`Simulation.advance` steps the physics to t_{k+1}.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import mujoco
import numpy as np

from services.sim.camera import HeadCameras
from services.sim.config import SimConfig
from services.sim.imaging import CameraDegrader
from services.sim.output import Timings, summary_ms
from services.sim.realism import (
    HeadRealism,
    Realism,
    StartRealism,
    plain_surfaces,
    robot_rng,
    room_lights,
)
from services.sim.realism_sensors import HeadEncoders, OdometryFaults, SonarEchoes, start_offset
from services.sim.render_pool import RenderPool
from services.sim.sensors import (
    ImuModel,
    OdometryModel,
    SonarModel,
    sonar_directions,
)
from services.sim.world import ROBOT_JOINTS, SONAR_GEOMGROUP, World, build_world
from shared.geometry import relative_pose, wrap
from shared.messages import (
    CameraFrame,
    ImuBatch,
    MotionCommand,
    OdometryIncrement,
    SonarReading,
    TruthObject,
    TruthObjects,
    TruthPose,
)
from shared.robot_model import NAO, NaoGeometry, camera_in_base
from shared.scenario import Scenario

# Acceleration limits of the walking engine: commands ramp instead of jumping.
ACCEL_LIMIT_MPS2 = 0.8
TURN_ACCEL_LIMIT_RADPS2 = 4.0


@dataclass
class RobotSensors:
    imu: ImuBatch
    odometry: OdometryIncrement
    truth: TruthPose
    sonar: SonarReading | None = None
    camera: CameraFrame | None = None


@dataclass
class TickSensors:
    tick: int
    t_s: float
    kinds: list[str]  # sensor kinds published this tick (for ClockTick.sensors)
    robots: dict[str, RobotSensors]


@dataclass
class _RobotState:
    # Views into the Simulation's per-robot arrays (one row each), so that the control loop
    # works on all robots at once with a few numpy operations per physics step.
    cmd_v: np.ndarray = field(default_factory=lambda: np.zeros(3))  # commanded vx, vy, wz
    cur_v: np.ndarray = field(default_factory=lambda: np.zeros(3))  # ramped vx, vy, wz
    head: tuple[float, float] = (0.0, 0.0)  # head yaw, pitch targets
    prev_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
    in_contact: bool = False
    free_ticks: int = 10**9  # ticks since the last contact
    collisions: int = 0
    contact_ticks: int = 0
    # The same count split by what was touched: another robot (0) or anything else (1), each
    # with its own contact state and gap (a robot-robot contact while already touching a wall
    # is still a robot-robot collision).
    by_kind: list[int] = field(default_factory=lambda: [0, 0])
    kind_in_contact: list[bool] = field(default_factory=lambda: [False, False])
    kind_free_ticks: list[int] = field(default_factory=lambda: [10**9, 10**9])


def flame_sequence(n: int, length: int = 64) -> list[int]:
    """A fixed, scrambled order of the n flame frames in which each frame differs from the two
    before it, so consecutive images (also at half the tick rate) always change."""
    rng = np.random.default_rng(12345)
    seq: list[int] = []
    for _ in range(length):
        allowed = [k for k in range(n) if k not in seq[-2:]] or list(range(n))
        seq.append(int(rng.choice(allowed)))
    return seq


def _clip(v: float, limit: float) -> float:
    return min(max(float(v), -limit), limit)


def _rpy(xmat: np.ndarray) -> tuple[float, float, float]:
    """Roll, pitch (positive: nose down), yaw of a rotation matrix, ZYX convention."""
    r = xmat.reshape(3, 3)
    return (
        math.atan2(r[2, 1], r[2, 2]),
        math.asin(max(-1.0, min(1.0, -r[2, 0]))),
        math.atan2(r[1, 0], r[0, 0]),
    )


class Simulation:
    """The home with its robots; deterministic for a given scenario, robots, config and seed."""

    def __init__(
        self,
        scenario: Scenario,
        robot_ids: list[str],
        cfg: SimConfig,
        seed: int,
        render: bool = True,
        geom: NaoGeometry = NAO,
        realism: Realism | None = None,
    ):
        self.realism = realism = realism or Realism()
        # Repainted surfaces are part of the world (the render helpers build it too).
        scenario = plain_surfaces(scenario, realism.surfaces.plain_frac, seed)
        self.sc, self.cfg, self.geom = scenario, cfg, geom
        self.ids = list(robot_ids)
        # Helpers start first: they build their world while this process builds its own.
        helpers = cfg.render_helpers if render and len(self.ids) > 1 else 0
        self.render_pool = RenderPool(scenario, self.ids, cfg, geom, helpers) if helpers else None
        self.world: World = build_world(
            scenario,
            self.ids,
            cfg.width_px,
            cfg.height_px,
            cfg.physics_timestep_s,
            cfg.fire_flicker_frames,
            geom,
        )
        self.model = self.world.model
        self.data = mujoco.MjData(self.model)
        self.tick = 0
        n = len(self.ids)
        self._cmd = np.zeros((n, 3))  # commanded vx, vy, wz per robot
        self._cur = np.zeros((n, 3))  # ramped vx, vy, wz per robot
        self._phase = np.zeros(n)  # gait phase in steps
        self.state = {
            rid: _RobotState(self._cmd[i], self._cur[i]) for i, rid in enumerate(self.ids)
        }
        robots = [self.world.robots[rid] for rid in self.ids]
        self._act = {j: np.array([ri.act[j] for ri in robots], dtype=int) for j in ROBOT_JOINTS}
        self._yaw_q = np.array([ri.qpos["yaw"] for ri in robots], dtype=int)
        self._vmax = np.array([cfg.max_vx_mps, max(cfg.max_vy_mps, 1e-9), cfg.max_wz_radps])
        # Raw (noise-free) IMU samples of the current tick: (robots, samples, gyro xyz + accel xyz);
        # noise is added per robot in sense(), in one draw per tick.
        self._imu_idx = np.array(
            [
                list(range(ri.gyro_adr, ri.gyro_adr + 3))
                + list(range(ri.accel_adr, ri.accel_adr + 3))
                for ri in robots
            ],
            dtype=int,
        )
        self._imu_raw = np.zeros((n, cfg.imu_samples, 6))
        self._imu_t: list[float] = []
        self._sonar, self._imu, self._odo = {}, {}, {}
        self._echoes: dict[str, SonarEchoes] = {}
        self._head_enc: dict[str, HeadEncoders] = {}
        self._degrade: dict[str, CameraDegrader] = {}
        self._drop_rng = np.random.default_rng(np.random.SeedSequence([seed, 1999]))
        self._lights = (
            room_lights(realism.lighting, scenario.rooms, seed) if realism.lighting.active else {}
        )
        self.dropped_frames = 0
        for i, rid in enumerate(self.ids):
            ri = self.world.robots[rid]
            mk = lambda k, i=i: np.random.default_rng(np.random.SeedSequence([seed, i, k]))  # noqa: E731
            self._sonar[rid] = SonarModel(
                cfg.sonar, geom.sonar_min_range_m, geom.sonar_max_range_m, mk(0)
            )
            self._imu[rid] = ImuModel(cfg.imu, mk(1))
            self._odo[rid] = OdometryModel(cfg.odometry, ri.start, mk(2))
            # Realism: its own generators per robot, the models above draw as before.
            ox, oy, oyaw = start_offset(realism.start, robot_rng(seed, i, 0))
            true_start = (
                (ri.start[0] + ox, ri.start[1] + oy, wrap(ri.start[2] + oyaw))
                if realism.start != StartRealism()
                else ri.start
            )
            if realism.odometry.active:
                self._odo[rid].faults = OdometryFaults(
                    realism.odometry, cfg.dt_s, robot_rng(seed, i, 1)
                )
            if realism.sonar.active:
                self._echoes[rid] = SonarEchoes(
                    realism.sonar, cfg.sonar.rays_per_cone, robot_rng(seed, i, 2)
                )
            if realism.head != HeadRealism():
                self._head_enc[rid] = HeadEncoders(realism.head, robot_rng(seed, i, 3))
            if realism.camera.active or realism.lighting.active:
                self._degrade[rid] = CameraDegrader(
                    realism.camera,
                    cfg.width_px,
                    cfg.height_px,
                    geom.fovy_deg(cfg.width_px, cfg.height_px),
                    robot_rng(seed, i, 4),
                )
            q = self.data.qpos
            q[ri.qpos["x"]], q[ri.qpos["y"]] = true_start[0], true_start[1]
            q[ri.qpos["yaw"]] = true_start[2]
            self.state[rid].prev_pose = true_start
        self._geom_robot = np.full(self.model.ngeom, -1, dtype=int)
        for i, rid in enumerate(self.ids):
            self._geom_robot[list(self.world.robots[rid].geoms)] = i
        self._cones = {
            side: sonar_directions(sgn * geom.sonar_yaw_deg, geom.sonar_cone_deg, cfg.sonar)
            for side, sgn in (("left", 1.0), ("right", -1.0))
        }
        mujoco.mj_forward(self.model, self.data)
        self._imu_period = cfg.substeps // cfg.imu_samples
        for i in range(cfg.imu_samples):  # tick 0's batch: the robots standing still
            self._sample_imu(i, -(cfg.imu_samples - 1 - i) * cfg.dt_s / cfg.imu_samples)
        self._flame_seq = flame_sequence(cfg.fire_flicker_frames)
        self.cameras = HeadCameras(self.world, self.ids, cfg, self.data) if render else None
        if self.render_pool is not None:
            self.render_pool.wait_ready()
        # The newest timings (a ring; the summaries count every value): bounded in a long run.
        self.step_ms = Timings(cfg.timing_keep_ticks)
        self.render_ms = Timings(cfg.timing_keep_ticks)
        self.degrade_ms = Timings(cfg.timing_keep_ticks)  # the camera realism chain, per frame

    # --- time -----------------------------------------------------------------------------
    @property
    def t_s(self) -> float:
        return self.tick * self.cfg.dt_s

    def truth_pose(self, rid: str) -> tuple[float, float, float]:
        q, ri = self.data.qpos, self.world.robots[rid]
        return float(q[ri.qpos["x"]]), float(q[ri.qpos["y"]]), wrap(float(q[ri.qpos["yaw"]]))

    def place(
        self,
        rid: str,
        x: float,
        y: float,
        yaw: float,
        head_yaw: float = 0.0,
        head_pitch: float = 0.0,
    ) -> None:
        """Put a robot at a pose with its head at given angles, at rest (tests, scenario checks).
        Odometry and the previous-pose memory restart there."""
        ri, st, q = self.world.robots[rid], self.state[rid], self.data.qpos
        q[ri.qpos["x"]], q[ri.qpos["y"]], q[ri.qpos["yaw"]] = x, y, yaw
        q[ri.qpos["head_yaw"]], q[ri.qpos["head_pitch"]] = head_yaw, head_pitch
        self.data.qvel[:] = 0.0
        st.prev_pose = (x, y, yaw)
        st.cmd_v[:], st.cur_v[:] = 0.0, 0.0
        self._set_head(rid, head_yaw, head_pitch)
        odo = self._odo[rid]
        odo.x, odo.y, odo.theta = x, y, yaw
        mujoco.mj_forward(self.model, self.data)

    def realism_stats(self) -> dict:
        """What the realism profile did in this run (evaluation reads it; agents never do)."""
        faults = {rid: o.faults for rid, o in self._odo.items() if o.faults is not None}
        return {
            "profile": self.realism.name,
            "dropped_camera_ticks": self.dropped_frames,
            "slip_bursts": {rid: f.bursts for rid, f in faults.items()},
            "stumbles": {rid: f.stumbles for rid, f in faults.items()},
            "degrade_ms": summary_ms(self.degrade_ms),
        }

    def collisions(self) -> dict[str, int]:
        return {rid: st.collisions for rid, st in self.state.items()}

    def robot_collisions(self) -> dict[str, int]:
        """Collisions of each robot with another robot (each contact counts for both)."""
        return {rid: st.by_kind[0] for rid, st in self.state.items()}

    def other_collisions(self) -> dict[str, int]:
        """Collisions of each robot with walls, furniture and objects."""
        return {rid: st.by_kind[1] for rid, st in self.state.items()}

    # --- commands ---------------------------------------------------------------------------
    def apply(self, rid: str, cmd: MotionCommand) -> None:
        """Store a command (clamped to the NAO's limits); it holds until the next one."""
        c, g, st = self.cfg, self.geom, self.state[rid]
        st.cmd_v[:] = (
            _clip(cmd.vx_mps, c.max_vx_mps),
            _clip(cmd.vy_mps, c.max_vy_mps),
            _clip(cmd.wz_radps, c.max_wz_radps),
        )
        self._set_head(
            rid,
            _clip(cmd.head_yaw_rad, g.head_yaw_limit_rad),
            min(max(float(cmd.head_pitch_rad), g.head_pitch_min_rad), g.head_pitch_max_rad),
        )

    def _set_head(self, rid: str, head_yaw: float, head_pitch: float) -> None:
        """Head servo targets hold until the next command (MuJoCo keeps ctrl between steps)."""
        ri = self.world.robots[rid]
        self.state[rid].head = (head_yaw, head_pitch)
        self.data.ctrl[ri.act["head_yaw"]], self.data.ctrl[ri.act["head_pitch"]] = (
            head_yaw,
            head_pitch,
        )

    # --- physics ----------------------------------------------------------------------------
    def advance(self) -> None:
        """Step the physics over one control tick with the stored commands."""
        t0 = time.perf_counter()
        m, d, cfg = self.model, self.data, self.cfg
        ts = cfg.physics_timestep_s
        dv = np.array([ACCEL_LIMIT_MPS2, ACCEL_LIMIT_MPS2, TURN_ACCEL_LIMIT_RADPS2]) * ts
        touched_by = np.zeros((len(self.ids), 2), dtype=bool)  # robot, other
        self._imu_t = []
        for j in range(cfg.substeps):
            self._control(dv, ts)
            mujoco.mj_step(m, d)
            if d.ncon:
                touched_by |= self._touching()
            if (j + 1) % self._imu_period == 0:
                self._sample_imu((j + 1) // self._imu_period - 1, self.t_s + (j + 1) * ts)
        touched = np.asarray(touched_by.any(axis=1))
        for i, rid in enumerate(self.ids):
            st = self.state[rid]
            for k in (0, 1):
                hit = bool(touched_by[i, k])
                if (
                    hit
                    and not st.kind_in_contact[k]
                    and st.kind_free_ticks[k] * cfg.dt_s >= cfg.collision_gap_s
                ):
                    st.by_kind[k] += 1
                st.kind_free_ticks[k] = 0 if hit else st.kind_free_ticks[k] + 1
                st.kind_in_contact[k] = hit
            # A collision is a contact after at least collision_gap_s without one (a bounce
            # against the same wall is one collision, not many).
            if touched[i] and not st.in_contact and st.free_ticks * cfg.dt_s >= cfg.collision_gap_s:
                st.collisions += 1
            st.contact_ticks += int(touched[i])
            st.free_ticks = 0 if touched[i] else st.free_ticks + 1
            st.in_contact = bool(touched[i])
        self.tick += 1
        self.step_ms.append((time.perf_counter() - t0) * 1e3)

    def _control(self, dv: np.ndarray, ts: float) -> None:
        """One physics step's actuator targets for every robot at once: velocities ramped
        toward the commands within the acceleration limits, turned into the world frame, and
        the gait oscillation scaled by how fast the robot walks."""
        d, gait, a, cur = self.data, self.cfg.gait, self._act, self._cur
        cur += np.minimum(np.maximum(self._cmd - cur, -dv), dv)
        vx, vy, wz = cur[:, 0], cur[:, 1], cur[:, 2]
        yaw = d.qpos[self._yaw_q]
        c, s = np.cos(yaw), np.sin(yaw)
        d.ctrl[a["x"]] = c * vx - s * vy
        d.ctrl[a["y"]] = s * vx + c * vy
        d.ctrl[a["yaw"]] = wz
        amp = np.minimum(1.0, (np.abs(cur) / self._vmax).max(axis=1))
        self._phase += np.where(amp > 0.02, gait.step_hz * ts, 0.0)
        ph = 2 * math.pi * self._phase
        d.ctrl[a["bob"]] = gait.bob_m * amp * np.cos(ph)
        d.ctrl[a["sway"]] = gait.sway_rad * amp * np.sin(ph / 2)
        d.ctrl[a["pitch"]] = gait.pitch_rad * amp * np.sin(ph)

    def _touching(self) -> np.ndarray:
        """(robots, 2) bool: which robots touch another robot (column 0) or anything else
        but themselves (column 1) right now."""
        out = np.zeros((len(self.ids), 2), dtype=bool)
        pairs = self.data.contact.geom[: self.data.ncon]
        r = self._geom_robot[pairs]
        for a, b in r:
            if a == b:
                continue
            if a >= 0:
                out[a, 0 if b >= 0 else 1] = True
            if b >= 0:
                out[b, 0 if a >= 0 else 1] = True
        return out

    def _sample_imu(self, i: int, t: float) -> None:
        """Store the true gyro and accelerometer of every robot as this tick's sample i."""
        self._imu_raw[:, i, :] = self.data.sensordata[self._imu_idx]
        self._imu_t.append(round(t, 9))

    # --- sensors ----------------------------------------------------------------------------
    def sense(self) -> TickSensors:
        """Every sensor of this tick (camera and sonar only on their ticks)."""
        kinds = self.begin_sense()
        return TickSensors(
            self.tick, self.t_s, kinds, {rid: self.sense_robot(rid) for rid in self.ids}
        )

    def begin_sense(self) -> list[str]:
        """Bring positions up to date for this tick's sensors and return the kinds due; then
        call :meth:`sense_robot` once per robot, in ``ids`` order. (The service publishes each
        robot's sensors as soon as they exist, so that agent starts on its camera frame while
        the sim renders the next robot's.)"""
        m, d, cfg, k = self.model, self.data, self.cfg, self.tick
        mujoco.mj_kinematics(m, d)  # positions consistent with qpos (mj_step leaves them stale)
        mujoco.mj_comPos(m, d)
        mujoco.mj_camlight(m, d)
        self._flicker()
        self._sonar_now = k % cfg.sonar_every_ticks == 0
        self._camera_now = k % cfg.camera_every_ticks == 0 and self.cameras is not None
        # A lost frame is lost for every robot of the tick (the clock lists the sensor kinds
        # of all robots at once: no agent waits for a frame that never comes).
        drop = self.realism.camera.drop_prob
        if self._camera_now and drop > 0 and self._drop_rng.random() < drop:
            self._camera_now = False
            self.dropped_frames += 1
        if self._camera_now and self.render_pool is not None:
            self.render_pool.submit(m, d, self.world.fire_geoms)
        return (
            ["imu", "odometry"]
            + (["sonar"] if self._sonar_now else [])
            + (["camera"] if self._camera_now else [])
        )

    def sense_robot(self, rid: str) -> RobotSensors:
        """One robot's sensors of this tick (after :meth:`begin_sense`)."""
        d, cfg, k, t = self.data, self.cfg, self.tick, self.t_s
        ri, st = self.world.robots[rid], self.state[rid]
        x, y, th = self.truth_pose(rid)
        roll, pitch, yaw = _rpy(d.site_xmat[ri.imu_site])
        imu_model = self._imu[rid]
        raw = self._imu_raw[self.ids.index(rid)]
        gyro, accel = imu_model.sample_batch(raw[:, :3], raw[:, 3:])
        r, p, yw = imu_model.angles(roll, pitch, yaw, cfg.dt_s)
        imu = ImuBatch(
            rid,
            k,
            t,
            list(self._imu_t),
            [tuple(v) for v in gyro.tolist()],
            [tuple(v) for v in accel.tolist()],
            r,
            p,
            yw,
        )
        inc = relative_pose(st.prev_pose, (x, y, th))
        st.prev_pose = (x, y, th)
        odo = self._odo[rid]
        ox, oy, oth = odo.step(*inc)
        odom = OdometryIncrement(rid, k, t, ox, oy, oth, odo.x, odo.y, odo.theta)
        truth = TruthPose(rid, k, t, x, y, float(d.qpos[ri.qpos["bob"]]), th, st.collisions)
        rs = RobotSensors(imu, odom, truth)
        if self._sonar_now:
            rs.sonar = self._sonar_reading(rid, x, y, th)
        if self._camera_now:
            rs.camera = self._camera_frame(rid)
        return rs

    def _flicker(self) -> None:
        mats = self.world.fire_materials
        phase = self.tick // self.cfg.fire_flicker_period_ticks
        for i, g in enumerate(self.world.fire_geoms):
            self.model.geom_matid[g] = mats[
                self._flame_seq[(phase + 17 * i) % len(self._flame_seq)]
            ]

    def sonar_ranges(self, rid: str, x: float, y: float, th: float) -> dict[str, np.ndarray]:
        """True ray distances of both cones (-1: no hit) from the chest of a robot at (x, y, th)."""
        ri, g = self.world.robots[rid], self.geom
        c, s = math.cos(th), math.sin(th)
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        origin = np.array([x + c * g.sonar_forward_m, y + s * g.sonar_forward_m, g.sonar_height_m])
        out = {}
        for side, dirs in self._cones.items():
            vec = (dirs @ rot.T).ravel()
            n = len(dirs)
            dist = np.zeros(n)
            gid = np.zeros(n, dtype=np.int32)
            mujoco.mj_multiRay(
                self.model,
                self.data,
                origin,
                vec,
                SONAR_GEOMGROUP,
                1,
                ri.body,
                gid,
                dist,
                None,
                n,
                g.sonar_max_range_m + 1.0,
            )
            out[side] = dist
        return out

    def _sonar_reading(self, rid: str, x: float, y: float, th: float) -> SonarReading:
        rays = self.sonar_ranges(rid, x, y, th)
        model, g = self._sonar[rid], self.geom
        echoes = self._echoes.get(rid)
        if echoes is not None:
            rays = {side: echoes.visible(self._cones[side], d) for side, d in rays.items()}
        left, right = model.measure(rays["left"]), model.measure(rays["right"])
        if echoes is not None:
            left, right = echoes.pair(left, right, g.sonar_min_range_m, g.sonar_max_range_m)
        return SonarReading(
            rid, self.tick, self.t_s, left, right, g.sonar_min_range_m, g.sonar_max_range_m
        )

    def head_angles(self, rid: str) -> tuple[float, float]:
        """Head joint encoders (yaw, pitch)."""
        ri, q = self.world.robots[rid], self.data.qpos
        return float(q[ri.qpos["head_yaw"]]), float(q[ri.qpos["head_pitch"]])

    def outside_view(self, camera: int) -> np.ndarray:
        """Ids of the geoms wholly outside a camera's view (HeadCameras.outside_view)."""
        assert self.cameras is not None, "simulation built with render=False"
        return self.cameras.outside_view(self.data, camera)

    def render(self, rid: str) -> np.ndarray:
        """The head camera image (H, W, 3) uint8 of the current state."""
        assert self.cameras is not None, "simulation built with render=False"
        t0 = time.perf_counter()
        cam = self.world.robots[rid].camera
        img = self.cameras.draw(self.data, cam, self.outside_view(cam))
        self.render_ms.append((time.perf_counter() - t0) * 1e3)
        return img

    def _camera_frame(self, rid: str) -> CameraFrame:
        pool = self.render_pool
        img = pool.image(rid) if pool is not None and pool.owns(rid) else None
        if img is None:
            img = self.render(rid)
        deg = self._degrade.get(rid)
        if deg is not None:
            t0 = time.perf_counter()
            vel = np.zeros(6)  # the camera's angular and linear velocity in its own frame
            cam = self.world.robots[rid].camera
            mujoco.mj_objectVelocity(self.model, self.data, mujoco.mjtObj.mjOBJ_CAMERA, cam, vel, 1)
            light = None
            if self._lights:
                pos = self.data.cam_xpos[cam]
                room = self.sc.room_at(float(pos[0]), float(pos[1]))
                light = self._lights.get(room.name) if room is not None else None
            img = deg.apply(img, self.t_s, deg.blur_px(vel[:3], vel[3:]), light)
            self.degrade_ms.append((time.perf_counter() - t0) * 1e3)
        hy, hp = self.head_angles(rid)
        enc = self._head_enc.get(rid)
        if enc is not None:
            hy, hp = enc.read(hy, hp)
        _, t_bc = camera_in_base(hy, hp, self.geom)  # nominal kinematics, not body truth
        return CameraFrame(
            rid,
            self.tick,
            self.t_s,
            hy,
            hp,
            self.geom.fovy_deg(self.cfg.width_px, self.cfg.height_px),
            (float(t_bc[0]), float(t_bc[1]), float(t_bc[2])),
            img,
        )

    def truth_objects(self) -> TruthObjects:
        objs = [
            TruthObject(o.name, o.kind, o.center_m[0], o.center_m[1], math.radians(o.yaw_deg))
            for o in self.sc.objects
        ]
        objs += [
            TruthObject(f.name, f.kind, f.center_m[0], f.center_m[1], math.radians(f.yaw_deg))
            for f in self.sc.furniture
        ]
        return TruthObjects(self.tick, self.t_s, objs)

    def close(self) -> None:
        if self.render_pool is not None:
            self.render_pool.close()
            self.render_pool = None
        if self.cameras is not None:
            self.cameras.close()
            self.cameras = None
