"""One worker thread that runs the viewer's handlers in the order the samples arrived.

Zenoh's receive thread only copies the payload into a queue (``put``), so a slow Rerun call
(JPEG, PNG, edges) never holds up the session -- a blocked receive thread would push back
through the router on the sim's reliable, blocking publishers and slow the whole lockstep.
One consumer keeps the arrival order across keys: the final clock tick is handled after
everything published before it.
"""

from __future__ import annotations

import logging
import os
import queue
import threading
import time
from collections.abc import Callable
from typing import BinaryIO

from services.viewer.trace import write_sample
from shared.codec import DecodeError

log = logging.getLogger("nao_home.viewer")

Handler = Callable[[str, bytes], None]


class OrderedPump:
    """``put(handler, key, payload)`` from any thread; ``handler(key, payload)`` runs on the
    worker. DecodeError goes to ``on_bad(key, exc)``; any other exception is logged. With a
    ``trace`` file every sample is also written to it, in handling order (see trace.py)."""

    def __init__(
        self,
        on_bad: Callable[[str, Exception], None],
        trace: BinaryIO | None = None,
        batch_period_s: float = 0.0,
    ):
        self._on_bad = on_bad
        self._batch_period_s = batch_period_s
        self._trace = trace
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._stop = object()
        self.max_backlog = 0
        self.handled = 0
        self._thread = threading.Thread(target=self._run, name="viewer-pump", daemon=True)
        self._thread.start()

    def put(self, handler: Handler, key: str, payload: bytes) -> None:
        self._q.put((handler, key, payload))
        n = self._q.qsize()
        if n > self.max_backlog:
            self.max_backlog = n

    def cpu_s(self) -> float:
        """CPU seconds the worker thread has used (0 where the platform cannot tell)."""
        tid = self._thread.native_id
        try:
            text = open(f"/proc/self/task/{tid}/stat").read()  # noqa: SIM115, PTH123
        except OSError:
            return 0.0
        f = text[text.rindex(")") + 2 :].split()
        return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")

    @property
    def backlog(self) -> int:
        return self._q.qsize()

    def _run(self) -> None:
        while True:
            try:
                item = self._q.get_nowait()
            except queue.Empty:
                if self._batch_period_s > 0:
                    # Wake a few times a second for what has queued up, not once a sample:
                    # the same work costs ~1.5-2.5x the CPU when split by a sleep each time
                    # (cold caches), measured on this 2-core machine.
                    time.sleep(self._batch_period_s)
                item = self._q.get()
            if item is self._stop:
                return
            handler, key, payload = item
            if self._trace is not None:
                write_sample(self._trace, key, payload)
            try:
                handler(key, payload)
            except DecodeError as exc:
                self._on_bad(key, exc)
            except Exception:  # noqa: BLE001 - the viewer must outlive one bad message
                log.exception("viewer: handler for %s failed", key)
            self.handled += 1

    def close(self, timeout_s: float = 30.0) -> None:
        """Handle what is queued, then stop the worker."""
        self._q.put(self._stop)
        self._thread.join(timeout_s)
