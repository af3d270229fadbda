"""The recording's content for the new views, read back with ``rerun.chunk``: detection boxes
only on logged camera frames, Laplacian edge images computed from the frame, the occupancy
grid placed in metres under the map, rate-limited feature maps (the newest always logged),
the y-up world transform and the embedded blueprint's views (names, origins, contents)."""

from __future__ import annotations

import cv2
import numpy as np
import rerun as rr
import rerun.chunk as rrc

from services.viewer import entities as ent
from services.viewer.blueprint import build_blueprint
from services.viewer.config import ViewerConfig
from services.viewer.recorder import Recorder
from shared.messages import (
    GRID_UNKNOWN,
    CameraFrame,
    DetectionBox,
    FeatureMap,
    FrameDetections,
    MapPoint,
    OccupancyGrid,
)
from shared.scenario import DEFAULT_SCENARIO, load_scenario
from shared.vision import laplacian_edges


def _record(path, fn, **cfg):
    scenario = load_scenario(DEFAULT_SCENARIO)
    rec = rr.RecordingStream("nao-home-test", recording_id="views")
    rec.save(
        path,
        default_blueprint=build_blueprint([r.id for r in scenario.robots], (0.0, 0.0, 11.0, 5.0)),
    )
    r = Recorder(rec, ViewerConfig(out_path=str(path), **cfg), scenario)
    fn(r)
    r.close()
    return r


def _column(path, entity, column) -> list:
    out = []
    for ch in rrc.RrdReader(path).stream().to_chunks():
        if ch.entity_path == entity:
            batch = ch.to_record_batch()
            if column in batch.schema.names:
                out += batch.column(column).to_pylist()
    return out


def _rows(path, entity) -> int:
    return sum(
        c.num_rows for c in rrc.RrdReader(path).stream().to_chunks() if c.entity_path == entity
    )


def _frame(k: int) -> CameraFrame:
    img = np.zeros((60, 80, 3), np.uint8)
    img[20:40, 30:50] = (200, 40, 40)  # a square: its outline is an edge
    return CameraFrame("nao1", k, 0.1 * k, 0.0, -0.3, 47.6, (0.05, 0.0, 0.5), img)


def test_boxes_follow_logged_frames_and_edges_come_from_pixels(tmp_path):
    path = tmp_path / "d.rrd"
    box = [DetectionBox("bottle", 30.0, 20.0, 20.0, 20.0, 0.75)]

    def run(r):
        for k in range(8):  # frames 0..7: logged 0, 2, 4, 6 (camera_every_n=2)
            r.camera(_frame(k))
            r.detections(FrameDetections("nao1", k, 0.1 * k, box if k in (0, 1, 2, 5) else []))

    r = _record(path, run, camera_every_n=2, edges_every_n=2)
    det = f"/{ent.detections('nao1')}"
    labels = _column(path, det, "Boxes2D:labels")
    # frame 0 box, frame 2 box, frame 4 clears, frame 6 (empty, nothing shown) no row;
    # the boxes of unlogged frames 1 and 5 are dropped
    assert labels == [["bottle 0.75"], ["bottle 0.75"], []]
    assert r.counts["detections"] == 8 and r.counts["box_rows"] == 3
    # edges of logged frames 0 and 4, decoded back: the agent's function on the same pixels
    blobs = _column(path, f"/{ent.edges('nao1')}", "EncodedImage:blob")
    assert len(blobs) == 2
    png = np.asarray(blobs[0][0], dtype=np.uint8)
    decoded = cv2.imdecode(png, cv2.IMREAD_GRAYSCALE)
    assert np.array_equal(decoded > 0, laplacian_edges(_frame(0).image) > 0)
    assert decoded[30, 30] > 0 and decoded[5, 5] == 0  # outline yes, flat background no
    assert _rows(path, f"/{ent.camera('nao1')}") == 4


