"""The registry as a real subprocess over Zenoh on loopback: fusion across robots, filtered
queries, malformed input, and durability across SIGKILL with agent-side resends."""

from __future__ import annotations

import json
import threading
import time

import pytest

from shared import keys
from shared.messages import Alert, AlertAck, Hazard
from shared.outbox import AlertOutbox
from tests.support.registry_harness import RegistryProcess, free_port, open_client, open_router

pytestmark = pytest.mark.integration


class Watch:
    """Latest published hazard per id, with a condition to wait on."""

    def __init__(self, session):
        self.hazards: dict[str, Hazard] = {}
        self.cond = threading.Condition()
        self.sub = session.declare_subscriber(keys.hazards_all(), self._on)

    def _on(self, sample) -> None:
        h = Hazard.decode(sample.payload.to_bytes())
        with self.cond:
            self.hazards[h.hazard_id] = h
            self.cond.notify_all()

    def wait_for(self, pred, timeout_s: float = 10.0) -> dict[str, Hazard]:
        with self.cond:
            assert self.cond.wait_for(lambda: pred(self.hazards), timeout_s), self.hazards
            return dict(self.hazards)


class FakeRobot:
    """An agent's alert side: publish, keep in an AlertOutbox, resend until acknowledged."""

    def __init__(self, session, robot_id: str):
        self.session, self.robot_id = session, robot_id
        self.outbox = AlertOutbox(robot_id, first_backoff_s=0.1, max_backoff_s=0.4)
        self.acked: set[tuple[str, int]] = set()
        self.cond = threading.Condition()
        self.sub = session.declare_subscriber(keys.hazard_ack(robot_id), self._on_ack)

    def _on_ack(self, sample) -> None:
        ack = AlertAck.decode(sample.payload.to_bytes())
        with self.cond:
            self.outbox.ack(ack)
            self.acked.update(ack.acked)
            self.cond.notify_all()

    def send(self, alert: Alert) -> None:
        with self.cond:
            self.outbox.add(alert, sent_at_s=time.monotonic())
        self.session.put(keys.alert(self.robot_id), alert.encode())

    def drain(self, timeout_s: float = 15.0) -> None:
        """Resend due alerts until every one is acknowledged."""
        deadline = time.monotonic() + timeout_s
        with self.cond:
            while len(self.outbox):
                now = time.monotonic()
                assert now < deadline, f"{self.robot_id}: unacked {self.outbox.pending()}"
                for a in self.outbox.due(now):
                    self.session.put(keys.alert(self.robot_id), a.encode())
                self.cond.wait(max(0.0, self.outbox.next_due_s() - time.monotonic()))


def make_alert(robot, n, seq, x, y, kind="fire", obs=1, var=0.01, t=1.0):
    return Alert(robot, f"{robot}-{n}", seq, int(t * 20), t, kind, x, y, [var, 0, 0, var], 0.8, obs)


def query(session, selector: str) -> list[tuple[str, Hazard]]:
    out = []
    for r in session.get(selector, timeout=5.0):
        assert r.ok is not None, r.err.payload.to_string()
        out.append((str(r.ok.key_expr), Hazard.decode(r.ok.payload.to_bytes())))
    return out


@pytest.fixture
def net():
    port = free_port()
    router = open_router(port)
    client = open_client(port)
    try:
        yield port, client
    finally:
        client.close()
        router.close()


@pytest.fixture
def registry(net, tmp_path):
    port, client = net
    reg = RegistryProcess(port, tmp_path / "reg")
    reg.start(client)
    try:
        yield reg
    finally:
        reg.stop()


def test_two_robots_one_object_one_hazard_and_filtered_queries(net, registry):
    _, s = net
    watch = Watch(s)
    r1, r2 = FakeRobot(s, "r1"), FakeRobot(s, "r2")
    r1.send(make_alert("r1", 1, 0, 1.00, 2.00))
    r2.send(make_alert("r2", 1, 0, 1.08, 1.95, var=0.02))
    r1.send(make_alert("r1", 2, 0, 4.0, 0.5, kind="bottle"))
    hz = watch.wait_for(
        lambda h: "fire-1" in h and h["fire-1"].robots == ["r1", "r2"] and "bottle-1" in h
    )
    assert set(hz) == {"fire-1", "bottle-1"}
    assert hz["fire-1"].state == "confirmed" and hz["bottle-1"].state == "tentative"
    assert 1.0 < hz["fire-1"].x_m < 1.08
    r1.drain()
    r2.drain()

    every = query(s, keys.hazards_all())
    assert sorted(k for k, _ in every) == [keys.hazard("bottle-1"), keys.hazard("fire-1")]
    assert all(k == keys.hazard(h.hazard_id) for k, h in every)
    assert [h.hazard_id for _, h in query(s, "home/hazards/**?type=fire;state=confirmed")] == [
        "fire-1"
    ]
    assert query(s, "home/hazards/**?type=bottle;state=confirmed") == []
    both = query(s, "home/hazards/**?state=tentative|confirmed")
    assert sorted(h.hazard_id for _, h in both) == ["bottle-1", "fire-1"]
    assert [h.hazard_id for _, h in query(s, keys.hazard("bottle-1"))] == ["bottle-1"]
    errs = [r.err for r in s.get("home/hazards/**?type=lava", timeout=5.0) if r.err]
    assert errs and "lava" in errs[0].payload.to_string()


