"""The viewer's intake: samples wait in Zenoh's own FIFO channels, one worker drains them.

Zenoh's receive threads push each sample into a Rust-side channel of its subscriber, without
running Python: they never wait for the GIL. With a Python callback per sample they did, and
the worker (niced, see ``lower_priority``) holding the GIL could stall them; the router then
held back the sim's reliable publishers behind the viewer (measurements:
docs/experiments-viewer.md).

The high-rate streams come through ring channels (the oldest sample dropped when full: a
viewer that falls behind for good must not hold ever more samples) and the others through
FIFO channels (a full one makes Zenoh wait); a sweep that finds a ring full is counted.

Every ``batch_period_s`` the worker sweeps the channels in the order they were added (the
clock's last, so a final tick is handled after what came before it in that sweep) and runs
each sample's handler. DecodeError goes to ``on_bad(key, exc)``, anything else is logged. With
a ``trace`` file every sample is also written to it, in handling order (see trace.py).
Replies to queries (callbacks) come in through :meth:`put`.

For measuring the viewer's cost within one run (``benchmarks/viewer_duty.py``),
``duty_s`` > 0 makes the pump handle samples only in even windows of that many seconds of the
monotonic clock (shared by every process on the machine) and drop them unread in odd ones
(but for subscriptions added with ``always``: the clock, whose final tick ends the run):
the recording then has gaps, which is why only that benchmark sets it (``NAO_VIEWER_DUTY_S``).
"""

from __future__ import annotations

import logging
import os
import queue
import threading
import time
from collections.abc import Callable
from typing import Any, BinaryIO

from services.viewer.trace import write_sample
from shared.codec import DecodeError

log = logging.getLogger("nao_home.viewer")

DUTY_ENV_VAR = "NAO_VIEWER_DUTY_S"


def duty_from_env(environ) -> float:
    """The benchmark's duty-cycle window (s) from ``NAO_VIEWER_DUTY_S``; 0 when unset."""
    text = environ.get(DUTY_ENV_VAR, "")
    if not text:
        return 0.0
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"{DUTY_ENV_VAR}={text!r}: not a number of seconds") from None
    if not 0.5 <= value <= 600:
        raise ValueError(f"{DUTY_ENV_VAR}={text!r}: must be within [0.5, 600] s")
    return value


Handler = Callable[[str, bytes], None]


class ChannelPump:
    def __init__(
        self,
        on_bad: Callable[[str, Exception], None],
        trace: BinaryIO | None = None,
        batch_period_s: float = 0.1,
        duty_s: float = 0.0,
    ):
        self._on_bad = on_bad
        self._trace = trace
        self._period_s = batch_period_s
        self._duty_s = duty_s
        self.dropped = 0  # samples dropped unread in the duty cycle's off windows
        self.discarding = False  # drop every sample unread (the recording was stopped)
        self._subs: list[tuple[Any, Handler, bool, int]] = []
        # Sweeps that found a ring channel full: its oldest samples were (likely) dropped.
        self.ring_full = 0
        self._ring_warned_s = -float("inf")
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._stop = threading.Event()
        self._lock = threading.Lock()  # one sweep at a time (the worker's, or close()'s)
        self.max_backlog = 0  # most samples handled in one sweep
        self.handled = 0
        self._thread = threading.Thread(target=self._run, name="viewer-pump", daemon=True)

    def add(self, subscriber: Any, handler: Handler, always: bool = False, ring: int = 0) -> None:
        """A Zenoh subscriber declared with a FifoChannel handler (or, ``ring`` > 0, a
        RingChannel of that capacity), and what handles its samples (``always``: in the duty
        cycle's off windows too)."""
        self._subs.append((subscriber, handler, always, ring))

    def start(self) -> None:
        self._thread.start()

    def put(self, handler: Handler, key: str, payload: bytes) -> None:
        self._q.put((handler, key, payload))

    def cpu_s(self) -> float:
        """CPU seconds the worker thread has used (0 where the platform cannot tell)."""
        tid = self._thread.native_id
        try:
            text = open(f"/proc/self/task/{tid}/stat").read()  # noqa: SIM115
        except (OSError, TypeError):
            return 0.0
        f = text[text.rindex(")") + 2 :].split()
        return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")

    def _handle(self, handler: Handler, key: str, payload: bytes) -> None:
        if self._trace is not None:
            write_sample(self._trace, key, payload)
        try:
            handler(key, payload)
        except DecodeError as exc:
            self._on_bad(key, exc)
        except Exception:  # logged: the viewer must outlive one bad message
            log.exception("viewer: handler for %s failed", key)
        self.handled += 1

    def off_window(self, now_s: float | None = None) -> bool:
        """In the duty cycle's off half (never without one)."""
        if self._duty_s <= 0:
            return False
        now_s = time.monotonic() if now_s is None else now_s
        return int(now_s // self._duty_s) % 2 == 1

    def _drain(self, sub: Any, handler: Handler | None) -> int:
        """Take every sample waiting on ``sub``: handled, or dropped unread (no handler)."""
        n = 0
        while (sample := sub.try_recv()) is not None:
            if handler is None:
                self.dropped += 1
            else:
                self._handle(handler, str(sample.key_expr), sample.payload.to_bytes())
            n += 1
        return n

    def sweep(self, final: bool = False) -> int:
        """Handle everything waiting now (in an off window of the duty cycle: drop it, but
        for the ``always`` subscriptions); returns how many samples."""
        n = 0
        with self._lock:
            off = self.discarding or (not final and self.off_window())
            while True:
                try:
                    handler, key, payload = self._q.get_nowait()
                except queue.Empty:
                    break
                if off:
                    self.dropped += 1
                else:
                    self._handle(handler, key, payload)
                n += 1
            for sub, handler, always, ring in self._subs:
                keep = always and not self.discarding
                got = self._drain(sub, None if off and not keep else handler)
                if ring and got >= ring:
                    self._ring_full()
                n += got
        if not off:
            self.max_backlog = max(self.max_backlog, n)
        return n

    def _ring_full(self) -> None:
        self.ring_full += 1
        now = time.monotonic()
        if now - self._ring_warned_s >= 60.0:  # at most a line a minute
            self._ring_warned_s = now
            log.warning(
                "viewer: behind, a stream channel was full (%d times so far): its oldest "
                "samples were dropped (a gap in the recording)",
                self.ring_full,
            )

    def discard(self) -> None:
        """From now on drop every sample unread (the channels keep being drained, so the
        session is never held up); returns once no handler runs any more."""
        self.discarding = True
        with self._lock:  # the sweep under way, if any, ends first
            pass

    def _run(self) -> None:
        while not self._stop.is_set():
            self.sweep()
            self._stop.wait(self._period_s)  # a sweep a period: batches cost less CPU

    def close(self, timeout_s: float = 30.0) -> None:
        """Stop the worker, then handle what is still waiting (call before undeclaring)."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout_s)
        self.sweep(final=True)  # the end of the run (its final tick) is always handled
