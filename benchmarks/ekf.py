"""EKF update cost vs number of landmarks: our block-sparse EkfSlam vs filterpy used naively.

Both filters hold the same state (5 robot entries + 2 per landmark) and process the same
range-bearing sighting; filterpy's ExtendedKalmanFilter gets a dense 2 x n Jacobian and
does its full-size Joseph update. Prints a table and writes JSON with --json OUT.

    PYTHONPATH=. python benchmarks/ekf.py --json out/ekf_bench.json
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from services.robot_agent.estimator.geometry import range_bearing, wrap
from services.robot_agent.estimator.slam import NR, EkfSlam, SlamConfig


def _filled(n_lm: int, rng: np.random.Generator) -> EkfSlam:
    ekf = EkfSlam(SlamConfig(max_landmarks=max(n_lm, 1)), 0.0, 0.0, 0.0)
    for k in range(n_lm):
        r, b = rng.uniform(1.0, 5.0), rng.uniform(-math.pi, math.pi)
        ekf.observe(r, b, key=k, t_s=0.0)
        ekf.predict_velocity(0.1, 0.05, 0.02)
    return ekf


def _time(fn, reps: int) -> float:
    fn()
    t0 = time.perf_counter()
    for _ in range(reps):
        fn()
    return (time.perf_counter() - t0) / reps


def bench(n_lm: int, reps: int, rng: np.random.Generator) -> dict:
    ekf = _filled(n_lm, rng)
    keys = list(ekf.slot)
    state = {"i": 0}

    def ours():
        k = keys[state["i"] % len(keys)]
        state["i"] += 1
        j = ekf.slot[k]
        a = NR + 2 * j
        z, _, _ = range_bearing(ekf.state, ekf.state[a : a + 2])
        ekf.observe(z[0] + 0.01, z[1] + 0.001, key=k, t_s=1.0)

    t_ours = _time(ours, reps)
    t_pred = _time(lambda: ekf.predict_velocity(0.1, 0.05, 0.015), reps)

    n = ekf.n
    fp = ExtendedKalmanFilter(dim_x=n, dim_z=2)
    fp.x = ekf.state.copy()
    fp.P = ekf.covariance
    R = np.diag([0.1**2, 0.02**2])

    def hj(x, a):
        _, Hp, Hl = range_bearing(x, x[a : a + 2])
        H = np.zeros((2, len(x)))
        H[:, :3] = Hp
        H[:, a : a + 2] = Hl
        return H

    def hx(x, a):
        return range_bearing(x, x[a : a + 2])[0]

    def resid(z, zh):
        return np.array([z[0] - zh[0], wrap(z[1] - zh[1])])

    def naive():
        a = NR + 2 * (state["i"] % n_lm)
        state["i"] += 1
        z = hx(fp.x, a)
        fp.update(
            np.array([z[0] + 0.01, z[1] + 0.001]),
            hj,
            hx,
            R=R,
            args=(a,),
            hx_args=(a,),
            residual=resid,
        )

    t_naive = _time(naive, max(3, reps // 10 if n_lm > 100 else reps))
    return {
        "landmarks": n_lm,
        "state_dim": n,
        "ours_update_ms": 1e3 * t_ours,
        "ours_predict_ms": 1e3 * t_pred,
        "filterpy_update_ms": 1e3 * t_naive,
        "speedup": t_naive / t_ours,
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--landmarks", type=int, nargs="+", default=[10, 50, 100, 200, 500])
    p.add_argument("--reps", type=int, default=200)
    p.add_argument("--json", type=Path)
    args = p.parse_args(argv)
    rng = np.random.default_rng(0)
    rows = [bench(n, args.reps, rng) for n in args.landmarks]
    print(
        f"{'landmarks':>9} {'dim':>5} {'ours upd ms':>12} {'ours pred ms':>13} "
        f"{'filterpy upd ms':>16} {'speedup':>8}"
    )
    for r in rows:
        print(
            f"{r['landmarks']:>9} {r['state_dim']:>5} {r['ours_update_ms']:>12.3f} "
            f"{r['ours_predict_ms']:>13.3f} {r['filterpy_update_ms']:>16.3f} {r['speedup']:>8.1f}"
        )
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
