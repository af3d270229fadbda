"""The viewer's input trace (NAO_VIEWER_TRACE): the pump writes every sample in handling
order, read_trace gives them back and refuses a torn file, and the replay feeds them to the
viewer's handlers into a recording with the same rows a live viewer writes, also looped as a
longer run (samples moved later each pass) with the process's memory sampled per pass."""

from __future__ import annotations

import io
import json
import threading
import warnings

import numpy as np
import pytest
import rerun.chunk as rrc

from services.viewer import entities as ent
from services.viewer.config import ViewerConfig
from services.viewer.replay import replay
from services.viewer.trace import TraceError, read_trace, shifted, write_sample
from shared import keys
from shared.codec import DecodeError
from shared.messages import Alert, CameraFrame, ClockTick, Hazard, ImuBatch, PoseEstimate, TruthPose
from shared.scenario import DEFAULT_SCENARIO

COV3 = [0.01, 0, 0, 0, 0.01, 0, 0, 0, 0.002]


def test_pump_traces_samples_in_handling_order(tmp_path):
    from services.viewer.channels import ChannelPump

    path = tmp_path / "t.bin"
    done = threading.Event()
    with open(path, "wb") as f:
        pump = ChannelPump(lambda k, e: None, f, batch_period_s=0.01)
        pump.add(_FakeSub("home/k", [bytes([i]) * i for i in range(50)]), lambda k, p: None)
        pump.add(_FakeSub("home/end", [b""]), lambda k, p: done.set())
        pump.start()
        assert done.wait(10)  # the worker's own sweep, not close()'s
        pump.close()
    got = list(read_trace(path))
    assert got == [("home/k", bytes([i]) * i) for i in range(50)] + [("home/end", b"")]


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


def test_shifted_moves_a_sample_later_in_the_run():
    img = np.zeros((4, 6, 3), np.uint8)
    frame = CameraFrame("nao1", 7, 0.35, 0.1, 0.2, 47.6, (0.0, 0.0, 0.5), img)
    got = CameraFrame.decode(shifted(frame.encode(), 100, 5.0))
    assert (got.tick, got.t_s) == (107, pytest.approx(5.35))
    assert got.head_pitch_rad == pytest.approx(0.2)  # the rest as it was (float32 header)
    imu = ImuBatch("nao1", 7, 0.35, [0.34, 0.35], [(0, 0, 0)] * 2, [(0, 0, 9.8)] * 2, 0, 0, 1)
    got = ImuBatch.decode(shifted(imu.encode(), 100, 5.0))
    assert got.tick == 107 and got.sample_t_s == pytest.approx([5.34, 5.35])
    hz = Hazard("h1", "fire", "confirmed", 1, 2, [1, 0, 0, 1], 0.9, 2, ["nao1"], 0.5, 0.9, 3)
    got = Hazard.decode(shifted(hz.encode(), 100, 5.0, 1000))
    assert (got.first_seen_t_s, got.last_seen_t_s, got.revision) == (5.5, 5.9, 1003)
    assert (got.x_m, got.y_m) == (1, 2)
    gone = Alert("nao1", "a1", 1, 7, 0.35, "fire", 1, 2, [1, 0, 0, 1], 0.8, 3, "gone")
    assert Alert.decode(shifted(gone.encode(), 100, 5.0)).missed_since_t_s == -1.0  # not given
    assert json.loads(shifted(b"{}", 1, 1.0)) == {}
    for bad in (b"[1]", b"\xff\x00junk", b"{trunc"):  # malformed samples stay malformed
        assert shifted(bad, 1, 1.0) == bad


def test_replay_loops_the_trace_later_each_time_and_samples_memory(tmp_path):
    path = tmp_path / "run.bin"
    with open(path, "wb") as f:
        for k in range(40):
            t = 0.05 * k
            pose = PoseEstimate("nao1", k, t, t, 1.0, 0.0, COV3, 0.0)
            write_sample(f, keys.pose("nao1"), pose.encode())
            write_sample(f, keys.clock(), ClockTick(k, t, 0.05, final=k == 39).encode())
    out = tmp_path / "loops.rrd"
    cfg = ViewerConfig(out_path=str(out), optimize_on_close=False)
    res = replay(path, cfg, DEFAULT_SCENARIO, loops=3)
    assert res["loops"] == 3 and res["bad"] == 0
    assert res["sim_s"] == pytest.approx(2 * 2.0 + 1.95)
    assert res["counts"]["pose"] == 120
    assert res["counts"]["clock"] == 120 - 2  # the final tick of the first passes left out
    assert [t for t, _ in res["rss_mb_by_sim_s"]] == [2.0, 4.0, 6.0]
    assert all(mb > 0 for _, mb in res["rss_mb_by_sim_s"])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # streamed without footer, not compacted
        chunks = list(rrc.RrdReader(out).stream().to_chunks())
    est = [c.to_record_batch() for c in chunks if c.entity_path == f"/{ent.est_path('nao1')}"]
    ticks = [
        t for b in est if "LineStrips2D:strips" in b.schema.names for t in b["tick"].to_pylist()
    ]
    assert ticks == list(range(4, 120, 5))  # one path over the three passes, segments of 5
    logs = [c.to_record_batch() for c in chunks if c.entity_path == f"/{ent.LOGS}/sim"]
    finished = [row for b in logs for row in b["TextLog:text"].to_pylist()]
    assert finished == [["run finished at tick 119"]]  # one final tick: the last pass's


