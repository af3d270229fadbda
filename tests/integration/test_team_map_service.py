"""The team map as a real subprocess over Zenoh on loopback: two robots' grids and poses in,
the merged map published on home/map and answered on queries, snapshots at the stop."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from shared import keys
from shared.messages import MergedMap, OccupancyGrid, PoseEstimate
from tests.support.procs import spawn, stop

pytestmark = pytest.mark.integration

UNKNOWN, FREE, OCC = 255, 20, 234


class MapInbox:
    def __init__(self, session):
        self.maps: list[MergedMap] = []
        self.cond = threading.Condition()
        self.sub = session.declare_subscriber(keys.team_map(), self._on)

    def _on(self, sample) -> None:
        m = MergedMap.decode(sample.payload.to_bytes())
        with self.cond:
            self.maps.append(m)
            self.cond.notify_all()

    def wait_for(self, pred, timeout_s: float = 20.0) -> MergedMap:
        with self.cond:
            ok = self.cond.wait_for(lambda: any(pred(m) for m in self.maps), timeout_s)
            assert ok, [(m.t_s, m.robots) for m in self.maps]
            return next(m for m in reversed(self.maps) if pred(m))


def _grid(rid: str, t: float, cells: np.ndarray, origin=(0.0, 0.0)) -> bytes:
    return OccupancyGrid.from_cells(rid, int(t * 20), t, origin, 0.05, cells).encode()


def _pose(rid: str, t: float, var: float) -> bytes:
    return PoseEstimate(rid, int(t * 20), t, 1.0, 1.0, 0.0, [var, 0, 0, 0, var, 0, 0, 0, 0.01])


def test_merges_publishes_answers_and_snapshots(router_endpoint, router_client, tmp_path):
    proc = spawn(
        ["services.team_map", "--connect", router_endpoint, "--out-dir", str(tmp_path)],
        tmp_path / "team_map.log",
    )
    try:
        alive = threading.Event()
        token = router_client.liveliness().declare_subscriber(
            keys.service_alive("team_map"), lambda s: alive.set(), history=True
        )
        assert alive.wait(30), (tmp_path / "team_map.log").read_text()
        inbox = MapInbox(router_client)
        a = np.full((20, 40), UNKNOWN, np.uint8)
        b = a.copy()
        a[:, :20] = FREE
        b[:, 20:] = OCC
        router_client.put(keys.pose("nao1"), _pose("nao1", 1.0, 0.0025).encode())
        router_client.put(keys.pose("nao2"), _pose("nao2", 1.0, 0.01).encode())
        router_client.put(keys.grid("nao1"), _grid("nao1", 2.0, a))
        router_client.put(keys.grid("nao2"), _grid("nao2", 2.0, b, origin=(0.5, 0.0)))
        router_client.put(keys.grid("nao2"), b"not json")  # counted, not fatal
        for t in (4.0, 6.0):  # newer grids: merges go on at publish_period_sim_s
            router_client.put(keys.grid("nao1"), _grid("nao1", t, a))
        m = inbox.wait_for(lambda m: m.robots == ["nao1", "nao2"] and m.t_s >= 4.0)
        assert m.width == 50 and m.height == 20  # nao2's grid is 0.5 m east
        cells = m.cells()
        assert (cells[:, :20] < 127).all() and (cells[:, 30:] > 127).all()
        assert (cells[:, 20:30] == UNKNOWN).all()
        assert m.weights[0] > m.weights[1]  # nao1 is better localized
        replies = [r.ok for r in router_client.get(keys.team_map(), timeout=10.0) if r.ok]
        assert len(replies) == 1
        got = MergedMap.decode(replies[0].payload.to_bytes())
        assert got.robots == ["nao1", "nao2"] and got.t_s >= 4.0
        token.undeclare()
    finally:
        assert stop(proc) == 0, (tmp_path / "team_map.log").read_text()
    snap = np.load(tmp_path / "team_map" / "map_final.npz")
    assert list(snap["robots"]) == ["nao1", "nao2"] and snap["first_free_s"].shape == (2, 20, 50)
    assert np.isfinite(snap["first_free_s"][0][:, :20]).all()
    stats = (tmp_path / "team_map" / "team_map_stats.json").read_text()
    assert '"rejected": 1' in stats
