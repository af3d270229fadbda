"""The run report: SLAM plots per robot and merged (as the reference paper's Fig. 11/12) and a
``report.md`` with the metrics table, drawn from the files a run leaves in its folder.

Pure: matplotlib (Agg) and numpy, no Zenoh, no Rerun. Inputs read from ``run_dir``:
``<id>_est.tum`` and ``truth_<id>.tum`` (TUM: ``t x y z qx qy qz qw``), ``features_<id>.csv``
(header ``x_m,y_m``) and ``hazards.json`` (a list of ``Hazard.to_json_dict()`` objects).
"""

from __future__ import annotations

import json
import math
import warnings
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # headless: no display on a supervisor's machine
import matplotlib.pyplot as plt  # noqa: E402 - the backend must be chosen first
import numpy as np  # noqa: E402

from services.viewer.home import home_geometry  # noqa: E402
from shared.codec import DecodeError  # noqa: E402
from shared.messages import Hazard  # noqa: E402
from shared.scenario import Scenario  # noqa: E402

EST_COLOUR = "#1050e0"       # estimated trajectory: blue, as in the paper
TRUTH_COLOUR = "#808080"     # ground truth: dashed grey
FEATURE_COLOUR = "#e01010"   # feature map: red crosses
POSE_COLOUR = "#10a020"      # current pose: green triangle
HAZARD_COLOURS = {"fire": "#ff5000", "bottle": "#009696", "plate": "#b47800",
                  "misplaced_object": "#c800c8", "misaligned_furniture": "#784614"}
MERGED_COLOURS = [EST_COLOUR, "#00a0d2", "#5a3cc8", "#142c8c"]


@dataclass(frozen=True)
class Trajectory:
    t_s: np.ndarray
    xy_m: np.ndarray   # (N, 2)
    yaw_rad: np.ndarray


def read_tum(path: Path) -> Trajectory | None:
    """A TUM trajectory file, or None when it is missing, empty or malformed."""
    if not path.is_file():
        return None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # an empty file is "no trajectory", not a warning
            a = np.loadtxt(path, comments="#", ndmin=2, dtype=float)
    except ValueError:
        return None
    if a.size == 0 or a.shape[1] < 8:
        return None
    qx, qy, qz, qw = a[:, 4], a[:, 5], a[:, 6], a[:, 7]
    yaw = np.arctan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
    return Trajectory(a[:, 0], a[:, 1:3], yaw)


def read_features(path: Path) -> np.ndarray:
    """Feature-map points (N, 2); empty when the file is missing or has no rows."""
    if not path.is_file():
        return np.zeros((0, 2))
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # a header-only file is an empty map
            a = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2, dtype=float)
    except ValueError:
        return np.zeros((0, 2))
    return a[:, :2] if a.size else np.zeros((0, 2))


def read_hazards(path: Path) -> list[Hazard]:
    """The registry's hazards; entries that do not fit the schema are skipped."""
    if not path.is_file():
        return []
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError):
        return []
    out = []
    for item in data if isinstance(data, list) else []:
        try:
            out.append(Hazard.from_json_dict(item))
        except DecodeError:
            continue
    return out


def robot_ids_in(run_dir: Path, scenario: Scenario, metrics: dict) -> list[str]:
    ids = {r.id for r in scenario.robots} | set(metrics.get("robots", {}))
    ids |= {p.name[: -len("_est.tum")] for p in run_dir.glob("*_est.tum")}
    ids |= {p.name[len("truth_"): -len(".tum")] for p in run_dir.glob("truth_*.tum")}
    return sorted(ids)


