"""Malformed input on every key each service subscribes to: no crash, every message counted.

Hypothesis draws (derandomized: the same every run) 1,000 malformed payloads per message
type, a quarter of them near-valid: right schema name and version, fields missing or of the
wrong type or out of range (for binary camera frames: the magic, then a broken header). The
rest are random bytes, broken UTF-8, random JSON and text. Each payload is checked to be
refused by the message's own ``decode`` (a non-``DecodeError`` exception there fails the
test: a crash bug). The real service process gets exactly 1,000 of them on each key; the
test waits for its log line "malformed message #1000 on <key>" (``shared.session.BadInput`` logs every
100th), sends SIGTERM, and checks the exit code and the counts in its stats file.
"""

from __future__ import annotations

import contextlib
import json
import math
import signal
import subprocess
import time
from pathlib import Path

import pytest
import zenoh
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from shared import keys
from shared.codec import DecodeError
from shared.messages import (
    Alert,
    AlertAck,
    CameraFrame,
    ClockTick,
    FeatureMap,
    FrameDetections,
    Hazard,
    ImuBatch,
    LogLine,
    MotionCommand,
    OccupancyGrid,
    OdometryIncrement,
    PoseEstimate,
    SonarReading,
    TeamClaim,
    TeamCoverage,
    TruthObjects,
    TruthPose,
)
from shared.scenario import DEFAULT_SCENARIO, load_scenario
from tests.support.procs import free_port, spawn, stop
from tests.support.router import zenoh_client, zenoh_router

pytestmark = pytest.mark.integration
slow = pytest.mark.slow  # 1,000 payloads per key through a real process: tens of seconds

N_PER_KEY = 1000  # a multiple of 100: BadInput logs the 100th, 200th, ... of each key
NEAR_VALID_PER_KEY = N_PER_KEY // 4
RID = "nao1"

_ANY = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=8),
    lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=6), c, max_size=4),
    max_leaves=6,
)
_WRONG = st.one_of(
    st.none(),
    st.text(max_size=6),
    st.just([]),
    st.just({}),
    st.just(-1),
    st.just(10**30),
    st.just(1e308),
    st.just("NaN"),
    st.lists(st.integers(), max_size=3),
    st.booleans(),
)


def _fields(cls) -> list[str]:
    return [n for n in cls.__struct_fields__ if n != "v"]


def _near_valid(cls) -> st.SearchStrategy[bytes]:
    """Right schema and version, every field present but some missing or wrong."""
    head = {"schema": st.just(cls.SCHEMA), "v": st.just(cls.VERSION)}
    return st.fixed_dictionaries(head, optional={n: _WRONG | _ANY for n in _fields(cls)}).map(
        lambda o: json.dumps(o).encode()
    )


def _camera_like() -> st.SearchStrategy[bytes]:
    """The frame magic followed by a broken header or body."""
    return st.binary(max_size=200).map(lambda b: b"NHCF" + b)


def malformed(cls) -> st.SearchStrategy[bytes]:
    """Any malformed payload: random bytes, broken UTF-8, random JSON, random text."""
    parts = [
        st.binary(max_size=256),
        st.binary(max_size=32).map(lambda b: b"\xff\xfe" + b),
        _ANY.map(lambda o: json.dumps(o).encode()),
        st.text(max_size=40).map(str.encode),
        st.binary(min_size=60, max_size=200),  # header-sized garbage for the binary frames
    ]
    return st.one_of(*parts).filter(lambda p: refused(cls, p))


def near_valid(cls) -> st.SearchStrategy[bytes]:
    """Payloads that reach the field checks (a frame-like header for binary frames)."""
    strategy = _near_valid(cls) if cls is not CameraFrame else _camera_like()
    return strategy.filter(lambda p: refused(cls, p))


def refused(cls, payload: bytes) -> bool:
    try:
        cls.decode(payload)
    except DecodeError:
        return True
    return False  # decodes: not malformed (other exceptions propagate: a crash bug)


_POOL: dict[type, list[bytes]] = {}


