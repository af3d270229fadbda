"""The team map's Zenoh wiring: grids and poses in, the merged map out on ``home/map``.

Threads: Zenoh's callback threads only decode and store the latest grid and position
covariance of each robot; one worker merges (``merge.MapMerger``) when a grid newer than
``publish_period_sim_s`` since the last merge has arrived, publishes the ``MergedMap`` and keeps
its encoded bytes for queries, and writes a snapshot every ``snapshot_period_sim_s``.
"""

from __future__ import annotations

import json
import logging
import math
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zenoh

from services.team_map.config import TeamMapConfig
from services.team_map.merge import MapMerger, Merged, RobotGrid, snapshot_arrays
from shared import keys
from shared.codec import DecodeError
from shared.messages import JSON_ENCODING, MergedMap, OccupancyGrid, PoseEstimate
from shared.session import ServiceContext

log = logging.getLogger("nao_home.team_map")
SERVICE = "team_map"


@dataclass
class Stats:
    """Counters written to ``team_map/team_map_stats.json`` at stop."""

    grids: int = 0  # grids received
    poses: int = 0  # pose estimates received
    merges: int = 0  # merged maps published
    queries: int = 0  # queries answered
    snapshots: int = 0
    merge_ms_max: float = 0.0
    merge_ms_total: float = 0.0
    bytes_last: int = 0  # size of the last published message
    rejected: int = 0


class TeamMap:
    def __init__(self, ctx: ServiceContext, cfg: TeamMapConfig):
        self.ctx, self.cfg = ctx, cfg
        self.merger = MapMerger(cfg.sigma0_m, cfg.known_logodds, cfg.missing_pose_weight)
        self.stats = Stats()
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._latest: bytes | None = None
        self._merged_t_s = -math.inf
        self._snap_t_s = -math.inf
        self._newest_t_s = -math.inf
        self._pub: zenoh.Publisher | None = None
        self._encoding = zenoh.Encoding(JSON_ENCODING)
        self._worker = threading.Thread(target=self._run, name="team-map-worker", daemon=True)
        self.out = Path(cfg.out_dir) / "team_map" if cfg.out_dir else None

    # --- inputs (Zenoh threads) ----------------------------------------------------------------
    def on_grid(self, key: str, payload: bytes) -> None:
        msg = OccupancyGrid.decode(payload)
        sender = keys.robot_of(key)
        if sender != msg.robot_id:
            raise DecodeError("robot_id", f"{msg.robot_id!r} does not match key robot {sender!r}")
        g = RobotGrid(
            msg.robot_id, msg.t_s, (msg.origin_x_m, msg.origin_y_m), msg.resolution_m, msg.cells()
        )
        with self._lock:
            self.merger.add_grid(g)
            self.stats.grids += 1
            self._newest_t_s = max(self._newest_t_s, msg.t_s)
        self._wake.set()

    def on_pose(self, key: str, payload: bytes) -> None:
        msg = PoseEstimate.decode(payload)
        if keys.robot_of(key) != msg.robot_id:
            raise DecodeError("robot_id", "does not match the key's robot")
        with self._lock:
            self.merger.set_pose(msg.robot_id, msg.cov[0] + msg.cov[4])
            self.stats.poses += 1

    def on_query(self, query: zenoh.Query) -> None:
        body = self._latest
        self.stats.queries += 1
        if body is not None and query.key_expr.intersects(zenoh.KeyExpr(keys.team_map())):
            query.reply(keys.team_map(), body, encoding=self._encoding)

    # --- worker ------------------------------------------------------------------------------
    def start(self) -> None:
        self._pub = self.ctx.publisher(keys.team_map())
        self._worker.start()

    def stop(self) -> None:
        """End the worker, then merge what arrived last and write the final snapshot."""
        self.ctx.stop_event.set()
        self._wake.set()
        self._worker.join()
        m = self.merge_and_publish(publish=False)
        if m is not None:
            self.snapshot(m, final=True)

    def _run(self) -> None:
        while not self.ctx.stop_event.is_set():
            self._wake.wait(0.5)
            self._wake.clear()
            if self.ctx.stop_event.is_set():
                return
            if self._newest_t_s - self._merged_t_s < self.cfg.publish_period_sim_s:
                continue
            try:
                m = self.merge_and_publish()
                if m is not None and m.t_s - self._snap_t_s >= self.cfg.snapshot_period_sim_s:
                    self.snapshot(m)
            except Exception:
                log.exception("team_map: merge failed")

    def merge_and_publish(self, publish: bool = True) -> Merged | None:
        t0 = time.perf_counter()
        with self._lock:
            m = self.merger.merge()
            self._merged_t_s = self._newest_t_s
        if m is None:
            return None
        msg = MergedMap.from_cells(
            m.t_s,
            m.lattice.origin_m,
            m.lattice.resolution_m,
            m.cells(),
            m.robots,
            [round(w, 4) for w in m.weights],
            m.grid_t_s,
            self.cfg.zlib_level,
        )
        body = msg.encode()
        self._latest = body
        if publish and self._pub is not None:
            self._pub.put(body)
            self.stats.merges += 1
        ms = (time.perf_counter() - t0) * 1e3
        self.stats.merge_ms_max = max(self.stats.merge_ms_max, ms)
        self.stats.merge_ms_total += ms
        self.stats.bytes_last = len(body)
        return m

    def snapshot(self, m: Merged, final: bool = False) -> None:
        if self.out is None:
            return
        self.out.mkdir(parents=True, exist_ok=True)
        with self._lock:
            arrays = snapshot_arrays(m, self.merger, self.cfg.known_logodds)
        name = "map_final.npz" if final else f"map_{m.t_s:07.1f}.npz"
        tmp = self.out / (name + ".tmp")
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **arrays)  # type: ignore[arg-type]  # numpy's stub types kwds as bool
        os.replace(tmp, self.out / name)
        self._snap_t_s = m.t_s
        self.stats.snapshots += 1

    def write_stats(self) -> None:
        if self.out is None:
            return
        self.out.mkdir(parents=True, exist_ok=True)
        self.stats.rejected = self.ctx.bad_input.total
        (self.out / "team_map_stats.json").write_text(json.dumps(self.stats.__dict__, indent=2))
