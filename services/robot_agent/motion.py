"""Motion control: the reference paper's Algorithm 3 as a small state machine.

Sonar obstacle → stop, turn away (towards the side with more room) until the cones are
clear, resume ``Forwards``; every ``scan_every_steps`` forward steps stop and scan by
sweeping the head's yaw. Pure: sonar ranges and time in, a velocity command out.

It is the reactive safety layer: a planner above it (:mod:`exploration`) may pass a
``drive`` (its wanted forward speed, turn rate and head yaw) that replaces the straight
``Forwards`` walk. A planned path keeps its own clearance from walls, so while driven the
obstacle and clear distances are the shorter ``guarded_*`` ones (a wall 0.35 m to the side
reads ~0.45 m in the outer edge of a cone and must not stop every walk along it).

Low floor objects the sonar cannot see enter as *virtual* sonar readings
(:func:`corridor_ranges`): an object whose contact disc crosses the corridor the body sweeps
walking straight on reads as an echo at the obstacle distance plus the walk left before
contact, in the cone of its side; already inside the contact disc it reads below the
obstacle distance, so the robot stops and turns until the object is out of its corridor.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

from shared.codec import check
from shared.messages import MotionAction


@dataclass(frozen=True)
class MotionConfig:
    # Walking speed; NAO walks at 0.1-0.2 m/s.
    forward_speed_mps: float = 0.15
    # Turning rate on the spot (TurnLeft60-like primitive).
    turn_rate_radps: float = 0.7
    # A sonar reading below this is an obstacle (Algorithm 3's CheckObstacles).
    obstacle_distance_m: float = 0.55
    # Keep turning until both cones read at least this far (hysteresis over the obstacle distance).
    clear_distance_m: float = 0.85
    # Stand still this long before turning (the paper's Stop()).
    stop_duration_s: float = 0.3
    # Forward control steps between two stop-and-scan pauses.
    scan_every_steps: int = 300
    # Head yaw sweep amplitude of a scan and its duration.
    scan_yaw_rad: float = 1.0
    scan_duration_s: float = 4.0
    # Head pitch while walking: looks down so that floor hazards 0.5-3 m ahead are in view.
    walk_head_pitch_rad: float = 0.38
    # Longest single turn before trying the other way (avoids spinning in a corner forever).
    max_turn_s: float = 6.0
    # Obstacle / clear distances while a planner drives (its paths keep their own clearance).
    guarded_obstacle_distance_m: float = 0.32
    guarded_clear_distance_m: float = 0.5
    # Narrow escape, while driven: a turn that has not found the clear distance within
    # ``narrow_after_s`` follows the planner's turn and ends once the planner would walk on
    # (its path ahead) and both cones read at least the guarded obstacle distance plus
    # ``narrow_resume_m``. Between two walls ~0.3 m to the sides no heading reads 0.5 m (a
    # 55 deg ray meets a side wall at ~0.38 m), so the turn alone never ended. The stop
    # threshold itself is unchanged: the cones still stop the walk at the guard distance.
    narrow_after_s: float = 3.0
    narrow_resume_m: float = 0.04
    # Upper limits of a planner's drive (NAO: walk <= 0.2 m/s, turn <= 1 rad/s).
    max_drive_speed_mps: float = 0.2
    max_drive_turn_radps: float = 1.0

    def __post_init__(self) -> None:
        check(0.0 < self.forward_speed_mps <= 0.25, "forward_speed_mps", "must be in (0, 0.25] m/s")
        check(self.turn_rate_radps > 0, "turn_rate_radps", "must be > 0")
        check(
            self.clear_distance_m >= self.obstacle_distance_m,
            "clear_distance_m",
            "must be >= obstacle_distance_m",
        )
        check(self.scan_every_steps >= 1, "scan_every_steps", "must be >= 1")
        check(
            self.guarded_clear_distance_m >= self.guarded_obstacle_distance_m,
            "guarded_clear_distance_m",
            "must be >= guarded_obstacle_distance_m",
        )
        check(self.narrow_after_s > 0, "narrow_after_s", "must be > 0")
        check(self.narrow_resume_m >= 0, "narrow_resume_m", "must be >= 0")


class Mode(Enum):
    FORWARD = "Forwards"
    STOP = "Stop"
    TURN = "Turn"
    SCAN = "Scan"


@dataclass(frozen=True)
class Command:
    action: MotionAction  # NAO motion words: Forwards, TurnLeft, TurnRight, Stop, Scan
    vx_mps: float
    wz_radps: float
    head_yaw_rad: float
    head_pitch_rad: float


def corridor_ranges(
    pose: tuple[float, float, float],
    objects: list[tuple[float, float, float]],
    obstacle_m: float,
    max_range_m: float = 2.55,
    stop_walk_m: float = 0.05,
) -> tuple[float | None, float | None]:
    """Virtual (left, right) sonar readings of objects (x, y, contact radius) in the corridor
    ahead: ``obstacle_m`` + the forward walk before the body reaches the object's contact
    disc - ``stop_walk_m`` (the robot stops that far before it; inside the disc the reading
    is below ``obstacle_m``). An object beside or behind the centre is not in the way of a walk
    forwards (turning on the spot cannot touch it: the body is a cylinder). None: no object."""
    x, y, th = pose
    c, s = math.cos(th), math.sin(th)
    left = right = None
    for ox, oy, r in objects:
        dx, dy = ox - x, oy - y
        xr, yr = c * dx + s * dy, -s * dx + c * dy
        if xr <= 0.0 or abs(yr) >= r:
            continue
        walk = max(0.0, xr - math.sqrt(r * r - yr * yr))
        v = max(0.0, obstacle_m + walk - stop_walk_m)
        if v >= max_range_m:
            continue
        if yr >= 0:
            left = v if left is None else min(left, v)
        else:
            right = v if right is None else min(right, v)
    return left, right


def _r(v: float | None, max_range: float) -> float:
    return max_range if v is None else v


class MotionController:
    """Algorithm 3. Call :meth:`step` once per control tick with the latest sonar ranges."""

    def __init__(self, cfg: MotionConfig, max_range_m: float = 2.55):
        self.cfg = cfg
        self.max_range_m = max_range_m
        self.mode = Mode.FORWARD
        self.step_count = 0
        self.turn_after_obstacle = False
        self._mode_t0 = 0.0
        self._turn_t0 = 0.0  # start of the current turn (``_mode_t0`` restarts on a flip)
        self._turn_sign = 1.0
        self.events: list[str] = []  # console lines produced by the last step
        self.obstacle_stops = 0
        self.narrow_resumes = 0  # turns ended by the narrow escape

    def object_ranges(self, pose, objects, driven: bool) -> tuple[float | None, float | None]:
        """:func:`corridor_ranges` at this controller's obstacle distance (the guarded one
        while a planner drives)."""
        cfg = self.cfg
        obstacle = cfg.guarded_obstacle_distance_m if driven else cfg.obstacle_distance_m
        return corridor_ranges(pose, objects, obstacle, self.max_range_m)

    def _enter(self, mode: Mode, t_s: float) -> None:
        self.mode = mode
        self._mode_t0 = t_s

    def step(
        self,
        t_s: float,
        sonar_left_m: float | None,
        sonar_right_m: float | None,
        steer_bias_radps: float = 0.0,
        drive: tuple[float, float, float] | None = None,
    ) -> Command:
        """``steer_bias_radps``: a gentle turn added while walking (e.g. away from a known hazard).
        ``drive``: (vx m/s, wz rad/s, head yaw rad) from a planner, used instead of the straight
        walk while no obstacle or scan intervenes."""
        cfg = self.cfg
        self.events = []
        left, right = _r(sonar_left_m, self.max_range_m), _r(sonar_right_m, self.max_range_m)
        nearest = min(left, right)
        elapsed = t_s - self._mode_t0
        pitch = cfg.walk_head_pitch_rad
        obstacle_m = cfg.obstacle_distance_m if drive is None else cfg.guarded_obstacle_distance_m
        clear_m = cfg.clear_distance_m if drive is None else cfg.guarded_clear_distance_m

        if self.mode in (Mode.FORWARD, Mode.SCAN) and nearest < obstacle_m:
            self.obstacle_stops += 1
            # Obstacle: Stop, then Turn towards the side with more room.
            self._turn_sign = 1.0 if left >= right else -1.0
            self.turn_after_obstacle = True
            self.events.append(f"Obstacle at {nearest:.2f} m - stopping and turning")
            self._enter(Mode.STOP, t_s)
            return Command("Stop", 0.0, 0.0, 0.0, pitch)
        if self.mode is Mode.STOP:
            if elapsed < cfg.stop_duration_s:
                return Command("Stop", 0.0, 0.0, 0.0, pitch)
            self._enter(Mode.TURN, t_s)
            self._turn_t0 = t_s
            elapsed = 0.0
        if self.mode is Mode.TURN:
            narrow = drive is not None and t_s - self._turn_t0 >= cfg.narrow_after_s
            if narrow and drive is not None and drive[0] <= 0.0 and drive[1] != 0.0:
                self._turn_sign = 1.0 if drive[1] > 0 else -1.0  # towards the planned path
                self._mode_t0 = t_s  # following the planner: no flip after max_turn_s
            resume = narrow and drive is not None and drive[0] > 0.0
            resume = resume and nearest >= obstacle_m + cfg.narrow_resume_m
            if (nearest >= clear_m or resume) and elapsed > 0.2:
                # Resume Forwards and clear the flag (Algorithm 3, lines 6-8).
                if nearest < clear_m:
                    self.narrow_resumes += 1
                    self.events.append("Narrow passage - walking on along the planned path")
                self.turn_after_obstacle = False
                self._enter(Mode.FORWARD, t_s)
                return Command("Forwards", cfg.forward_speed_mps, 0.0, 0.0, pitch)
            if elapsed > cfg.max_turn_s:
                self._turn_sign = -self._turn_sign
                self._mode_t0 = t_s
            action: MotionAction = "TurnLeft" if self._turn_sign > 0 else "TurnRight"
            return Command(action, 0.0, self._turn_sign * cfg.turn_rate_radps, 0.0, pitch)
        if self.mode is Mode.SCAN:
            if elapsed >= cfg.scan_duration_s:
                self._enter(Mode.FORWARD, t_s)
                return Command("Forwards", cfg.forward_speed_mps, 0.0, 0.0, pitch)
            # One full sweep left-right-left over the scan.
            yaw = cfg.scan_yaw_rad * math.sin(2 * math.pi * elapsed / cfg.scan_duration_s)
            return Command("Scan", 0.0, 0.0, yaw, pitch * 0.6)
        # FORWARD
        if self.step_count >= cfg.scan_every_steps:
            self.step_count = 0
            self.events.append("Pausing to scan the environment")
            self._enter(Mode.SCAN, t_s)
            return Command("Stop", 0.0, 0.0, 0.0, pitch)
        self.step_count += 1
        if drive is not None:
            vx = max(0.0, min(cfg.max_drive_speed_mps, drive[0]))
            wz = max(-cfg.max_drive_turn_radps, min(cfg.max_drive_turn_radps, drive[1]))
            drive_action: MotionAction
            if vx > 0.0:
                drive_action = "Forwards"
            elif wz != 0.0:
                drive_action = "TurnLeft" if wz > 0 else "TurnRight"
            else:
                drive_action = "Stop"
            return Command(drive_action, vx, wz, drive[2], pitch)
        return Command("Forwards", cfg.forward_speed_mps, steer_bias_radps, 0.0, pitch)
