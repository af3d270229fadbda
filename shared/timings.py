"""Fixed-size rings of float timings: a process that runs for days (issue #21) keeps the
newest values of a per-tick or per-frame measurement, not every one, and still counts them
all (n, sum, max). float64 storage: 8 bytes a value instead of a Python float's 32."""

from __future__ import annotations

import numpy as np


class Timings:
    """Per-tick (or per-frame) timings: the newest ``keep`` values in a ring, and the count,
    sum and maximum of every value ever added (a day's run would otherwise hold millions)."""

    def __init__(self, keep: int):
        if keep < 1:
            raise ValueError("keep must be >= 1")
        self.keep = keep
        self._a = np.empty(0, np.float64)  # grows by doubling up to keep, then a ring
        self.n = 0  # values ever added
        self.total = 0.0
        self.max = -np.inf

    def append(self, v: float) -> None:
        i = self.n % self.keep
        if i >= len(self._a):
            grown = np.empty(min(self.keep, max(64, 2 * len(self._a))), np.float64)
            grown[: len(self._a)] = self._a
            self._a = grown
        self._a[i] = v
        self.n += 1
        self.total += v
        self.max = max(self.max, v)

    def __len__(self) -> int:
        """Values held (at most ``keep``)."""
        return min(self.n, self.keep)

    def values(self) -> np.ndarray:
        """The held values, oldest first."""
        k = len(self)
        if self.n <= self.keep:
            return self._a[:k].copy()
        i = self.n % self.keep
        return np.concatenate([self._a[i:k], self._a[:i]])

    def rounded(self, digits: int) -> list[float]:
        return [round(v, digits) for v in self.values().tolist()]
