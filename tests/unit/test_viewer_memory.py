"""The viewer's memory stays flat over a long run (issue 8): its Python state does not grow
with the number of messages, the file is streamed without Rerun's chunk manifest (which Rerun
would otherwise hold in memory for the whole run), the footer being written on close, and the
viewer process starts Rerun's allocator with prompt purging of freed pages.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import warnings
from collections import deque
from dataclasses import fields, is_dataclass
from pathlib import Path

import numpy as np
import rerun.chunk as rrc
import rerun_bindings

from services.viewer import allocator
from services.viewer import entities as ent
from services.viewer.__main__ import finish_file, open_recording
from services.viewer.config import ViewerConfig
from services.viewer.recorder import Recorder
from shared.messages import (
    Alert,
    CameraFrame,
    ClockTick,
    DetectionBox,
    FeatureMap,
    FrameDetections,
    Hazard,
    ImuBatch,
    LogLine,
    MapPoint,
    OccupancyGrid,
    OdometryIncrement,
    PoseEstimate,
    SonarReading,
    TruthPose,
)
from shared.scenario import DEFAULT_SCENARIO, load_scenario

REPO = Path(__file__).resolve().parents[2]
ROBOTS = ("nao1", "nao2")
COV3 = [0.01, 0, 0, 0, 0.01, 0, 0, 0, 0.002]
COV2 = [0.01, 0, 0, 0.01]
DT = 0.05
# A multiple of every buffer's period (IMU columns of 100 rows, sonar 100 rows at 10 Hz,
# segments of 5 poses sent 10 rows at a time, maps every 100 ticks, camera frames and edge
# images 10 rows a call: an edge image every 8 ticks) and of the message pattern below: the
# state is in the same phase after any multiple of it.
PERIOD_TICKS = 400
IMG = np.random.default_rng(3).integers(0, 255, (48, 64, 3), dtype=np.uint8)
GRID = np.full((20, 30), 255, np.uint8)
GRID[5:10, 5:20] = 0


def _tick(r: Recorder, k: int) -> None:
    """One control tick of what the viewer receives from two robots, the registry and the sim:
    every kind, with ids that come back (alerts, hazards, map points), as in a real run."""
    t = k * DT
    r.clock(ClockTick(k, t, DT, ["imu", "odometry"]))
    for i, rid in enumerate(ROBOTS):
        x, y = math.cos(0.01 * k + i), math.sin(0.01 * k + i)
        r.truth_pose(TruthPose(rid, k, t, x, y, 0.3, 0.01 * k))
        r.odometry(OdometryIncrement(rid, k, t, 0.01, 0, 0, x, y, 0.01 * k))
        r.imu(ImuBatch(rid, k, t, [t], [(0, 0, 0)], [(0, 0, 9.8)], 0.01, 0.02, 0.01 * k))
        r.pose(PoseEstimate(rid, k, t, x, y, 0.01 * k, COV3))
        if k % 2 == 0:
            r.sonar(SonarReading(rid, k, t, 1.0, None if k % 4 else 0.7))
            r.camera(CameraFrame(rid, k, t, 0.0, 0.0, 47.6, (0, 0, 0.5), IMG))
            boxes = [DetectionBox("fire", 3, 4, 10, 12, 0.9)] if k % 8 == 0 else []
            r.detections(FrameDetections(rid, k, t, boxes))
        if k % 20 == 0:  # maps and grids at 1 Hz, the same 60 points moving a little
            pts = [MapPoint(j, j * 0.1 + 0.001 * (k % 200), 1.0) for j in range(60)]
            r.feature_map(FeatureMap(rid, k, t, pts))
            r.grid(OccupancyGrid.from_cells(rid, k, t, (-1.0, -1.0), 0.1, GRID))
            r.log_line(ent.robot_log(rid), LogLine(rid, k, t, "INFO", f"tick {k}"))
        if k % 20 == 0:  # five alert tracks seen, then gone, again and again
            j = k // 20
            aid, status = f"{rid}-{j % 5}", "gone" if j % 10 >= 5 else "seen"
            r.alert(Alert(rid, aid, k, k, t, "fire", 1.0, 2.0, COV2, 0.8, 3, status))
    if k % 25 == 0:  # registry hazards: new revisions of four ids, one cleared now and then
        j = k // 25
        hid, state = f"h{j % 4}", "cleared" if j % 8 == 7 else "confirmed"
        r.hazard(Hazard(hid, "fire", state, 1, 2, COV2, 0.9, 2, ["nao1"], 0.0, t, revision=k))


def _footprint(obj, seen: set[int] | None = None) -> int:
    """Items held in every list, dict, deque and set reachable from ``obj`` through
    dataclass fields, instance attributes and containers (excluding the Rerun stream and the
    config): grows if any of the recorder's state grows with the run."""
    seen = set() if seen is None else seen
    if id(obj) in seen or isinstance(obj, (str, bytes, int, float, np.ndarray)):
        return 0
    seen.add(id(obj))
    n = 0
    if isinstance(obj, dict):
        n += len(obj)
        for k, v in obj.items():
            n += _footprint(k, seen) + _footprint(v, seen)
    elif isinstance(obj, (list, tuple, deque, set, frozenset)):
        n += len(obj) if not isinstance(obj, tuple) else 0
        for v in obj:
            n += _footprint(v, seen)
    elif is_dataclass(obj) and not isinstance(obj, type):
        for f in fields(obj):
            n += _footprint(getattr(obj, f.name), seen)
    elif isinstance(obj, Recorder):
        for name, v in vars(obj).items():
            if name not in ("rec", "cfg"):
                n += _footprint(v, seen)
    return n


