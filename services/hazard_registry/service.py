"""The registry's Zenoh wiring: alerts in, durable state, hazards and acknowledgements out.

Threads: Zenoh's callback thread only decodes and validates an alert, then queues it; one
worker thread takes whatever is queued (up to ``max_batch``), fuses it, commits it to SQLite
in one transaction, and only then publishes the changed hazards and acknowledges the alerts
(write-ahead: an acknowledged alert survives SIGKILL). Queries read a snapshot under a lock.
"""

from __future__ import annotations

import json
import logging
import math
import os
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from services.hazard_registry.config import RegistryConfig
from services.hazard_registry.fusion import HazardFusion, Track
from services.hazard_registry.guard import AlertGuard
from services.hazard_registry.query import QueryError, parse_filter, split_parameters
from services.hazard_registry.recent import RecentPayloads
from services.hazard_registry.store import RegistryStore, StoreError
from shared import keys
from shared.messages import JSON_ENCODING, Alert, AlertAck, ClockTick, Hazard
from shared.scenario import Rect
from shared.session import ServiceContext

log = logging.getLogger("nao_home.hazard_registry")
SERVICE = "hazard_registry"


@dataclass
class Stats:
    """Counters the service reports at stop (``registry_stats.json``)."""

    alerts: int = 0  # valid alerts processed
    fused: int = 0  # alerts that changed a hazard (new or updated track)
    duplicates: int = 0  # alerts already stored (resends, stale seq)
    ignored: int = 0  # "gone" from a robot that never saw the hazard
    batches: int = 0  # SQLite commits
    published: int = 0  # hazard samples published
    rejected: int = 0  # malformed alerts (filled from the session's bad-input counter)
    expired: int = 0  # cleared hazards forgotten by the retention
    store_failures: int = 0  # batches whose commit failed (full disk): none of it acked
    queue_dropped: int = 0  # alerts dropped unacknowledged: the worker's queue was full
    # Filled from the guard at stop: refusals per reason, quota drops per robot.
    refused: dict[str, int] = field(default_factory=dict)
    rate_dropped: dict[str, int] = field(default_factory=dict)
    track_cap_dropped: dict[str, int] = field(default_factory=dict)


