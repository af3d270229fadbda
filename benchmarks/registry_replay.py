"""Hazard consistency replay: the sim, every agent core and the registry's fusion in ONE
process, in lockstep, without Zenoh (deterministic for a scenario and seed).

It measures what the distributed run cannot see without reading ground truth inside an agent:

- NEES of every located observation (perception.locate), of every track the agents publish
  (their alerts) and of the registry's final hazards, against the scenario's true object
  positions (2 degrees of freedom: a consistent estimate has mean NEES ~2 and ~95 % of the
  values below 5.99);
- registry duplicates: ``evaluation.metrics.hazard_metrics`` (two hazards within 0.5 m of one
  true object) and ``same_object_duplicates`` (hazards of one type whose nearest true object
  within 1.0 m is the same: also catches a second hazard that is 0.5-1.0 m off);
- clears: hazards cleared by "gone" alerts, and among them those that are true hazards
  (``--remove NAME@T`` takes a scenario object out of the world at sim time T: its hazard
  should be cleared, no other).

The message flow is the service's: alerts go to the fusion, every changed hazard goes back
to every agent's ``on_hazard`` before the next tick (the registry answers in < 1 ms).

    PYTHONPATH=. MUJOCO_GL=egl python benchmarks/registry_replay.py [--scenario FILE]
        [--robots 2] [--duration 90] [--seed N] [--remove bottle-1@40] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from evaluation.metrics import hazard_metrics
from services.hazard_registry.fusion import HazardFusion
from services.robot_agent.config import AgentConfig
from services.robot_agent.core import AgentCore
from services.robot_agent.perception import locate
from services.sim.config import SimConfig
from services.sim.engine import Simulation
from shared.messages import ClockTick
from shared.robot_model import Intrinsics
from shared.scenario import DEFAULT_SCENARIO, Scenario, load_scenario

# Detector kind -> scenario object kind whose position it estimates.
_TRUTH_KIND = {
    "fire": "fire",
    "red_object": "red_box",
    "bottle": "bottle",
    "plate": "plate",
    "toy": "toy",
}
ASSOC_RADIUS_M = 1.0  # an observation farther than this from every true object is a false one
CHI2_95 = 5.991  # chi-square 2 dof, 95 %


def nees(err: np.ndarray, cov: np.ndarray) -> float:
    return float(err @ np.linalg.solve(np.asarray(cov, float).reshape(2, 2), err))


def nees_summary(values: list[float]) -> dict:
    if not values:
        return {"n": 0}
    v = np.asarray(values)
    return {
        "n": int(len(v)),
        "mean": round(float(v.mean()), 3),
        "median": round(float(np.median(v)), 3),
        "frac_below_chi2_95": round(float((v <= CHI2_95).mean()), 3),
    }


class Truth:
    """True object and hazard positions of a scenario (evaluation only)."""

    def __init__(self, sc: Scenario):
        self.objects = [(o.kind, np.array(o.center_m[:2], float), o.name) for o in sc.objects]
        self.hazards = [(h.type, np.array(h.position_m[:2], float), h.id) for h in sc.hazards]

    def nearest(self, kind: str, xy, table) -> tuple[str, np.ndarray, float] | None:
        best = None
        for k, p, name in table:
            if k != kind:
                continue
            d = float(np.hypot(*(np.asarray(xy) - p)))
            if d <= ASSOC_RADIUS_M and (best is None or d < best[2]):
                best = (name, p, d)
        return best


def same_object_duplicates(hazards: list[dict], truth: Truth) -> list[list[str]]:
    """Groups of live hazards (more than one) whose nearest true hazard is the same."""
    groups: dict[str, list[str]] = {}
    for h in hazards:
        if h["state"] == "cleared":
            continue
        m = truth.nearest(h["hazard_type"], (h["x_m"], h["y_m"]), truth.hazards)
        if m is not None:
            groups.setdefault(m[0], []).append(h["hazard_id"])
    return [g for g in groups.values() if len(g) > 1]


def _remove(sim: Simulation, name: str) -> int:
    """Sink a scenario object's geoms 20 m under the floor (out of every view)."""
    import mujoco

    n = 0
    for g in range(sim.model.ngeom):
        gname = mujoco.mj_id2name(sim.model, mujoco.mjtObj.mjOBJ_GEOM, g) or ""
        if gname == f"object/{name}" or gname.startswith(f"object/{name}/"):
            sim.model.geom_pos[g, 2] -= 20.0
            n += 1
    return n


