"""Fast JSON encoding of the sim's messages (IMU, odometry, sonar, truth, clock): the same
bytes as ``msg.encode()``, from :mod:`shared.fastencode` (the generic recursive ``to_dict``
cost ~3 ms of an 8-robot tick in the profile).
"""

from __future__ import annotations

from shared.fastencode import encode

__all__ = ["encode"]
