"""The viewer as a real subprocess over Zenoh on loopback: it records what is published,
writes a valid .rrd on SIGTERM (footer, blueprint views, entities, row counts, detection boxes
on the logged camera frames only, Laplacian edge images), a SIGKILLed recording is made
whole again by ``repair_rrd``, and ``--live`` serves the same stream on 127.0.0.1 only to a
Rerun client (the ``rerun`` CLI connecting to it and saving what it receives)."""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
import rerun.chunk as rrc
import zenoh

from services.viewer import entities as ent
from services.viewer import live, repair_rrd
from services.viewer.__main__ import ZENOH_THREADS
from services.viewer.config import ViewerConfig
from services.viewer.segments import finish_segments
from shared import keys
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
    PoseEstimate,
    SonarReading,
    TruthPose,
)
from shared.net import free_port

pytestmark = pytest.mark.integration
REPO = Path(__file__).resolve().parents[2]
ROBOTS = ("nao1", "nao2")
TICKS = 40  # 2 s of sim time at 20 Hz
DT = 0.05
COV3 = [0.01, 0, 0, 0, 0.01, 0, 0, 0, 0.002]


@pytest.fixture
def router(router_endpoint):
    return router_endpoint


@pytest.fixture
def client(router_client):
    return router_client


class Viewer:
    """The viewer subprocess in its own process group, with events for 'ready' and 'done'."""

    def __init__(
        self, session: zenoh.Session, endpoint: str, out: Path, extra: tuple[str, ...] = ()
    ):
        self.ready, self.done = threading.Event(), threading.Event()
        self.done_text = ""
        self._live = session.liveliness().declare_subscriber(
            keys.service_alive("viewer"), lambda s: self.ready.set(), history=True
        )
        self._log = session.declare_subscriber(keys.service_log("viewer"), self._on_log)
        env = {**os.environ, "PYTHONPATH": str(REPO), "RERUN_ANALYTICS": "0"}
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "services.viewer",
                "--out",
                str(out),
                "--connect",
                endpoint,
                *extra,
            ],
            cwd=REPO,
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )

    def _on_log(self, sample: zenoh.Sample) -> None:
        line = LogLine.decode(sample.payload.to_bytes())
        if "run finished" in line.text:
            self.done_text = line.text
            self.done.set()

    def signal(self, sig: int) -> None:
        os.killpg(self.proc.pid, sig)

    def wait_exit(self, timeout_s: float = 30.0) -> tuple[int, str]:
        out, _ = self.proc.communicate(timeout=timeout_s)
        return self.proc.returncode, out.decode(errors="replace")

    def cleanup(self) -> None:
        self._live.undeclare()
        self._log.undeclare()
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(timeout=10)