def test_grid_is_placed_in_metres_and_maps_are_rate_limited(tmp_path):
    path = tmp_path / "g.rrd"
    cells = np.full((10, 20), GRID_UNKNOWN, np.uint8)
    cells[:, :10] = 0  # west half free
    cells[5, 15] = 254  # one occupied cell

    def run(r):
        for k in range(7):  # one map and one grid per sim second, 0..6 s
            t = float(k)
            # point i appears at t = i; point 0 moves by 0.2 m at t = 4
            pts = [
                MapPoint(i, 0.1 * i + (0.2 if i == 0 and k >= 4 else 0.0), 1.0)
                for i in range(k + 1)
            ]
            r.feature_map(FeatureMap("nao1", 20 * k, t, pts))
            r.grid(OccupancyGrid.from_cells("nao1", 20 * k, t, (0.5, -0.25), 0.05, cells))

    r = _record(path, run, map_every_s=5.0)
    # logged at t=0 (full), t=5 (delta: points 1..5 are new, point 0 moved) and the pending
    # newest (t=6) at close, as a full map
    strips = _column(path, f"/{ent.features('nao1')}", "LineStrips2D:strips")
    assert [len(s) for s in strips] == [2 * 1, 2 * 7]  # two strokes per cross
    delta = _column(path, f"/{ent.features_new('nao1')}", "LineStrips2D:strips")
    assert [len(s) for s in delta] == [2 * 6]
    centres = sorted(round(float(np.mean(stroke, axis=0)[0]), 3) for stroke in delta[0][::2])
    assert centres == [0.1, 0.2, 0.2, 0.3, 0.4, 0.5]  # 0 moved to 0.2, and 1..5
    assert r.counts["map"] == 7 and r.counts["map_rows"] == 3
    grid = f"/{ent.grid('nao1')}"
    assert _column(path, grid, "Transform3D:translation")[0] == [[0.5, -0.25, 0.0]]
    assert np.allclose(_column(path, grid, "Transform3D:scale")[0], [[0.05] * 3])
    blob = np.asarray(_column(path, grid, "EncodedImage:blob")[0][0], dtype=np.uint8)
    rgba = cv2.imdecode(blob, cv2.IMREAD_UNCHANGED)
    assert rgba.shape == (10, 20, 4)
    assert rgba[0, 0, 3] > 0 and rgba[0, 19, 3] == 0  # free is drawn, unknown transparent
    assert rgba[5, 15, 0] < rgba[0, 0, 0]  # occupied darker than free
    assert r.counts["grid_rows"] == 3


def test_world_is_y_up_and_blueprint_has_every_view(tmp_path):
    path = tmp_path / "b.rrd"
    _record(path, lambda r: None)
    assert _column(path, f"/{ent.WORLD}", "Transform3D:scale") == [[[1.0, -1.0, 1.0]]]
    reader = rrc.RrdReader(path)
    views: dict[str, str] = {}
    queries: dict[str, list[str]] = {}
    windows: list[str] = []  # entities with a time-range override
    for store in reader.blueprints():
        for ch in reader.stream(store=store).to_chunks():
            batch = ch.to_record_batch()
            if "ViewBlueprint:display_name" in batch.schema.names:
                name = batch.column("ViewBlueprint:display_name").to_pylist()[-1][0]
                views[ch.entity_path] = name
            if "VisibleTimeRanges:ranges" in batch.schema.names:
                windows.append(ch.entity_path.split("/ViewContents/overrides/")[-1])
            if "ViewContents:query" in batch.schema.names:
                queries[ch.entity_path.removesuffix("/ViewContents")] = batch.column(
                    "ViewContents:query"
                ).to_pylist()[-1]
    by_name = {name: queries.get(p, []) for p, name in views.items()}
    # deltas are shown over a window in the merged map and in each robot's own map
    delta = f"{ent.features_new('nao1')}/visualizers"
    assert windows.count(delta) == 2 and windows.count(f"{ent.est_path('nao1')}/visualizers") == 2
    expected = {
        "Merged map",
        "SLAM nao1",
        "SLAM nao2",
        "Camera nao1",
        "Camera nao2",
        "Edges nao1",
        "Edges nao2",
        "IMU nao1",
        "IMU nao2",
        "Yaw nao1",
        "Yaw nao2",
        "Sonar nao1",
        "Sonar nao2",
        "Console",
    }
    assert expected <= set(by_name)
    # collaboration: each robot's map shows the other robot's alerts and the registry's
    assert f"+ /{ent.alerts('nao2')}" in by_name["SLAM nao1"]
    assert f"+ /{ent.alerts('nao1')}" in by_name["SLAM nao2"]
    assert f"+ /{ent.HAZARDS}/**" in by_name["SLAM nao1"]
    assert f"+ /{ent.robot_world('nao1')}/**" in by_name["SLAM nao1"]
    assert not any("nao2/est_path" in q for q in by_name["SLAM nao1"])
    assert f"- /{ent.imu('nao1', 'yaw')}" in by_name["IMU nao1"]
    assert by_name["Yaw nao1"] == [f"+ /{ent.imu('nao1', 'yaw')}"]
    merged = by_name["Merged map"]
    assert {
        f"+ /{ent.est_path('nao1')}",
        f"+ /{ent.est_path('nao2')}",
        f"+ /{ent.grid('nao1')}",
        f"+ /{ent.features('nao2')}",
        f"+ /{ent.features_new('nao2')}",
    } <= set(merged)
