"""Occupancy mapping for the robot agent: a log-odds grid fed by sonar cones and camera
floor evidence, seeded with the plan's expected layout. Pure numpy: no zenoh or rerun."""

from .grid import GridConfig, OccupancyGrid, grid_bounds_for_plan
from .objects import FloorObject, FloorObjects, FloorObjectsConfig

__all__ = [
    "FloorObject",
    "FloorObjects",
    "FloorObjectsConfig",
    "GridConfig",
    "OccupancyGrid",
    "grid_bounds_for_plan",
]