def run(
    scenario: Scenario,
    robots: int,
    duration_s: float,
    seed: int,
    remove: dict[str, float] | None = None,
) -> dict:
    ids = [r.id for r in scenario.robots[:robots]]
    sim = Simulation(scenario, ids, SimConfig(), seed)
    remove = dict(remove or {})
    removed: dict[str, float] = {}
    src_of = {h.id: h.source for h in scenario.hazards}
    cfg = AgentConfig()
    cores = {}
    for r in scenario.robots[:robots]:
        cores[r.id] = AgentCore(
            r.id, cfg, r.start_m, math.radians(r.start_yaw_deg), scenario.plan(r.id)
        )
    fusion = HazardFusion()
    truth = Truth(scenario)
    obs_nees: dict[str, list[float]] = {}
    observations: list[dict] = []  # every located observation matched to a true object
    alert_nees: dict[str, list[float]] = {}
    gone_alerts: list[dict] = []
    # "robot:hazard" -> frames per absence status and the longest run of misses (a run goes
    # on through frames out of view; only a sighting ends it)
    absence: dict[str, dict] = {}
    cleared: dict[str, dict] = {}
    n_ticks = int(round(duration_s / sim.cfg.dt_s))
    t0 = time.perf_counter()
    for _ in range(n_ticks):
        for name, t_rm in list(remove.items()):
            if sim.t_s >= t_rm:
                if not _remove(sim, name):
                    raise SystemExit(f"--remove: no object {name!r} in the scenario")
                removed[name] = sim.t_s
                del remove[name]
        ts = sim.sense()
        clock = ClockTick(ts.tick, ts.t_s, sim.cfg.dt_s, robots=ids, sensors=ts.kinds)
        for rid, core in cores.items():
            rs = ts.robots[rid]
            core.on_odometry(rs.odometry)
            core.on_imu(rs.imu)
            if rs.sonar is not None:
                core.on_sonar(rs.sonar)
            if rs.camera is None:
                continue
            f = rs.camera
            pose = tuple(float(v) for v in core.ekf.pose)
            pcov = np.array(core.ekf.cov, float)
            alerts = core.on_camera(f)
            for hid, st in core.absence.last_view.status.items():
                a = absence.setdefault(f"{rid}:{hid}", {"run": 0, "longest_miss_run": 0})
                a[st] = a.get(st, 0) + 1
                a["run"] = a["run"] + 1 if st == "miss" else (0 if st == "seen" else a["run"])
                a["longest_miss_run"] = max(a["longest_miss_run"], a["run"])
            h, w = f.image.shape[:2]
            intr = Intrinsics.from_fovy(w, h, f.fovy_deg)
            for det in core.last_detections:
                loc = locate(det, pose, f.head_yaw_rad, f.head_pitch_rad, intr, pcov)
                if loc is None:
                    continue
                m = truth.nearest(_TRUTH_KIND.get(det.kind, det.kind), loc[0], truth.objects)
                if m is not None:
                    e = nees(loc[0] - m[1], loc[1])
                    obs_nees.setdefault(det.kind, []).append(e)
                    observations.append(
                        {
                            "robot": rid,
                            "t_s": f.t_s,
                            "kind": det.kind,
                            "object": m[0],
                            "range_m": round(math.dist(loc[0], pose[:2]), 3),
                            "err_m": [round(float(v), 4) for v in loc[0] - m[1]],
                            "cov": [round(float(v), 6) for v in np.ravel(loc[1])],
                            "nees": e,
                            # Inputs of locate, to re-run it offline with other noise models.
                            "px": [float(v) for v in det.contact_px],
                            "bbox": list(det.bbox),
                            "off": det.centre_offset_m,
                            "hgt": det.contact_height_m,
                            "pose": list(pose),
                            "pcov": pcov.ravel().tolist(),
                            "head": [f.head_yaw_rad, f.head_pitch_rad],
                            "img": [w, h, f.fovy_deg],
                            "truth_pose": [rs.truth.x_m, rs.truth.y_m, rs.truth.theta_rad],
                            "cmd": [core.last_cmd.vx_mps, core.last_cmd.wz_radps],
                            "truth_xy": m[1].tolist(),
                        }
                    )
            for a in alerts:
                if a.status == "gone":
                    gone_alerts.append(
                        {"robot": rid, "alert_id": a.alert_id, "t_s": a.t_s, "type": a.hazard_type}
                    )
                else:
                    m = truth.nearest(a.hazard_type, (a.x_m, a.y_m), truth.hazards)
                    if m is not None:
                        alert_nees.setdefault(a.hazard_type, []).append(
                            nees(np.array([a.x_m, a.y_m]) - m[1], a.cov)
                        )
                res = fusion.ingest(a)
                if a.status == "gone":
                    gone_alerts[-1].update(hazard_id=a.hazard_id, outcome=res.outcome)
                for hz in res.changed:
                    if hz.state == "cleared" and hz.hazard_id not in cleared:
                        m = truth.nearest(hz.hazard_type, (hz.x_m, hz.y_m), truth.hazards)
                        cleared[hz.hazard_id] = {
                            "t_s": a.t_s,
                            "by": rid,
                            "true_hazard": m[0] if m else None,
                            "removed": m is not None and src_of.get(m[0]) in removed,
                        }
                    elif hz.state != "cleared":
                        cleared.pop(hz.hazard_id, None)
                    for c in cores.values():
                        c.on_hazard(hz)
        for rid, core in cores.items():
            out = core.tick(clock)
            sim.apply(rid, out.command)
            if out.pose is not None:  # teammates read each other's pose estimates
                for other, c in cores.items():
                    if other != rid:
                        c.on_teammate_pose(out.pose)
        sim.advance()
    wall = time.perf_counter() - t0
    hazards = [h.to_json_dict() for h in fusion.hazards()]
    hm = hazard_metrics(hazards, scenario)
    hz_nees: dict[str, list[float]] = {}
    for h in hazards:
        if h["state"] == "cleared":
            continue
        m = truth.nearest(h["hazard_type"], (h["x_m"], h["y_m"]), truth.hazards)
        if m is not None:
            hz_nees.setdefault(h["hazard_type"], []).append(
                nees(np.array([h["x_m"], h["y_m"]]) - m[1], h["cov"])
            )

    def per_range(obs):
        bands = {}
        for o in obs:
            b = f"{int(o['range_m'])}-{int(o['range_m']) + 1}m"
            bands.setdefault(b, []).append(o["nees"])
        return {b: nees_summary(v) for b, v in sorted(bands.items())}

    def per_kind(d):
        allv = [v for vs in d.values() for v in vs]
        return {"all": nees_summary(allv), **{k: nees_summary(v) for k, v in sorted(d.items())}}

    return {
        "scenario": scenario.name,
        "robots": ids,
        "duration_s": duration_s,
        "seed": seed,
        "wall_s": round(wall, 1),
        "registry_duplicates": hm["registry_duplicates"],
        "same_object_duplicates": same_object_duplicates(hazards, truth),
        "precision": hm["precision"],
        "recall": hm["recall"],
        "median_position_error_m": hm["median_position_error_m"],
        "nees_located": per_kind(obs_nees),
        "nees_located_by_range": per_range(observations),
        "nees_alerts": per_kind(alert_nees),
        "nees_hazards": per_kind(hz_nees),
        "gone_alerts": gone_alerts,
        "cleared": cleared,
        "removed": removed,
        "absence": absence,
        "true_hazards_cleared": sorted(
            {c["true_hazard"] for c in cleared.values() if c["true_hazard"] and not c["removed"]}
        ),
        "hazards": [
            {
                k: h[k]
                for k in (
                    "hazard_id",
                    "hazard_type",
                    "state",
                    "x_m",
                    "y_m",
                    "cov",
                    "robots",
                    "observations",
                )
            }
            for h in hazards
        ],
        "observations": observations,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default=str(DEFAULT_SCENARIO))
    p.add_argument("--robots", type=int, default=2)
    p.add_argument("--duration", type=float, default=90.0, help="sim seconds")
    p.add_argument("--seed", type=int, default=None, help="noise seed (default: the scenario's)")
    p.add_argument(
        "--remove",
        action="append",
        default=[],
        metavar="NAME@T",
        help="take scenario object NAME out of the world at sim time T (repeatable)",
    )
    p.add_argument("--json", help="write the result here")
    a = p.parse_args(argv)
    sc = load_scenario(a.scenario)
    remove = {}
    for item in a.remove:
        name, _, t = item.partition("@")
        remove[name] = float(t or 0.0)
    out = run(sc, a.robots, a.duration, sc.seed if a.seed is None else a.seed, remove)
    text = json.dumps(out, indent=2)
    if a.json:
        Path(a.json).write_text(text + "\n")
    brief = {k: v for k, v in out.items() if k not in ("hazards", "observations")}
    print(json.dumps(brief, indent=1))
    for h in out["hazards"]:
        print(
            f"  {h['hazard_id']:24s} {h['state']:9s} ({h['x_m']:.2f}, {h['y_m']:.2f}) "
            f"sd {math.sqrt(h['cov'][0]):.3f}/{math.sqrt(h['cov'][3]):.3f} {h['robots']} "
            f"n={h['observations']}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
