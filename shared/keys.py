"""Every Zenoh key expression of nao-home, built by functions in this one module.

No service writes a key string inline: a typo here is one fix, and the access-control
rules in ``deploy/`` are generated from the same functions.

Layout::

    home/sim/clock                              tick and sim time (sim)
    home/robot/<id>/sensor/{imu,sonar,camera,odometry}   sensors (sim)
    home/robot/<id>/sensor/{velocity,sightings} logged sensors (nao-home mrclam-replay)
    home/robot/<id>/cmd                         motion command for a tick (agent)
    home/robot/<id>/{pose,map,log,detections}   agent outputs
    home/robot/<id>/grid                        occupancy grid (agent)
    home/robot/<id>/alert                       hazard observations (agent)
    home/robot/<id>/alive                       liveliness token (agent)
    home/robot/<id>/team/{claim,coverage}       team protocol: goal claim, coverage summary (agent)
    home/robot/<id>/team/{estimate,landmarks}   cooperative localization: pose, landmark map (agent)
    home/hazards/<hazard_id>                    merged hazards (registry; queryable on home/hazards/**)
    home/map                                    the team's merged occupancy map (team_map; queryable)
    home/service/<name>/alive                   liveliness of sim, registry, viewer
    home/service/<name>/log                     console lines of a service
    home/truth/robot/<id>/pose                  ground truth (sim -> viewer, evaluation only)
    home/truth/objects                          ground truth of every object (sim)
"""

from __future__ import annotations

import re

ROOT = "home"
SENSOR_KINDS = ("imu", "sonar", "camera", "odometry")
# Sensors of a logged data set replayed to the agents (MR.CLAM: commanded velocities and
# range-bearing sightings), published by ``nao-home mrclam-replay`` in the sim's place.
LOG_SENSOR_KINDS = ("velocity", "sightings")
_ID_RE = re.compile(r"^[A-Za-z0-9_\-]{1,64}$")


def valid_id(name: str) -> bool:
    """Robot, hazard and service ids are single key chunks: no '/', '*', '$', '#', '?'."""
    return bool(_ID_RE.match(name))


def _chunk(name: str) -> str:
    if not valid_id(name):
        raise ValueError(f"invalid id {name!r}: use letters, digits, '_' or '-' (1-64 chars)")
    return name


# --- simulation ---------------------------------------------------------------------------
def clock() -> str:
    return f"{ROOT}/sim/clock"


def sensor(robot_id: str, kind: str) -> str:
    if kind not in SENSOR_KINDS + LOG_SENSOR_KINDS:
        raise ValueError(
            f"unknown sensor kind {kind!r}; expected one of {SENSOR_KINDS + LOG_SENSOR_KINDS}"
        )
    return f"{ROOT}/robot/{_chunk(robot_id)}/sensor/{kind}"


def sensors_of(robot_id: str) -> str:
    return f"{ROOT}/robot/{_chunk(robot_id)}/sensor/*"


def sensors_all() -> str:
    return f"{ROOT}/robot/*/sensor/**"


# --- agent outputs ---------------------------------------------------------------------------
def robot_root(robot_id: str) -> str:
    return f"{ROOT}/robot/{_chunk(robot_id)}"


def cmd(robot_id: str) -> str:
    return f"{robot_root(robot_id)}/cmd"


def cmd_all() -> str:
    return f"{ROOT}/robot/*/cmd"


def pose(robot_id: str) -> str:
    return f"{robot_root(robot_id)}/pose"


def pose_all() -> str:
    return f"{ROOT}/robot/*/pose"


def feature_map(robot_id: str) -> str:
    return f"{robot_root(robot_id)}/map"


def feature_map_all() -> str:
    return f"{ROOT}/robot/*/map"


def grid(robot_id: str) -> str:
    """The agent's occupancy grid (shared.messages.OccupancyGrid), every few seconds."""
    return f"{robot_root(robot_id)}/grid"


def grid_all() -> str:
    return f"{ROOT}/robot/*/grid"


def detections(robot_id: str) -> str:
    """Per-frame detections (boxes in pixels) for the viewer's camera overlay."""
    return f"{robot_root(robot_id)}/detections"


def detections_all() -> str:
    return f"{ROOT}/robot/*/detections"


def log(robot_id: str) -> str:
    return f"{robot_root(robot_id)}/log"


def log_all() -> str:
    return f"{ROOT}/robot/*/log"