def _publish_run(s: zenoh.Session, ticks: int = TICKS) -> dict[str, int]:
    """Two robots driving circles: poses, truth, IMU, sonar, camera every 2nd tick, one map,
    one alert, one hazard, console lines and one malformed pose; then the final clock."""
    img = np.zeros((240, 320, 3), np.uint8)
    img[:, :, 2] = np.linspace(0, 255, 320, dtype=np.uint8)[None, :]
    pubs: dict[str, zenoh.Publisher] = {}

    def put(key: str, payload: bytes) -> None:
        if key not in pubs:
            # BLOCK as the services' reliable publishers: DROP would lose camera bursts
            pubs[key] = s.declare_publisher(
                key,
                congestion_control=zenoh.CongestionControl.BLOCK,
                reliability=zenoh.Reliability.RELIABLE,
            )
        pubs[key].put(payload)

    frames = 0
    for k in range(ticks):
        t = k * DT
        for i, rid in enumerate(ROBOTS):
            a = 0.2 * t + i
            x, y = 2 + 4 * i + math.cos(a), 2.5 + math.sin(a)
            put(keys.truth_pose(rid), TruthPose(rid, k, t, x, y, 0.3, a + 1.57).encode())
            put(
                keys.sensor(rid, "imu"),
                ImuBatch(rid, k, t, [t], [(0, 0, 0.2)], [(0, 0, 9.8)], 0.01, -0.02, a).encode(),
            )
            if k % 2 == 0:
                put(
                    keys.sensor(rid, "sonar"),
                    SonarReading(rid, k, t, 1.2, None if k % 4 else 0.8).encode(),
                )
                put(
                    keys.sensor(rid, "camera"),
                    CameraFrame(rid, k, t, 0.0, -0.3, 47.6, (0.05, 0.0, 0.5), img).encode(),
                )
                frames += 1
                # nao1 sees a fire on the frames k % 8 == 0 (logged: every 2nd frame = k % 4
                # == 0) and on unlogged ones (k % 4 == 2, dropped); nao2 never sees anything
                seen = rid == "nao1" and (k % 8 == 0 or k % 4 == 2)
                boxes = [DetectionBox("fire", 10.0 + k, 20.0, 30.0, 40.0, 0.9)] if seen else []
                put(keys.detections(rid), FrameDetections(rid, k, t, boxes).encode())
            put(
                keys.pose(rid),
                PoseEstimate(rid, k, t, x + 0.05, y, a + 1.57, COV3, 0.01 * k).encode(),
            )
        put(keys.clock(), ClockTick(k, t, DT, robots=list(ROBOTS)).encode())
    t = ticks * DT
    put(
        keys.feature_map("nao1"),
        FeatureMap("nao1", ticks, t, [MapPoint(1, 1.0, 1.0), MapPoint(2, 3.0, 4.0)]).encode(),
    )
    put(
        keys.alert("nao1"),
        Alert("nao1", "nao1-1", 0, ticks, t, "fire", 4.0, 1.0, [0.01, 0, 0, 0.01], 0.9, 3).encode(),
    )
    put(
        keys.hazard("h1"),
        Hazard(
            "h1", "fire", "confirmed", 4.0, 1.0, [0.01, 0, 0, 0.01], 0.9, 3, ["nao1"], 1.0, t
        ).encode(),
    )
    put(keys.log("nao1"), LogLine("nao1", ticks, t, "WARNING", "Fire detected").encode())
    put(keys.service_log("sim"), LogLine("sim", ticks, t, "INFO", "sim: step").encode())
    put(keys.pose("nao2"), b'{"schema":"nao-home/pose","v":1}')  # malformed: counted
    put(keys.clock(), ClockTick(ticks, t, DT, robots=list(ROBOTS), final=True).encode())
    return {"frames": frames}


def _rows(path: Path) -> dict[str, int]:
    rows: dict[str, int] = {}
    for ch in rrc.RrdReader(path).stream().to_chunks():
        rows[ch.entity_path] = rows.get(ch.entity_path, 0) + ch.num_rows
    return rows


def _column(path: Path, entity: str, column: str) -> list:
    out = []
    for ch in rrc.RrdReader(path).stream().to_chunks():
        if ch.entity_path == entity:
            batch = ch.to_record_batch()
            if column in batch.schema.names:
                out += batch.column(column).to_pylist()
    return out


def _view_names(path: Path) -> set[str]:
    reader = rrc.RrdReader(path)
    names = set()
    for store in reader.blueprints():
        for ch in reader.stream(store=store).to_chunks():
            batch = ch.to_record_batch()
            if "ViewBlueprint:display_name" in batch.schema.names:
                for row in batch.column("ViewBlueprint:display_name").to_pylist():
                    names.update(row if isinstance(row, list) else [row])
    return names


