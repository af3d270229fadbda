"""Hazard detection over whole-system runs: precision, recall, fire/red confusions and
position error of the registry's hazards against each scenario's ground truth.

For each seed a home is generated (services.sim.generator.generate), written as TOML, and the
whole system is run through the supervisor as a subprocess (router, registry, agents, sim;
no viewer). The registry's final hazards (``hazards.json`` of the run folder) are scored with
evaluation.metrics.hazard_metrics (greedy nearest matching by type within 0.5 m).

Fire/red confusions (the paper's texture test, judged on the registry's output):
* ``red_as_fire``: a registry fire hazard within 0.5 m of a red non-fire object (red_box)
  and not within 0.5 m of a true fire;
* ``fire_missed``: a true fire with no registry fire hazard within 0.5 m (reported as
  nothing, or as something else). This also counts a fire the robots never saw: the
  per-scenario table says which.
``fire_red_confusions`` is their sum.

It cannot flatter (issue #19): every registry hazard that matches no true hazard is a false
positive, duplicates included; a run that failed or did not finish (no hazards.json, a
non-zero exit) counts every true hazard of its home as missed; per class it reports
precision, recall and the time to first detection (the registry's ``first_seen_t_s`` of the
matched hazard; missed hazards count as never); the hard negatives (fire look-alikes and
clutter: shared.scenario.FIRE_LOOKALIKES, CLUTTER) are scored apart: how many were ever
reported (a hazard that matches no truth within 0.5 m of one's footprint: a 1.4 m rug's
reports land far from its centre) and as what. Seeds in
evaluation/tuning_seeds.py are refused.

    PYTHONPATH=. python benchmarks/hazards.py --seeds 1-10 --duration 300 --json OUT
    PYTHONPATH=. python benchmarks/hazards.py --scenario scenarios/default_home.toml --duration 120
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from evaluation.metrics import HAZARD_MATCH_RADIUS_M, hazard_metrics
from evaluation.tuning_seeds import refused
from services.sim.generator import generate
from shared.net import free_port
from shared.scenario import CLUTTER, FIRE_LOOKALIKES, Scenario, load_scenario

REPO = Path(__file__).resolve().parent.parent


def parse_seeds(text: str) -> list[int]:
    """ "1-10" -> [1..10]; "1,3,5" and "2" also work."""
    out: list[int] = []
    for part in text.split(","):
        a, _, b = part.strip().partition("-")
        out.extend(range(int(a), int(b) + 1) if b else [int(a)])
    return out


def run_system(scenario_path: Path, out_dir: Path, duration_s: float, timeout_s: float) -> dict:
    """Run the supervisor on one scenario; returns {returncode, wall_s}."""
    cmd = [
        sys.executable,
        "-m",
        "deploy.supervisor",
        "--scenario",
        str(scenario_path),
        "--duration",
        str(duration_s),
        "--out",
        str(out_dir),
        "--router-endpoint",
        f"tcp/127.0.0.1:{free_port()}",
        "--no-progress",
        "--no-viewer",
    ]
    env = dict(os.environ, PYTHONPATH=str(REPO), MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    t0 = time.monotonic()
    with open(out_dir.parent / f"{out_dir.name}.log", "w") as log:
        proc = subprocess.Popen(
            cmd, cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True
        )
        try:
            rc = proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, 15)
            rc = proc.wait(timeout=60)
    return {"returncode": rc, "wall_s": round(time.monotonic() - t0, 1)}


def confusions(hazards: list[dict], sc: Scenario, radius_m: float = HAZARD_MATCH_RADIUS_M) -> dict:
    live = [h for h in hazards if h.get("state") != "cleared"]
    fires = [(h["x_m"], h["y_m"]) for h in live if h["hazard_type"] == "fire"]
    true_fires = [t.position_m for t in sc.hazards if t.type == "fire"]
    reds = [o.center_m for o in sc.objects if o.kind == "red_box"]
    red_as_fire = sum(
        1
        for f in fires
        if any(math.dist(f, r) <= radius_m for r in reds)
        and not any(math.dist(f, t) <= radius_m for t in true_fires)
    )
    fire_missed = sum(1 for t in true_fires if not any(math.dist(f, t) <= radius_m for f in fires))
    return {
        "red_as_fire": red_as_fire,
        "fire_missed": fire_missed,
        "fire_red_confusions": red_as_fire + fire_missed,
    }


def score(hazards: list[dict], sc: Scenario) -> dict:
    m = hazard_metrics(hazards, sc)
    m.update(confusions(hazards, sc))
    live = {h["hazard_id"]: h for h in hazards if h.get("state") != "cleared"}
    # Duplicates are false positives too: every report not matched to a truth.
    m["false_positives"] = len(live) - m["matched"]
    m["registry_duplicates_in_fp"] = m["registry_duplicates"]
    rep = m["matched"] + m["false_positives"]
    m["precision"] = m["matched"] / rep if rep else None
    for mt in m["matches"]:
        mt["first_seen_t_s"] = live[mt["hazard_id"]].get("first_seen_t_s")
    m["hard_negatives"] = hard_negatives(list(live.values()), m, sc)
    return m


def failed_run(sc: Scenario, why: str) -> dict:
    """A run without a result: every true hazard missed, nothing reported."""
    per_class: dict[str, dict] = {}
    for t in sc.hazards:
        pc = per_class.setdefault(t.type, {"truth": 0, "reported": 0, "matched": 0})
        pc["truth"] += 1
    n_neg = sum(1 for o in sc.objects if o.kind in FIRE_LOOKALIKES + CLUTTER)
    return {
        "failed": why,
        "reported": 0,
        "truth": len(sc.hazards),
        "matched": 0,
        "false_positives": 0,
        "registry_duplicates": 0,
        "precision": None,
        "recall": 0.0,
        "red_as_fire": 0,
        "fire_missed": sum(1 for t in sc.hazards if t.type == "fire"),
        "fire_red_confusions": sum(1 for t in sc.hazards if t.type == "fire"),
        "per_class": per_class,
        "matches": [],
        "hard_negatives": {"objects": n_neg, "reported": 0, "as": {}, "by_kind": {}},
    }


# Half the longest side of the flat hard negatives (services/sim/world.py's sizes at scale 1),
# whose floor footprint radius is 0 (walked over, or on a wall): a report anywhere on a 1.4 m
# rug is the rug's.
FLAT_HALF_LENGTH_M = {"rug": 0.7, "sweater": 0.24, "poster": 0.4}


def _extent_m(o) -> float:
    return max(o.radius_m, FLAT_HALF_LENGTH_M.get(o.kind, 0.0) * o.scale)


def hard_negatives(live: list[dict], m: dict, sc: Scenario) -> dict:
    """Hard-negative objects ever reported: an unmatched registry hazard within the match
    radius of one's footprint (its centre distance minus its half length; each object counts
    once; 'as' counts the reports' types)."""
    matched = {mt["hazard_id"] for mt in m["matches"]}
    negs = [o for o in sc.objects if o.kind in FIRE_LOOKALIKES + CLUTTER]
    by_kind: dict[str, dict] = {}
    as_type: dict[str, int] = {}
    hit_objects = 0
    for o in negs:
        bk = by_kind.setdefault(o.kind, {"objects": 0, "reported": 0})
        bk["objects"] += 1
        hits = [
            h
            for h in live
            if h["hazard_id"] not in matched
            and math.dist((h["x_m"], h["y_m"]), o.center_m) <= HAZARD_MATCH_RADIUS_M + _extent_m(o)
        ]
        if hits:
            hit_objects += 1
            bk["reported"] += 1
            for h in hits:
                key = f"{o.kind}->{h['hazard_type']}"
                as_type[key] = as_type.get(key, 0) + 1
    return {"objects": len(negs), "reported": hit_objects, "as": as_type, "by_kind": by_kind}