def test_gone_alert_clears_a_hazard_and_the_change_is_published_on_its_key(net, registry):
    _, s = net
    got: list[Hazard] = []
    cond = threading.Condition()

    def on(sample) -> None:
        with cond:
            got.append(Hazard.decode(sample.payload.to_bytes()))
            cond.notify_all()

    sub = s.declare_subscriber(keys.hazard("fire-1"), on)  # the hazard's own key
    r1, r2 = FakeRobot(s, "r1"), FakeRobot(s, "r2")
    r1.send(make_alert("r1", 1, 0, 3.0, 2.0, obs=5, t=10.0))
    with cond:
        assert cond.wait_for(lambda: got and got[-1].state == "confirmed", 10.0), got
    # r2 looked for it from t = 12 s on and never detected it: it reports it gone.
    r2.send(
        Alert(
            "r2",
            "r2-g1",
            0,
            290,
            14.5,
            "fire",
            3.0,
            2.0,
            [0.01, 0, 0, 0.01],
            1.0,
            25,
            status="gone",
            hazard_id="fire-1",
            missed_since_t_s=12.0,
        )
    )
    with cond:
        assert cond.wait_for(lambda: got[-1].state == "cleared", 10.0), got
    assert got[-1].robots == ["r1"] and "r2" not in got[-1].robots
    r2.drain()  # the gone alert is acknowledged like any other
    assert [h.state for _, h in query(s, "home/hazards/**?state=cleared")] == ["cleared"]
    # r1 sees it again later: re-opened, published on the same key.
    r1.send(make_alert("r1", 1, 1, 3.0, 2.0, obs=7, t=20.0))
    with cond:
        assert cond.wait_for(lambda: got[-1].state == "confirmed", 10.0), got
    r1.drain()
    sub.undeclare()


def test_malformed_alerts_are_counted_and_the_service_goes_on(net, registry):
    _, s = net
    watch = Watch(s)
    good = make_alert("r1", 1, 0, 3.0, 3.0, kind="plate")
    bad = [
        b"not json",
        b'{"schema":"nao-home/alert","v":1}',
        good.encode().replace(b'"v":1', b'"v":9'),
    ]
    for payload in bad:
        s.put(keys.alert("r1"), payload)
    s.put(keys.alert("r2"), good.encode())  # r2's key but r1's alert: rejected
    robot = FakeRobot(s, "r1")
    robot.send(good)
    watch.wait_for(lambda h: "plate-1" in h)
    robot.drain()
    for _ in range(2):  # byte-identical resends: acknowledged again, counted as duplicates
        robot.outbox.add(good)
        robot.drain()
    assert registry.stop() == 0
    stats = json.loads((registry.out_dir / "registry_stats.json").read_text())
    assert stats["rejected"] == 4 and stats["fused"] == 1 and stats["duplicates"] == 2
    assert "does not match key robot" in registry.log()
    listed = json.loads((registry.out_dir / "hazards.json").read_text())
    assert [h["hazard_id"] for h in listed] == ["plate-1"]
    assert Hazard.from_json_dict(listed[0]).robots == ["r1"]


def test_sigkill_and_restart_lose_nothing(net, registry):
    _, s = net
    robots = {r: FakeRobot(s, r) for r in ("r1", "r2")}
    # Seven objects 2 m apart, each seen by both robots, re-published with growing seq.
    objects = [(2.0 * i, 1.0) for i in range(7)]

    def stream(obj_ids, seq):
        for i in obj_ids:
            for k, (rid, robot) in enumerate(robots.items()):
                x, y = objects[i]
                robot.send(make_alert(rid, i, seq, x + 0.03 * k, y, obs=seq + 1))

    stream(range(5), 0)
    for robot in robots.values():
        robot.drain()
    acked_before = {h.hazard_id for _, h in query(s, keys.hazards_all())}
    assert len(acked_before) == 5
    stream(range(2), 1)  # mid-stream: the registry dies with these in flight
    registry.kill(s)
    stream(range(2, 7), 1)  # sent while it is down: lost on the wire, kept by the outboxes
    assert all(len(r.outbox) for r in robots.values())

    registry.start(s)
    restored = {h.hazard_id for _, h in query(s, keys.hazards_all())}
    assert acked_before <= restored  # every acknowledged alert survived SIGKILL
    for robot in robots.values():
        robot.drain()
    final = {h.hazard_id: h for _, h in query(s, keys.hazards_all())}
    assert len(final) == 7, sorted(final)
    for h in final.values():
        assert h.robots == ["r1", "r2"] and h.state == "confirmed"
        assert h.observations == 4  # two tracks with obs=2 each: resends did not double count
