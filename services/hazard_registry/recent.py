"""The registry's cache of recently stored alert payloads, bounded by count and by age.

A resend is byte-identical to the alert it repeats, so a payload seen before is acknowledged
without being decoded again. Resends come within the outbox's retry period, or after a
partition heals: minutes, not hours. Entries older than ``max_age_s`` are dropped, so the
cache plateaus at (alert rate x max age) within ``max_age_s`` of the start instead of
filling towards ``capacity`` for hours (the soak's slowly climbing registry). A resend older
than that is still recognised, by the fusion's per-alert sequence number, only after a decode.
"""

from __future__ import annotations

from collections import deque


class RecentPayloads:
    """payload -> (robot_id, alert_id, seq) of the last ``capacity`` payloads, none older
    than ``max_age_s`` (times given by the caller: monotonic seconds)."""

    def __init__(self, capacity: int, max_age_s: float):
        self.capacity, self.max_age_s = capacity, max_age_s
        self._ident: dict[bytes, tuple[str, str, int]] = {}
        self._added: deque[tuple[float, bytes]] = deque()  # insertion (= time) order

    def get(self, payload: bytes) -> tuple[str, str, int] | None:
        return self._ident.get(payload)

    def add(self, payload: bytes, ident: tuple[str, str, int], now_s: float) -> None:
        """Remember ``payload`` (a payload already known keeps its first time)."""
        if payload in self._ident:
            return
        self.expire(now_s)
        while len(self._ident) >= self.capacity:
            del self._ident[self._added.popleft()[1]]
        self._ident[payload] = ident
        self._added.append((now_s, payload))

    def expire(self, now_s: float) -> None:
        old, added = now_s - self.max_age_s, self._added
        while added and added[0][0] < old:
            del self._ident[added.popleft()[1]]

    def __len__(self) -> int:
        return len(self._ident)


__all__ = ["RecentPayloads"]