class _FakeSub:
    """A subscriber with a FifoChannel: try_recv gives the queued samples, then None."""

    def __init__(self, key: str, payloads: list[bytes]):
        self._key = key
        self._items = [self._sample(p) for p in payloads]

    def _sample(self, payload: bytes):
        return type("S", (), {"key_expr": self._key, "payload": _Payload(payload)})

    def push(self, payload: bytes) -> None:
        self._items.append(self._sample(payload))

    def try_recv(self):
        return self._items.pop(0) if self._items else None


class _Payload:
    def __init__(self, data: bytes):
        self._data = data

    def to_bytes(self) -> bytes:
        return self._data


def test_channel_pump_sweeps_channels_in_order_and_drains_on_close():
    from services.viewer.channels import ChannelPump

    got: list[tuple[str, bytes]] = []
    bad: list[str] = []

    def handle(k: str, p: bytes) -> None:
        if p == b"bad":
            raise DecodeError("x", "broken")
        got.append((k, p))

    pump = ChannelPump(lambda k, e: bad.append(k), batch_period_s=0.05)
    pump.add(_FakeSub("home/sensor", [b"s1", b"s2"]), handle)
    pump.add(_FakeSub("home/clock", [b"c1", b"bad"]), handle)
    pump.put(handle, "home/hazards/h1", b"reply")  # a query reply comes in as a callback
    pump.close()  # never started: close alone handles everything waiting
    assert got == [
        ("home/hazards/h1", b"reply"),
        ("home/sensor", b"s1"),
        ("home/sensor", b"s2"),
        ("home/clock", b"c1"),
    ]
    assert bad == ["home/clock"] and pump.handled == 5 and pump.max_backlog == 5


def test_duty_cycle_drops_unread_in_off_windows_but_never_the_clock_or_the_end(monkeypatch):
    from services.viewer import channels
    from services.viewer.channels import ChannelPump, duty_from_env

    got: list[tuple[str, bytes]] = []
    pump = ChannelPump(lambda k, e: None, batch_period_s=0.05, duty_s=2.0)
    sensor, clock = _FakeSub("home/sensor", [b"s1"]), _FakeSub("home/clock", [b"c1"])
    pump.add(sensor, lambda k, p: got.append((k, p)))
    pump.add(clock, lambda k, p: got.append((k, p)), always=True)
    assert not pump.off_window(4.5) and pump.off_window(6.5)  # [4, 6) on, [6, 8) off
    monkeypatch.setattr(channels.time, "monotonic", lambda: 6.5)
    pump.put(lambda k, p: got.append((k, p)), "home/hazards/h1", b"reply")
    assert pump.sweep() == 3
    assert got == [("home/clock", b"c1")] and pump.dropped == 2 and pump.handled == 1
    monkeypatch.setattr(channels.time, "monotonic", lambda: 8.5)  # on again
    sensor.push(b"s2")
    pump.sweep()
    assert got[-1] == ("home/sensor", b"s2")
    monkeypatch.setattr(channels.time, "monotonic", lambda: 10.5)  # off: close handles it all
    sensor.push(b"s3")
    pump.close()
    assert got[-1] == ("home/sensor", b"s3") and pump.dropped == 2
    # off by default; the benchmark's variable is checked
    assert not ChannelPump(lambda k, e: None).off_window(6.5)
    assert duty_from_env({}) == 0.0 and duty_from_env({"NAO_VIEWER_DUTY_S": "3"}) == 3.0
    for bad in ("x", "0.1", "-3"):
        with pytest.raises(ValueError, match="NAO_VIEWER_DUTY_S"):
            duty_from_env({"NAO_VIEWER_DUTY_S": bad})
