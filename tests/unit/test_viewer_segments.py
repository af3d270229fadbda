"""Recording segments: a run cut every 10 sim-seconds gives finished segments that are each
whole (footer, the home, the robots' styles, the hazards as they stood), share one recording
id, and split the poses by sim time with none lost; retention deletes the oldest first."""

from __future__ import annotations

import warnings

import pyarrow as pa
import pytest
import rerun.chunk as rrc

from services.viewer import entities as ent
from services.viewer.__main__ import _segmenter, finish_file, open_recording
from services.viewer.config import ViewerConfig
from services.viewer.home import home_geometry
from services.viewer.recorder import Recorder
from services.viewer.segments import finished_segments, retain, segment_path
from shared.codec import DecodeError
from shared.messages import ClockTick, Hazard, PoseEstimate
from shared.scenario import DEFAULT_SCENARIO, load_scenario

COV3 = [0.01, 0, 0, 0, 0.01, 0, 0, 0, 0.002]
COV2 = [0.01, 0, 0, 0.01]


def _files(tmp_path, sizes_mb):
    out = tmp_path / "recording.rrd"
    for i, mb in enumerate(sizes_mb):
        segment_path(out, i).write_bytes(b"x" * int(mb * 1e6))
    return out


def test_segment_names_and_their_order(tmp_path):
    out = _files(tmp_path, [0.0] * 3)
    (tmp_path / "recording.seg-x.rrd").write_bytes(b"")  # not a segment's name
    (tmp_path / "recording.seg-0001.rrd.damaged").write_bytes(b"")
    segment_path(out, 10).write_bytes(b"")  # numbers, not strings, order them
    names = [p.name for p in finished_segments(out)]
    assert names == [f"recording.seg-{i:04d}.rrd" for i in (0, 1, 2, 10)]


def test_retention_by_count_then_by_size(tmp_path):
    out = _files(tmp_path, [1.0, 1.0, 1.0, 1.0, 1.0])
    gone = retain(out, keep=3, keep_mb=0)
    assert [p.name for p in gone] == ["recording.seg-0000.rrd", "recording.seg-0001.rrd"]
    gone = retain(out, keep=0, keep_mb=1.5)
    assert [p.name for p in gone] == ["recording.seg-0002.rrd", "recording.seg-0003.rrd"]
    assert [p.name for p in finished_segments(out)] == ["recording.seg-0004.rrd"]
    assert retain(out, keep=0, keep_mb=0) == []


def test_config_refuses_bad_segment_settings():
    with pytest.raises(DecodeError, match="segment_sim_s"):
        ViewerConfig(segment_sim_s=5)
    with pytest.raises(DecodeError, match="segment_keep"):
        ViewerConfig(segment_keep=-1)
    ViewerConfig(segment_sim_s=0)  # one file


def _read(path):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a file without footer warns: each must have one
        reader = rrc.RrdReader(path)
        chunks = list(reader.stream().to_chunks())
        ids = {r.recording_id for r in reader.recordings()}
    return chunks, ids


def _pose_times(chunks, robot):
    times = []
    for c in chunks:
        if c.entity_path != f"/{ent.est_path(robot)}" or c.is_static:
            continue
        col = c.to_record_batch().column("sim_time")
        times += [t.total_seconds() for t in pa.array(col).to_pylist()]
    return times


def test_a_run_cut_into_segments_keeps_every_row_in_whole_files(tmp_path):
    out = tmp_path / "recording.rrd"
    cfg = ViewerConfig(out_path=str(out), segment_sim_s=10, trajectory_batch_poses=1)
    scenario = load_scenario(DEFAULT_SCENARIO)
    bounds = home_geometry(scenario).bounds()
    rec, _ = open_recording(cfg, ["nao1"], bounds)
    recorder = Recorder(rec, cfg, scenario)
    seg = _segmenter(cfg, recorder, rec.get_recording_id(), None, bounds)
    cuts = []
    for k in range(26):
        t = float(k)
        if seg.due(t):
            cuts.append(seg.cut(t).name)
        recorder.clock(ClockTick(k, t, 1.0))
        recorder.pose(PoseEstimate("nao1", k, t, 0.1 * k, 1.0, 0.0, COV3))
        if k == 3:
            recorder.hazard(Hazard("h1", "fire", "confirmed", 1, 1, COV2, 0.9, 2, ["nao1"], 0, 3))
    recorder.close()
    seg.join(60)
    assert finish_file(cfg)
    assert cuts == ["recording.seg-0000.rrd", "recording.seg-0001.rrd"]
    files = [*finished_segments(out), out]
    all_ids, poses = set(), []
    for i, f in enumerate(files):
        chunks, ids = _read(f)
        all_ids |= ids
        entities = {c.entity_path for c in chunks}
        # each segment stands alone: the home, the robot's path style and the hazard
        assert {f"/{ent.HOME}/walls", f"/{ent.HAZARDS}"} <= entities, f.name
        assert any(c.is_static and c.entity_path == f"/{ent.est_path('nao1')}" for c in chunks)
        times = _pose_times(chunks, "nao1")
        assert times and min(times) >= 10 * i and max(times) < 10 * (i + 1), (f.name, times)
        poses += times
    assert len(all_ids) == 1  # one recording, opened together
    # every path row once (a row joins a pose to the one before: the first row is at t=1)
    assert sorted(poses) == [float(k) for k in range(1, 26)]
