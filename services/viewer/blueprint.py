"""The recording's Rerun blueprint, built in code: merged map, one map per robot, the
cameras, IMU and sonar time series, and the console text log."""

from __future__ import annotations

import rerun.blueprint as rrb

from services.viewer import entities as ent

_TIMELINES = ("sim_time", "tick")


def _history() -> rrb.VisibleTimeRanges:
    """Everything up to the cursor: trajectories are logged as segments, so a map needs
    their history while the rest of the map shows the latest state (Rerun's default)."""
    ranges = []
    for tl in _TIMELINES:
        end = (rrb.TimeRangeBoundary.cursor_relative(seconds=0.0) if tl == "sim_time"
               else rrb.TimeRangeBoundary.cursor_relative(seq=0))
        ranges.append(rrb.VisibleTimeRange(tl, start=rrb.TimeRangeBoundary.infinite(), end=end))
    return rrb.VisibleTimeRanges(ranges)


def _map_view(name: str, robot_ids: list[str], with_robot_subtree: bool) -> rrb.Spatial2DView:
    contents = [f"+ {ent.HOME}/**", f"+ {ent.HAZARDS}/**"]
    overrides = {}
    for rid in robot_ids:
        if with_robot_subtree:
            contents.append(f"+ {ent.robot_world(rid)}/**")
        else:
            contents += [f"+ {ent.est_path(rid)}", f"+ {ent.truth_path(rid)}", f"+ {ent.pose(rid)}"]
        for p in ent.paths(rid):
            overrides[p] = _history()
    if not with_robot_subtree:
        contents.append(f"+ {ent.TRUTH_OBJECTS}")
    return rrb.Spatial2DView(name=name, origin=f"/{ent.WORLD}", contents=contents,
                             overrides=overrides)


def build_blueprint(robot_ids: list[str]) -> rrb.Blueprint:
    robot_ids = sorted(robot_ids)
    maps = [_map_view("Merged map", robot_ids, with_robot_subtree=False)]
    maps += [_map_view(f"SLAM {rid}", [rid], with_robot_subtree=True) for rid in robot_ids]
    cameras = [rrb.Spatial2DView(name=f"Camera {rid}", origin=f"/{ent.camera(rid)}")
               for rid in robot_ids]
    imu = [rrb.TimeSeriesView(name=f"IMU {rid}", origin=f"/robots/{rid}/imu") for rid in robot_ids]
    sonar = [rrb.TimeSeriesView(name=f"Sonar {rid}", origin=f"/robots/{rid}/sonar")
             for rid in robot_ids]
    right = [rrb.Horizontal(*cameras, name="Cameras")] if cameras else []
    right += [rrb.Tabs(*imu, *sonar, name="Time series")] if robot_ids else []
    right.append(rrb.TextLogView(name="Console", origin=f"/{ent.LOGS}"))
    layout = rrb.Horizontal(
        rrb.Tabs(*maps, name="Maps"),
        rrb.Vertical(*right, row_shares=[2, 2, 1][-len(right):]),
        column_shares=[3, 2],
    )
    return rrb.Blueprint(layout, rrb.TimePanel(timeline="sim_time"), collapse_panels=False)