def test_recorder_state_is_bounded_however_long_the_run(tmp_path):
    cfg = ViewerConfig(out_path=str(tmp_path / "m.rrd"), recording_id="unit")
    rec, _ = open_recording(cfg, list(ROBOTS))
    r = Recorder(rec, cfg, load_scenario(DEFAULT_SCENARIO))
    sizes = []
    for period in range(3):
        for k in range(period * PERIOD_TICKS, (period + 1) * PERIOD_TICKS):
            _tick(r, k)
        sizes.append(_footprint(r))
    r.close()
    assert r.counts["pose"] == 3 * PERIOD_TICKS * len(ROBOTS)
    # the first period fills the bounded buffers (the last 64 logged frames' ticks); after it,
    # the same state after two periods as after three: nothing is kept per message
    assert 0 < sizes[0] <= sizes[1]
    assert sizes[2] == sizes[1], sizes


def _rows(path) -> dict[str, int]:
    rows: dict[str, int] = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "no footer": expected before the compaction
        for c in rrc.RrdReader(path).stream().to_chunks():
            rows[c.entity_path] = rows.get(c.entity_path, 0) + c.num_rows
    return rows


def _record(cfg: ViewerConfig, ticks: int = 60) -> None:
    rec, _ = open_recording(cfg, list(ROBOTS))
    r = Recorder(rec, cfg, load_scenario(DEFAULT_SCENARIO))
    for k in range(ticks):
        _tick(r, k)
    r.close()


def test_file_is_streamed_without_manifest_and_gets_its_footer_on_close(tmp_path):
    path = tmp_path / "s.rrd"
    cfg = ViewerConfig(out_path=str(path), recording_id="unit")
    _record(cfg)
    # No footer while streaming: Rerun kept no per-chunk manifest in memory.
    assert not rerun_bindings.check_for_rrd_footer(str(path))
    before = _rows(path)
    assert finish_file(cfg)  # compaction writes the footer
    assert rerun_bindings.check_for_rrd_footer(str(path))
    after = _rows(path)
    assert after == before  # every row kept
    assert after[f"/{ent.est_path('nao1')}"] == 60 // 5 + 1  # segments + the style row
    assert after[f"/{ent.camera('nao2')}"] == 60 // 2 // 2  # every 2nd of the 10 Hz frames
    # (`rerun rrd verify` of the finished file: tests/integration/test_viewer_service.py)


def test_footer_streamed_on_request_and_a_failed_compaction_is_reported(tmp_path):
    streamed = ViewerConfig(
        out_path=str(tmp_path / "f.rrd"), stream_footer=True, optimize_on_close=False
    )
    _record(streamed, ticks=10)
    assert rerun_bindings.check_for_rrd_footer(streamed.out_path)
    assert finish_file(streamed)  # no compaction asked for: the file is left as it is
    # A compaction that cannot finish leaves the streamed file without footer: reported, so
    # the viewer exits non-zero and the supervisor repairs the file.
    failing = ViewerConfig(out_path=str(tmp_path / "g.rrd"), optimize_timeout_s=0.001)
    _record(failing, ticks=10)
    assert not finish_file(failing)
    assert not rerun_bindings.check_for_rrd_footer(failing.out_path)


def test_viewer_process_starts_rerun_with_prompt_purging():
    # mimalloc reads its options when rerun's library loads: the viewer's entry point must set
    # them before anything imports rerun (mimalloc prints its options when verbose).
    env = {k: v for k, v in os.environ.items() if k != allocator.PURGE_DELAY_ENV}
    res = subprocess.run(
        [sys.executable, "-m", "services.viewer", "--help"],
        capture_output=True,
        text=True,
        env={**env, "MIMALLOC_VERBOSE": "1", "RERUN_ANALYTICS": "0"},
        cwd=REPO,
        timeout=60,
    )
    assert res.returncode == 0, res.stderr
    assert "option 'purge_delay': 0" in res.stderr
