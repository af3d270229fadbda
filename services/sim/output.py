"""Run outputs: ground-truth trajectories in TUM format and the sim's statistics JSON.

A patrol can run for days (issue #21), so neither grows in memory with the run: the truth
rows go to their files as they come (:class:`TruthLog`), and per-tick timings are kept in
fixed-size rings (:class:`Timings`) whose summaries still count every value."""

from __future__ import annotations

import json
from pathlib import Path
from typing import IO

import numpy as np

from shared.timings import Timings
from shared.tum import tum_line, write_tum

__all__ = ["Timings", "TruthLog", "jitter_ms", "summary_ms", "write_outputs", "write_stats"]


def summary_ms(values: list[float] | Timings) -> dict[str, float]:
    """n, mean and max over every value; p50 and p95 over the held ones (all of them unless
    a :class:`Timings` ring has wrapped)."""
    if not len(values):
        return {"n": 0, "mean": 0.0, "p50": 0.0, "p95": 0.0, "max": 0.0}
    if isinstance(values, Timings):
        a, n, mean, mx = values.values(), values.n, values.total / values.n, values.max
    else:
        a = np.asarray(values)
        n, mean, mx = int(a.size), float(a.mean()), float(a.max())
    return {
        "n": int(n),
        "mean": round(float(mean), 4),
        "p50": round(float(np.percentile(a, 50)), 4),
        "p95": round(float(np.percentile(a, 95)), 4),
        "max": round(float(mx), 4),
    }


def jitter_ms(errors_ms: list[float] | Timings, late_ms: float = 5.0) -> dict[str, float]:
    """Tick start error statistics (ms): p50, p99, max, mean |error|, and how many ticks
    started more than ``late_ms`` after their slot (over the held values of a ring)."""
    if not len(errors_ms):
        return {"n": 0, "p50": 0.0, "p99": 0.0, "max": 0.0, "mean_abs": 0.0, "late": 0}
    a = errors_ms.values() if isinstance(errors_ms, Timings) else np.asarray(errors_ms)
    return {
        "n": int(a.size),
        "p50": round(float(np.percentile(a, 50)), 4),
        "p99": round(float(np.percentile(a, 99)), 4),
        "max": round(float(a.max()), 4),
        "mean_abs": round(float(np.abs(a).mean()), 4),
        "late": int((a > late_ms).sum()),
    }


class TruthLog:
    """Each robot's true pose per tick, written to ``truth_<id>.tum`` in ``out_dir`` as it
    comes (the run folder's ground truth) instead of held until the end; without a folder
    nothing is kept."""

    def __init__(self, out_dir: Path | None, ids: list[str]):
        self.out_dir, self.rows = out_dir, dict.fromkeys(ids, 0)
        self._files: dict[str, IO[str]] = {}
        if out_dir is not None:
            out_dir.mkdir(parents=True, exist_ok=True)
            self._files = {rid: open(out_dir / f"truth_{rid}.tum", "w") for rid in ids}  # noqa: SIM115

    def add(self, rid: str, t_s: float, x: float, y: float, z: float, theta: float) -> None:
        self.rows[rid] += 1
        f = self._files.get(rid)
        if f is not None:
            f.write(tum_line(t_s, x, y, theta, z))

    def close(self) -> None:
        for f in self._files.values():
            f.close()
        self._files = {}


def write_outputs(out_dir: Path, trajectories: dict[str, list], stats: dict) -> None:
    """Whole trajectories held in memory and the statistics (short runs and tests)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    for rid, rows in trajectories.items():
        a = np.asarray(rows, float).reshape(-1, 5)  # rows of (t, x, y, z, yaw)
        write_tum(out_dir / f"truth_{rid}.tum", a[:, 0], a[:, 1], a[:, 2], a[:, 4], z=a[:, 3])
    write_stats(out_dir, stats)


def write_stats(out_dir: Path, stats: dict) -> None:
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "sim_stats.json").write_text(json.dumps(stats, indent=1))
