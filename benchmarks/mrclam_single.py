"""MR.CLAM single-robot benchmark: the causal EKF-SLAM against causal GTSAM, the smoothed
EKF (RTS, and the iterated smoother) against batch GTSAM, and dead reckoning, per robot,
known and unknown correspondences, on slices of the log.

    PYTHONPATH=. python benchmarks/mrclam_single.py [DATASET_DIR] --json out/mrclam_single.json
        [--slices whole report late tune] [--known-only] [--no-cal]

Like for like: ``ekf_known`` (causal) with ``gtsam_causal`` (iSAM2, each keyframe's pose
read when it is added, odometry calibrated with the filter's calibration at that time:
evaluation/mrclam/gtsam_causal.py); ``ekf_rts``, ``ekf_ieks`` (the iterated extended Kalman
smoother, evaluation/mrclam/single_ieks.py) and ``ekf_rts_cal`` (offline) with ``gtsam``
(batch, given the filter's end-of-log calibration). Per robot: ATE RMSE (no alignment),
position NEES (2 for a consistent filter), CPU seconds; unknown correspondences also
landmarks made (15 true) and association errors (barcodes,
evaluation/mrclam/association_score.py) and lost events. ``unknown_rivals`` is the
unknown-correspondence filter with AssociationConfig.joint_rivals on (measured, not the
default). ``ekf_rts_cal``: ekf_rts started from a first pass's odometry calibration (as
GTSAM is given it; three passes over the log, offline). Baseline in the same run: dead
reckoning and GTSAM. Slices (s after the first odometry): ``tune`` 0-450 is where
association settings were chosen (issue #25); ``report`` 450-end and ``late`` 600-end were
not; ``whole`` is the issues' target. ekf_rts, ekf_ieks and gtsam_causal have no setting
fitted to the data (every slice reports them). DATASET_DIR defaults to
$NAO_HOME_MRCLAM_DIR or ../shared/datasets/mrclam6.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from benchmarks.mrclam import default_dataset
from benchmarks.sim_speed import machine_reference_ms
from evaluation.mrclam import runner as mrclam
from evaluation.mrclam.association_score import score
from evaluation.mrclam.data import load_dataset
from evaluation.mrclam.gtsam_batch import gtsam_batch
from evaluation.mrclam.gtsam_causal import gtsam_causal
from evaluation.mrclam.runs import MrclamConfig, dead_reckoning, ekf_slam
from evaluation.mrclam.single_ieks import ekf_slam_ieks
from evaluation.mrclam.single_rts import ekf_slam_rts

SLICES = {"whole": (0.0, 1e9), "tune": (0.0, 450.0), "report": (450.0, 1e9), "late": (600.0, 1e9)}


def _scored(tr, log, cfg, cpu: float) -> dict:
    m = mrclam.evaluate(tr, log, cfg)
    out = {"ate_rmse_m": m["ate_rmse_m"], "max_error_m": m["max_error_m"], "cpu_s": cpu}
    if "nees_pos" in m:
        out["nees_pos"] = m["nees_pos"]
        out["nees_pos_bounds_95"] = m["nees_pos_bounds_95"]
    return out


def _timed(fn):
    c0 = time.thread_time()
    r = fn()
    return r, time.thread_time() - c0


def run_robot(log, cfg: MrclamConfig, unknown: bool = True, cal: bool = True) -> dict:
    row: dict = {}
    dr, c = _timed(lambda: dead_reckoning(log, cfg))
    row["dead_reckoning"] = _scored(dr, log, cfg, c)
    known = mrclam.slam_config(True)
    (filt, smooth), c = _timed(lambda: ekf_slam_rts(log, cfg, known))
    row["ekf_known"] = _scored(filt, log, cfg, filt.extra["cpu_s"])
    row["ekf_rts"] = _scored(smooth, log, cfg, c)
    if cal:
        (_, smooth2), c = _timed(lambda: ekf_slam_rts(log, cfg, known, calibration_pass=True))
        row["ekf_rts_cal"] = _scored(smooth2, log, cfg, c)
    ie, c = _timed(lambda: ekf_slam_ieks(log, cfg, known))
    row["ekf_ieks"] = _scored(ie, log, cfg, c)
    row["ekf_ieks"]["passes"] = ie.extra["passes"]
    g, c = _timed(lambda: gtsam_batch(log, cfg, known, calibration=filt.extra["calibration"]))
    row["gtsam"] = _scored(g, log, cfg, c)
    track = filt.extra["calibration_track"]
    g, c = _timed(lambda: gtsam_causal(log, cfg, known, calibration_track=track))
    row["gtsam_causal"] = _scored(g, log, cfg, c)
    if not unknown:
        return row
    base = mrclam.slam_config(False)
    rivals = replace(base, association=replace(base.association, joint_rivals=True))
    for name, scfg in (("ekf_unknown", base), ("unknown_rivals", rivals)):
        tr, c = _timed(lambda s=scfg: ekf_slam(log, cfg, s, known=False))
        r = _scored(tr, log, cfg, c)
        x = tr.extra
        a = score(x["association"], x["merges"], x["landmark_map"].keys())
        r.update(
            landmarks=a["landmarks_made"],
            association_errors=a["association_errors"],
            accepted=a["accepted"],
            lost_events=x["monitor"]["lost_events"],
        )
        row[name] = r
    return row


KNOWN_COLS = (
    "dead_reckoning",
    "ekf_known",
    "gtsam_causal",
    "ekf_rts",
    "ekf_rts_cal",
    "ekf_ieks",
    "gtsam",
)
COLS = (*KNOWN_COLS, "ekf_unknown", "unknown_rivals")


def table(name: str, rows: dict) -> str:
    unknown = all("ekf_unknown" in r for r in rows.values())
    cols = [c for c in (COLS if unknown else KNOWN_COLS) if all(c in r for r in rows.values())]
    head = f"{'robot':>5}" + "".join(f"{c:>16}" for c in cols)
    lines = [
        f"## {name}: ATE RMSE m (NEES)",
        head + (f"{'lm/err':>12}{'rivals lm/err':>15}" if unknown else ""),
    ]
    for n, r in rows.items():
        cells = []
        for c in cols:
            nees = r[c].get("nees_pos")
            cells.append(
                f"{r[c]['ate_rmse_m']:>9.3f}" + (f" ({nees:4.1f})" if nees is not None else " " * 7)
            )
        if not unknown:
            lines.append(f"{n:>5}" + "".join(cells))
            continue
        u, v = r["ekf_unknown"], r["unknown_rivals"]
        lines.append(
            f"{n:>5}"
            + "".join(cells)
            + f"{u['landmarks']:>6}/{u['association_errors']:<5}"
            + f"{v['landmarks']:>9}/{v['association_errors']:<5}"
        )
    mean = [np.mean([r[c]["ate_rmse_m"] for r in rows.values()]) for c in cols]
    lines.append(f"{'mean':>5}" + "".join(f"{m:>9.3f}       " for m in mean))
    lines.append(
        "ekf_ieks passes: " + " ".join(str(r["ekf_ieks"]["passes"]) for r in rows.values())
    )
    cpu = {c: sum(r[c]["cpu_s"] for r in rows.values()) for c in cols}
    lines.append("CPU s (sum over robots): " + ", ".join(f"{c} {v:.1f}" for c, v in cpu.items()))
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("dataset_dir", nargs="?", type=Path, default=None)
    p.add_argument("--json", type=Path, default=Path("out/mrclam_single.json"))
    p.add_argument("--slices", nargs="+", default=list(SLICES), choices=list(SLICES))
    p.add_argument("--robots", type=int, nargs="+", default=[1, 2, 3, 4, 5])
    p.add_argument(
        "--known-only", action="store_true", help="skip the unknown-correspondence columns"
    )
    p.add_argument("--no-cal", action="store_true", help="skip the ekf_rts_cal column")
    args = p.parse_args(argv)
    folder = args.dataset_dir or default_dataset()
    if not folder.is_dir():
        print(f"MR.CLAM data not found at {folder} (set NAO_HOME_MRCLAM_DIR)", file=sys.stderr)
        return 2
    data = load_dataset(folder)
    cfg = MrclamConfig()
    results: dict = {"machine_ref_ms": machine_reference_ms(), "slices": {}}
    for name in args.slices:
        a, b = SLICES[name]
        rows = {
            n: run_robot(
                mrclam.slice_log(data.robots[n], a, b), cfg, not args.known_only, not args.no_cal
            )
            for n in args.robots
        }
        results["slices"][name] = rows
        print(table(f"{name} {SLICES[name]}", rows), flush=True)
    print(f"machine_ref_ms {results['machine_ref_ms']:.1f}")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(results, indent=2, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
