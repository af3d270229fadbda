"""SimConfig: the simulator's one frozen config (TOML section ``[sim]``)."""

from __future__ import annotations

from dataclasses import dataclass, field

from services.sim.sensors import ImuParams, OdometryParams, SonarParams
from shared.codec import check


@dataclass(frozen=True)
class GaitParams:
    step_hz: float = 2.0  # steps per second at full walking speed (NAO walks ~2 steps/s)
    bob_m: float = 0.008  # vertical torso bob amplitude at full speed
    sway_rad: float = 0.03  # lateral sway (roll) amplitude at full speed
    pitch_rad: float = 0.02  # fore-aft pitch amplitude at full speed

    def __post_init__(self) -> None:
        check(self.step_hz > 0, "step_hz", "must be > 0")
        for name in ("bob_m", "sway_rad", "pitch_rad"):
            check(getattr(self, name) >= 0, name, "must be >= 0")


@dataclass(frozen=True)
class SimConfig:
    dt_s: float = 0.05  # control tick (20 Hz), the lockstep period
    physics_timestep_s: float = 0.005  # MuJoCo step; dt_s must be a multiple of it
    imu_rate_hz: float = 100.0  # gyro/accelerometer samples per second (batched per tick)
    sonar_every_ticks: int = 2  # sonar at 10 Hz
    camera_every_ticks: int = 2  # camera at 10 Hz
    width_px: int = 320  # camera image width
    height_px: int = 240  # camera image height
    max_vx_mps: float = 0.2  # |forward speed| limit (NAO walks 0.1-0.2 m/s)
    max_vy_mps: float = 0.1  # |sideways speed| limit
    max_wz_radps: float = 1.0  # |turn rate| limit
    command_timeout_s: float = 2.0  # lockstep: longest wait for the live agents' commands
    startup_wait_s: float = 30.0  # before tick 0: longest wait for every expected agent
    # Lockstep: when every agent's liveliness token is gone at once (the router restarting,
    # or this sim's own link to it lost), the longest wait for them to be back before the
    # ticks go on without them (as they do for a single dead agent, whose robot stops).
    reconnect_wait_s: float = 15.0
    truth_objects_period_s: float = 1.0  # truth objects are published this often (sim time)
    progress_period_s: float = 10.0  # a progress line on stdout every this many sim seconds
    collision_gap_s: float = (
        1.0  # contacts closer than this after the last one are the same collision
    )
    fire_flicker_frames: int = 6  # prebuilt flame materials the fire cycles through
    fire_flicker_period_ticks: int = 1  # switch flame material every this many ticks
    # Mesa llvmpipe's rasterizer threads (LP_NUM_THREADS) unless the environment sets them;
    # -1 leaves Mesa's default (one per core). 0 rasterizes in the sim's own thread: a camera
    # image is too small to pay for the hand-off to worker threads, and on 2 cores those
    # threads compete with the agents. Same pixels. Measurements: docs/experiments-sim.md.
    render_threads: int = 0
    # Helper processes that render a share of the robots' cameras while the sim renders the
    # rest (services.sim.render_pool; same pixels); 0: the sim renders every camera itself.
    # Only with 2 or more robots. Measurements: docs/experiments-sim.md.
    render_helpers: int = 1
    # Per-tick timings held for sim_stats.json (tick, step, render, publish, wait): the
    # newest this many values of each (36000: 30 sim-minutes at 20 Hz, about 0.3 MB each),
    # so a run of days does not grow; n, mean and max still count every tick.
    timing_keep_ticks: int = 36000
    gait: GaitParams = field(default_factory=GaitParams)  # walking oscillation the IMU sees
    sonar: SonarParams = field(default_factory=SonarParams)  # sonar cone and noise
    imu: ImuParams = field(default_factory=ImuParams)  # gyro/accel/angle noise
    odometry: OdometryParams = field(default_factory=OdometryParams)  # odometry error

    def __post_init__(self) -> None:
        check(self.dt_s > 0, "dt_s", "must be > 0")
        check(self.physics_timestep_s > 0, "physics_timestep_s", "must be > 0")
        n = self.dt_s / self.physics_timestep_s
        check(abs(n - round(n)) < 1e-6, "physics_timestep_s", "dt_s must be a multiple of it")
        k = self.imu_rate_hz * self.dt_s
        check(
            k >= 1 and abs(k - round(k)) < 1e-6,
            "imu_rate_hz",
            "must give a whole number of samples per tick",
        )
        check(round(n) % round(k) == 0, "imu_rate_hz", "IMU samples must fall on physics steps")
        check(
            self.sonar_every_ticks >= 1 and self.camera_every_ticks >= 1,
            "sonar_every_ticks",
            "must be >= 1",
        )
        check(
            16 <= self.width_px <= 1920 and 16 <= self.height_px <= 1440,
            "width_px",
            "resolution out of range",
        )
        check(
            self.max_vx_mps > 0 and self.max_vy_mps >= 0 and self.max_wz_radps > 0,
            "max_vx_mps",
            "limits must be > 0",
        )
        check(self.command_timeout_s > 0, "command_timeout_s", "must be > 0")
        check(self.startup_wait_s >= 0, "startup_wait_s", "must be >= 0")
        check(self.reconnect_wait_s >= 0, "reconnect_wait_s", "must be >= 0")
        check(self.truth_objects_period_s > 0, "truth_objects_period_s", "must be > 0")
        check(self.progress_period_s > 0, "progress_period_s", "must be > 0")
        check(self.collision_gap_s >= 0, "collision_gap_s", "must be >= 0")
        check(
            self.fire_flicker_frames >= 3,
            "fire_flicker_frames",
            "must be >= 3 to flicker without repeating",
        )
        check(self.fire_flicker_period_ticks >= 1, "fire_flicker_period_ticks", "must be >= 1")
        check(self.render_threads >= -1, "render_threads", "must be >= -1 (-1: Mesa's default)")
        check(0 <= self.render_helpers <= 8, "render_helpers", "must be within [0, 8]")
        check(self.timing_keep_ticks >= 1, "timing_keep_ticks", "must be >= 1")

    @property
    def substeps(self) -> int:
        return round(self.dt_s / self.physics_timestep_s)

    @property
    def imu_samples(self) -> int:
        return round(self.imu_rate_hz * self.dt_s)
