"""Loader for UTIAS MR.CLAM data set folders (Leung et al., IJRR 2011), any of Datasets 1-9.

Reads ``Barcodes.dat``, ``Landmark_Groundtruth.dat`` and ``RobotN_{Odometry,Measurement,
Groundtruth}.dat``, gzipped or plain. Measurements name barcodes; they are mapped to subject
numbers here (robots 1-5, landmarks 6-20) and rows with barcodes in no table are dropped.
Odometry rows with duplicated timestamps keep the last command logged at that time.
"""

from __future__ import annotations

import gzip
from dataclasses import dataclass
from pathlib import Path

import numpy as np


def _read(folder: Path, name: str, cols: int) -> np.ndarray:
    for p in (folder / f"{name}.dat.gz", folder / f"{name}.dat"):
        if p.is_file():
            opener = gzip.open if p.suffix == ".gz" else open
            with opener(p, "rt") as fh:
                d = np.loadtxt(fh, comments="#", ndmin=2)
            if d.size == 0:
                return np.zeros((0, cols))
            if d.shape[1] < cols:
                raise ValueError(f"{p}: expected {cols} columns, got {d.shape[1]}")
            return d[:, :cols]
    raise FileNotFoundError(f"{folder}: no {name}.dat(.gz)")


@dataclass(frozen=True)
class RobotLog:
    """One robot's logs, times in UNIX seconds, sorted."""

    subject: int
    odom: np.ndarray  # (N, 3) t, v [m/s], w [rad/s]; unique times
    meas: np.ndarray  # (M, 4) t, subject, range [m], bearing [rad]
    gt: np.ndarray  # (G, 4) t, x, y, theta
    dropped_barcodes: int  # measurement rows with a barcode in no table
    duplicate_odom: int  # odometry rows removed because their timestamp repeated


@dataclass(frozen=True)
class Dataset:
    folder: Path
    barcode_to_subject: dict[int, int]
    landmarks: dict[int, tuple[float, float]]  # subject -> true (x, y), for evaluation only
    robots: dict[int, RobotLog]

    @property
    def robot_subjects(self) -> tuple[int, ...]:
        return tuple(sorted(self.robots))


def _dedupe_last(a: np.ndarray) -> tuple[np.ndarray, int]:
    order = np.argsort(a[:, 0], kind="stable")
    a = a[order]
    keep = np.append(a[1:, 0] != a[:-1, 0], True)  # last row of each timestamp run
    return a[keep], int((~keep).sum())


def load_dataset(folder: str | Path, robots: list[int] | None = None) -> Dataset:
    folder = Path(folder)
    bc = _read(folder, "Barcodes", 2).astype(int)
    barcode_to_subject = {int(b): int(s) for s, b in bc}
    lm = _read(folder, "Landmark_Groundtruth", 3)
    landmarks = {int(r[0]): (float(r[1]), float(r[2])) for r in lm}
    if robots is None:
        robots = [
            s
            for s in sorted(barcode_to_subject.values())
            if (folder / f"Robot{s}_Odometry.dat.gz").is_file()
            or (folder / f"Robot{s}_Odometry.dat").is_file()
        ]
    logs = {}
    for n in robots:
        odom, dup = _dedupe_last(_read(folder, f"Robot{n}_Odometry", 3))
        raw = _read(folder, f"Robot{n}_Measurement", 4)
        subj = np.array([barcode_to_subject.get(int(b), -1) for b in raw[:, 1]])
        ok = subj > 0
        meas = np.column_stack([raw[ok, 0], subj[ok], raw[ok, 2], raw[ok, 3]])
        meas = meas[np.argsort(meas[:, 0], kind="stable")]
        gt = _read(folder, f"Robot{n}_Groundtruth", 4)
        gt = gt[np.argsort(gt[:, 0], kind="stable")]
        logs[n] = RobotLog(n, odom, meas, gt, int((~ok).sum()), dup)
    return Dataset(folder, barcode_to_subject, landmarks, logs)