def test_viewer_records_and_closes_cleanly_on_sigterm(router, client, tmp_path):
    out = tmp_path / "run.rrd"
    v = Viewer(client, router, out)
    try:
        assert v.ready.wait(30), "viewer never announced its liveliness"
        # it yields the cores to the lockstep: every thread niced by its config, Zenoh's
        # receive threads included (nice_zenoh_threads); done before it announces itself
        lowered, kept = _niceness(v.proc.pid)
        want = min(19, os.getpriority(os.PRIO_PROCESS, 0) + ViewerConfig().nice)
        assert set(lowered.values()) == {want} and len(lowered) >= 3, lowered
        assert any(n.startswith(ZENOH_THREADS) for n in lowered), lowered
        assert not kept, kept
        sent = _publish_run(client)
        assert v.done.wait(20), "viewer never saw the final tick"
        assert "bad input 1" in v.done_text
        assert "detections=" in v.done_text and "edges=" in v.done_text
        v.signal(signal.SIGTERM)
        rc, output = v.wait_exit()
    finally:
        v.cleanup()
    assert rc == 0, output
    verify = subprocess.run(
        [sys.executable, "-m", "rerun", "rrd", "verify", str(out)],
        capture_output=True,
        text=True,
        env={**os.environ, "RERUN_ANALYTICS": "0"},
    )
    assert verify.returncode == 0, verify.stderr

    rows = _rows(out)
    frames_per_robot = sent["frames"] // len(ROBOTS)  # 20: one every 2nd tick
    for rid in ROBOTS:
        # every 2nd frame logged (camera_every_n=2), edges of every 2nd logged frame
        assert rows[f"/{ent.camera(rid)}"] == frames_per_robot // 2
        assert rows[f"/{ent.edges(rid)}"] == frames_per_robot // 4
        # 40 poses in segments of 5, plus one static style row each
        assert rows[f"/{ent.est_path(rid)}"] == TICKS // 5 + 1
        assert rows[f"/{ent.truth_path(rid)}"] == TICKS // 5 + 1
        # every 2nd pose drawn (pose_every_n=2), the last one at close, + the style row
        assert rows[f"/{ent.pose(rid)}"] == TICKS // 2 + 1 + 1
        for axis in ("roll", "pitch", "yaw"):
            assert rows[f"/{ent.imu(rid, axis)}"] == TICKS + 1  # + static series style
        assert rows[f"/{ent.sonar(rid, 'left')}"] == TICKS // 2 + 1
        assert rows[f"/{ent.sonar(rid, 'right')}"] == TICKS // 4 + 1  # no-echo gaps dropped
    # nao1: boxes on 5 logged frames, each followed by a logged empty frame that clears them,
    # + the style row
    assert rows[f"/{ent.detections('nao1')}"] == 10 + 1
    assert f"/{ent.detections('nao2')}" not in rows  # nothing seen: no rows at all
    det = f"/{ent.detections('nao1')}"
    labels = _column(out, det, "Boxes2D:labels")
    assert [row for row in labels if row] == [["fire 0.90"]] * 5
    half = [row[0] for row in _column(out, det, "Boxes2D:half_sizes") if row]
    assert half == [[15.0, 20.0]] * 5  # 30 x 40 px boxes
    centres = [row[0][0] for row in _column(out, det, "Boxes2D:centers") if row]
    assert centres == [10.0 + k + 15.0 for k in range(0, TICKS, 8)]  # only k % 8 == 0
    edge_types = _column(out, f"/{ent.edges('nao1')}", "EncodedImage:media_type")
    assert edge_types == [["image/png"]] * (frames_per_robot // 4)
    assert rows[f"/{ent.features('nao1')}"] >= 1
    assert rows[f"/{ent.alerts('nao1')}"] == 1
    assert rows[f"/{ent.HAZARDS}"] == 1
    assert rows[f"/{ent.HOME}/walls"] == 1
    assert rows[f"/{ent.robot_log('nao1')}"] == 1
    assert rows[f"/{ent.service_log('sim')}"] == 1

    names = _view_names(out)
    assert {
        "Merged map",
        "SLAM nao1",
        "SLAM nao2",
        "Camera nao1",
        "Camera nao2",
        "Edges nao1",
        "Edges nao2",
        "IMU nao1",
        "IMU nao2",
        "Sonar nao1",
        "Sonar nao2",
        "Console",
    } <= names


def _niceness(pid: int) -> tuple[dict[str, int], dict[str, int]]:
    """The process's threads that run niced and those that do not: name -> niceness."""
    lowered, kept = {}, {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            stat = (task / "stat").read_text()
        except OSError:
            continue  # ended meanwhile
        name = stat[stat.index("(") + 1 : stat.rindex(")")]
        nice = int(stat[stat.rindex(")") + 2 :].split()[16])
        (lowered if nice > os.getpriority(os.PRIO_PROCESS, 0) else kept)[f"{name}/{task.name}"] = (
            nice
        )
    return lowered, kept


def _readable_camera(path: Path) -> bool:
    """The file already holds the home's walls and camera frames (they reach it on their own
    schedules: columns at once, logged rows when Rerun's batcher flushes)."""
    if not path.exists():
        return False
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "no footer": expected while it is being written
        try:
            rows = _rows(path)
        except Exception:  # noqa: BLE001 - a half-written first message is not readable yet
            return False
    return rows.get(f"/{ent.camera('nao1')}", 0) >= 1 and f"/{ent.HOME}/walls" in rows


def test_killed_recording_is_repaired(router, client, tmp_path):
    out = tmp_path / "killed.rrd"
    v = Viewer(client, router, out)
    try:
        assert v.ready.wait(30), "viewer never announced its liveliness"
        # 60 ticks: 15 logged frames a robot, so ten of them leave the viewer's column
        # buffer (ten rows a call) before the kill; what is still buffered dies with it.
        _publish_run(client, ticks=60)
        assert v.done.wait(20), "viewer never saw the final tick"
        # The file sink writes in the background: poll (with a deadline) until the torn file
        # already holds camera frames, then kill without any chance to write the footer.
        deadline = time.monotonic() + 15
        while not _readable_camera(out) and time.monotonic() < deadline:
            v.done.wait(0.1)
        v.signal(signal.SIGKILL)
        v.proc.wait(timeout=10)
    finally:
        v.cleanup()
    assert _readable_camera(out), "no camera frame reached the file before the kill"
    repaired = repair_rrd(out)
    assert repaired == out and (tmp_path / "killed.rrd.damaged").exists()
    rows = _rows(out)
    assert rows.get(f"/{ent.HOME}/walls") == 1
    assert rows.get(f"/{ent.camera('nao1')}", 0) >= 1
    verify = subprocess.run(
        [sys.executable, "-m", "rerun", "rrd", "verify", str(out)], capture_output=True, text=True
    )
    assert verify.returncode == 0, verify.stderr


def _connected_to(port: int) -> bool:
    """An ESTABLISHED TCP connection whose local end is ``port`` (the server's side)."""
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        f = line.split()
        if f[3] == "01" and int(f[1].rsplit(":", 1)[1], 16) == port:
            return True
    return False


def test_live_stream_on_loopback_reaches_a_connected_rerun_client(router, client, tmp_path):
    out, got = tmp_path / "live.rrd", tmp_path / "received.rrd"
    port = free_port()
    v = Viewer(client, router, out, ("--live", "--live-port", str(port)))
    reader = None
    try:
        assert v.ready.wait(30), "viewer never announced its liveliness"
        url = f"rerun+http://127.0.0.1:{port}/proxy"
        # written before the liveliness token: the supervisor prints it once the viewer is up
        assert live.url_file(out).read_text().strip() == url
        # the gRPC server listens on 127.0.0.1 only (no 0.0.0.0 or IPv6 socket on the port)
        assert live.listening_addresses(port) == [live.LOOPBACK_HEX]
        # a Rerun client (what `rerun --connect` does, minus the window): it saves what it
        # receives and quits when the stream ends; its own server on loopback as well
        env = {**os.environ, "RERUN_ANALYTICS": "0"}
        reader = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "rerun",
                url,
                "--save",
                str(got),
                "--bind",
                "127.0.0.1",
                "--port",
                str(free_port()),
            ],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            env=env,
            start_new_session=True,
        )
        deadline = time.monotonic() + 30
        while not _connected_to(port):  # publish once it is there: it sees the run live
            assert reader.poll() is None and time.monotonic() < deadline, "no client connected"
            v.done.wait(0.05)
        _publish_run(client)
        assert v.done.wait(20), "viewer never saw the final tick"
        v.signal(signal.SIGTERM)
        rc, output = v.wait_exit()
        assert rc == 0, output
        # the viewer closing ends the stream: the client stops by itself
        reader_out, _ = reader.communicate(timeout=30)
        assert reader.returncode == 0, reader_out.decode(errors="replace")
    finally:
        v.cleanup()
        if reader is not None and reader.poll() is None:
            os.killpg(reader.pid, signal.SIGKILL)
            reader.wait(timeout=10)
    assert not live.url_file(out).exists(), "a stale live URL was left behind"
    on_file, streamed = _rows(out), _rows(got)
    # the file is recorded as without --live, and the client received every row of it
    assert streamed == on_file
    assert streamed[f"/{ent.camera('nao1')}"] == 10 and streamed[f"/{ent.HAZARDS}"] == 1
    assert {"Merged map", "SLAM nao1", "Camera nao2", "Console"} <= _view_names(got)


