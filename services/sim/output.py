"""Run outputs: ground-truth trajectories in TUM format and the sim's statistics JSON."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from shared.tum import write_tum


def summary_ms(values: list[float]) -> dict[str, float]:
    if not values:
        return {"n": 0, "mean": 0.0, "p50": 0.0, "p95": 0.0, "max": 0.0}
    a = np.asarray(values)
    return {
        "n": int(a.size),
        "mean": round(float(a.mean()), 4),
        "p50": round(float(np.percentile(a, 50)), 4),
        "p95": round(float(np.percentile(a, 95)), 4),
        "max": round(float(a.max()), 4),
    }


def jitter_ms(errors_ms: list[float], late_ms: float = 5.0) -> dict[str, float]:
    """Tick start error statistics (ms): p50, p99, max, mean |error|, and how many ticks
    started more than ``late_ms`` after their slot."""
    if not errors_ms:
        return {"n": 0, "p50": 0.0, "p99": 0.0, "max": 0.0, "mean_abs": 0.0, "late": 0}
    a = np.asarray(errors_ms)
    return {
        "n": int(a.size),
        "p50": round(float(np.percentile(a, 50)), 4),
        "p99": round(float(np.percentile(a, 99)), 4),
        "max": round(float(a.max()), 4),
        "mean_abs": round(float(np.abs(a).mean()), 4),
        "late": int((a > late_ms).sum()),
    }


def write_outputs(out_dir: Path, trajectories: dict[str, list], stats: dict) -> None:
    out_dir.mkdir(parents=True, exist_ok=True)
    for rid, rows in trajectories.items():
        a = np.asarray(rows, float).reshape(-1, 5)  # rows of (t, x, y, z, yaw)
        write_tum(out_dir / f"truth_{rid}.tum", a[:, 0], a[:, 1], a[:, 2], a[:, 4], z=a[:, 3])
    (out_dir / "sim_stats.json").write_text(json.dumps(stats, indent=1))
