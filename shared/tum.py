"""TUM trajectory files, one format for every writer and reader: the agent's estimate and
dead reckoning (``<id>_est.tum``, ``<id>_odom.tum``), the sim's ground truth
(``truth_<id>.tum``) and evaluation, which reads them all (``evo`` reads them too).

A row is ``timestamp tx ty tz qx qy qz qw`` with a yaw-only quaternion (``qx = qy = 0``).
Every number has 9 decimals (nanoseconds, nanometres): more than any estimate needs, so
the file never rounds a score. No header line: streamed files are appended row by row
and tests count rows; readers skip ``#`` comments all the same.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np


def tum_line(t: float, x: float, y: float, theta: float, z: float = 0.0) -> str:
    """One TUM row (newline included) of a planar pose with yaw ``theta``."""
    return (
        f"{t:.9f} {x:.9f} {y:.9f} {z:.9f} 0 0 {math.sin(theta / 2):.9f} {math.cos(theta / 2):.9f}\n"
    )


def write_tum(path, t, x, y, theta, z=0.0) -> None:
    """Write a whole trajectory (arrays, or scalars broadcast to ``t``'s length)."""
    t = np.asarray(t, float).reshape(-1)
    n = len(t)
    x, y, th, zz = (np.broadcast_to(np.asarray(v, float), (n,)) for v in (x, y, theta, z))
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    rows = zip(t.tolist(), x.tolist(), y.tolist(), th.tolist(), zz.tolist(), strict=True)
    Path(path).write_text("".join(tum_line(*r) for r in rows))


def read_tum(path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Read a TUM trajectory; returns (t, x, y, theta) with theta the yaw of the quaternion.
    Raises OSError for a missing file and ValueError for one that is not 8 numeric columns."""
    d = np.loadtxt(path, comments="#", ndmin=2)
    if d.shape[1] != 8:
        raise ValueError(f"{path}: TUM rows need 8 columns, got {d.shape[1]}")
    qx, qy, qz, qw = d[:, 4], d[:, 5], d[:, 6], d[:, 7]
    yaw = np.arctan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
    return d[:, 0], d[:, 1], d[:, 2], yaw
