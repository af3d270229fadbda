"""Typed messages on the wire, each with a schema name, a schema version and an encoding.

JSON (Zenoh encoding ``application/json``) for everything a person or a foreign client
reads: poses, maps, alerts, hazards, console lines, clock, commands, low-rate sensors.
Camera frames are a compact binary: a fixed little-endian header then raw RGB bytes
(encoding ``application/octet-stream;nao-home/camera/1``). No pickle anywhere.

Every JSON object carries ``"schema": "<name>"`` and ``"v": <version>``. ``decode``
refuses what does not fit with :class:`shared.codec.DecodeError` (never another exception),
so services can count and log bad input and go on. msgspec Structs: msgspec checks each field
(bool is not int, no NaN, no unknown fields, ``Literal``s, ``__post_init__``) and encodes them.

Frames: world frame is the home's plan frame (x east, y north, metres, yaw counter-clockwise
from +x in radians). Robot frame: x forward, y left.
"""

from __future__ import annotations

import base64
import binascii
import math
import struct
from dataclasses import dataclass, field
from typing import ClassVar, Literal, TypeVar, Union, get_args

import msgspec
import numpy as np

from shared import keys
from shared.codec import DecodeError, check, plain_number, to_dict, translate

JSON_ENCODING = "application/json"
CAMERA_ENCODING = "application/octet-stream;nao-home/camera/1"

HazardType = Literal["fire", "bottle", "plate", "misplaced_object", "misaligned_furniture"]
HAZARD_TYPES: tuple[str, ...] = get_args(HazardType)
LogLevel = Literal["DEBUG", "INFO", "WARNING", "ERROR"]

M = TypeVar("M", bound="JsonMessage")


def _finite(value: float, name: str) -> None:
    check(math.isfinite(value), name, "must be a finite number")


def _cov(values: list[float], n: int, name: str) -> None:
    check(len(values) == n * n, name, f"must hold {n * n} numbers (row-major {n}x{n})")
    # Plain Python on 9 or 4 numbers: numpy's allclose cost ~100 us a message, and every agent
    # decodes every teammate's 20 Hz pose. Same test as allclose(m, m.T, atol=1e-9) both ways.
    for i in range(n):
        for j in range(i + 1, n):
            a, b = values[i * n + j], values[j * n + i]
            ok = abs(a - b) <= 1e-9 + 1e-5 * min(abs(a), abs(b))
            check(ok, name, "must be symmetric")
    for i in range(n):
        check(values[i * n + i] >= 0.0, name, "diagonal must be non-negative")


def _robot(robot_id: str) -> None:
    check(keys.valid_id(robot_id), "robot_id", "must be 1-64 letters, digits, '_' or '-'")


class JsonMessage(
    msgspec.Struct, frozen=True, forbid_unknown_fields=True, tag_field="schema", kw_only=True
):
    """Base of the JSON messages: ``encode()`` to UTF-8 JSON bytes with schema and version,
    ``decode()`` back. msgspec writes and checks the schema name (the tag) and the fields;
    ``v`` is the last field (keyword-only, so constructors stay positional)."""

    SCHEMA: ClassVar[str]  # the tag, set below for every subclass
    VERSION: ClassVar[int] = 1
    ENCODING: ClassVar[str] = JSON_ENCODING
    v: Literal[1] = 1  # schema version: every JSON message is at version 1

    def to_json_dict(self) -> dict:
        obj = to_dict(self)  # the tag first, "v" last
        return {"schema": obj.pop("schema"), "v": obj.pop("v"), **obj}

    def encode(self) -> bytes:
        # Today's layout, byte for byte in the keys: '{"schema":..,"v":1,<fields>}' (msgspec
        # puts the tag first and the keyword-only "v" last: move it).
        out = _ENCODER.encode(self)
        head = _HEADS[type(self)]
        body = head + out[len(head) - 6 : -7] + b"}"
        if b"null" in out:  # NaN and infinity encode as null: a DecodeError (ValueError) here
            type(self).decode(body)  # refuses them, as json.dumps(allow_nan=False) did
        return body

    @classmethod
    def from_json_dict(cls: type[M], obj: object) -> M:
        try:
            raw = _ENCODER.encode(obj)
        except (TypeError, OverflowError) as exc:
            raise DecodeError("", f"{cls.SCHEMA}: not a JSON object ({exc})") from None
        return cls.decode(raw)

    @classmethod
    def decode(cls: type[M], payload: bytes | bytearray | memoryview) -> M:
        dec = _DECODERS.get(cls) or _DECODERS.setdefault(cls, _decoder(cls))
        try:
            msg = dec.decode(payload)
        except msgspec.ValidationError as exc:
            err = translate(exc)
            raise DecodeError(err.field, f"{cls.SCHEMA}: {err.reason}") from None
        except (msgspec.DecodeError, RecursionError) as exc:
            raise DecodeError("", f"{cls.SCHEMA}: not valid UTF-8 JSON ({exc})") from None
        if type(msg) is not cls:
            raise DecodeError("schema", f"expected {cls.SCHEMA!r}, got {msg.SCHEMA!r}")
        # "v" has a default for the constructors but is required on the wire: a bytes scan (a
        # "v" only in a string or written with escapes is not told apart from the key).
        if b'"v"' not in bytes(payload):  # bytes(b) of bytes is b itself, no copy
            raise DecodeError("v", f"{cls.SCHEMA}: missing schema version (expected {cls.VERSION})")
        return msg


