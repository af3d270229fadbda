"""Camera perception for the robot agent: hazard detection (Algorithm 2), floor-plane
location with covariance, hazard tracking, feature mapping (Algorithm 1), Laplacian edges
and placement validation. Pure numpy/OpenCV: no zenoh, rerun or mujoco here."""

from .absence import AbsenceConfig, AbsenceMonitor, GoneReport, SeenBox, WatchedHazard
from .config import PerceptionConfig
from .edges import FloorColours, floor_boundary, laplacian_edges
from .features import FeatureConfig, FeatureExtractor, FeatureMap, FeatureObservation
from .hazards import Detection, HazardDetector
from .locate import Location, floor_point, locate, locate_full
from .placement import PlacementConfig, PlacementEvent, PlacementValidator
from .tracker import HAZARD_KINDS, RED_OBJECT_LINE, HazardTracker, Track, TrackEvent, console_level

__all__ = [
    "HAZARD_KINDS",
    "RED_OBJECT_LINE",
    "AbsenceConfig",
    "AbsenceMonitor",
    "Detection",
    "FeatureConfig",
    "FeatureExtractor",
    "FeatureMap",
    "FeatureObservation",
    "FloorColours",
    "GoneReport",
    "HazardDetector",
    "HazardTracker",
    "Location",
    "PerceptionConfig",
    "PlacementConfig",
    "PlacementEvent",
    "PlacementValidator",
    "SeenBox",
    "Track",
    "TrackEvent",
    "WatchedHazard",
    "console_level",
    "floor_boundary",
    "floor_point",
    "laplacian_edges",
    "locate",
    "locate_full",
]