def test_listening_addresses_tells_loopback_from_all_interfaces():
    with socket.socket() as wide, socket.socket() as lo:
        wide.bind(("0.0.0.0", 0))
        lo.bind(("127.0.0.1", 0))
        wide.listen()
        lo.listen()
        assert live.listening_addresses(wide.getsockname()[1]) == ["00000000"]
        assert live.listening_addresses(lo.getsockname()[1]) == [live.LOOPBACK_HEX]
    assert live.how_to_open("rerun+http://127.0.0.1:5/proxy").count("127.0.0.1:5/proxy") == 3


def test_recording_stops_whole_when_its_disk_fills_and_the_viewer_goes_on(router, client, tmp_path):
    """The recording on a 16 MB tmpfs; the test fills it to below min_free_mb: the viewer
    closes the file while it is whole, says so on its console, drops what comes after, and
    stops cleanly (exit 0) with a readable file. Needs root to mount (CI runs as root)."""
    disk = tmp_path / "disk"
    disk.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=16m", "tmpfs", str(disk)])
    if r.returncode != 0:
        pytest.skip("cannot mount a tmpfs here (needs root)")
    cfg = tmp_path / "viewer.toml"
    cfg.write_text("[viewer]\nmin_free_mb = 6.0\ndisk_check_s = 0.1\n")
    stopped = threading.Event()
    sub = client.declare_subscriber(
        keys.service_log("viewer"),
        lambda s: (
            stopped.set()
            if "stopped recording" in LogLine.decode(s.payload.to_bytes()).text
            else None
        ),
    )
    out = disk / "run.rrd"
    v = Viewer(client, router, out, ("--config", str(cfg)))
    try:
        assert v.ready.wait(30), "viewer never announced its liveliness"
        # Leave 4 MB: below min_free_mb.
        with open(disk / "filler", "wb") as f:
            f.truncate(0)
        free = os.statvfs(disk).f_bavail * os.statvfs(disk).f_frsize
        with open(disk / "filler", "wb") as f:
            f.write(b"\1" * (free - (4 << 20)))
        assert stopped.wait(20), "the viewer never said it stopped recording"
        size = out.stat().st_size
        _publish_run(client, ticks=20)  # the run goes on: the viewer drops it
        assert v.proc.poll() is None
        v.signal(signal.SIGTERM)
        code, text = v.wait_exit(120)  # a loaded machine
        rows = _rows(out)
        assert out.stat().st_size == size  # nothing written after the stop
    finally:
        sub.undeclare()
        v.cleanup()
        subprocess.run(["umount", "-l", str(disk)], check=False)
    assert code == 0, text
    assert "stopped recording" in text and "kept as streamed" in text
    # The file is readable and holds what came before the stop (the home), nothing after.
    assert rows.get(f"/{ent.HOME}/walls") == 1
    assert rows.get(f"/{ent.camera('nao1')}", 0) == 0


