"""Room coverage, occupancy-grid accuracy and collisions: the supervisor on the default home
and on generated homes (services.sim.generator), one full run each, metrics from metrics.json.

    PYTHONPATH=. python benchmarks/coverage.py [--default-duration 600] [--seeds 0-9]
        [--generated-duration 300] [--skip-default] [--out runs/coverage] [--json out.json]
    PYTHONPATH=. python benchmarks/coverage.py --from-runs WORK --seeds 1-10 --json out.json
        (score the runs benchmarks/hazards.py left in its --work folder)

Runs are sequential (each is a whole system: router, registry, agents, sim) and expensive on
a small machine; ``--no-viewer`` unless ``--viewer``. Prints a table and writes JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from services.sim.generator import generate
from shared.net import free_port
from shared.scenario import DEFAULT_SCENARIO

FIELDS = ("coverage", "time_to_90_coverage_s", "occupancy_accuracy", "collisions", "distance_m")


def parse_seeds(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        if "-" in part:
            a, b = part.split("-")
            out += list(range(int(a), int(b) + 1))
        elif part:
            out.append(int(part))
    return out


def run_one(name: str, scenario: Path, duration_s: float, out: Path, viewer: bool) -> dict:
    run_dir = out / name
    argv = [
        sys.executable,
        "-m",
        "deploy.supervisor",
        "--scenario",
        str(scenario),
        "--duration",
        str(duration_s),
        "--out",
        str(run_dir),
        "--no-progress",
        "--router-endpoint",
        f"tcp/127.0.0.1:{free_port()}",
    ]
    if not viewer:
        argv.append("--no-viewer")
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    t0 = time.monotonic()
    proc = subprocess.run(argv, env=env, capture_output=True, text=True)
    wall = time.monotonic() - t0
    if proc.returncode != 0:
        return {
            "name": name,
            "error": f"exit {proc.returncode}",
            "stderr": proc.stderr[-2000:],
            "wall_s": round(wall, 1),
        }
    return collect(name, run_dir, duration_s, wall)


def collect(name: str, run_dir: Path, duration_s: float | None, wall: float | None) -> dict:
    """The coverage fields of one finished run folder (its metrics.json and sim_stats.json)."""
    metrics_path = run_dir / "metrics.json"
    if not metrics_path.is_file():
        return {"name": name, "error": "no metrics.json", "wall_s": wall}
    m = json.loads(metrics_path.read_text())
    robots = {
        rid: {k: r.get(k) for k in (*FIELDS, "coverage_over_time")}
        for rid, r in m.get("robots", {}).items()
    }
    stats = run_dir / "sim_stats.json"
    sim = json.loads(stats.read_text()) if stats.is_file() else {}
    for rid, r in robots.items():
        r["contact_ticks"] = sim.get("contact_ticks", {}).get(rid)
        r["object_clearance"] = object_clearance(run_dir, rid)
    return {
        "name": name,
        "run_dir": str(run_dir),
        "duration_s": duration_s,
        "wall_s": None if wall is None else round(wall, 1),
        "robots": robots,
    }


def object_clearance(run_dir: Path, rid: str) -> dict | None:
    """Ground-truth evaluation only: per scene object, the smallest gap between the robot's
    body and the object's radius over the run (negative = contact), nearest first."""
    truth = run_dir / f"truth_{rid}.tum"
    if not truth.is_file() or not (run_dir / "scenario.toml").is_file():
        return None
    import numpy as np

    from shared.robot_model import NAO
    from shared.scenario import load_scenario
    from shared.tum import read_tum

    sc = load_scenario(run_dir / "scenario.toml")
    _, x, y, _ = read_tum(truth)
    gaps = {
        o.name: round(
            float(
                np.hypot(x - o.center_m[0], y - o.center_m[1]).min()
                - NAO.body_radius_m
                - o.radius_m
            ),
            3,
        )
        for o in sc.objects
    }
    return dict(sorted(gaps.items(), key=lambda kv: kv[1])[:3])


