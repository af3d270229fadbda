"""The recording's Rerun blueprint, built in code.

Left: the merged map of all robots on top (every trajectory, pose and feature map, the
registry's hazards, the true objects) and one SLAM map per robot below it (its trajectory in
blue, features as red crosses, its pose as a green triangle, its occupancy grid underneath,
the registry's hazards and the alerts of the *other* robots: what collaboration gives it).
Right: each camera with its detection boxes, the Laplacian edge images, IMU roll/pitch/yaw
and sonar left/right time series, and the console with levels.

Maps are views of ``/`` restricted to ``world/**``: ``world`` carries the y-flip that makes
the plan y-up (a view never applies its origin's own transform).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import rerun as rr
import rerun.blueprint as rrb

from services.viewer import entities as ent
from services.viewer.config import FEATURE_DELTA_WINDOW_S

if TYPE_CHECKING:
    from rerun.blueprint.api import VisualizerLike
    from rerun.encodings import EntityPathLike

_TIMELINES = ("sim_time", "tick")
TICK_S = 0.05  # the lockstep control tick
MAP_BACKGROUND = (250, 250, 250)  # paper-like white under the plan, as the report's plots


def _history() -> rrb.VisibleTimeRanges:
    """Everything up to the cursor: trajectories are logged as segments, so a map needs
    their history while the rest of the map shows the latest state (Rerun's default)."""
    ranges = []
    for tl in _TIMELINES:
        end = (
            rrb.TimeRangeBoundary.cursor_relative(seconds=0.0)
            if tl == "sim_time"
            else rrb.TimeRangeBoundary.cursor_relative(seq=0)
        )
        ranges.append(rrb.VisibleTimeRange(tl, start=rrb.TimeRangeBoundary.infinite(), end=end))
    return rrb.VisibleTimeRanges(ranges)


def _recent(seconds: float) -> rrb.VisibleTimeRanges:
    """The last ``seconds`` up to the cursor (feature-map deltas since the last full map)."""
    ticks = int(round(seconds / TICK_S))
    return rrb.VisibleTimeRanges(
        [
            rrb.VisibleTimeRange(
                "sim_time",
                start=rrb.TimeRangeBoundary.cursor_relative(seconds=-seconds),
                end=rrb.TimeRangeBoundary.cursor_relative(seconds=0.0),
            ),
            rrb.VisibleTimeRange(
                "tick",
                start=rrb.TimeRangeBoundary.cursor_relative(seq=-ticks),
                end=rrb.TimeRangeBoundary.cursor_relative(seq=0),
            ),
        ]
    )


def _bounds(bounds_m: tuple[float, float, float, float] | None) -> rrb.VisualBounds2D | None:
    if bounds_m is None:
        return None
    x0, y0, x1, y1 = bounds_m
    return rrb.VisualBounds2D(x_range=[x0, x1], y_range=[-y1, -y0])  # drawn y-flipped


def _no_labels() -> rr.Points2D:
    """A per-view override: the points stay, their labels show on hover only (labels of the
    same hazard from the registry and from the robots would overprint each other)."""
    return rr.Points2D.from_fields(show_labels=False)


def _robot_map(rid: str, robot_ids: list[str], bounds_m) -> rrb.Spatial2DView:
    contents = [
        f"+ /{ent.HOME}/**",
        f"+ /{ent.HAZARDS}/**",
        f"+ /{ent.robot_world(rid)}/**",
        f"- /{ent.odom_path(rid)}",
    ]
    contents += [f"+ /{ent.alerts(o)}" for o in robot_ids if o != rid]  # collaboration
    overrides: dict[EntityPathLike, VisualizerLike] = {p: _history() for p in ent.paths(rid)}
    overrides[ent.features_new(rid)] = _recent(FEATURE_DELTA_WINDOW_S)
    overrides[ent.HAZARDS] = _no_labels()  # the robots' own alert labels say it here
    return rrb.Spatial2DView(
        name=f"SLAM {rid}",
        origin="/",
        contents=contents,
        overrides=overrides,
        visual_bounds=_bounds(bounds_m),
        background=MAP_BACKGROUND,
    )


def _merged_map(robot_ids: list[str], bounds_m) -> rrb.Spatial2DView:
    contents = [
        f"+ /{ent.HOME}/**",
        f"+ /{ent.TEAM_MAP}",
        f"+ /{ent.HAZARDS}/**",
        f"+ /{ent.TRUTH_OBJECTS}",
    ]
    # The registry's hazard labels say it here.
    overrides: dict[EntityPathLike, VisualizerLike] = {ent.TRUTH_OBJECTS: _no_labels()}
    for rid in robot_ids:
        contents += [
            f"+ /{ent.est_path(rid)}",
            f"+ /{ent.truth_path(rid)}",
            f"+ /{ent.pose(rid)}",
            f"+ /{ent.features(rid)}",
            f"+ /{ent.features_new(rid)}",
            f"+ /{ent.grid(rid)}",
        ]
        overrides.update({p: _history() for p in ent.paths(rid)})
        overrides[ent.features_new(rid)] = _recent(FEATURE_DELTA_WINDOW_S)
    return rrb.Spatial2DView(
        name="Merged map",
        origin="/",
        contents=contents,
        overrides=overrides,
        visual_bounds=_bounds(bounds_m),
        background=MAP_BACKGROUND,
    )


def build_blueprint(
    robot_ids: list[str], bounds_m: tuple[float, float, float, float] | None = None
) -> rrb.Blueprint:
    """``bounds_m``: (x0, y0, x1, y1) of the home, the maps' initial extent."""
    robot_ids = sorted(robot_ids)
    maps: list = [_merged_map(robot_ids, bounds_m)]
    if robot_ids:
        maps.append(
            rrb.Horizontal(
                *[_robot_map(r, robot_ids, bounds_m) for r in robot_ids], name="SLAM maps"
            )
        )
    right: list = []
    if robot_ids:
        right.append(
            rrb.Horizontal(
                *[
                    rrb.Spatial2DView(name=f"Camera {r}", origin=f"/{ent.camera(r)}")
                    for r in robot_ids
                ],
                name="Cameras",
            )
        )
        right.append(
            rrb.Horizontal(
                *[
                    rrb.Spatial2DView(name=f"Edges {r}", origin=f"/{ent.edges(r)}")
                    for r in robot_ids
                ],
                name="Laplacian edges",
            )
        )
        # roll/pitch (a few degrees of gait sway) apart from yaw (+-180): one axis would
        # flatten them
        imu = [
            rrb.TimeSeriesView(
                name=f"IMU {r}",
                origin=f"/robots/{r}/imu",
                contents=["+ $origin/**", f"- /{ent.imu(r, 'yaw')}"],
            )
            for r in robot_ids
        ]
        imu += [
            rrb.TimeSeriesView(
                name=f"Yaw {r}", origin=f"/robots/{r}/imu", contents=[f"+ /{ent.imu(r, 'yaw')}"]
            )
            for r in robot_ids
        ]
        sonar = [
            rrb.TimeSeriesView(name=f"Sonar {r}", origin=f"/robots/{r}/sonar") for r in robot_ids
        ]
        right.append(
            rrb.Horizontal(
                rrb.Tabs(*imu, name="IMU"), rrb.Tabs(*sonar, name="Sonar"), name="Time series"
            )
        )
    right.append(rrb.TextLogView(name="Console", origin=f"/{ent.LOGS}"))
    layout = rrb.Horizontal(
        rrb.Vertical(*maps, row_shares=[1, 1][: len(maps)], name="Maps"),
        rrb.Vertical(*right, row_shares=[3, 3, 3, 2][-len(right) :]),
        column_shares=[3, 2],
    )
    return rrb.Blueprint(
        layout,
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline="sim_time", state="collapsed"),
        collapse_panels=False,
    )
