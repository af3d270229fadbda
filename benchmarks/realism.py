"""Realism benchmark (issue #18): the whole system under each realism profile, per profile
ATE, max error, NEES with its 95 % interval, hazard precision/recall per class, fire/red
confusions, coverage, collisions and the real-time factor, with ``ideal`` as the baseline
in the same run (the realism's cost in speed is the RTF against it).

For each seed a home is generated (services.sim.generator.generate, as benchmarks/hazards.py
does) and written once per profile with ``realism_profile`` set, then run through the
supervisor (benchmarks.hazards.run_system: router, registry, team map, two agents, sim; no
viewer). Scoring reuses the other benchmarks: benchmarks.slam_sim.analyse (ATE, NEES and
its bounds from the agents' pose/covariance history), benchmarks.hazards.score/aggregate
(registry hazards against the truth, fire/red confusions), the run's metrics.json (max
error, coverage) and sim_stats.json (RTF, collisions, what the profile did).

    PYTHONPATH=. MUJOCO_GL=egl python benchmarks/realism.py --profiles ideal nao harsh \\
        --seeds 11 12 --duration 180 --json out/realism.json

``--variant NAME=PROFILE:GROUP.FIELD=V,...`` adds a row: a profile with single values
overridden through the scenario's ``[[realism]]`` rows (an ablation, e.g.
``nao_exact_start=nao:start.xy_std_m=0,start.yaw_std_deg=0``). ``--reuse`` keeps the run
folders of --work that already hold a metrics.json (only the missing runs are made).

Seeds: 1-10 are the tuning seeds of the other benchmarks and of this issue's diagnostics
(the default home too); report on others (11 and up). ``--rescore --work DIR`` re-reads the
run folders of an earlier run.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")
REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from benchmarks.hazards import aggregate, run_system, score  # noqa: E402
from benchmarks.slam_sim import analyse  # noqa: E402
from services.sim.generator import generate  # noqa: E402
from shared.scenario import RealismParam, load_scenario  # noqa: E402


def parse_variant(text: str) -> tuple[str, str, list[RealismParam]]:
    """``NAME=PROFILE:GROUP.FIELD=V,...`` -> (name, profile, override rows)."""
    name, _, rest = text.partition("=")
    prof, _, sets = rest.partition(":")
    rows = []
    for item in filter(None, sets.split(",")):
        k, _, v = item.partition("=")
        rows.append(RealismParam(k.strip(), float(v)))
    return name.strip(), prof.strip(), rows


def run_record(run: Path) -> dict:
    """One run folder's numbers (robots pooled where the table needs one value)."""
    metrics = json.loads((run / "metrics.json").read_text())
    stats = json.loads((run / "sim_stats.json").read_text())
    slam = analyse(run)
    robots = {}
    for rid, row in slam.items():
        m = metrics["robots"].get(rid, {})
        robots[rid] = {
            "distance_m": row.get("distance_m"),
            "ate_rmse_m": row.get("ate_rmse_m"),
            "max_error_m": m.get("max_error_m"),
            "nees_avg": row.get("nees_avg"),
            "nees_95_bounds": row.get("nees_95_bounds"),
            "nees_consistent": row.get("nees_consistent"),
        }
    return {
        "robots": robots,
        "coverage": metrics.get("team", {}).get("coverage"),
        "collisions": sum(stats.get("collisions", {}).values()),
        "rtf": stats.get("real_time_factor"),
        "realism": stats.get("realism"),
    }


def summarize(records: list[dict], hazard_scores: list[dict]) -> dict:
    """Per profile: worst robot ATE and max error, NEES inside its interval on how many
    robots, pooled hazards, mean coverage and RTF, total collisions."""
    robots = [r for rec in records for r in rec["robots"].values()]

    def worst(key: str):
        vals = [r[key] for r in robots if r.get(key) is not None]
        return max(vals) if vals else None

    inside = [r["nees_consistent"] for r in robots if r.get("nees_consistent") is not None]
    hz = aggregate(hazard_scores) if hazard_scores else {}
    cov = [rec["coverage"] for rec in records if rec.get("coverage") is not None]
    rtf = [rec["rtf"] for rec in records if rec.get("rtf")]
    return {
        "runs": len(records),
        "robots": len(robots),
        "distance_min_m": min((r["distance_m"] or 0.0) for r in robots) if robots else None,
        "ate_worst_m": worst("ate_rmse_m"),
        "ate_mean_m": float(np.mean([r["ate_rmse_m"] for r in robots])) if robots else None,
        "max_error_m": worst("max_error_m"),
        "nees": [(r["nees_avg"], r["nees_95_bounds"]) for r in robots],
        "nees_inside": f"{sum(inside)}/{len(inside)}",
        "precision": hz.get("precision"),
        "recall": hz.get("recall"),
        "per_class": hz.get("per_class", {}),
        "fire_red_confusions": hz.get("fire_red_confusions"),
        "coverage_mean": float(np.mean(cov)) if cov else None,
        "collisions": sum(rec["collisions"] for rec in records),
        "rtf_mean": float(np.mean(rtf)) if rtf else None,
    }


