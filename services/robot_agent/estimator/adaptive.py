"""Innovation-based noise adaptation: the filter's own evidence that its noise model is off.

For a consistent EKF the normalised innovation squared of a d-dof measurement has mean d.
:class:`NoiseAdapter` keeps the mean NIS of the last ``window`` accepted sightings; once a
full window is in and its mean over d leaves the band [low, high], the process-noise scale
moves one ``step`` (up when the innovations are too large: the pose was more uncertain than
the filter thought; down when too small) within [min, max], and the window starts again, so
each change is judged on fresh evidence. Inside the band the scale does not move at all
(a consistent filter keeps exactly its configured noise).

The band is wide on purpose: gated (NIS above the gate dropped) and Huber-weighted sightings
bias the mean, and landmark errors are correlated; the aim is to catch a model that is off
by a factor of 2, not to chase noise.
"""

from __future__ import annotations

import math
from collections import deque


class NoiseAdapter:
    def __init__(
        self,
        dof: int,
        window: int,
        low: float,
        high: float,
        step: float,
        scale_min: float,
        scale_max: float,
    ):
        self.dof, self.window = dof, window
        self.low, self.high, self.step = low, high, step
        self.scale_min, self.scale_max = scale_min, scale_max
        self.scale = 1.0
        self._nis: deque[float] = deque(maxlen=max(window, 1))
        self.ups = self.downs = 0

    @property
    def enabled(self) -> bool:
        return self.window > 0

    def add(self, nis: float) -> bool:
        """One accepted innovation's NIS; True when the scale changed."""
        if not self.enabled or math.isnan(nis):
            return False
        self._nis.append(float(nis))
        if len(self._nis) < self.window:
            return False
        ratio = sum(self._nis) / (len(self._nis) * self.dof)
        new = self.scale
        if ratio > self.high:
            new = min(self.scale * self.step, self.scale_max)
        elif ratio < self.low:
            new = max(self.scale / self.step, self.scale_min)
        if new == self.scale:
            if ratio > self.high or ratio < self.low:
                self._nis.clear()  # at the limit: judge again on a fresh window
            return False
        self.ups += new > self.scale
        self.downs += new < self.scale
        self.scale = new
        self._nis.clear()
        return True

    def mean_ratio(self) -> float | None:
        if not self._nis:
            return None
        return sum(self._nis) / (len(self._nis) * self.dof)