def _draw_home(ax, scenario: Scenario) -> None:
    g = home_geometry(scenario)
    for name, (x0, y0, x1, y1) in g.rooms:
        ax.add_patch(plt.Rectangle((x0, y0), x1 - x0, y1 - y0, facecolor="#f4f4f4",
                                   edgecolor="none", zorder=0))
        ax.text(x0 + 0.1, y1 - 0.1, name, fontsize=8, color="#909090", va="top", zorder=1)
    for w, width in zip(g.walls, g.wall_widths_m, strict=True):
        ax.plot(w[:, 0], w[:, 1], color="#303030", linewidth=max(1.5, 30 * width),
                solid_capstyle="butt", zorder=2)
    for fp, label in zip(g.furniture, g.furniture_labels, strict=True):
        ax.fill(fp[:, 0], fp[:, 1], facecolor="#e8d8c0", edgecolor="#96643a", linewidth=1,
                zorder=2)
        c = fp[:-1].mean(axis=0)
        ax.text(c[0], c[1], label, fontsize=6, color="#6a4420", ha="center", va="center",
                zorder=3)
    x0, y0, x1, y1 = g.bounds()
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


def _draw_hazards(ax, hazards: list[Hazard]) -> None:
    for h in hazards:
        colour = "#b0b0b0" if h.state == "cleared" else HAZARD_COLOURS[h.hazard_type]
        ax.scatter([h.x_m], [h.y_m], s=90, marker="o", facecolors="none", edgecolors=colour,
                   linewidths=2, zorder=6)
        ax.annotate(f"{h.hazard_type} ({h.state})", (h.x_m, h.y_m), xytext=(6, 6),
                    textcoords="offset points", fontsize=7, color=colour, zorder=7)


def _draw_robot(ax, rid: str, est: Trajectory | None, truth: Trajectory | None,
                feats: np.ndarray, colour: str, label_prefix: str = "") -> None:
    if truth is not None:
        ax.plot(truth.xy_m[:, 0], truth.xy_m[:, 1], linestyle="--", color=TRUTH_COLOUR,
                linewidth=1.2, label=f"{label_prefix}ground truth", zorder=4)
    if len(feats):
        ax.scatter(feats[:, 0], feats[:, 1], marker="x", color=FEATURE_COLOUR, s=18,
                   linewidths=1, label=f"{label_prefix}features ({len(feats)})", zorder=5)
    if est is not None:
        ax.plot(est.xy_m[:, 0], est.xy_m[:, 1], color=colour, linewidth=2.0,
                label=f"{label_prefix}estimated", zorder=5)
        x, y = est.xy_m[-1]
        # a regular triangle's vertex points up (90 deg): turn it to the heading
        ax.scatter([x], [y], marker=(3, 0, math.degrees(est.yaw_rad[-1]) - 90), s=160,
                   color=POSE_COLOUR, edgecolors="#0a5010", zorder=8)
        ax.annotate(rid, (x, y), xytext=(8, -10), textcoords="offset points", fontsize=8,
                    color="#0a5010", zorder=8)


def _plot(path: Path, title: str, scenario: Scenario, robots: list[tuple], hazards: list[Hazard],
          truth_hazards: bool) -> Path:
    fig, ax = plt.subplots(figsize=(12.5, 6), dpi=110)
    try:
        _draw_home(ax, scenario)
        for i, (rid, est, truth, feats) in enumerate(robots):
            colour = MERGED_COLOURS[i % len(MERGED_COLOURS)] if len(robots) > 1 else EST_COLOUR
            _draw_robot(ax, rid, est, truth, feats, colour,
                        label_prefix=f"{rid} " if len(robots) > 1 else "")
        _draw_hazards(ax, hazards)
        if truth_hazards and scenario.hazards:
            xy = np.array([h.position_m for h in scenario.hazards])
            ax.scatter(xy[:, 0], xy[:, 1], marker="s", s=50, facecolors="none",
                       edgecolors="black", linewidths=0.8, label="true hazards", zorder=5)
        ax.set_title(title)
        handles, _ = ax.get_legend_handles_labels()
        if handles:
            ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, framealpha=0.9)
        fig.tight_layout()
        fig.savefig(path)
    finally:
        plt.close(fig)
    return path


