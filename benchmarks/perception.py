"""Per-frame cost of the camera pipeline at 320x240: hazard detection, FAST+ORB features,
feature-map update and Laplacian edges + floor boundary. Frames are painted by
tests.support.synthetic (objects over a textured floor), so the numbers are reproducible.

    PYTHONPATH=. python benchmarks/perception.py [--frames 200] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import time

import cv2
import numpy as np

from services.robot_agent.perception import (
    FeatureExtractor,
    FeatureMap,
    HazardDetector,
    floor_boundary,
    laplacian_edges,
)
from tests.support.synthetic import Thing, default_intrinsics, paint

TARGET_MS = 15.0  # budget for detect + features + edges per frame


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--json", default="")
    args = ap.parse_args(argv)
    intr = default_intrinsics()
    rng = np.random.default_rng(0)
    things = [
        Thing("plate", (2.0, 1.3)),
        Thing("bottle", (2.2, 0.6)),
        Thing("fire", (3.0, 1.5)),
        Thing("red_box", (2.8, 0.3), 0.3),
        Thing("toy", (1.8, 0.9)),
    ]
    frames = [paint(things, (1.0 + 0.01 * k, 1.0, 0.0), 0.0, 0.35, intr, rng, k) for k in range(10)]
    det, fx, fm = HazardDetector(), FeatureExtractor(), FeatureMap()
    stages = {"detect": [], "features": [], "feature_map": [], "edges": [], "total": []}
    for k in range(args.frames):
        img, pose = frames[k % len(frames)], (1.0 + 0.01 * (k % 10), 1.0, 0.0)
        t0 = time.perf_counter()
        det.detect(img, 0.1 * k)
        t1 = time.perf_counter()
        gray = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
        uv, desc = fx.extract(gray)
        t2 = time.perf_counter()
        fm.update(0.1 * k, uv, desc, pose, 0.0, 0.35, intr)
        t3 = time.perf_counter()
        floor_boundary(laplacian_edges(gray), 0.0, 0.35, intr, image=img)
        t4 = time.perf_counter()
        for name, dt in (
            ("detect", t1 - t0),
            ("features", t2 - t1),
            ("feature_map", t3 - t2),
            ("edges", t4 - t3),
            ("total", t4 - t0),
        ):
            stages[name].append(dt * 1e3)
    result = {
        "resolution": "320x240",
        "frames": args.frames,
        "target_ms": TARGET_MS,
        "map_points": len(fm.points),
        "stages_ms": {},
    }
    print(f"{'stage':<12} {'mean ms':>8} {'p50 ms':>8} {'p95 ms':>8}")
    for name, v in stages.items():
        a = np.array(v[5:])  # skip warm-up
        row = {
            "mean": float(a.mean()),
            "p50": float(np.percentile(a, 50)),
            "p95": float(np.percentile(a, 95)),
        }
        result["stages_ms"][name] = row
        print(f"{name:<12} {row['mean']:8.2f} {row['p50']:8.2f} {row['p95']:8.2f}")
    ok = result["stages_ms"]["total"]["p50"] <= TARGET_MS
    result["within_target"] = ok
    print(f"total p50 {'<=' if ok else '>'} {TARGET_MS} ms target; map points {len(fm.points)}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