def _draw(strategy: st.SearchStrategy[bytes], n: int, seen: dict[bytes, None]) -> None:
    """Add up to ``n`` new distinct payloads from ``strategy`` to ``seen`` (deterministic)."""
    goal = len(seen) + n

    # Ten payloads per example: the engine's per-example cost dominates otherwise.
    @settings(
        max_examples=max(1, n // 3),
        derandomize=True,  # the same payloads every run: a CI result can be reproduced
        database=None,
        deadline=None,
        phases=[Phase.generate],
        suppress_health_check=list(HealthCheck),
    )
    @given(st.lists(strategy, min_size=10, max_size=10, unique=True))
    def draw(batch: list[bytes]) -> None:
        for p in batch:
            if len(seen) < goal:
                seen.setdefault(p, None)

    draw()


def payloads(cls) -> list[bytes]:
    """N_PER_KEY distinct malformed payloads for ``cls`` (drawn once per session).

    A quarter are near-valid so that every field check is exercised, not only the parser.
    """
    if cls not in _POOL:
        seen: dict[bytes, None] = {}
        _draw(near_valid(cls), NEAR_VALID_PER_KEY, seen)
        _draw(malformed(cls), N_PER_KEY - len(seen), seen)
        assert len(seen) >= N_PER_KEY, f"only {len(seen)} distinct payloads for {cls.__name__}"
        _POOL[cls] = list(seen)[:N_PER_KEY]
    return _POOL[cls]


def _is_near_valid(cls, payload: bytes) -> bool:
    if cls is CameraFrame:
        return payload.startswith(b"NHCF")
    try:
        obj = json.loads(payload)
    except ValueError:
        return False
    return isinstance(obj, dict) and obj.get("schema") == cls.SCHEMA and obj.get("v") == cls.VERSION


def test_generated_payloads_are_all_refused_and_varied():
    for cls in (Alert, MotionCommand, CameraFrame, ClockTick):
        ps = payloads(cls)
        assert len(ps) == N_PER_KEY and all(refused(cls, p) for p in ps)
        near = [p for p in ps if _is_near_valid(cls, p)]
        assert len(near) >= NEAR_VALID_PER_KEY, f"{cls.__name__}: too few near-valid payloads"


def _send_all(session: zenoh.Session, plan: list[tuple[str, type]]) -> None:
    for key, cls in plan:
        pub = session.declare_publisher(
            key,
            reliability=zenoh.Reliability.RELIABLE,
            congestion_control=zenoh.CongestionControl.BLOCK,
        )
        for p in payloads(cls):
            pub.put(p)
        pub.undeclare()


def _wait_log(log: Path, lines: list[str], proc, timeout_s: float = 120.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        text = log.read_text(errors="replace")
        if all(ln in text for ln in lines):
            return
        assert proc.poll() is None, f"service died:\n{text[-3000:]}"
        with contextlib.suppress(subprocess.TimeoutExpired):  # still running, as it should
            proc.wait(0.2)
    missing = [ln for ln in lines if ln not in log.read_text(errors="replace")]
    pytest.fail(f"not all malformed messages were counted: missing {missing}")


def _wait_ready(session: zenoh.Session, alive_key: str, proc, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if any(r.ok is not None for r in session.liveliness().get(alive_key, timeout=1.0)):
            return
        assert proc.poll() is None, "service exited before it was ready"
    pytest.fail(f"{alive_key} never appeared")


def _run_service(
    tmp_path: Path, args: list[str], alive_key: str, plan: list[tuple[str, type]]
) -> tuple[int, str]:
    for _, cls in plan:
        payloads(cls)  # draw before the service starts: its wait is then only on Zenoh
    port = free_port()
    log = tmp_path / "service.log"
    with zenoh_router(port), zenoh_client(port) as s:
        proc = spawn([*args, "--connect", f"tcp/127.0.0.1:{port}"], log)
        try:
            _wait_ready(s, alive_key, proc)
            # A subscription may reach the router just after the token: settle with one
            # round per key, then the real counted batch.
            _send_all(s, plan)
            expected = [f"malformed message #{N_PER_KEY} on {key}" for key, _ in plan]
            _wait_log(log, expected, proc)
        finally:
            code = stop(proc, signal.SIGTERM)
    return code, log.read_text(errors="replace")


@slow
def test_registry_counts_every_malformed_alert(tmp_path):
    plan = [(keys.alert(RID), Alert), (keys.alert("nao2"), Alert)]
    # The per-robot quota is checked before decoding (a flood costs no decode); lift it so
    # that every malformed alert reaches the decoder and is counted there.
    cfg = tmp_path / "registry.toml"
    cfg.write_text("[registry]\nalert_rate_per_s = 1000000.0\nalert_burst = 1000000\n")
    code, log = _run_service(
        tmp_path,
        ["services.hazard_registry", "--out-dir", str(tmp_path), "--config", str(cfg)],
        keys.service_alive("hazard_registry"),
        plan,
    )
    assert code == 0, log[-3000:]
    stats = json.loads((tmp_path / "registry_stats.json").read_text())
    assert stats["rejected"] >= 2 * N_PER_KEY and stats["alerts"] == 0, stats
    assert json.loads((tmp_path / "hazards.json").read_text()) == []


@slow
def test_team_map_counts_malformed_grids_and_poses(tmp_path):
    plan = [(keys.grid(RID), OccupancyGrid), (keys.pose(RID), PoseEstimate)]
    code, log = _run_service(
        tmp_path,
        ["services.team_map", "--out-dir", str(tmp_path)],
        keys.service_alive("team_map"),
        plan,
    )
    assert code == 0, log[-3000:]
    stats = json.loads((tmp_path / "team_map" / "team_map_stats.json").read_text())
    assert stats["rejected"] >= 2 * N_PER_KEY and stats["merges"] == 0, stats
    assert "Traceback" not in log, log[-3000:]


@slow
def test_sim_counts_every_malformed_command(tmp_path):
    plan = [(keys.cmd(RID), MotionCommand)]
    code, log = _run_service(
        tmp_path,
        [
            "services.sim",
            "--robots",
            "1",
            "--duration",
            "0",
            "--realtime",
            "--no-wait",
            "--resolution",
            "32x24",
            "--out-dir",
            str(tmp_path),
        ],
        keys.service_alive("sim"),
        plan,
    )
    assert code == 0, log[-3000:]
    stats = json.loads((tmp_path / "sim_stats.json").read_text())
    assert stats["bad_commands"] >= N_PER_KEY, stats


@slow
def test_agent_counts_malformed_input_on_each_of_its_keys(tmp_path):
    plan_toml = tmp_path / "plan.toml"
    plan_toml.write_text(load_scenario(DEFAULT_SCENARIO).plan(RID).to_toml())
    plan = [
        (keys.sensor(RID, "imu"), ImuBatch),
        (keys.sensor(RID, "sonar"), SonarReading),
        (keys.sensor(RID, "odometry"), OdometryIncrement),
        (keys.sensor(RID, "camera"), CameraFrame),
        (keys.clock(), ClockTick),
        (keys.hazard("fuzz"), Hazard),
        (keys.hazard_ack(RID), AlertAck),
        (keys.pose("nao2"), PoseEstimate),  # a teammate's pose
        (keys.team_claim("nao2"), TeamClaim),  # a teammate's claim
        (keys.team_coverage("nao2"), TeamCoverage),  # a teammate's coverage summary
    ]
    code, log = _run_service(
        tmp_path,
        [
            "services.robot_agent",
            "--robot-id",
            RID,
            "--plan",
            str(plan_toml),
            "--out-dir",
            str(tmp_path),
        ],
        keys.alive(RID),
        plan,
    )
    assert code == 0, log[-3000:]
    stats = json.loads((tmp_path / f"agent_{RID}_stats.json").read_text())
    for key, _ in plan:
        assert stats["bad_input"].get(key, 0) >= N_PER_KEY, (key, stats["bad_input"])
    assert "Traceback" not in log, log[-3000:]


@slow
def test_viewer_counts_malformed_input_on_each_of_its_keys(tmp_path):
    plan = [
        (keys.pose(RID), PoseEstimate),
        (keys.feature_map(RID), FeatureMap),
        (keys.detections(RID), FrameDetections),
        (keys.grid(RID), OccupancyGrid),
        (keys.log(RID), LogLine),
        (keys.service_log("sim"), LogLine),
        (keys.alert(RID), Alert),
        (keys.hazard("fuzz"), Hazard),
        (keys.truth_pose(RID), TruthPose),
        (keys.truth_objects(), TruthObjects),
        (keys.clock(), ClockTick),
        (keys.sensor(RID, "imu"), ImuBatch),
        (keys.sensor(RID, "camera"), CameraFrame),
    ]
    # The high-rate streams come through ring channels that drop the oldest samples when
    # the viewer falls behind (a burst of 1000 on one key does that); make the rings deeper
    # than the burst so that every malformed sample reaches the decoder and is counted
    # there. The ring itself (newest kept, drops counted): tests/unit/test_bounds.py.
    cfg = tmp_path / "viewer.toml"
    cfg.write_text(f"[viewer]\nstream_channel_capacity = {2 * N_PER_KEY}\n")
    code, log = _run_service(
        tmp_path,
        ["services.viewer", "--out", str(tmp_path / "rec.rrd"), "--config", str(cfg)],
        keys.service_alive("viewer"),
        plan,
    )
    assert code == 0, log[-3000:]
    total = len(plan) * N_PER_KEY
    counted = [
        int(line.rsplit("bad input", 1)[1].split(";")[0])
        for line in log.splitlines()
        if "viewer: stopped" in line and "bad input" in line
    ]
    assert counted and counted[-1] >= total, log[-2000:]
    assert math.isfinite(total)
