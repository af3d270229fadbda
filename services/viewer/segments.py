"""Recording segments for long runs: the recording is cut every ``segment_sim_s`` of sim time.

The newest segment is always the recording's own file (``recording.rrd``); a finished one is
renamed ``recording.seg-0000.rrd``, ``recording.seg-0001.rrd``, ... (oldest first), then
compacted in the background (which writes its footer; a compaction still under way when the
viewer stops is ended, and the supervisor compacts that segment after the run:
:func:`finish_segments`). Every segment is valid on its own:
it carries the home, the robots' styles, the blueprint, the hazards as they stood and a full
feature map within ``map_every_s``. All segments share one recording id, so
``rerun recording.seg-*.rrd recording.rrd`` opens them as one recording. Finished segments
beyond ``segment_keep`` (count) or ``segment_keep_mb`` (total size) are deleted oldest first.
"""

from __future__ import annotations

import logging
import os
import re
import threading
from collections.abc import Callable
from pathlib import Path

import rerun_bindings

from services.viewer.repair import RepairError, kill_running, optimize_rrd, repair_rrd

log = logging.getLogger("nao_home.viewer")


def segment_path(out_path: str | Path, index: int) -> Path:
    """Where finished segment ``index`` (0: the run's first) of ``out_path`` lives."""
    p = Path(out_path)
    return p.with_name(f"{p.stem}.seg-{index:04d}{p.suffix}")


def finished_segments(out_path: str | Path) -> list[Path]:
    """The finished segments of ``out_path``, oldest first (the newest is ``out_path``)."""
    p = Path(out_path)
    pattern = re.compile(re.escape(p.stem) + r"\.seg-(\d{4,})" + re.escape(p.suffix) + "$")
    found = []
    for f in p.parent.glob(f"{p.stem}.seg-*{p.suffix}"):
        m = pattern.match(f.name)
        if m:
            found.append((int(m.group(1)), f))
    return [f for _, f in sorted(found)]


def retain(out_path: str | Path, keep: int, keep_mb: float) -> list[Path]:
    """Delete the oldest finished segments until at most ``keep`` remain (0: any number) and
    they hold at most ``keep_mb`` MB together (0: any size). Returns the deleted files."""
    segs = finished_segments(out_path)
    sizes = [f.stat().st_size / 1e6 for f in segs]
    deleted = []
    while segs and ((keep > 0 and len(segs) > keep) or (keep_mb > 0 and sum(sizes) > keep_mb)):
        f = segs.pop(0)
        sizes.pop(0)
        f.unlink(missing_ok=True)
        deleted.append(f)
    return deleted


class Segmenter:
    """Cuts the recording every ``every_s`` sim-seconds. ``close_current`` ends the stream of
    the current file (flushed, disconnected); ``open_next`` starts a new one on the same
    path and returns nothing. Both run on the caller's thread (the viewer's worker), so no
    message is logged between them."""

    def __init__(
        self,
        out_path: str | Path,
        every_s: float,
        keep: int,
        keep_mb: float,
        close_current: Callable[[], None],
        open_next: Callable[[], None],
        compact_timeout_s: Callable[[Path], float],
    ):
        self.out_path = Path(out_path)
        self.every_s = every_s
        self.keep, self.keep_mb = keep, keep_mb
        self._close_current, self._open_next = close_current, open_next
        self._timeout_of = compact_timeout_s
        existing = finished_segments(self.out_path)
        self.index = int(existing[-1].stem.rsplit("-", 1)[-1]) + 1 if existing else 0
        self.next_t_s = every_s if every_s > 0 else float("inf")
        self.cuts = 0
        self._workers: list[threading.Thread] = []
        self._stopping = threading.Event()

    def due(self, t_s: float) -> bool:
        return t_s >= self.next_t_s

    def cut(self, t_s: float) -> Path:
        """End the current segment at sim time ``t_s`` and start the next; the finished file
        is compacted and the retention applied in the background. Returns the finished file."""
        self._close_current()
        done = segment_path(self.out_path, self.index)
        os.replace(self.out_path, done)
        self._open_next()
        self.index += 1
        self.cuts += 1
        while self.next_t_s <= t_s:
            self.next_t_s += self.every_s
        for f in retain(self.out_path, self.keep, self.keep_mb):
            log.info("viewer: segment %s deleted (retention)", f.name)
        worker = threading.Thread(target=self._finish, args=(done,), name="segment", daemon=True)
        self._workers = [w for w in self._workers if w.is_alive()] + [worker]
        worker.start()
        return done

    def _finish(self, done: Path) -> None:
        if self._stopping.is_set():
            return
        try:
            finish_segment(done, self._timeout_of(done), self._stopping)
        except RepairError as exc:
            if exc.killed or self._stopping.is_set():
                log.info("viewer: segment %s left for the supervisor to compact", done.name)
            else:
                log.error("viewer: segment %s kept as written: %s", done.name, exc)

    def join(self, timeout_s: float) -> None:
        """Wait for the background compactions to end on their own."""
        for w in self._workers:
            w.join(timeout_s)

    def stop(self, timeout_s: float = 5.0) -> None:
        """At the end of the run: end the compactions under way (the supervisor finishes
        those segments once every service has stopped) and wait for their threads."""
        self._stopping.set()
        kill_running()
        for w in self._workers:
            w.join(timeout_s)


def finish_segment(path: Path, timeout_s: float, stopping: threading.Event | None = None) -> None:
    """Give a finished segment its footer: compact it, or if that fails, rewrite what can be
    read (a torn tail after a kill). Raises RepairError when neither works, or when
    ``stopping`` is set by the time the compaction failed (it was killed: no repair now)."""
    try:
        optimize_rrd(path, timeout_s)
    except RepairError as exc:
        if exc.killed or (stopping is not None and stopping.is_set()):
            raise  # stopped, not broken: finished after the run (finish_segments)
        log.warning("viewer: segment %s not compacted (%s); repairing it", path.name, exc)
        repair_rrd(path, timeout_s)
        path.with_name(path.name + ".damaged").unlink(missing_ok=True)


def finish_segments(out_path: str | Path, timeout_s_per_mb: float) -> list[Path]:
    """After the run: every finished segment still without its footer gets one (the
    viewer stopped while compacting it, or was killed). Returns those it could not finish."""
    failed = []
    for f in finished_segments(out_path):
        if rerun_bindings.check_for_rrd_footer(str(f)):
            continue
        try:
            finish_segment(f, 60.0 + timeout_s_per_mb * f.stat().st_size / 1e6)
        except RepairError as exc:
            log.error("segment %s kept as written: %s", f.name, exc)
            failed.append(f)
    return failed