class Registry:
    """The running registry: owns the fusion state, the store and the worker thread."""

    # A console line about one robot's dropped alerts at most this often (wall s).
    drop_log_period_s = 10.0

    def __init__(
        self,
        ctx: ServiceContext,
        cfg: RegistryConfig,
        store: RegistryStore,
        bounds: Rect | None = None,
    ):
        self.ctx, self.cfg, self.store = ctx, cfg, store
        self.guard = AlertGuard(cfg.guard_params(), bounds, cfg.cov_floor_m2)
        self._drop_logged: dict[tuple[str, str], float] = {}  # (robot, what) -> last line
        self._store_down_since: float | None = None  # monotonic time of the first failure
        self._store_logged = 0.0
        self.fusion = HazardFusion(cfg.fusion_params())
        self.fusion.restore(*store.load(), store.next_numbers())
        self.stats = Stats()
        self._expired_at_s = -math.inf  # sim time of the last retention pass
        # Last state of each hazard, to print a console line when it changes.
        self._states = {h.hazard_id: h.state for h in self.fusion.hazards()}
        self._lock = threading.Lock()
        # Per sender, FIFO: (alert, payload), or (None, payload) for a known resend. The worker
        # takes at most batch_per_robot of each sender into a batch, so a flooding robot's
        # backlog never stands in front of another robot's alert.
        self._queues: dict[str, deque[tuple[Alert | None, bytes]]] = {}
        self._queued = 0
        self._stopping = False
        self._cond = threading.Condition()
        # Payload bytes of recently stored alerts -> (robot_id, alert_id, seq): a byte-identical
        # resend is acknowledged without decoding it again (a resend is the common duplicate).
        self._seen = RecentPayloads(cfg.dedup_cache_alerts, cfg.dedup_cache_s)
        # Payloads validated and queued but not yet committed -> sender robot id.
        self._inflight: dict[bytes, str] = {}
        self._hazard_pubs: dict[str, zenoh.Publisher] = {}
        self._ack_pubs: dict[str, zenoh.Publisher] = {}
        self._worker = threading.Thread(target=self._run, name="registry-worker", daemon=True)
        self._encoding = zenoh.Encoding(JSON_ENCODING)

    # --- inputs (Zenoh threads) ----------------------------------------------------------------
    def on_alert(self, key: str, payload: bytes) -> None:
        sender = keys.robot_of(key) or ""
        # The quota comes first: a flood costs one bucket update per sample, no decoding.
        if not self.guard.admit(sender, time.monotonic()):
            self._dropped(sender, "rate", self.guard.stats.rate_dropped[sender])
            return
        if self._queued >= self.cfg.max_queue_alerts:
            self.stats.queue_dropped += 1
            self._dropped(sender, "queue", self.stats.queue_dropped)
            return
        known = self._seen.get(payload)
        if (known is not None and known[0] == sender) or self._inflight.get(payload) == sender:
            self._enqueue(sender, (None, payload))
            return
        alert = Alert.decode(payload)
        refused = self.guard.refusal(sender, alert)
        if refused is not None:
            raise refused  # a DecodeError: counted and logged as bad input, with its reason
        self._inflight[payload] = sender
        self._enqueue(sender, (alert, payload))

    def _enqueue(self, sender: str, item: tuple[Alert | None, bytes]) -> None:
        with self._cond:
            q = self._queues.get(sender)
            if q is None:
                q = self._queues[sender] = deque()
            q.append(item)
            self._queued += 1
            self._cond.notify()

    def on_clock(self, key: str, payload: bytes) -> None:
        self.guard.clock(ClockTick.decode(payload).t_s)

    def _dropped(self, robot_id: str, what: str, total: int) -> None:
        """A console line (rate-limited per robot) about alerts dropped unacknowledged."""
        now = time.monotonic()
        last = self._drop_logged.get((robot_id, what))
        if last is not None and now - last < self.drop_log_period_s:
            return
        self._drop_logged[(robot_id, what)] = now
        why = {
            "rate": f"over its quota of {self.cfg.alert_rate_per_s:g} alerts/s",
            "queue": f"the registry's queue is full ({self.cfg.max_queue_alerts})",
            "tracks": f"over its cap of {self.cfg.max_open_tracks_per_robot} open tracks",
        }[what]
        text = f"Registry: dropping alerts of {robot_id} ({why}); {total} dropped so far"
        log.warning("%s", text)
        t = self.guard.sim_now_s or 0.0
        self.ctx.console(keys.service_log(SERVICE), int(t * 20), t, "WARNING", text)

    def on_query(self, query: zenoh.Query) -> None:
        try:
            flt = parse_filter(split_parameters(str(query.parameters)))
        except QueryError as exc:
            query.reply_err(str(exc).encode(), encoding=zenoh.Encoding("text/plain"))
            return
        selector = query.key_expr
        with self._lock:
            hazards = flt.apply(self.fusion.hazards())
        for h in hazards:
            key = keys.hazard(h.hazard_id)
            if selector.intersects(zenoh.KeyExpr(key)):
                query.reply(key, h.encode(), encoding=self._encoding)

    # --- worker ------------------------------------------------------------------------------
    def start(self) -> None:
        self._worker.start()

    def stop(self) -> None:
        """Process what is queued, then end the worker."""
        with self._cond:
            self._stopping = True
            self._cond.notify()
        self._worker.join()

    def snapshot(self) -> list[Hazard]:
        with self._lock:
            return self.fusion.hazards()

    def _next_batch(self) -> list[tuple[Alert | None, bytes]] | None:
        """Wait for alerts; take them round-robin over senders (None: stopped, all done)."""
        cfg = self.cfg
        with self._cond:
            while not self._queued:
                if self._stopping:
                    return None
                self._cond.wait()
            # One pass over the senders, at most batch_per_robot of each: a batch of a
            # flooding robot's backlog is short, so another robot's alert waits little.
            batch: list[tuple[Alert | None, bytes]] = []
            for sender in list(self._queues):
                q = self._queues[sender]
                for _ in range(min(len(q), cfg.batch_per_robot, cfg.max_batch - len(batch))):
                    batch.append(q.popleft())
                if not q:
                    del self._queues[sender]
                if len(batch) >= cfg.max_batch:
                    break
            self._queued -= len(batch)
            return batch

    def _run(self) -> None:
        while (batch := self._next_batch()) is not None:
            try:
                self.process(batch)
            except Exception:  # logged; unacked alerts will be resent
                log.exception("registry: batch of %d alerts failed", len(batch))

    def process(self, batch: list[tuple[Alert | None, bytes]]) -> list[Hazard]:
        """Fuse, commit, then publish and acknowledge one batch. Returns changed hazards."""
        changed: dict[str, Alert] = {}  # hazard id -> the last alert that changed it
        tracks: dict[tuple[str, str], tuple[Track, Alert, bytes]] = {}
        acks: dict[str, list[tuple[str, int]]] = {}
        seen: dict[bytes, tuple[str, str, int]] = {}
        capped: list[str] = []  # robots whose new track was over the open-track cap
        open_n: dict[str, int] = {}  # robot -> its open tracks (counted once per batch)
        with self._lock:
            for a, payload in batch:
                self.stats.alerts += 1
                if a is None:  # a byte-identical resend of an alert queued or stored before
                    ident = seen.get(payload) or self._seen.get(payload)
                    if ident is not None:
                        acks.setdefault(ident[0], []).append(ident[1:])
                        self.stats.duplicates += 1
                        continue
                    a = Alert.decode(payload)  # evicted from the cache: take the long way
                opens = a.status == "seen" and self.fusion.track(a.robot_id, a.alert_id) is None
                if opens:
                    # Counted once per robot and batch (then kept up to date): a robot at its
                    # cap must not cost a scan of its tracks per alert. Clears within the
                    # batch only lower the true count, so the kept one errs on the safe side.
                    n_open = open_n.get(a.robot_id)
                    if n_open is None:
                        n_open = open_n[a.robot_id] = self.fusion.open_tracks(a.robot_id)
                    if not self.guard.may_open(a.robot_id, n_open):
                        capped.append(a.robot_id)  # dropped unacknowledged
                        continue
                    open_n[a.robot_id] = n_open + 1
                outcome, ids = self.fusion.apply(a)
                acks.setdefault(a.robot_id, []).append((a.alert_id, a.seq))
                seen.setdefault(payload, (a.robot_id, a.alert_id, a.seq))
                if outcome == "duplicate":
                    self.stats.duplicates += 1
                    continue
                if outcome == "ignored":
                    self.stats.ignored += 1
                    continue
                self.stats.fused += 1
                t = self.fusion.track(a.robot_id, a.alert_id)
                if t is not None:
                    tracks[(a.robot_id, a.alert_id)] = (t, a, payload)
                for hid in ids:
                    changed[hid] = a
            hazards: dict[str, Hazard] = {}
            for hid in changed:
                h = self.fusion.hazard(hid)
                assert h is not None  # apply() named it: the fusion holds it
                hazards[hid] = h
            bodies = {hid: h.encode() for hid, h in hazards.items()}
            # The stored body is the received payload when the track holds that very alert
            # (no re-encoding); a "gone" alert changed the track, so that one is encoded.
            rows = [
                (t.alert, t.hazard_id, payload if t.alert is a else None)
                for t, a, payload in tracks.values()
            ]
            try:
                self.store.write_rows(rows, bodies.items())
            except StoreError as exc:
                # Nothing of the batch is stored: back to the durable state, publish and
                # acknowledge nothing (the robots' outboxes resend), and say so.
                self.fusion.restore(*self.store.load(), self.store.next_numbers())
                self.stats.store_failures += 1
                for _, payload in batch:
                    self._inflight.pop(payload, None)
                self._store_failed(exc)
                return []
            self.stats.batches += 1
        if self._store_down_since is not None:
            self._store_back()
        self._retain()
        for payload, ident in seen.items():
            self._remember(payload, ident)
        for _, payload in batch:
            self._inflight.pop(payload, None)  # capped ones: a resend is checked anew
        for robot_id in capped:
            self._dropped(robot_id, "tracks", self.guard.stats.track_cap_dropped[robot_id])
        for hid, body in bodies.items():
            self._publish(hid, body)
        for robot_id, acked in acks.items():
            self._ack(robot_id, acked)
        for hid, h in hazards.items():
            if self._states.get(hid) != h.state:
                self._announce(changed[hid], h, "new" if hid not in self._states else "state")
                self._states[hid] = h.state
        return list(hazards.values())

    def _retain(self) -> None:
        """Once a sim minute: forget cleared hazards older than ``retention_cleared_s``."""
        now = self.guard.sim_now_s
        if now is None or now - self._expired_at_s < 60.0:
            return
        self._expired_at_s = now
        with self._lock:
            old = self.fusion.expire(now, self.cfg.retention_cleared_s)
            if not old:
                return
            try:
                self.store.expire(old, self.fusion.next_numbers())
            except StoreError as exc:  # kept in the database: retried at the next pass
                log.warning("hazard_registry: retention pass not stored: %s", exc)
                return
        self.stats.expired += len(old)
        for hid in old:
            self._states.pop(hid, None)
            pub = self._hazard_pubs.pop(hid, None)
            if pub is not None:
                pub.undeclare()
        log.info("hazard_registry: forgot %d cleared hazards (retention)", len(old))

    def _store_failed(self, exc: StoreError) -> None:
        now = time.monotonic()
        first = self._store_down_since is None
        if first:
            self._store_down_since = now
        elif now - self._store_logged < self.drop_log_period_s:
            return
        self._store_logged = now
        text = (
            f"Registry: cannot store alerts ({exc.__cause__ or exc}); not acknowledging them, "
            f"the robots keep them ({self.stats.store_failures} batches refused so far)"
        )
        log.error("%s", text)
        t = self.guard.sim_now_s or 0.0
        self.ctx.console(keys.service_log(SERVICE), int(t * 20), t, "ERROR", text)

    def _store_back(self) -> None:
        assert self._store_down_since is not None
        down_s = time.monotonic() - self._store_down_since
        self._store_down_since = None
        text = f"Registry: storing alerts again after {down_s:.1f} s"
        log.warning("%s", text)
        t = self.guard.sim_now_s or 0.0
        self.ctx.console(keys.service_log(SERVICE), int(t * 20), t, "WARNING", text)

    def _remember(self, payload: bytes, ident: tuple[str, str, int]) -> None:
        self._inflight.pop(payload, None)
        self._seen.add(payload, ident, time.monotonic())

    def _publish(self, hazard_id: str, body: bytes) -> None:
        pub = self._hazard_pubs.get(hazard_id)
        if pub is None:
            pub = self._hazard_pubs[hazard_id] = self.ctx.publisher(keys.hazard(hazard_id))
        pub.put(body)
        self.stats.published += 1

    def _ack(self, robot_id: str, acked: list[tuple[str, int]]) -> None:
        pub = self._ack_pubs.get(robot_id)
        if pub is None:
            pub = self._ack_pubs[robot_id] = self.ctx.publisher(keys.hazard_ack(robot_id))
        pub.put(AlertAck(robot_id, acked).encode())

    def _announce(self, a: Alert, h: Hazard, outcome: str) -> None:
        if outcome == "new":
            text = (
                f"Registry: new {h.hazard_type} hazard {h.hazard_id} at "
                f"({h.x_m:.2f}, {h.y_m:.2f}) reported by {a.robot_id}"
            )
        else:
            text = f"Registry: hazard {h.hazard_id} is {h.state} (robots: {', '.join(h.robots)})"
        self.ctx.console(keys.service_log(SERVICE), a.tick, a.t_s, "INFO", text)

    # --- outputs at stop -----------------------------------------------------------------------
    def write_outputs(self, out_dir: Path) -> None:
        out_dir.mkdir(parents=True, exist_ok=True)
        self.stats.rejected = self.ctx.bad_input.total
        g = self.guard.stats
        self.stats.refused = dict(g.refused)
        self.stats.rate_dropped = dict(g.rate_dropped)
        self.stats.track_cap_dropped = dict(g.track_cap_dropped)
        try:
            _write_json(out_dir / "hazards.json", [h.to_json_dict() for h in self.snapshot()])
            _write_json(out_dir / "registry_stats.json", self.stats.__dict__)
        except OSError as exc:  # a full disk: the database still holds everything acked
            log.error("hazard_registry: cannot write outputs to %s: %s", out_dir, exc)


def _write_json(path: Path, obj: object) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(obj, indent=2) + "\n")
    os.replace(tmp, path)