def _fmt(v) -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.3f}"
    return str(v)


ROBOT_COLUMNS = [("distance_m", "distance (m)"), ("ate_rmse_m", "ATE RMSE (m)"),
                 ("ate_aligned_rmse_m", "ATE aligned (m)"), ("final_error_m", "final error (m)"),
                 ("rpe_per_m", "RPE per m"), ("dead_reckoning_ate_rmse_m", "dead reckoning (m)"),
                 ("collisions", "collisions")]
HAZARD_ROWS = [("reported", "reported"), ("truth", "in scenario"), ("matched", "matched"),
               ("false_positives", "false positives"), ("precision", "precision"),
               ("recall", "recall"), ("median_position_error_m", "median position error (m)"),
               ("registry_duplicates", "registry duplicates")]
RUN_ROWS = [("complete", "complete"), ("sim_time_s", "sim time (s)"),
            ("wall_time_s", "wall time (s)"), ("real_time_factor", "real-time factor")]


def _markdown(scenario: Scenario, metrics: dict, robot_ids: list[str], pngs: list[Path]) -> str:
    lines = [f"# nao-home run report: {scenario.name}", ""]
    robots = metrics.get("robots", {})
    lines += ["## Localization", "",
              "| robot | " + " | ".join(h for _, h in ROBOT_COLUMNS) + " |",
              "|---" * (len(ROBOT_COLUMNS) + 1) + "|"]
    for rid in robot_ids:
        r = robots.get(rid, {})
        lines.append(f"| {rid} | " + " | ".join(_fmt(r.get(k)) for k, _ in ROBOT_COLUMNS) + " |")
    hz = metrics.get("hazards", {})
    lines += ["", "## Hazards", "", "| metric | value |", "|---|---|"]
    lines += [f"| {h} | {_fmt(hz.get(k))} |" for k, h in HAZARD_ROWS]
    run = metrics.get("run", {})
    if run:
        lines += ["", "## Run", "", "| metric | value |", "|---|---|"]
        lines += [f"| {h} | {_fmt(run.get(k))} |" for k, h in RUN_ROWS]
    lines += ["", "## SLAM plots", "",
              "Blue: estimated trajectory; dashed grey: ground truth; red crosses: feature map; "
              "green triangle: current pose; circles: registry hazards (squares: true hazards).",
              ""]
    lines += [f"![{p.stem}]({p.name})" for p in pngs]
    lines += ["", "All numbers: `metrics.json` beside this file.", ""]
    return "\n".join(lines)


def make_report(run_dir: Path, scenario: Scenario, metrics: dict) -> list[Path]:
    """Write ``slam_<id>.png`` per robot, ``slam_merged.png`` and ``report.md`` into
    ``run_dir``; returns their paths (PNGs first, report.md last)."""
    run_dir = Path(run_dir)
    hazards = read_hazards(run_dir / "hazards.json")
    ids = robot_ids_in(run_dir, scenario, metrics)
    data = [(rid, read_tum(run_dir / f"{rid}_est.tum"), read_tum(run_dir / f"truth_{rid}.tum"),
             read_features(run_dir / f"features_{rid}.csv")) for rid in ids]
    pngs = []
    for rid, est, truth, feats in data:
        mine = [h for h in hazards if rid in h.robots]
        ate = metrics.get("robots", {}).get(rid, {}).get("ate_rmse_m")
        title = f"SLAM {rid}" + (f" (ATE RMSE {ate:.3f} m)" if isinstance(ate, float) else "")
        pngs.append(_plot(run_dir / f"slam_{rid}.png", title, scenario,
                          [(rid, est, truth, feats)], mine, truth_hazards=False))
    pngs.append(_plot(run_dir / "slam_merged.png", f"Merged map ({len(ids)} robots)", scenario,
                      data, hazards, truth_hazards=True))
    md = run_dir / "report.md"
    md.write_text(_markdown(scenario, metrics, ids, pngs))
    return [*pngs, md]
