"""SQLite persistence of the registry's state (standard library only, no Zenoh).

Two tables: ``tracks`` (each robot track's latest alert and the hazard it feeds) and
``hazards`` (the published record, in creation order). The service writes every batch of
alerts in one transaction *before* it publishes or acknowledges anything (write-ahead), so a
registry killed with SIGKILL restarts with every hazard whose alerts it acknowledged.
WAL journal mode lets a commit cost one append instead of a rewrite of the database.
"""

from __future__ import annotations

import sqlite3
from collections.abc import Iterable
from pathlib import Path

from services.hazard_registry.fusion import Track
from shared.messages import Alert, Hazard

_SCHEMA = """
CREATE TABLE IF NOT EXISTS hazards (
    ord INTEGER PRIMARY KEY AUTOINCREMENT,
    hazard_id TEXT UNIQUE NOT NULL,
    body TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS tracks (
    robot_id TEXT NOT NULL,
    alert_id TEXT NOT NULL,
    seq INTEGER NOT NULL,
    hazard_id TEXT NOT NULL,
    body TEXT NOT NULL,
    PRIMARY KEY (robot_id, alert_id)
);
"""


class RegistryStore:
    """The registry's database; one writer (the service's worker thread)."""

    def __init__(self, path: str | Path, synchronous: str = "NORMAL"):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # check_same_thread off: opened in main, written by the worker thread only.
        self._db = sqlite3.connect(str(self.path), check_same_thread=False, isolation_level=None)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute(f"PRAGMA synchronous={synchronous}")
        self._db.executescript(_SCHEMA)

    def load(self) -> tuple[list[Hazard], list[Track]]:
        """Everything stored: hazards in creation order and every track."""
        hazards = [
            Hazard.decode(b.encode())
            for (b,) in self._db.execute("SELECT body FROM hazards ORDER BY ord")
        ]
        tracks = [
            Track(Alert.decode(b.encode()), hid)
            for hid, b in self._db.execute("SELECT hazard_id, body FROM tracks")
        ]
        return hazards, tracks

    def write(self, tracks: Iterable[Track], hazards: Iterable[Hazard]) -> None:
        """Store changed tracks and hazards in one transaction (one commit per batch)."""
        self.write_rows(
            [(t.alert, t.hazard_id, None) for t in tracks],
            [(h.hazard_id, h.encode()) for h in hazards],
        )

    def write_rows(
        self,
        tracks: Iterable[tuple[Alert, str, bytes | None]],
        hazards: Iterable[tuple[str, bytes]],
    ) -> None:
        """Like :meth:`write` with bodies already encoded: tracks as (alert, hazard_id, its
        JSON or None to encode it), hazards as (hazard_id, JSON)."""
        cur = self._db.cursor()
        cur.execute("BEGIN")
        try:
            cur.executemany(
                "INSERT INTO tracks (robot_id, alert_id, seq, hazard_id, body) "
                "VALUES (?, ?, ?, ?, ?) ON CONFLICT (robot_id, alert_id) DO UPDATE SET "
                "seq=excluded.seq, hazard_id=excluded.hazard_id, body=excluded.body",
                [
                    (a.robot_id, a.alert_id, a.seq, hid, (body or a.encode()).decode())
                    for a, hid, body in tracks
                ],
            )
            cur.executemany(
                "INSERT INTO hazards (hazard_id, body) VALUES (?, ?) "
                "ON CONFLICT (hazard_id) DO UPDATE SET body=excluded.body",
                [(hid, body.decode()) for hid, body in hazards],
            )
            cur.execute("COMMIT")
        except BaseException:
            cur.execute("ROLLBACK")
            raise

    def close(self) -> None:
        self._db.close()
