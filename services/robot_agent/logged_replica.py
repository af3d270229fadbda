"""The logged-sensor agent with the replica method (``[agent.coop] method = "replica"``):
estimator/replica.py over Zenoh.

Per window the agent publishes its own raw window and the one before (``team/raw``,
TeamRawWindows, msgpack), adds it to its replica, then fuses up to the previous window and
reports it (the teammates' windows of that one have come by then: they publish before they
answer the clock, and the replay sends the next window only after every answer). Lost
windows (sequence gaps) still missing one report later are fetched from the teammate's
queryable on its own ``team/raw`` key, which serves the agent's last ``lag_buffer_s`` of
windows; the query names the ticks wanted ("k1,k2,a-b"). ``--drop P`` loses that fraction
of received team messages, replies included. A restarted agent first fetches its
teammates' windows since its checkpoint, then tells the replay where it resumes (it serves
its own history from the restart on).
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections import OrderedDict
from pathlib import Path

import zenoh

from services.robot_agent.estimator.coop import CoopConfig, slam_config_for
from services.robot_agent.estimator.replica import (
    RawWindow,
    ReplicaSlam,
    WindowMaker,
    params_of,
)
from shared import keys
from shared.codec import DecodeError
from shared.messages import TEAM_RAW_ENCODING, TeamRawWindows
from shared.session import ServiceContext

from .logged import LoggedAgent, subject_of

log = logging.getLogger("nao_home.agent.replica")

QUERY_RETRY_S = 0.02  # wall seconds before a lost window is asked for again (each report)
ABSENT_QUERY_S = 1.0  # wall seconds between asks of an absent teammate
MAX_ASK = 64  # windows named in one query
# Each packet also carries the window before (Dataset 6, 30 % loss: a lost window is then
# repaired by the next packet 70 % of the time, a query per 4 lost windows instead of one
# per lost window, fewer bytes in all: the replies and queries cost more than the repeat).
REPEAT_WINDOWS = 1
HISTORY_WAIT_S = 5.0  # after a restart: wall seconds to wait for the teammates' history
FINAL_WAIT_S = 5.0  # after the final window: wall seconds to wait for teammates' last ones
MAX_REPLY_WINDOWS = 2000


class ReplicaAgent(LoggedAgent):
    """LoggedAgent whose estimator is a replica of the team filter."""

    def __init__(
        self,
        ctx: ServiceContext,
        robot_id: str,
        cfg: CoopConfig,
        start: tuple[float, float, float],
        team: list[int],
        out_dir: Path | None,
        drop: float = 0.0,
        seed: int = 0,
    ):
        super().__init__(ctx, robot_id, cfg, start, team, out_dir, drop, seed)
        self.params = params_of(cfg)
        self.team = sorted(team)
        self.start_pose = (float(start[0]), float(start[1]), float(start[2]))
        self.maker = WindowMaker(self.subject, self.start_pose, self.params)
        self.rep: ReplicaSlam | None = None
        self._early: list[RawWindow] = []  # teammates' windows before our first one
        self.history: OrderedDict[int, RawWindow] = OrderedDict()
        self._hist_lock = threading.Lock()
        self._asked: dict[int, float] = {}  # absent teammate -> wall time of the last ask
        self._asked_tick: dict[tuple[int, int], float] = {}  # (teammate, tick) -> last ask
        self._prev_t: float | None = None  # end of the previous own window
        self._history_wanted: set[int] = set()
        self._history_deadline = 0.0
        self._est_state: dict = {}
        self.sent.update(raw_bytes=0, raw_msgs=0, reply_bytes=0, reply_msgs=0, queries=0)
        self.received.update(raw=0, replies=0)

    # -- wiring -------------------------------------------------------------------------------
    def start(self) -> None:
        ctx = self.ctx
        self.pub_raw = ctx.publisher(keys.team_raw(self.rid), encoding=TEAM_RAW_ENCODING)

        def on_raw(key: str, payload: bytes) -> None:
            sender = keys.robot_of(key)
            if sender == self.rid or sender is None:
                return
            self.inbox.put(("raw", (key, sender, payload)))  # decoded unless lost

        # On the receive thread, as the sensors: a teammate's window published before it
        # answered the clock is queued before our next window.
        ctx.subscribe(keys.team_raw_all(), on_raw, indirect=False)
        assert ctx.session is not None
        # Callbacks on Zenoh's own thread (quick: a lookup or a queue put): an indirect
        # callback costs a thread hop per query, and per get() a thread of its own.
        self._qbl = ctx.session.declare_queryable(
            keys.team_raw(self.rid), zenoh.handlers.Callback(self._on_query, indirect=False)
        )
        super().start()

    def _restore(self, state: dict) -> None:
        super()._restore(state)
        if self.rep is not None:  # the teammates' windows since the checkpoint, first
            self._history_wanted = {n for n in self.team if n != self.subject}
            self._history_deadline = time.monotonic() + HISTORY_WAIT_S
            for n in sorted(self._history_wanted):
                self._query(n, f"{self.rep.next_tick[n]}-{1 << 30}")

    def _hello(self) -> None:
        if self._history_wanted and time.monotonic() < self._history_deadline:
            return  # the teammates' windows since the checkpoint first
        super()._hello()

    def _on_query(self, query) -> None:
        """A teammate's re-request: ticks "k1,k2,a-b"; one reply with those windows."""
        try:
            raw = query.payload.to_bytes().decode() if query.payload is not None else ""
            spans = []
            for item in raw.split(","):
                a, _, b = item.partition("-")
                spans.append((int(a), int(b or a)))
        except (ValueError, UnicodeDecodeError):
            self.ctx.bad_input.record(keys.team_raw(self.rid), DecodeError("query", "not ticks"))
            return
        with self._hist_lock:
            wins = [w for k, w in self.history.items() if any(a <= k <= b for a, b in spans)]
        wins = wins[:MAX_REPLY_WINDOWS]
        if not wins:
            return
        body = self._encode(wins)
        query.reply(keys.team_raw(self.rid), body, encoding=TEAM_RAW_ENCODING)
        self.sent["reply_bytes"] += len(body)
        self.sent["reply_msgs"] += 1

    def _query(self, n: int, ticks: str) -> None:
        self.sent["queries"] += 1
        assert self.ctx.session is not None

        def on_reply(reply) -> None:
            if reply.ok is None:
                return
            key = keys.team_raw(f"robot{n}")
            self.inbox.put(("reply", (key, f"robot{n}", reply.ok.payload.to_bytes())))

        self.ctx.session.get(
            keys.team_raw(f"robot{n}"),
            zenoh.handlers.Callback(on_reply, indirect=False),
            payload=ticks.encode(),
            timeout=5.0,
        )

    def _encode(self, wins: list[RawWindow]) -> bytes:
        rows = [(w.tick, w.t_end_s, w.cmds, w.sights) for w in wins]
        return TeamRawWindows.build(self.rid, self.start_pose, rows).encode()

    # -- loop ---------------------------------------------------------------------------------
    def run(self) -> None:
        super().run()
        self._final()

    def _teammate(self, kind: str, item) -> None:
        if kind not in ("raw", "reply"):
            return
        if self.drop > 0.0 and self.rng.random() < self.drop:
            self.received["dropped"] += 1
            return
        key, sender, payload = item
        try:
            msg = TeamRawWindows.decode(payload)
            if msg.robot_id != sender:
                raise DecodeError("robot_id", f"{msg.robot_id!r} on {sender}'s key")
        except DecodeError as exc:  # counted and logged; the agent goes on
            self.ctx.bad_input.record(key, exc)
            return
        self.received["raw" if kind == "raw" else "replies"] += 1
        try:
            subj = subject_of(msg.robot_id)
        except ValueError as exc:
            raise DecodeError("robot_id", str(exc)) from None
        for ww in msg.windows:
            cmds, sights = TeamRawWindows.rows(ww)
            w = RawWindow(subj, ww.tick, ww.t_end_ms / 1000.0, msg.start, cmds, sights)
            if self.rep is None:
                self._early.append(w)
            else:
                self.rep.add(w)
        if kind == "reply":
            self._history_wanted.discard(subj)

    def _process_ready(self) -> None:
        while self.windows:
            tick = min(self.windows)
            w = self.windows[tick]
            if "velocity" not in w or "sightings" not in w:
                return
            del self.windows[tick]
            vel, sig = w["velocity"], w["sightings"]
            if self.t_first is None:
                self.t_first = vel.t_s
            self._own_window(tick, vel, sig)
            self.done_tick, self.t_last = tick, vel.t_s
            self._write_records()
            if vel.t_s >= self.next_ckpt:
                self.next_ckpt = vel.t_s + 10.0
                self._save()

    def _own_window(self, tick: int, vel, sig) -> None:
        if self.rep is None:
            self.rep = ReplicaSlam(
                self.params, slam_config_for(self.cfg), self.team, self.subject, vel.t_s
            )
            for e in self._early:
                self.rep.add(e)
            self._early.clear()
        w = self.maker.make(tick, vel.t_s, vel.rows, sig.rows)
        self.rep.add(w)
        self._remember(w)
        if self.cfg.cooperative and len(self.team) > 1:
            prev = self.history.get(tick - REPEAT_WINDOWS) if REPEAT_WINDOWS else None
            body = self._encode([prev, w] if prev is not None else [w])
            self.pub_raw.put(body)
            self.sent["raw_bytes"] += len(body)
            self.sent["raw_msgs"] += 1
        if self._prev_t is not None:
            self._report(tick - 1, self._prev_t)
        self._prev_t = vel.t_s

    def _report(self, tick: int, t_end: float) -> None:
        rep = self.rep
        assert rep is not None
        rep.advance(tick)
        rep.report(t_end)
        # A window lost now comes again in the teammate's next packet (REPEAT_WINDOWS):
        # only windows missing one report later are asked for.
        self._ask_missing(tick - REPEAT_WINDOWS)

    def _ask_missing(self, tick: int) -> None:
        """Query the teammates for their windows up to ``tick`` that have not come."""
        rep = self.rep
        assert rep is not None
        now = time.monotonic()
        for n in self.team:
            if n == self.subject:
                continue
            miss = rep.missing(n, tick)
            if not miss:
                continue
            if n in rep.absent:  # silent (perhaps down): its range, now and then
                if now - self._asked.get(n, -1e9) >= ABSENT_QUERY_S:
                    self._asked[n] = now
                    self._query(n, f"{miss[0]}-{miss[-1]}")
                continue
            want = [k for k in miss if now - self._asked_tick.get((n, k), -1e9) >= QUERY_RETRY_S]
            for k in want:
                self._asked_tick[(n, k)] = now
            if want:
                self._query(n, ",".join(str(k) for k in want[:MAX_ASK]))
        if len(self._asked_tick) > 4096:  # bounded: forget asks of windows since received
            self._asked_tick = {
                key: t for key, t in self._asked_tick.items() if now - t < 10 * QUERY_RETRY_S
            }

    def _remember(self, w: RawWindow) -> None:
        with self._hist_lock:
            self.history[w.tick] = w
            t_old = w.t_end_s - self.params.lag_buffer_s
            while self.history and next(iter(self.history.values())).t_end_s < t_old:
                self.history.popitem(last=False)

    def _final(self) -> None:
        """After the final window: wait (bounded) for the teammates' last windows, then
        report the last one."""
        rep = self.rep
        if rep is None or self._prev_t is None:
            return
        last = self.done_tick
        deadline = time.monotonic() + FINAL_WAIT_S
        while time.monotonic() < deadline and rep.advance(last) < last:
            self._ask_missing(last)
            try:
                kind, msg = self.inbox.get(timeout=0.05)
            except queue.Empty:
                continue
            self._teammate(kind, msg)
        rep.advance(last)
        rep.report(self._prev_t)
        self._write_records()

    # -- checkpoint ---------------------------------------------------------------------------
    def _save(self) -> None:
        self._est_state = {
            "replica": None if self.rep is None else self.rep.checkpoint(),
            "maker": self.maker.checkpoint(),
            "prev_t": self._prev_t,
        }
        super()._save()

    def checkpoint_estimator(self) -> dict:
        return self._est_state

    def restore_estimator(self, st: dict) -> None:
        self.maker.restore(st["maker"])
        self._prev_t = st["prev_t"]
        if st["replica"] is not None:
            r = st["replica"]
            self.rep = ReplicaSlam(
                self.params, slam_config_for(self.cfg), self.team, self.subject, r["t_done"]
            )
            self.rep.restore(r)

    def team_totals(self) -> tuple[int, int]:
        s = self.sent
        return s["raw_bytes"] + s["reply_bytes"], s["raw_msgs"] + s["reply_msgs"]

    def pending_records(self) -> list:
        return self.rep.records if self.rep is not None else []

    def estimator_counts(self) -> dict:
        if self.rep is None:
            return {}
        return {**self.rep.counts, **self.rep.f.counts}
