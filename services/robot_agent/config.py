"""The robot agent's configuration: one frozen dataclass, TOML section ``[agent]``."""

from __future__ import annotations

from dataclasses import dataclass, field

from services.robot_agent.estimator import EkfConfig
from services.robot_agent.estimator.agent import FeatureSlamConfig
from services.robot_agent.estimator.coop import CoopConfig
from services.robot_agent.estimator.start_fix import StartFixConfig
from services.robot_agent.exploration import ExplorerConfig
from services.robot_agent.mapping import GridConfig
from services.robot_agent.motion import MotionConfig
from services.robot_agent.perception import AbsenceConfig, PerceptionConfig
from services.robot_agent.perception.obstacles import ObstacleConfig
from services.robot_agent.perception.teammates import TeammateConfig
from services.robot_agent.team import TeamConfig
from shared.codec import check


@dataclass(frozen=True)
class AgentConfig:
    # How long to wait for a tick's listed sensors before answering anyway (lockstep safety).
    sensor_wait_timeout_s: float = 2.0
    # Publish the pose every N control ticks (20 Hz ticks: 2 → 10 Hz).
    pose_every_ticks: int = 2
    # Print "Current position: X=…, Y=…, Heading=…°" every this many sim seconds.
    position_log_period_s: float = 5.0
    # Write a data-log row (the paper's Table 1) every this many sim seconds.
    datalog_period_s: float = 1.0
    # Publish the feature map every this many sim seconds.
    map_period_s: float = 2.0
    # Std-dev of the inertial unit's yaw as a measurement of heading.
    imu_yaw_std_rad: float = 0.02
    # Resend an unacknowledged alert after this long (the registry may be restarting).
    alert_resend_s: float = 1.0
    # After the final tick (or SIGTERM) the agent waits up to this long for the registry to
    # acknowledge the alerts it still holds, resending them as due: an alert made on the
    # run's last frames is delivered, not left in the outbox.
    final_ack_timeout_s: float = 5.0
    # Keep this far from a known fire; other hazards get half of it.
    fire_margin_m: float = 1.0
    # Niceness of the agent's session scheduler group when it leads its session (as under
    # the supervisor; shared.priority), 0 for none. The sim renders every robot's camera in
    # turn on the lockstep's path while the agents that have their frame already work: at
    # 5 the sim goes first. The viewer's group is at 15, below it. Measurements:
    # docs/experiments-robot_agent.md.
    session_nice: int = 5
    # The placement check's furniture evidence (the floor boundary's obstacle points) is fed
    # to the validator once every this many camera frames, the frames' points together: the
    # same points in the same order, one call (walls, pieces, a judgement) instead of N.
    furniture_batch_frames: int = 2
    motion: MotionConfig = field(default_factory=MotionConfig)
    ekf: EkfConfig = field(default_factory=EkfConfig)
    # The SLAM estimator's own noise model, start prior and noise adaptation
    # (estimator/agent.py FeatureSlamConfig; the robot_agent README's estimator table).
    estimator: FeatureSlamConfig = field(default_factory=FeatureSlamConfig)
    # A robot put down by hand (plan: start_rough) matches its first seconds of floor
    # boundary against the plan to find its start (estimator/start_fix.py).
    start_fix: StartFixConfig = field(default_factory=StartFixConfig)
    perception: PerceptionConfig = field(default_factory=PerceptionConfig)
    # Occupancy grid (sonar cones, camera floor rays) and the frontier/patrol planner above it.
    grid: GridConfig = field(default_factory=GridConfig)
    explorer: ExplorerConfig = field(default_factory=ExplorerConfig)
    # When a known hazard in view but undetected is reported gone (perception.absence).
    absence: AbsenceConfig = field(default_factory=AbsenceConfig)
    # How the other robots' bodies (from their published poses) are masked out of detections.
    teammates: TeammateConfig = field(default_factory=TeammateConfig)
    # Unplanned low obstacles seen by the camera (perception.obstacles): kept clear of.
    obstacles: ObstacleConfig = field(default_factory=ObstacleConfig)
    # The team protocol (team.py): claims, coverage summaries, yielding in doors.
    team: TeamConfig = field(default_factory=TeamConfig)
    # Cooperative localization of the logged-sensor mode (--log-sensors, estimator/coop.py).
    coop: CoopConfig = field(default_factory=CoopConfig)

    def __post_init__(self) -> None:
        check(self.sensor_wait_timeout_s > 0, "sensor_wait_timeout_s", "must be > 0")
        check(self.final_ack_timeout_s >= 0, "final_ack_timeout_s", "must be >= 0")
        check(self.pose_every_ticks >= 1, "pose_every_ticks", "must be >= 1")
        check(self.position_log_period_s > 0, "position_log_period_s", "must be > 0")
        check(self.datalog_period_s > 0, "datalog_period_s", "must be > 0")
        check(self.fire_margin_m >= 0, "fire_margin_m", "must be >= 0")
        check(0 <= self.session_nice <= 19, "session_nice", "must be within [0, 19]")
        check(self.furniture_batch_frames >= 1, "furniture_batch_frames", "must be >= 1")