def aggregate(results: list[dict]) -> dict:
    """Pooled counts over scenarios (each true hazard and each report weighs the same)."""
    errors = [mt["error_m"] for r in results for mt in r["matches"]]
    tp = sum(r["matched"] for r in results)
    fp = sum(r["false_positives"] for r in results)
    truth = sum(r["truth"] for r in results)
    per_class: dict[str, dict] = {}
    for r in results:
        for cls, c in r["per_class"].items():
            pc = per_class.setdefault(cls, {"truth": 0, "reported": 0, "matched": 0, "errors": []})
            pc["truth"] += c["truth"]
            pc["reported"] += c["reported"]
            pc["matched"] += c["matched"]
        for mt in r["matches"]:
            per_class[mt["type"]]["errors"].append(mt["error_m"])
    firsts: dict[str, list[float]] = {}
    for r in results:
        for mt in r["matches"]:
            if mt.get("first_seen_t_s") is not None:
                firsts.setdefault(mt["type"], []).append(float(mt["first_seen_t_s"]))
    for cls, pc in per_class.items():
        f = firsts.get(cls, [])
        pc["median_first_detection_s"] = float(np.median(f)) if f else None
        pc["max_first_detection_s"] = float(np.max(f)) if f else None
    neg: dict = {"objects": 0, "reported": 0, "as": {}, "by_kind": {}}
    for r in results:
        hn = r["hard_negatives"]
        neg["objects"] += hn["objects"]
        neg["reported"] += hn["reported"]
        for k, v in hn["as"].items():
            neg["as"][k] = neg["as"].get(k, 0) + v
        for k, v in hn["by_kind"].items():
            bk = neg["by_kind"].setdefault(k, {"objects": 0, "reported": 0})
            bk["objects"] += v["objects"]
            bk["reported"] += v["reported"]
    neg["reported_as_fire"] = sum(v for k, v in neg["as"].items() if k.endswith("->fire"))
    for pc in per_class.values():
        e = pc.pop("errors")
        pc["precision"] = pc["matched"] / pc["reported"] if pc["reported"] else None
        pc["recall"] = pc["matched"] / pc["truth"] if pc["truth"] else None
        pc["median_position_error_m"] = float(np.median(e)) if e else None
        pc["p90_position_error_m"] = float(np.percentile(e, 90)) if e else None
    return {
        "scenarios": len(results),
        "failed_runs": sum(1 for r in results if r.get("failed")),
        "hard_negatives": neg,
        "truth": truth,
        "matched": tp,
        "false_positives": fp,
        "registry_duplicates": sum(r["registry_duplicates"] for r in results),
        "precision": tp / (tp + fp) if tp + fp else None,
        "recall": tp / truth if truth else None,
        "red_as_fire": sum(r["red_as_fire"] for r in results),
        "fire_missed": sum(r["fire_missed"] for r in results),
        "fire_red_confusions": sum(r["fire_red_confusions"] for r in results),
        "median_position_error_m": float(np.median(errors)) if errors else None,
        "p90_position_error_m": float(np.percentile(errors, 90)) if errors else None,
        "per_class": per_class,
    }


