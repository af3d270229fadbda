"""Camera perception for the robot agent: hazard detection (Algorithm 2), floor-plane
location with covariance, hazard tracking, feature mapping (Algorithm 1), Laplacian edges
and placement validation. Pure numpy/OpenCV: no zenoh, rerun or mujoco here."""

from .config import PerceptionConfig
from .hazards import Detection, HazardDetector
from .locate import floor_point, locate
from .tracker import HAZARD_KINDS, RED_OBJECT_LINE, HazardTracker, Track, TrackEvent, console_level

__all__ = ["HAZARD_KINDS", "RED_OBJECT_LINE", "Detection", "HazardDetector", "HazardTracker",
           "PerceptionConfig", "Track", "TrackEvent", "console_level", "floor_point", "locate"]