class _NoMessage(JsonMessage, tag="", frozen=True):
    """Second member of each decoder's union: makes msgspec require the "schema" key."""


_ENCODER = msgspec.json.Encoder(enc_hook=plain_number)
_DECODERS: dict[type, msgspec.json.Decoder] = {}
_HEADS: dict[type, bytes] = {}  # b'{"schema":"<tag>","v":1,' per class


def _decoder(cls: type) -> msgspec.json.Decoder:
    return msgspec.json.Decoder(Union[cls, _NoMessage])  # noqa: UP007 - a runtime union


# --- simulation -------------------------------------------------------------------------------
class ClockTick(JsonMessage, tag="nao-home/clock", frozen=True):
    """Sim → all, once per control tick. In lockstep the sim then waits for every live agent's command."""

    tick: int
    t_s: float
    dt_s: float
    mode: Literal["lockstep", "realtime"] = "lockstep"
    robots: list[str] = msgspec.field(default_factory=list)
    # Sensor kinds published for this tick (before this message): an agent waits for all of
    # them before it answers, since Zenoh orders samples per key, not across keys.
    sensors: list[str] = msgspec.field(default_factory=list)
    final: bool = False  # the last tick of the run: no command is expected

    def __post_init__(self) -> None:
        check(self.tick >= 0, "tick", "must be >= 0")
        check(self.dt_s > 0, "dt_s", "must be > 0")


class ImuBatch(JsonMessage, tag="nao-home/imu", frozen=True):
    """Sim → agent: the IMU samples of one control tick (gyro, accelerometer) plus the
    inertial unit's derived angles (``inertial unit`` in Webots) at the tick's end."""

    robot_id: str
    tick: int
    t_s: float
    sample_t_s: list[float]
    gyro_radps: list[tuple[float, float, float]]
    accel_mps2: list[tuple[float, float, float]]
    roll_rad: float
    pitch_rad: float
    yaw_rad: float

    def __post_init__(self) -> None:
        _robot(self.robot_id)
        n = len(self.sample_t_s)
        check(len(self.gyro_radps) == n, "gyro_radps", f"must have {n} samples like sample_t_s")
        check(len(self.accel_mps2) == n, "accel_mps2", f"must have {n} samples like sample_t_s")


class SonarReading(JsonMessage, tag="nao-home/sonar", frozen=True):
    """Sim → agent: minimum range in each chest sonar cone (``Sonar/Left``, ``Sonar/Right``);
    ``None`` when nothing echoes within range (or the reading dropped out)."""

    robot_id: str
    tick: int
    t_s: float
    left_m: float | None
    right_m: float | None
    min_range_m: float = 0.25
    max_range_m: float = 2.55

    def __post_init__(self) -> None:
        _robot(self.robot_id)
        for name in ("left_m", "right_m"):
            v = getattr(self, name)
            check(v is None or v >= 0.0, name, "must be >= 0 or null")


class OdometryIncrement(JsonMessage, tag="nao-home/odometry", frozen=True):
    """Sim → agent: the walking engine's own motion estimate for one tick, in the robot frame
    at the tick's start (x forward, y left), plus its integrated odometry pose. It carries
    scale error, slip and heading drift: it is *not* ground truth."""

    robot_id: str
    tick: int
    t_s: float
    dx_m: float
    dy_m: float
    dtheta_rad: float
    x_m: float
    y_m: float
    theta_rad: float

    def __post_init__(self) -> None:
        _robot(self.robot_id)


