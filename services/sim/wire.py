"""Fast JSON encoding of the sim's messages (IMU, odometry, sonar, truth, clock): the same
bytes as ``msg.encode()``, from :mod:`shared.fastencode` (the generic recursive ``to_dict``
was a visible part of an 8-robot tick; measurements: docs/experiments-sim.md).
"""

from __future__ import annotations

from shared.fastencode import encode

__all__ = ["encode"]
