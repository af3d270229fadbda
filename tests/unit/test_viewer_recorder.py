"""The recorder logs trajectories as joined segments, drops no-echo sonar readings, keeps only
live hazards, and a truncated recording is made readable again by ``repair_rrd``."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import rerun as rr
import rerun.chunk as rrc

from services.viewer import entities as ent
from services.viewer.config import ViewerConfig
from services.viewer.recorder import Recorder
from services.viewer.repair import RepairError, optimize_rrd, repair_rrd
from shared.codec import DecodeError
from shared.messages import CameraFrame, Hazard, MergedMap, PoseEstimate, SonarReading
from shared.scenario import DEFAULT_SCENARIO, load_scenario

COV3 = [0.01, 0, 0, 0, 0.01, 0, 0, 0, 0.002]
COV2 = [0.01, 0, 0, 0.01]


def _record(path, fn, **cfg):
    rec = rr.RecordingStream("nao-home-test", recording_id="unit")
    rec.save(path)
    r = Recorder(rec, ViewerConfig(out_path=str(path), **cfg), load_scenario(DEFAULT_SCENARIO))
    fn(r)
    r.close()
    return r


def _chunks(path, entity):
    return [c for c in rrc.RrdReader(path).stream().to_chunks() if c.entity_path == entity]


def _strip_points(path, entity) -> list[np.ndarray]:
    out = []
    for c in _chunks(path, entity):
        batch = c.to_record_batch()
        if "LineStrips2D:strips" not in batch.schema.names:
            continue  # the static style row (colour, radius) has no points
        col = batch.column("LineStrips2D:strips").to_pylist()
        out += [np.array(row[0]) for row in col]
    return out


def test_trajectory_segments_join_and_cover_every_pose(tmp_path):
    path = tmp_path / "a.rrd"
    xs = np.arange(13) * 0.1

    def run(r):
        for k, x in enumerate(xs):
            r.pose(PoseEstimate("nao1", k, 0.05 * k, float(x), 1.0, 0.0, COV3))

    r = _record(path, run, trajectory_batch_poses=4)
    strips = _strip_points(path, f"/{ent.est_path('nao1')}")
    # rows of 4 new poses each (+ the previous row's end), and the 13th flushed at close
    assert [len(s) for s in strips] == [4, 5, 5, 2]
    for a, b in zip(strips, strips[1:], strict=False):
        assert np.allclose(a[-1], b[0])  # segments join: no gap in the drawn path
    drawn = np.unique(np.concatenate(strips)[:, 0].round(6))
    assert np.allclose(drawn, xs)
    assert r.counts["pose"] == 13


def test_sonar_gaps_are_dropped_and_hazards_cleared(tmp_path):
    path = tmp_path / "b.rrd"

    def run(r):
        for k in range(6):
            r.sonar(SonarReading("nao1", k, 0.1 * k, 1.0 + k, None if k % 2 else 0.5))
        r.hazard(Hazard("h1", "fire", "confirmed", 1, 1, COV2, 0.9, 2, ["nao1"], 0, 1))
        r.hazard(Hazard("h2", "plate", "tentative", 2, 2, COV2, 0.5, 1, ["nao1"], 0, 2))
        r.hazard(Hazard("h1", "fire", "cleared", 1, 1, COV2, 0.9, 2, ["nao1"], 0, 3, revision=1))
        r.hazard(Hazard("h1", "fire", "confirmed", 1, 1, COV2, 0.9, 2, ["nao1"], 0, 1))  # stale

    _record(path, run, series_flush_rows=4)
    rows = {
        e: sum(c.num_rows for c in _chunks(path, f"/{e}"))
        for e in (ent.sonar("nao1", "left"), ent.sonar("nao1", "right"))
    }
    assert rows == {ent.sonar("nao1", "left"): 6 + 1, ent.sonar("nao1", "right"): 3 + 1}
    hz = _chunks(path, f"/{ent.HAZARDS}")
    labels = [row for c in hz for row in c.to_record_batch().column("Points2D:labels").to_pylist()]
    assert labels[-1] == ["plate (tentative)"]  # h1 cleared, its stale revision ignored
    assert len(labels) == 3


def test_team_map_is_logged_rate_limited_and_its_newest_at_close(tmp_path):
    path = tmp_path / "tm.rrd"
    cells = np.full((20, 30), 255, np.uint8)
    cells[5:10, 5:10] = 10

    def run(r):
        for t in (0.0, 1.0, 2.0):  # within map_every_s: the last one waits for the close
            r.team_map(MergedMap.from_cells(t, (-0.5, 0.25), 0.05, cells, ["nao1"], [1.0], [t]))

    r = _record(path, run)
    assert r.counts["team_map"] == 3 and r.counts["team_map_rows"] == 2
    images = [
        row
        for c in _chunks(path, f"/{ent.TEAM_MAP}")
        if "EncodedImage:blob" in c.to_record_batch().schema.names
        for row in c.to_record_batch().column("EncodedImage:blob").to_pylist()
        if row
    ]
    assert len(images) == 2


def test_camera_every_n(tmp_path):
    path = tmp_path / "c.rrd"
    img = np.full((24, 32, 3), 200, np.uint8)

    def run(r):
        for k in range(6):
            r.camera(CameraFrame("nao1", k, 0.1 * k, 0.0, 0.0, 47.6, (0, 0, 0.5), img))

    _record(path, run, camera_every_n=2)
    assert sum(c.num_rows for c in _chunks(path, f"/{ent.camera('nao1')}")) == 3


def test_camera_and_edge_rows_go_out_as_columns_with_their_ticks(tmp_path):
    """25 frames, 10 rows a column call: two full calls while recording and the rest at close;
    every frame lands at its own tick, as JPEG, every edge image as PNG."""
    path = tmp_path / "cols.rrd"
    img = np.zeros((24, 32, 3), np.uint8)
    img[:, 16:] = 220  # a vertical edge, so the edge image is not empty

    def run(r):
        for k in range(25):
            r.camera(CameraFrame("nao1", 2 * k, 0.1 * k, 0.0, 0.0, 47.6, (0, 0, 0.5), img))

    _record(path, run, camera_every_n=1, edges_every_n=1, strip_rows_per_send=10)
    for entity, media in ((ent.camera("nao1"), "image/jpeg"), (ent.edges("nao1"), "image/png")):
        ticks, medias, blobs = [], [], []
        for c in _chunks(path, f"/{entity}"):
            b = c.to_record_batch()
            if "EncodedImage:blob" not in b.schema.names:
                continue
            ticks += b.column("tick").to_pylist()
            medias += [m[0] for m in b.column("EncodedImage:media_type").to_pylist()]
            blobs += [bytes(x[0]) for x in b.column("EncodedImage:blob").to_pylist()]
        assert sorted(ticks) == [2 * k for k in range(25)], entity
        assert set(medias) == {media}
        magic = b"\xff\xd8" if media == "image/jpeg" else b"\x89PNG"
        assert all(blob.startswith(magic) for blob in blobs)


def test_config_is_validated():
    with pytest.raises(DecodeError):
        ViewerConfig(jpeg_quality=0)
    with pytest.raises(DecodeError):
        ViewerConfig(trajectory_batch_poses=0)


def test_repair_truncated_recording(tmp_path):
    path = tmp_path / "t.rrd"
    img = np.random.default_rng(0).integers(0, 255, (120, 160, 3), dtype=np.uint8)

    def run(r):
        for k in range(30):
            r.camera(CameraFrame("nao1", k, 0.1 * k, 0.0, 0.0, 47.6, (0, 0, 0.5), img))
            r.pose(PoseEstimate("nao1", k, 0.1 * k, 0.1 * k, 1.0, 0.0, COV3))

    _record(path, run)
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * 0.7)])  # a torn tail and no footer, as after SIGKILL
    repair_rrd(path)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the repaired file has its footer: no legacy warning
        reader = rrc.RrdReader(path)
        entities = {c.entity_path for c in reader.stream().to_chunks()}
    assert f"/{ent.HOME}/walls" in entities
    assert (tmp_path / "t.rrd.damaged").stat().st_size == int(len(data) * 0.7)


def test_repair_refuses_an_empty_file(tmp_path):
    (tmp_path / "e.rrd").write_bytes(b"")
    with pytest.raises(RepairError):
        repair_rrd(tmp_path / "e.rrd")
    with pytest.raises(RepairError):
        repair_rrd(tmp_path / "missing.rrd")


def test_optimize_compacts_and_keeps_every_row(tmp_path):
    path = tmp_path / "o.rrd"

    def run(r):
        for k in range(40):
            r.pose(PoseEstimate("nao1", k, 0.05 * k, 0.1 * k, 1.0, 0.0, COV3))
            r.sonar(SonarReading("nao1", k, 0.05 * k, 1.0, 0.5))

    _record(path, run, series_flush_rows=4, trajectory_batch_poses=2)

    def summary(p):
        chunks = list(rrc.RrdReader(p).stream().to_chunks())
        rows: dict[str, int] = {}
        for c in chunks:
            rows[c.entity_path] = rows.get(c.entity_path, 0) + c.num_rows
        return len(chunks), rows

    n_before, rows_before = summary(path)
    optimize_rrd(path)
    n_after, rows_after = summary(path)
    assert rows_after == rows_before
    assert n_after < n_before
    with pytest.raises(RepairError):
        optimize_rrd(tmp_path / "missing.rrd")