def test_viewer_cuts_its_recording_into_whole_segments(router, client, tmp_path):
    """``--segment-s 10`` over 24 sim-seconds: two finished segments and the current file,
    each passing ``rerun rrd verify`` with the home in it, one recording id, every pose drawn."""
    out = tmp_path / "recording.rrd"
    v = Viewer(client, router, out, ("--segment-s", "10"))
    xs = [round(0.1 * k, 3) for k in range(49)]
    try:
        assert v.ready.wait(30), "viewer never announced its liveliness"
        pub = client.declare_publisher(
            keys.pose("nao1"), congestion_control=zenoh.CongestionControl.BLOCK
        )
        clock = client.declare_publisher(
            keys.clock(), congestion_control=zenoh.CongestionControl.BLOCK
        )
        for k, x in enumerate(xs):
            t = 0.5 * k
            pub.put(PoseEstimate("nao1", k, t, x, 1.0, 0.0, COV3).encode())
            clock.put(ClockTick(k, t, 0.5, robots=["nao1"]).encode())
        clock.put(ClockTick(len(xs), 0.5 * len(xs), 0.5, robots=["nao1"], final=True).encode())
        assert v.done.wait(30), "viewer never saw the final tick"
        v.signal(signal.SIGTERM)
        rc, output = v.wait_exit(60)
    finally:
        v.cleanup()
    assert rc == 0, output
    # a compaction the stop ended is finished after the run, as the supervisor does
    assert finish_segments(out, 1.0) == []
    files = [tmp_path / f"recording.seg-{i:04d}.rrd" for i in (0, 1)] + [out]
    ids, drawn = set(), set()
    for f in files:
        verify = subprocess.run(
            [sys.executable, "-m", "rerun", "rrd", "verify", str(f)],
            capture_output=True,
            text=True,
            env={**os.environ, "RERUN_ANALYTICS": "0"},
        )
        assert verify.returncode == 0, (f.name, verify.stderr)
        assert _rows(f)[f"/{ent.HOME}/walls"] == 1, f.name
        ids |= {r.recording_id for r in rrc.RrdReader(f).recordings()}
        for row in _column(f, f"/{ent.est_path('nao1')}", "LineStrips2D:strips"):
            drawn |= {round(p[0], 3) for strip in row for p in strip}
    assert len(ids) == 1
    assert drawn == set(xs)