def _f(v, spec: str = ".3f") -> str:
    return "-" if v is None else format(v, spec)


def table(summary: dict[str, dict]) -> str:
    base = summary.get("ideal", {}).get("rtf_mean")
    head = (
        "profile  robots  min dist  ATE worst  ATE mean  max err  NEES in  prec   recall "
        "fire/red  coverage  coll  RTF    RTF/ideal"
    )
    lines = [head]
    for name, s in summary.items():
        rel = s["rtf_mean"] / base if base and s.get("rtf_mean") else None
        lines.append(
            f"{name:<8} {s['robots']:>6}  {_f(s['distance_min_m'], '7.1f')}m "
            f"{_f(s['ate_worst_m']):>9}  {_f(s['ate_mean_m']):>8}  {_f(s['max_error_m']):>7}  "
            f"{s['nees_inside']:>7}  {_f(s['precision'], '.2f'):>5}  {_f(s['recall'], '.2f'):>6} "
            f"{_f(s['fire_red_confusions'], 'd'):>8}  {_f(s['coverage_mean'], '.2f'):>8}  "
            f"{s['collisions']:>4}  {_f(s['rtf_mean'], '.2f'):>5}  {_f(rel, '.2f'):>9}"
        )
    for name, s in summary.items():
        cls = ", ".join(
            f"{c} P={_f(v['precision'], '.2f')} R={_f(v['recall'], '.2f')}"
            for c, v in sorted(s["per_class"].items())
        )
        lines.append(f"  {name} per class: {cls}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--profiles", nargs="+", default=["ideal", "nao", "harsh"])
    p.add_argument("--seeds", nargs="+", type=int, default=[11])
    p.add_argument("--duration", type=float, default=180.0, help="sim seconds per run")
    p.add_argument("--work", default="", help="folder for scenarios and run folders")
    p.add_argument("--rescore", action="store_true", help="score the runs already in --work")
    p.add_argument("--reuse", action="store_true", help="keep finished runs of --work")
    p.add_argument("--variant", action="append", default=[], help="NAME=PROFILE:G.F=V,...")
    p.add_argument("--json", default="")
    a = p.parse_args(argv)
    if "ideal" not in a.profiles:
        a.profiles.insert(0, "ideal")  # the baseline of the same run
    from benchmarks.sim_speed import machine_reference_ms

    ref_ms = machine_reference_ms()
    work = Path(a.work or tempfile.mkdtemp(prefix="realism_bench_"))
    work.mkdir(parents=True, exist_ok=True)
    per_run: dict[str, dict] = {}
    summary: dict[str, dict] = {}
    rows = [(prof, prof, []) for prof in a.profiles] + [parse_variant(v) for v in a.variant]
    for label, prof, overrides in rows:
        records, scores = [], []
        for seed in a.seeds:
            name = f"{label}_seed{seed}"
            path, run = work / f"{name}.toml", work / f"run_{name}"
            done = a.rescore or (a.reuse and (run / "metrics.json").is_file())
            if not done:
                sc = replace(generate(seed), realism_profile=prof, realism=overrides)
                path.write_text(sc.to_toml())
                print(f"[{name}] {a.duration:.0f} sim s ...", flush=True)
                info = run_system(path, run, a.duration, timeout_s=120 + 30 * a.duration)
            else:
                info = {}
            if not (run / "metrics.json").is_file():
                per_run[name] = {"error": f"no metrics.json ({info})"}
                print(f"[{name}] failed: {info}", flush=True)
                continue
            rec = run_record(run)
            hz = score(json.loads((run / "hazards.json").read_text()), load_scenario(path))
            rec.update(info, hazards={k: v for k, v in hz.items() if k != "matches"})
            per_run[name] = rec
            records.append(rec)
            scores.append(hz)
        summary[label] = summarize(records, scores)
    print()
    print(table(summary))
    print(f"machine_ref_ms {ref_ms:.1f}")
    if a.json:
        out = {
            "duration_s": a.duration,
            "seeds": a.seeds,
            "tuning_seeds": "1-10 and scenarios/default_home.toml (not reported here)",
            "machine_ref_ms": ref_ms,
            "summary": summary,
            "runs": per_run,
        }
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(out, indent=2, default=float))
    return 0 if all("error" not in r for r in per_run.values()) else 1


if __name__ == "__main__":
    raise SystemExit(main())