def _f(v, nd=2) -> str:
    return "-" if v is None else f"{v:.{nd}f}"


def print_table(agg: dict, per_scenario: dict) -> None:
    print(
        f"{'scenario':<22} {'truth':>5} {'found':>5} {'FP':>3} {'dup':>3} {'prec':>5} "
        f"{'recall':>6} {'fire/red':>8} {'med m':>6} {'p90 m':>6}"
    )
    for name, r in per_scenario.items():
        if r.get("failed"):
            print(f"{name:<22} FAILED ({r['failed']}): all {r['truth']} hazards counted missed")
            continue
        print(
            f"{name:<22} {r['truth']:>5} {r['matched']:>5} {r['false_positives']:>3} "
            f"{r['registry_duplicates']:>3} {_f(r['precision']):>5} {_f(r['recall']):>6} "
            f"{r['fire_red_confusions']:>8} {_f(r['median_position_error_m']):>6} "
            f"{_f(r['p90_position_error_m']):>6}"
        )
    print(
        f"{'ALL':<22} {agg['truth']:>5} {agg['matched']:>5} {agg['false_positives']:>3} "
        f"{agg['registry_duplicates']:>3} {_f(agg['precision']):>5} {_f(agg['recall']):>6} "
        f"{agg['fire_red_confusions']:>8} {_f(agg['median_position_error_m']):>6} "
        f"{_f(agg['p90_position_error_m']):>6}"
    )
    print(
        f"\n{'class':<22} {'truth':>5} {'rep':>5} {'hit':>5} {'prec':>5} {'recall':>6} "
        f"{'med m':>6} {'p90 m':>6} {'t1 med s':>8} {'t1 max s':>8}"
    )
    for cls, c in agg["per_class"].items():
        print(
            f"{cls:<22} {c['truth']:>5} {c['reported']:>5} {c['matched']:>5} "
            f"{_f(c['precision']):>5} {_f(c['recall']):>6} {_f(c['median_position_error_m']):>6} "
            f"{_f(c['p90_position_error_m']):>6} {_f(c['median_first_detection_s'], 0):>8} "
            f"{_f(c['max_first_detection_s'], 0):>8}"
        )
    hn = agg["hard_negatives"]
    print(
        f"\nhard negatives: {hn['reported']} of {hn['objects']} ever reported "
        f"({hn['reported_as_fire']} reports as fire); as: {hn['as'] or '-'}"
    )
    for k, v in sorted(hn["by_kind"].items()):
        print(f"  {k:<12} {v['reported']}/{v['objects']} reported")
    print(
        f"\nfire/red confusions: {agg['fire_red_confusions']} "
        f"(red_as_fire {agg['red_as_fire']}, fire_missed {agg['fire_missed']})"
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="", help="generated homes, e.g. 1-10 or 1,4,7")
    ap.add_argument("--scenario", action="append", default=[], help="a scenario TOML (repeatable)")
    ap.add_argument("--duration", type=float, default=120.0, help="sim seconds per run")
    ap.add_argument(
        "--work", default="", help="folder for scenarios and run folders (default: temp)"
    )
    ap.add_argument(
        "--rescore", action="store_true", help="do not run: score the run folders already in --work"
    )
    ap.add_argument("--json", default="")
    args = ap.parse_args(argv)
    work = Path(args.work or tempfile.mkdtemp(prefix="hazards_bench_"))
    work.mkdir(parents=True, exist_ok=True)
    jobs: list[tuple[str, Path]] = []
    seeds = parse_seeds(args.seeds) if args.seeds else []
    bad = refused(seeds)
    if bad:
        ap.error(f"seeds {bad} are tuning/test seeds (evaluation/tuning_seeds.py): not scored")
    for seed in seeds:
        path = work / f"seed{seed}.toml"
        if not args.rescore:
            path.write_text(generate(seed).to_toml())
        jobs.append((f"seed{seed}", path))
    for s in args.scenario:
        jobs.append((Path(s).stem, Path(s).resolve()))
    if not jobs:
        ap.error("give --seeds and/or --scenario")
    per_scenario: dict[str, dict] = {}
    for name, path in jobs:
        sc = load_scenario(path)
        run_dir = work / f"run_{name}"
        info = {"wall_s": None, "returncode": None}
        if not args.rescore:
            print(f"[{name}] running {args.duration:.0f} sim s ...", flush=True)
            info = run_system(path, run_dir, args.duration, timeout_s=60 + 20 * args.duration)
        hz_path = run_dir / "hazards.json"
        if not hz_path.is_file() or info["returncode"] not in (0, None):
            why = f"rc {info['returncode']}" + ("" if hz_path.is_file() else ", no hazards.json")
            per_scenario[name] = {**failed_run(sc, why), **info}
            print(f"[{name}] FAILED ({why}): counted as all missed", flush=True)
            continue
        r = score(json.loads(hz_path.read_text()), sc)
        r.update(info)
        r["false_reports"] = _false_reports(json.loads(hz_path.read_text()), r)
        per_scenario[name] = r
        print(
            f"[{name}] {r['matched']}/{r['truth']} found, {r['false_positives']} false, "
            f"wall {info['wall_s']} s",
            flush=True,
        )
    ok = list(per_scenario.values())  # failed runs included: they count as misses
    agg = aggregate(ok) if ok else {}
    if agg:
        print()
        print_table(agg, per_scenario)
    from benchmarks.sim_speed import machine_reference_ms

    ref_ms = machine_reference_ms()
    result = {
        "duration_s": args.duration,
        "work": str(work),
        "machine_ref_ms": round(ref_ms, 1),
        **agg,
        "per_scenario": per_scenario,
    }
    print(f"machine_ref_ms {ref_ms:.1f}")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2))
    return 0 if ok and not agg.get("failed_runs") else 1


def _false_reports(hazards: list[dict], r: dict) -> list[dict]:
    """The reports that matched nothing (for diagnosis): type, position, robots, info."""
    matched = {m["hazard_id"] for m in r["matches"]}
    return [
        {
            "hazard_id": h["hazard_id"],
            "type": h["hazard_type"],
            "xy": [round(h["x_m"], 2), round(h["y_m"], 2)],
            "robots": h.get("robots"),
            "info": h.get("info", ""),
        }
        for h in hazards
        if h.get("state") != "cleared" and h["hazard_id"] not in matched
    ]


if __name__ == "__main__":
    raise SystemExit(main())
