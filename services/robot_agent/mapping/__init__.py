"""Occupancy mapping for the robot agent: a log-odds grid fed by sonar cones and camera
floor evidence, seeded with the plan's expected layout. Pure numpy: no zenoh or rerun."""

from .grid import GridConfig, OccupancyGrid, grid_bounds_for_plan
from .objects import FloorObject, FloorObjects, FloorObjectsConfig
from .truth import grid_scores, room_truth_mask, truth_occupancy

__all__ = [
    "FloorObject",
    "FloorObjects",
    "FloorObjectsConfig",
    "GridConfig",
    "OccupancyGrid",
    "grid_bounds_for_plan",
    "grid_scores",
    "room_truth_mask",
    "truth_occupancy",
]
