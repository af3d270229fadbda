"""Service logs that rotate: each child's stdout and stderr go through a pipe to a thread of
the supervisor that writes ``logs/<service>.log`` and, past ``max_bytes``, renames it
``<service>.log.1`` (the older ones shift to ``.2`` ... ``.<keep>``, the oldest is deleted)
and starts a fresh file. The cut falls at a line end, so no line is split between files,
and the writer is the supervisor alone, so renaming loses nothing (a child writing into a
file that another process renames or truncates would).
"""

from __future__ import annotations

import os
import threading
from pathlib import Path


class RotatingLog:
    """A log file written in byte chunks, rotated at line ends; thread-safe."""

    def __init__(self, path: str | Path, max_bytes: int, keep: int):
        if max_bytes < 1024:
            raise ValueError(f"max_bytes must be >= 1024, got {max_bytes}")
        if keep < 1:
            raise ValueError(f"keep must be >= 1, got {keep}")
        self.path = Path(path)
        self.max_bytes, self.keep = max_bytes, keep
        self.rotations = 0
        self._lock = threading.Lock()
        self._file = self.path.open("ab")
        self._size = self._file.tell()

    def write(self, data: bytes) -> None:
        with self._lock:
            while data:
                room = self.max_bytes - self._size
                if len(data) <= room:
                    self._put(data)
                    return
                # as much as fits, up to its last line end (a line longer than the whole
                # file's limit is cut where the limit falls)
                cut = data.rfind(b"\n", 0, max(room, 0)) + 1
                if cut == 0 and self._size == 0:
                    cut = room
                self._put(data[:cut])
                data = data[cut:]
                self._rotate()

    def _put(self, data: bytes) -> None:
        self._file.write(data)
        self._file.flush()
        self._size += len(data)

    def _rotate(self) -> None:
        self._file.close()
        for i in range(self.keep, 0, -1):
            older = self.path.with_name(f"{self.path.name}.{i}")
            if i == self.keep:
                older.unlink(missing_ok=True)
            else:
                newer = self.path.with_name(f"{self.path.name}.{i + 1}")
                if older.exists():
                    os.replace(older, newer)
        os.replace(self.path, self.path.with_name(self.path.name + ".1"))
        self._file = self.path.open("ab")
        self._size = 0
        self.rotations += 1

    def note(self, text: str) -> None:
        """A line of the supervisor's own (restarts, for example)."""
        self.write(text.encode() + b"\n")

    def close(self) -> None:
        with self._lock:
            self._file.close()


def pipe_into(log: RotatingLog) -> tuple[int, threading.Thread]:
    """A pipe whose write end is for a child's stdout and stderr; a daemon thread copies what
    comes out of it into ``log`` until every writer has closed it. Returns the write end
    (close it in the parent once the child has it) and the thread."""
    r, w = os.pipe()

    def copy() -> None:
        with os.fdopen(r, "rb", buffering=0) as src:
            while chunk := src.read(65536):
                log.write(chunk)

    t = threading.Thread(target=copy, name=f"log-{log.path.stem}", daemon=True)
    t.start()
    return w, t
