"""The viewer's input trace (NAO_VIEWER_TRACE): the pump writes every sample in handling
order, read_trace gives them back and refuses a torn file, and the replay feeds them to the
viewer's handlers into a recording with the same rows a live viewer writes."""

from __future__ import annotations

import io
import threading
import warnings

import pytest
import rerun.chunk as rrc

from services.viewer import entities as ent
from services.viewer.config import ViewerConfig
from services.viewer.pump import OrderedPump
from services.viewer.replay import replay
from services.viewer.trace import TraceError, read_trace, write_sample
from shared import keys
from shared.messages import ClockTick, PoseEstimate, TruthPose
from shared.scenario import DEFAULT_SCENARIO

COV3 = [0.01, 0, 0, 0, 0.01, 0, 0, 0, 0.002]


def test_pump_traces_samples_in_handling_order(tmp_path):
    path = tmp_path / "t.bin"
    done = threading.Event()
    with open(path, "wb") as f:
        pump = OrderedPump(lambda k, e: None, f)
        for i in range(50):
            pump.put(lambda k, p: None, f"home/k{i % 3}", bytes([i]) * i)
        pump.put(lambda k, p: done.set(), "home/end", b"")
        assert done.wait(10)
        pump.close()
    got = list(read_trace(path))
    assert got == [(f"home/k{i % 3}", bytes([i]) * i) for i in range(50)] + [("home/end", b"")]


def test_torn_trace_is_refused(tmp_path):
    buf = io.BytesIO()
    write_sample(buf, "home/a", b"12345")
    path = tmp_path / "torn.bin"
    path.write_bytes(buf.getvalue()[:-2])
    with pytest.raises(TraceError):
        list(read_trace(path))


def test_replay_writes_the_recording_and_measures_it(tmp_path):
    path = tmp_path / "run.bin"
    with open(path, "wb") as f:
        for k in range(40):
            t = 0.05 * k
            write_sample(f, keys.truth_pose("nao1"), TruthPose("nao1", k, t, t, 1, 0, 0).encode())
            pose = PoseEstimate("nao1", k, t, t, 1.0, 0.0, COV3, 0.0)
            write_sample(f, keys.pose("nao1"), pose.encode())
            write_sample(f, keys.clock(), ClockTick(k, t, 0.05).encode())
        write_sample(f, keys.pose("nao1"), b"{}")  # malformed: counted, not fatal
    out = tmp_path / "replay.rrd"
    res = replay(path, ViewerConfig(out_path=str(out), optimize_on_close=False), DEFAULT_SCENARIO)
    assert res["samples"] == 121 and res["bad"] == 1 and res["unrouted"] == 0
    assert res["sim_s"] == pytest.approx(1.95)
    assert res["process_cpu_s"] > 0 and set(res["handler_cpu_s_by_kind"]) >= {"pose", "clock"}
    rows: dict[str, int] = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # streamed without footer, not compacted: "no footer"
        for ch in rrc.RrdReader(out).stream().to_chunks():
            rows[ch.entity_path] = rows.get(ch.entity_path, 0) + ch.num_rows
    # 40 poses: 8 segments of 5 (+ the static style row); shapes of every 2nd pose, of the
    # last one at close, + style
    assert rows[f"/{ent.est_path('nao1')}"] == 8 + 1
    assert rows[f"/{ent.truth_path('nao1')}"] == 8 + 1
    assert rows[f"/{ent.pose('nao1')}"] == 20 + 1 + 1