def summarize(results: list[dict], prefix: str) -> dict:
    rows = [
        r
        for res in results
        if res["name"].startswith(prefix) and "robots" in res
        for r in res["robots"].values()
    ]

    def mean(k):
        vals = [r[k] for r in rows if r.get(k) is not None]
        return round(sum(vals) / len(vals), 4) if vals else None

    return {
        "robots": len(rows),
        "mean_coverage": mean("coverage"),
        "mean_occupancy_accuracy": mean("occupancy_accuracy"),
        "total_collisions": sum(r.get("collisions") or 0 for r in rows),
        "reached_90": sum(1 for r in rows if r.get("time_to_90_coverage_s") is not None),
    }


def print_table(results: list[dict]) -> None:
    print(
        f"{'run':<14}{'robot':<8}{'coverage':>9}{'t90 [s]':>9}{'accuracy':>9}{'coll':>6}"
        f"{'dist [m]':>9}{'wall [s]':>9}"
    )
    for res in results:
        if "robots" not in res:
            print(f"{res['name']:<14}{'-':<8} {res['error']}")
            continue
        for rid, r in res["robots"].items():

            def f(v, fmt):
                return format(v, fmt) if v is not None else "-"

            print(
                f"{res['name']:<14}{rid:<8}{f(r['coverage'], '.3f'):>9}"
                f"{f(r['time_to_90_coverage_s'], '.0f'):>9}{f(r['occupancy_accuracy'], '.3f'):>9}"
                f"{f(r['collisions'], 'd'):>6}{f(r['distance_m'], '.1f'):>9}{f(res['wall_s'], '.0f'):>9}"
                f"  {r.get('object_clearance')}"
            )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--default-duration", type=float, default=600.0, help="sim s, default home")
    p.add_argument("--generated-duration", type=float, default=300.0, help="sim s, each seed")
    p.add_argument("--seeds", default="0-9", help="generated homes, e.g. 0-9 or 1,4 ('' none)")
    p.add_argument("--skip-default", action="store_true")
    p.add_argument("--viewer", action="store_true", help="also record (slower)")
    p.add_argument("--out", type=Path, default=None, help="runs go here (default: a temp dir)")
    p.add_argument("--json", type=Path, default=None, help="write the results here")
    p.add_argument(
        "--from-runs",
        type=Path,
        default=None,
        help="do not run: score the run folders run_seed<N> already in this folder "
        "(e.g. the --work folder of benchmarks/hazards.py, which runs the same "
        "supervisor on the same generated homes)",
    )
    a = p.parse_args(argv)
    if a.from_runs:
        results = [
            collect(f"seed{seed}", a.from_runs / f"run_seed{seed}", None, None)
            for seed in parse_seeds(a.seeds)
        ]
        report = {"results": results, "generated": summarize(results, "seed")}
        print_table(results)
        print(json.dumps({"generated": report["generated"]}, indent=2))
        if a.json:
            a.json.write_text(json.dumps(report, indent=2))
        return 0
    out = a.out or Path(tempfile.mkdtemp(prefix="nao-coverage-"))
    out.mkdir(parents=True, exist_ok=True)
    results = []
    if not a.skip_default:
        results.append(run_one("default", DEFAULT_SCENARIO, a.default_duration, out, a.viewer))
        print_table(results[-1:])
    for seed in parse_seeds(a.seeds):
        path = out / f"gen_{seed}.toml"
        path.write_text(generate(seed).to_toml())
        results.append(run_one(f"seed{seed}", path, a.generated_duration, out, a.viewer))
        print_table(results[-1:])
    report = {
        "results": results,
        "default": summarize(results, "default"),
        "generated": summarize(results, "seed"),
    }
    print()
    print_table(results)
    print(json.dumps({"default": report["default"], "generated": report["generated"]}, indent=2))
    if a.json:
        a.json.write_text(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
