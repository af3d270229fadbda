"""The end of a run: repair the recording if its writer died, compute metrics.json, write
the report (PNG SLAM plots, report.md) and print a summary table a person can read."""

from __future__ import annotations

import json
import math
from pathlib import Path

from rich.console import Console
from rich.table import Table

from evaluation import metrics as run_metrics
from shared.scenario import Scenario


def _fmt(v, unit: str = "", digits: int = 2) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    if isinstance(v, float):
        return f"{v:.{digits}f}{unit}"
    return f"{v}{unit}"


def finish_run(sup, scenario: Scenario, ok: bool, wall_s: float) -> dict:
    run_dir: Path = sup.run_dir
    console = Console()
    rrd = run_dir / "recording.rrd"
    viewer = next((c for c in sup.children if c.name == "viewer"), None)
    if (
        viewer is not None
        and viewer.proc is not None
        and viewer.proc.returncode not in (0, None)
        and rrd.is_file()
    ):
        from services.viewer.repair import RepairError, repair_rrd

        try:
            repair_rrd(rrd)
            sup.note("recording.rrd repaired after the viewer did not stop cleanly")
        except RepairError as exc:
            sup.note(f"recording.rrd could not be repaired: {exc}")
    if viewer is not None:
        from services.viewer.config import COMPACT_S_PER_MB
        from services.viewer.segments import finish_segments

        for f in finish_segments(rrd, 3 * COMPACT_S_PER_MB):
            sup.note(f"{f.name} kept without footer (could not be compacted)")
    metrics = run_metrics.compute(run_dir, scenario, sup.robot_ids)
    metrics["run"] = {
        "complete": ok,
        "wall_time_s": round(wall_s, 2),
        "sim_time_s": round(sup.sim_t_s, 2),
        "real_time_factor": round(sup.sim_t_s / wall_s, 3) if wall_s > 0 else None,
        "restarts": {c.name: c.restarts for c in sup.children},
        "exit_codes": {
            c.name: c.exit_codes + ([c.proc.returncode] if c.proc else []) for c in sup.children
        },
        "events": sup.events,
    }
    (run_dir / "metrics.json").write_text(json.dumps(metrics, indent=2, default=str))
    try:
        from evaluation.report import make_report

        make_report(run_dir, scenario, metrics)
    except Exception as exc:  # noqa: BLE001 - a failed plot must not hide the metrics
        sup.note(f"report failed: {exc}")

    table = Table(title=f"nao-home run ({'complete' if ok else 'INCOMPLETE'})")
    for col in (
        "robot",
        "distance",
        "ATE RMSE",
        "final err",
        "dead reck.",
        "precision",
        "collisions",
    ):
        table.add_column(col, justify="right")
    for rid, r in metrics["robots"].items():
        table.add_row(
            rid,
            _fmt(r.get("distance_m"), " m"),
            _fmt(r.get("ate_rmse_m"), " m", 3),
            _fmt(r.get("final_error_m"), " m", 3),
            _fmt(r.get("dead_reckoning_ate_rmse_m"), " m", 3),
            _fmt(r.get("localization_precision"), "", 4),
            _fmt(r.get("collisions")),
        )
    console.print(table)
    hz = metrics["hazards"]
    console.print(
        f"hazards: {hz['reported']} registered, {hz['matched']}/{hz['truth']} true hazards found, "
        f"precision {_fmt(hz['precision'])}, recall {_fmt(hz['recall'])}, "
        f"median position error {_fmt(hz['median_position_error_m'], ' m')}, "
        f"duplicates {hz['registry_duplicates']}"
    )
    team = metrics.get("team") or {}
    if "coverage" in team:
        col = team.get("collisions", {})
        console.print(
            f"team: whole-home coverage {_fmt(team['coverage'])}, time to 95 % "
            f"{_fmt(team.get('time_to_95_coverage_s'), ' s', 1)}, redundant "
            f"{_fmt(team.get('redundant_coverage'))}, robot-robot collisions "
            f"{_fmt(col.get('robot_robot_collisions'))}, other collisions "
            f"{_fmt(col.get('other_collisions'))}"
        )
    run = metrics["run"]
    console.print(
        f"sim {run['sim_time_s']} s in {run['wall_time_s']} s wall "
        f"({_fmt(run['real_time_factor'], 'x real time')})"
    )
    console.print(f"run folder: {run_dir}")
    return metrics
