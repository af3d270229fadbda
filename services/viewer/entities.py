"""Rerun entity paths of the recording: one place, used by the recorder, the blueprint and
the tests. ``world/**`` is the 2D plan (metres, y up: ``world`` carries a y-flip, since Rerun's 2D views
draw y down), ``robots/<id>/**`` the per-robot streams (camera pixels, series)."""

from __future__ import annotations

WORLD = "world"
HOME = "world/home"
HAZARDS = "world/hazards"  # the registry's merged hazards
TEAM_MAP = "world/team_map"  # the team map service's merged occupancy map (home/map)
TRUTH_OBJECTS = "world/truth/objects"
LOGS = "logs"
SIM = "sim"


def robot_world(robot_id: str) -> str:
    return f"world/robots/{robot_id}"


def est_path(robot_id: str) -> str:
    return f"{robot_world(robot_id)}/est_path"


def truth_path(robot_id: str) -> str:
    return f"{robot_world(robot_id)}/truth_path"


def odom_path(robot_id: str) -> str:
    return f"{robot_world(robot_id)}/odom_path"


def pose(robot_id: str) -> str:
    return f"{robot_world(robot_id)}/pose"


def features(robot_id: str) -> str:
    return f"{robot_world(robot_id)}/features"


def features_new(robot_id: str) -> str:
    """Feature-map points new or moved since the last full map on :func:`features`."""
    return f"{robot_world(robot_id)}/features_new"


def alerts(robot_id: str) -> str:
    return f"{robot_world(robot_id)}/alerts"


def paths(robot_id: str) -> tuple[str, str, str]:
    """The entities whose whole history a map shows (trajectories)."""
    return est_path(robot_id), truth_path(robot_id), odom_path(robot_id)


def grid(robot_id: str) -> str:
    """The robot's occupancy grid, an image placed under its map (metres via a transform)."""
    return f"{robot_world(robot_id)}/grid"


def camera(robot_id: str) -> str:
    return f"robots/{robot_id}/camera"


def detections(robot_id: str) -> str:
    """Detection boxes (pixels) under the camera entity, so the camera view draws them on it."""
    return f"{camera(robot_id)}/detections"


def edges(robot_id: str) -> str:
    """Laplacian edge image of the robot's camera frame."""
    return f"robots/{robot_id}/edges"


def imu(robot_id: str, axis: str) -> str:
    return f"robots/{robot_id}/imu/{axis}_deg"


def sonar(robot_id: str, side: str) -> str:
    return f"robots/{robot_id}/sonar/{side}_m"


def robot_log(robot_id: str) -> str:
    return f"logs/robots/{robot_id}"


def service_log(name: str) -> str:
    return f"logs/services/{name}"