def alert(robot_id: str) -> str:
    return f"{robot_root(robot_id)}/alert"


def alert_all() -> str:
    return f"{ROOT}/robot/*/alert"


def alive(robot_id: str) -> str:
    return f"{robot_root(robot_id)}/alive"


def alive_all() -> str:
    return f"{ROOT}/robot/*/alive"


def team_claim(robot_id: str) -> str:
    """The agent's current goal claim (shared.messages.TeamClaim), ~1 Hz and on change."""
    return f"{robot_root(robot_id)}/team/claim"


def team_claim_all() -> str:
    return f"{ROOT}/robot/*/team/claim"


def team_coverage(robot_id: str) -> str:
    """The agent's coarse coverage summary (shared.messages.TeamCoverage), every few seconds."""
    return f"{robot_root(robot_id)}/team/coverage"


def team_coverage_all() -> str:
    return f"{ROOT}/robot/*/team/coverage"


def team_estimate(robot_id: str) -> str:
    """The agent's pose estimate for cooperative localization
    (shared.messages.TeamPoseEstimate), every few tenths of a second of log time."""
    return f"{robot_root(robot_id)}/team/estimate"


def team_estimate_all() -> str:
    return f"{ROOT}/robot/*/team/estimate"


def team_landmarks(robot_id: str) -> str:
    """The agent's landmark map summary (shared.messages.TeamLandmarks), every few seconds."""
    return f"{robot_root(robot_id)}/team/landmarks"


def team_landmarks_all() -> str:
    return f"{ROOT}/robot/*/team/landmarks"


def team_raw(robot_id: str) -> str:
    """The agent's raw windows for its teammates' replicas (shared.messages.TeamRawWindows),
    one per lockstep window; also its queryable serving its recent history."""
    return f"{robot_root(robot_id)}/team/raw"


def team_raw_all() -> str:
    return f"{ROOT}/robot/*/team/raw"


def team_all() -> str:
    """Every robot's team messages (what an agent reads of its teammates)."""
    return f"{ROOT}/robot/*/team/**"


def agent_outputs(robot_id: str) -> str:
    """Everything an agent may publish (used for access control)."""
    return f"{robot_root(robot_id)}/**"


# --- registry ----------------------------------------------------------------------------
def hazard(hazard_id: str) -> str:
    return f"{ROOT}/hazards/{_chunk(hazard_id)}"


def hazards_all() -> str:
    return f"{ROOT}/hazards/**"


def hazard_ack(robot_id: str) -> str:
    """The registry acknowledges an agent's alerts here (agents resend until acknowledged)."""
    return f"{ROOT}/registry/ack/{_chunk(robot_id)}"


def hazard_ack_all() -> str:
    return f"{ROOT}/registry/ack/*"


# --- team map ------------------------------------------------------------------------------
def team_map() -> str:
    """The robots' occupancy grids merged in the world frame (shared.messages.MergedMap),
    published by the team_map service every few seconds and answered on queries."""
    return f"{ROOT}/map"


# --- services --------------------------------------------------------------------------------
def service_alive(name: str) -> str:
    return f"{ROOT}/service/{_chunk(name)}/alive"


def service_alive_all() -> str:
    return f"{ROOT}/service/*/alive"


def service_log(name: str) -> str:
    return f"{ROOT}/service/{_chunk(name)}/log"


def service_log_all() -> str:
    return f"{ROOT}/service/*/log"


# --- ground truth (sim -> viewer/evaluation only) ------------------------------------------
def truth_pose(robot_id: str) -> str:
    return f"{ROOT}/truth/robot/{_chunk(robot_id)}/pose"


def truth_pose_all() -> str:
    return f"{ROOT}/truth/robot/*/pose"


def truth_objects() -> str:
    return f"{ROOT}/truth/objects"


def truth_all() -> str:
    return f"{ROOT}/truth/**"


# --- parsing -----------------------------------------------------------------------------------
_ROBOT_KEY = re.compile(rf"^{ROOT}/(?:truth/)?robot/([^/]+)/")


def robot_of(key: str) -> str | None:
    """The robot id in a per-robot key (sensor, cmd, pose, truth pose ...), or None."""
    m = _ROBOT_KEY.match(str(key))
    return m.group(1) if m else None


def hazard_id_of(key: str) -> str | None:
    prefix = f"{ROOT}/hazards/"
    key = str(key)
    return key[len(prefix) :] if key.startswith(prefix) else None