class TruthPose(JsonMessage, tag="nao-home/truth-pose", frozen=True):
    """Sim → viewer/evaluation only (``home/truth/**``; agents are denied)."""

    robot_id: str
    tick: int
    t_s: float
    x_m: float
    y_m: float
    z_m: float
    theta_rad: float
    collisions: int = 0

    def __post_init__(self) -> None:
        _robot(self.robot_id)


class TruthObject(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    name: str
    kind: str
    x_m: float
    y_m: float
    yaw_rad: float


class TruthObjects(JsonMessage, tag="nao-home/truth-objects", frozen=True):
    tick: int
    t_s: float
    objects: list[TruthObject]


# --- agent ----------------------------------------------------------------------------------
MotionAction = Literal["Forwards", "TurnLeft", "TurnRight", "Stop", "Scan", "Backwards", "Goto"]


class MotionCommand(JsonMessage, tag="nao-home/cmd", frozen=True):
    """Agent → sim, one per tick: body velocity in the robot frame and head joint targets.
    ``action`` names the paper's motion primitive (NAO motion-file words)."""

    robot_id: str
    tick: int
    action: MotionAction
    vx_mps: float = 0.0
    vy_mps: float = 0.0
    wz_radps: float = 0.0
    head_yaw_rad: float = 0.0
    head_pitch_rad: float = 0.0

    def __post_init__(self) -> None:
        _robot(self.robot_id)


class PoseEstimate(JsonMessage, tag="nao-home/pose", frozen=True):
    """Agent → all: the EKF's pose with its 3x3 covariance (row-major, x, y, theta)."""

    robot_id: str
    tick: int
    t_s: float
    x_m: float
    y_m: float
    theta_rad: float
    cov: list[float]
    distance_m: float = 0.0

    def __post_init__(self) -> None:
        _robot(self.robot_id)
        _cov(self.cov, 3, "cov")


class MapPoint(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    id: int
    x_m: float
    y_m: float
    observations: int = 1


class FeatureMap(JsonMessage, tag="nao-home/map", frozen=True):
    """Agent → all: its feature map (landmarks shared with the estimator) and the hazards it
    holds (its own and the other robots', through the registry)."""

    robot_id: str
    tick: int
    t_s: float
    points: list[MapPoint]
    hazard_ids: list[str] = msgspec.field(default_factory=list)

    def __post_init__(self) -> None:
        _robot(self.robot_id)


class DetectionBox(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    kind: str  # fire | red_object | bottle | plate | toy
    x_px: float
    y_px: float
    w_px: float
    h_px: float
    score: float


class FrameDetections(JsonMessage, tag="nao-home/detections", frozen=True):
    """Agent → viewer: what perception found in one camera frame (pixels, row 0 at the top)."""

    robot_id: str
    tick: int
    t_s: float
    boxes: list[DetectionBox]

    def __post_init__(self) -> None:
        _robot(self.robot_id)


GRID_UNKNOWN = 255  # OccupancyGrid cell value of a never observed cell


class OccupancyGrid(JsonMessage, tag="nao-home/grid", frozen=True):
    """Agent → viewer: its occupancy grid over the plan (published every few seconds).

    ``cells_b64``: base64 of ``width*height`` uint8, row-major, row 0 at ``origin_y_m``
    (south), column 0 at ``origin_x_m`` (west); cell (row, col) covers
    [origin_x + col*res, +res) x [origin_y + row*res, +res). Value = round(254 * P(occupied))
    (0 free, 127 unsure, 254 occupied), 255 = never observed (``GRID_UNKNOWN``).
    ``mode``: the explorer's mode (explore, patrol, idle); ``room``: the room it covers."""

    robot_id: str
    tick: int
    t_s: float
    origin_x_m: float
    origin_y_m: float
    resolution_m: float
    width: int
    height: int
    cells_b64: str
    mode: str = ""
    room: str = ""

    def __post_init__(self) -> None:
        _robot(self.robot_id)
        _finite(self.origin_x_m, "origin_x_m")
        _finite(self.origin_y_m, "origin_y_m")
        check(
            self.resolution_m > 0 and math.isfinite(self.resolution_m),
            "resolution_m",
            "must be > 0",
        )
        check(0 < self.width <= 4096 and 0 < self.height <= 4096, "width", "must be in 1..4096")
        try:
            n = len(base64.b64decode(self.cells_b64, validate=True))
        except (binascii.Error, ValueError):
            raise DecodeError("cells_b64", "not valid base64") from None
        check(n == self.width * self.height, "cells_b64", f"holds {n} cells, expected width*height")

    @classmethod
    def from_cells(
        cls,
        robot_id: str,
        tick: int,
        t_s: float,
        origin: tuple[float, float],
        resolution_m: float,
        cells: np.ndarray,
        mode: str = "",
        room: str = "",
    ) -> OccupancyGrid:
        cells = np.ascontiguousarray(cells, dtype=np.uint8)
        h, w = cells.shape
        return cls(
            robot_id,
            tick,
            t_s,
            float(origin[0]),
            float(origin[1]),
            float(resolution_m),
            w,
            h,
            base64.b64encode(cells.tobytes()).decode(),
            mode,
            room,
        )

    def cells(self) -> np.ndarray:
        """(height, width) uint8, row 0 = south."""
        raw = base64.b64decode(self.cells_b64)
        return np.frombuffer(raw, dtype=np.uint8).reshape(self.height, self.width)


class LogLine(JsonMessage, tag="nao-home/log", frozen=True):
    """A console line, in the reference paper's words where it has them."""

    source: str
    tick: int
    t_s: float
    level: LogLevel
    text: str


class Alert(JsonMessage, tag="nao-home/alert", frozen=True):
    """Agent → registry: one tracked observation of a hazard (not one per frame).

    ``alert_id`` is unique per robot and object track (``<robot>-<n>``); ``seq`` grows each
    time the robot re-publishes the track with more evidence. Position in the world frame,
    metres, with a 2x2 covariance (row-major)."""

    robot_id: str
    alert_id: str
    seq: int
    tick: int
    t_s: float
    hazard_type: HazardType
    x_m: float
    y_m: float
    cov: list[float]
    confidence: float
    observations: int
    status: Literal["seen", "gone"] = "seen"
    info: str = ""
    # status "gone" only: the registry hazard the robot looked for and did not find (empty:
    # the robot's own track ``alert_id``), and the sim time of the first of the consecutive
    # frames that had it in view without detecting it (-1: not given).
    hazard_id: str = ""
    missed_since_t_s: float = -1.0

    def __post_init__(self) -> None:
        _robot(self.robot_id)
        check(keys.valid_id(self.alert_id), "alert_id", "must be 1-64 letters, digits, '_' or '-'")
        check(
            not self.hazard_id or keys.valid_id(self.hazard_id),
            "hazard_id",
            "must be empty or 1-64 letters, digits, '_' or '-'",
        )
        check(self.seq >= 0, "seq", "must be >= 0")
        check(0.0 <= self.confidence <= 1.0, "confidence", "must be within [0, 1]")
        check(self.observations >= 1, "observations", "must be >= 1")
        _cov(self.cov, 2, "cov")


class Hazard(JsonMessage, tag="nao-home/hazard", frozen=True):
    """Registry → all (``home/hazards/<hazard_id>``): one physical hazard, merged over robots."""

    hazard_id: str
    hazard_type: HazardType
    state: Literal["tentative", "confirmed", "cleared"]
    x_m: float
    y_m: float
    cov: list[float]
    confidence: float
    observations: int
    robots: list[str]
    first_seen_t_s: float
    last_seen_t_s: float
    revision: int = 0
    info: str = ""

    def __post_init__(self) -> None:
        check(
            keys.valid_id(self.hazard_id), "hazard_id", "must be 1-64 letters, digits, '_' or '-'"
        )
        _cov(self.cov, 2, "cov")


class AlertAck(JsonMessage, tag="nao-home/alert-ack", frozen=True):
    """Registry → agent: these alerts (``alert_id``, ``seq``) are stored durably."""

    robot_id: str
    acked: list[tuple[str, int]]


MERGED_MAP_CELLS = "zlib+base64;uint8;p254;255=unknown"  # MergedMap.cells_encoding


class MergedMap(JsonMessage, tag="nao-home/merged-map", frozen=True):
    """team_map → all (``home/map``, also answered on queries): the robots' occupancy grids
    merged in the world (plan) frame.

    Cells as :class:`OccupancyGrid`'s (``width*height`` uint8, row-major, row 0 at
    ``origin_y_m`` (south), column 0 at ``origin_x_m`` (west); value = round(254 * P(occupied)),
    255 = observed by no robot), zlib-compressed then base64 (``cells_zb64``; the encoding is
    named in ``cells_encoding``). ``robots``: the contributing robots, each with its weight in
    the merge (``weights``, from its position covariance) and the sim time of its grid
    (``grid_t_s``). ``t_s``: the newest contributing grid's sim time."""

    t_s: float
    origin_x_m: float
    origin_y_m: float
    resolution_m: float
    width: int
    height: int
    cells_zb64: str
    robots: list[str] = msgspec.field(default_factory=list)
    weights: list[float] = msgspec.field(default_factory=list)
    grid_t_s: list[float] = msgspec.field(default_factory=list)
    observed_cells: int = 0
    cells_encoding: str = MERGED_MAP_CELLS

    def __post_init__(self) -> None:
        _finite(self.t_s, "t_s")
        _finite(self.origin_x_m, "origin_x_m")
        _finite(self.origin_y_m, "origin_y_m")
        check(
            self.resolution_m > 0 and math.isfinite(self.resolution_m),
            "resolution_m",
            "must be > 0",
        )
        check(0 < self.width <= 8192 and 0 < self.height <= 8192, "width", "must be in 1..8192")
        check(self.cells_encoding == MERGED_MAP_CELLS, "cells_encoding", "unknown encoding")
        for rid in self.robots:
            _robot(rid)
        n = len(self.robots)
        check(len(self.weights) == n, "weights", "must have one weight per robot")
        check(len(self.grid_t_s) == n, "grid_t_s", "must have one time per robot")
        check(all(0.0 <= w <= 1.0 for w in self.weights), "weights", "must be within [0, 1]")
        check(self.observed_cells >= 0, "observed_cells", "must be >= 0")

    @classmethod
    def from_cells(
        cls,
        t_s: float,
        origin: tuple[float, float],
        resolution_m: float,
        cells: np.ndarray,
        robots: list[str] | None = None,
        weights: list[float] | None = None,
        grid_t_s: list[float] | None = None,
        level: int = 6,
    ) -> MergedMap:
        import zlib

        cells = np.ascontiguousarray(cells, dtype=np.uint8)
        h, w = cells.shape
        return cls(
            float(t_s),
            float(origin[0]),
            float(origin[1]),
            float(resolution_m),
            w,
            h,
            base64.b64encode(zlib.compress(cells.tobytes(), level)).decode(),
            list(robots or []),
            [float(x) for x in (weights or [])],
            [float(x) for x in (grid_t_s or [])],
            int((cells != GRID_UNKNOWN).sum()),
        )

    def cells(self) -> np.ndarray:
        """(height, width) uint8, row 0 = south. Raises DecodeError on a corrupt payload."""
        import zlib

        try:
            raw = zlib.decompress(base64.b64decode(self.cells_zb64, validate=True))
        except (binascii.Error, ValueError, zlib.error):
            raise DecodeError("cells_zb64", "not valid zlib+base64") from None
        if len(raw) != self.width * self.height:
            raise DecodeError("cells_zb64", f"holds {len(raw)} cells, expected width*height")
        return np.frombuffer(raw, dtype=np.uint8).reshape(self.height, self.width)


# --- team protocol: claims and coverage summaries between agents ----------------------------
TEAM_PATH_MAX = 8  # points of a claim's path (the start of the route, for yielding)


class TeamClaim(JsonMessage, tag="nao-home/team-claim", frozen=True):
    """Agent → teammates (``home/robot/<id>/team/claim``), ~1 Hz and whenever the goal
    changes: what this robot is going for. ``mode`` explore: a frontier goal at
    (``goal_x_m``, ``goal_y_m``); patrol: a visit of room ``goal_room``; idle: no goal (the
    goal fields are ignored). ``cost_m``: the planner's path cost to the goal in metres
    (path length weighted by clearance; the claim with the lower cost wins, then the lower
    robot id). ``path``: the first points of the planned route (<= 8, world frame), which
    lower-priority teammates keep out of in doors."""

    robot_id: str
    tick: int
    t_s: float
    mode: Literal["explore", "patrol", "idle"]
    goal_x_m: float = 0.0
    goal_y_m: float = 0.0
    goal_room: str = ""
    cost_m: float = 0.0
    path: list[tuple[float, float]] = msgspec.field(default_factory=list)

    def __post_init__(self) -> None:
        _robot(self.robot_id)
        check(self.cost_m >= 0.0, "cost_m", "must be >= 0")
        check(len(self.path) <= TEAM_PATH_MAX, "path", f"must hold <= {TEAM_PATH_MAX} points")


class TeamCoverage(JsonMessage, tag="nao-home/team-coverage", frozen=True):
    """Agent → teammates (``home/robot/<id>/team/coverage``), every few seconds: the cells
    this robot has observed, on a coarse grid (row 0 at ``origin_y_m``, column 0 at
    ``origin_x_m``, ``resolution_m`` a cell): ``seen_b64`` = base64(zlib(numpy.packbits of the
    row-major ``height*width`` booleans)). ``room_names`` / ``room_seen_s``: the sim time
    this robot last stood in each room (-1: never)."""

    robot_id: str
    tick: int
    t_s: float
    origin_x_m: float
    origin_y_m: float
    resolution_m: float
    width: int
    height: int
    seen_b64: str
    room_names: list[str] = msgspec.field(default_factory=list)
    room_seen_s: list[float] = msgspec.field(default_factory=list)

    def __post_init__(self) -> None:
        _robot(self.robot_id)
        _finite(self.origin_x_m, "origin_x_m")
        _finite(self.origin_y_m, "origin_y_m")
        check(self.resolution_m > 0, "resolution_m", "must be > 0")
        check(0 < self.width <= 4096 and 0 < self.height <= 4096, "width", "must be in 1..4096")
        check(len(self.room_names) == len(self.room_seen_s), "room_seen_s", "one per room name")


# --- logged data sets replayed to the agents (nao-home mrclam-replay) --------------------------
class VelocityLog(JsonMessage, tag="nao-home/velocity-log", frozen=True):
    """Replay → agent (``home/robot/<id>/sensor/velocity``): the commanded velocities logged
    in one lockstep window, ``rows`` = (t_s, v_mps, w_radps) in time order. The robot
    follows a command some time later and holds it until the next (the agent's model)."""

    robot_id: str
    tick: int
    t_s: float  # the window's end
    rows: list[tuple[float, float, float]]

    def __post_init__(self) -> None:
        _robot(self.robot_id)
        for r in self.rows:
            for x in r:
                _finite(x, "rows")


class SightingLog(JsonMessage, tag="nao-home/sighting-log", frozen=True):
    """Replay → agent (``home/robot/<id>/sensor/sightings``): the range-bearing sightings of
    one window, ``rows`` = (t_s, subject, range_m, bearing_rad); subjects are the data set's
    (MR.CLAM: 1-5 robots, 6-20 landmarks), rows of one image share their time."""

    robot_id: str
    tick: int
    t_s: float
    rows: list[tuple[float, int, float, float]]

    def __post_init__(self) -> None:
        _robot(self.robot_id)
        for r in self.rows:
            _finite(r[0], "rows")
            _finite(r[2], "rows")
            _finite(r[3], "rows")
            check(r[2] >= 0.0, "rows", "range must be >= 0")


# --- cooperative localization between agents ---------------------------------------------------
class TeamPoseEstimate(JsonMessage, tag="nao-home/team-estimate", frozen=True):
    """Agent → teammates (``home/robot/<id>/team/estimate``): the robot's pose at t_s with
    its covariance (upper triangle xx, xy, xt, yy, yt, tt) and the command it holds (scaled
    by its estimated odometry calibration), so that a teammate can bring it forward."""

    robot_id: str
    t_s: float
    x_m: float
    y_m: float
    theta_rad: float
    cov: tuple[float, float, float, float, float, float]
    v_mps: float = 0.0
    w_radps: float = 0.0

    def __post_init__(self) -> None:
        _robot(self.robot_id)
        xx, xy, xt, yy, yt, tt = self.cov
        _cov([xx, xy, xt, xy, yy, yt, xt, yt, tt], 3, "cov")


class TeamLandmarks(JsonMessage, tag="nao-home/team-landmarks", frozen=True):
    """Agent → teammates (``home/robot/<id>/team/landmarks``): its confirmed landmarks,
    ``rows`` = (key, x_m, y_m, cxx, cxy, cyy, oxx, oxy, oyy) in the world frame: the
    position, its covariance, and its covariance given the other landmarks of the message
    (the part of its error that is its own; the rest is common to the map)."""

    robot_id: str
    t_s: float
    rows: list[tuple[int, float, float, float, float, float, float, float, float]]

    def __post_init__(self) -> None:
        _robot(self.robot_id)
        for _, x, y, cxx, cxy, cyy, oxx, oxy, oyy in self.rows:
            _cov([cxx, cxy, cxy, cyy], 2, "rows")
            _cov([oxx, oxy, oxy, oyy], 2, "rows")
            _finite(x, "rows")
            _finite(y, "rows")


for _cls in JsonMessage.__subclasses__():
    _cls.SCHEMA = str(_cls.__struct_config__.tag)
    _HEADS[_cls] = b'{"schema":%s,"v":%d,' % (msgspec.json.encode(_cls.SCHEMA), _cls.VERSION)


# --- camera (binary) -------------------------------------------------------------------------
_CAM_MAGIC = b"NHCF"
_CAM_VERSION = 1
# magic, version, tick, t_s, width, height, channels, id_len,
# head_yaw, head_pitch, fovy_deg, cam_x, cam_y, cam_z (camera in robot base frame, from kinematics)
_CAM_HEADER = struct.Struct("<4sHIdHHBB8f")


@dataclass(frozen=True)
class CameraFrame:
    """Sim → agent: one rendered head-camera image (``CameraTop``), RGB8, row 0 at the top.

    ``cam_xyz_m`` and the head angles come from the robot's kinematics (joint encoders and
    nominal body height), which a real NAO also knows; they are not ground truth of the body."""

    SCHEMA: ClassVar[str] = "nao-home/camera"
    VERSION: ClassVar[int] = _CAM_VERSION
    ENCODING: ClassVar[str] = CAMERA_ENCODING
    robot_id: str
    tick: int
    t_s: float
    head_yaw_rad: float
    head_pitch_rad: float
    fovy_deg: float
    cam_xyz_m: tuple[float, float, float]
    image: np.ndarray = field(repr=False)  # (H, W, 3) uint8

    def __post_init__(self) -> None:
        _robot(self.robot_id)
        check(
            self.image.dtype == np.uint8 and self.image.ndim == 3 and self.image.shape[2] == 3,
            "image",
            "must be an (H, W, 3) uint8 array",
        )

    def encode(self) -> bytes:
        rid = self.robot_id.encode()
        h, w, c = self.image.shape
        header = _CAM_HEADER.pack(
            _CAM_MAGIC,
            _CAM_VERSION,
            self.tick,
            self.t_s,
            w,
            h,
            c,
            len(rid),
            self.head_yaw_rad,
            self.head_pitch_rad,
            self.fovy_deg,
            *self.cam_xyz_m,
            0.0,
            0.0,
        )
        return header + rid + np.ascontiguousarray(self.image).tobytes()

    @classmethod
    def decode(cls, payload: bytes | bytearray | memoryview) -> CameraFrame:
        buf = memoryview(bytes(payload))
        if len(buf) < _CAM_HEADER.size:
            raise DecodeError("", f"camera frame: {len(buf)} bytes is shorter than its header")
        (magic, version, tick, t_s, w, h, c, id_len, yaw, pitch, fovy, cx, cy, cz, _, _) = (
            _CAM_HEADER.unpack_from(buf)
        )
        if magic != _CAM_MAGIC:
            raise DecodeError("magic", "not a nao-home camera frame")
        if version != _CAM_VERSION:
            raise DecodeError(
                "v", f"camera frame: unsupported version {version} (expected {_CAM_VERSION})"
            )
        if c != 3 or w == 0 or h == 0:
            raise DecodeError("shape", f"camera frame: unsupported shape {w}x{h}x{c}")
        off = _CAM_HEADER.size
        rid_b = bytes(buf[off : off + id_len])
        off += id_len
        if len(buf) - off != w * h * c:
            raise DecodeError(
                "image", f"camera frame: expected {w * h * c} pixel bytes, got {len(buf) - off}"
            )
        try:
            rid = rid_b.decode()
        except UnicodeDecodeError:
            raise DecodeError("robot_id", "not UTF-8") from None
        floats = (t_s, yaw, pitch, fovy, cx, cy, cz)
        if not all(math.isfinite(v) for v in floats):
            raise DecodeError("header", "camera frame: non-finite number in header")
        image = np.frombuffer(buf[off:], dtype=np.uint8).reshape(h, w, c)
        return cls(rid, tick, t_s, yaw, pitch, fovy, (cx, cy, cz), image)


def cov_matrix(values: list[float]) -> np.ndarray:
    n = int(round(math.sqrt(len(values))))
    return np.asarray(values, dtype=float).reshape(n, n)


def cov_list(matrix: np.ndarray) -> list[float]:
    m = np.asarray(matrix, dtype=float)
    m = 0.5 * (m + m.T)
    return [float(v) for v in m.ravel()]


# --- cooperative localization: raw windows (binary, msgpack) ----------------------------------
TEAM_RAW_ENCODING = "application/msgpack;nao-home/team-raw/1"
_CMD_ROW = np.dtype([("dt_ms", "<i4"), ("v", "<i2"), ("w", "<i2")])  # 8 bytes
_SIGHT_ROW = np.dtype([("dt_ms", "<i4"), ("subj", "<u2"), ("r", "<u2"), ("b", "<i2")])  # 10


class RawWindowWire(msgspec.Struct, array_like=True, frozen=True, forbid_unknown_fields=True):
    """One lockstep window of a robot's raw inputs. Times in ms before ``t_end_ms``;
    commands in mm/s and mrad/s, ranges in mm, bearings in mrad (MR.CLAM's own
    resolution: its logs round-trip exactly)."""

    tick: int
    t_end_ms: int
    cmds: bytes  # rows of _CMD_ROW: (dt_ms, v, w)
    sights: bytes  # rows of _SIGHT_ROW: (dt_ms, subject, range, bearing)


class TeamRawWindows(msgspec.Struct, array_like=True, frozen=True, forbid_unknown_fields=True):
    """Agent → teammates (``home/robot/<id>/team/raw``): its own raw windows (one per
    packet when published, many in a reply to a history query), with its start pose.
    msgpack: ``schema``, ``v`` first, then the fields, as an array."""

    SCHEMA: ClassVar[str] = "nao-home/team-raw"
    VERSION: ClassVar[int] = 1
    ENCODING: ClassVar[str] = TEAM_RAW_ENCODING
    schema: str
    v: int
    robot_id: str
    start: tuple[float, float, float]
    windows: list[RawWindowWire]

    @classmethod
    def build(cls, robot_id: str, start, windows: list[tuple]) -> TeamRawWindows:
        """windows: (tick, t_end_s, cmds (t_s, v, w), sights (t_s, subject, range, bearing))."""
        out = []
        for tick, t_end, cmds, sights in windows:
            te = int(round(t_end * 1000.0))
            c = np.zeros(len(cmds), _CMD_ROW)
            if cmds:
                a = np.asarray(cmds, float)
                c["dt_ms"] = np.round(a[:, 0] * 1000.0) - te
                c["v"], c["w"] = np.round(a[:, 1] * 1000.0), np.round(a[:, 2] * 1000.0)
            s = np.zeros(len(sights), _SIGHT_ROW)
            if sights:
                a = np.asarray(sights, float)
                s["dt_ms"] = np.round(a[:, 0] * 1000.0) - te
                s["subj"], s["r"] = a[:, 1], np.round(a[:, 2] * 1000.0)
                s["b"] = np.round(a[:, 3] * 1000.0)
            out.append(RawWindowWire(int(tick), te, c.tobytes(), s.tobytes()))
        x, y, th = (float(v) for v in start)
        return cls(cls.SCHEMA, cls.VERSION, robot_id, (x, y, th), out)

    def encode(self) -> bytes:
        return _MSGPACK_ENC.encode(self)

    @classmethod
    def decode(cls, payload: bytes | bytearray | memoryview) -> TeamRawWindows:
        try:
            msg = _RAW_DEC.decode(bytes(payload))
        except msgspec.ValidationError as exc:
            err = translate(exc)
            raise DecodeError(err.field, f"{cls.SCHEMA}: {err.reason}") from None
        except msgspec.DecodeError as exc:
            raise DecodeError("", f"{cls.SCHEMA}: not msgpack ({exc})") from None
        if msg.schema != cls.SCHEMA:
            raise DecodeError("schema", f"expected {cls.SCHEMA!r}, got {msg.schema!r}")
        if msg.v != cls.VERSION:
            raise DecodeError("v", f"{cls.SCHEMA}: unsupported version {msg.v}")
        _robot(msg.robot_id)
        for x in msg.start:
            _finite(x, "start")
        for w in msg.windows:
            check(len(w.cmds) % _CMD_ROW.itemsize == 0, "cmds", "must be whole 8-byte rows")
            check(len(w.sights) % _SIGHT_ROW.itemsize == 0, "sights", "must be 10-byte rows")
            check(w.tick >= 0, "tick", "must be >= 0")
        return msg

    @staticmethod
    def rows(w: RawWindowWire) -> tuple[list[tuple], list[tuple]]:
        """(commands (t_s, v, w), sightings (t_s, subject, range, bearing)) of a window."""
        c = np.frombuffer(w.cmds, _CMD_ROW)
        s = np.frombuffer(w.sights, _SIGHT_ROW)
        te = w.t_end_ms
        # tolist(): Python ints at once (iterating the structured array is ~10x slower).
        cmds = [((te + a) / 1000.0, v / 1000.0, o / 1000.0) for a, v, o in c.tolist()]
        sights = [((te + a) / 1000.0, j, r / 1000.0, b / 1000.0) for a, j, r, b in s.tolist()]
        return cmds, sights


_MSGPACK_ENC = msgspec.msgpack.Encoder()
_RAW_DEC = msgspec.msgpack.Decoder(TeamRawWindows)
