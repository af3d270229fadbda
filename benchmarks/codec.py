"""Message codec speed: the fast encoder and decoder (shared.fastencode, shared.fastcodec)
against the reference codec (``Message.encode`` / ``Message.decode``) on the biggest and the
most frequent messages, in the same run. Both give byte-identical payloads and equal messages
(tests/unit/test_viewer_fastcodec.py, test_sim_fastencode.py); this measures what that buys.

Times are thread CPU seconds, best of ``--repeat`` batches, so other processes on the machine
count for little.

    python -m benchmarks.codec [--repeat 7] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from functools import partial
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from shared import fastcodec, fastencode
from shared.messages import (
    ClockTick,
    FeatureMap,
    ImuBatch,
    MapPoint,
    PoseEstimate,
)


def _messages() -> dict[str, object]:
    cov = [1e-4, 0.0, 0.0, 0.0, 1e-4, 0.0, 0.0, 0.0, 1e-5]
    ts = [0.15 + 0.01 * i for i in range(5)]  # one tick of the sim's 100 Hz IMU
    return {
        "FeatureMap (1000 points)": FeatureMap(
            "nao1", 3, 0.15, [MapPoint(i, 0.01 * i, 1.0) for i in range(1000)]
        ),
        "ImuBatch (5 samples)": ImuBatch(
            "nao1", 3, 0.15, ts, [(0.01, -0.02, 0.3)] * 5, [(0.1, 0.2, 9.81)] * 5, 0.01, 0.02, 0.5
        ),
        "PoseEstimate": PoseEstimate("nao1", 3, 0.15, 1.0, 2.0, 0.5, cov, 3.2),
        "ClockTick": ClockTick(3, 0.15, 0.05, robots=["nao1", "nao2"], sensors=["imu", "odometry"]),
    }


def _best(fn, repeat: int, n: int) -> float:
    """Best per-call thread CPU seconds over ``repeat`` batches of ``n`` calls."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.thread_time()
        for _ in range(n):
            fn()
        best = min(best, (time.thread_time() - t0) / n)
    return best


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--repeat", type=int, default=7, help="batches per measurement (best is kept)")
    p.add_argument("--json", metavar="OUT", help="also write the records as JSON")
    a = p.parse_args(argv)
    rows = []
    for name, msg in _messages().items():
        cls = type(msg)
        payload = msg.encode()
        assert fastencode.encode(msg) == payload and fastcodec.decode(cls, payload) == msg
        n = max(1, 200_000 // len(payload))
        rec = {
            "message": name,
            "bytes": len(payload),
            "decode_ref_us": 1e6 * _best(partial(cls.decode, payload), a.repeat, n),
            "decode_fast_us": 1e6 * _best(partial(fastcodec.decode, cls, payload), a.repeat, n),
            "encode_ref_us": 1e6 * _best(msg.encode, a.repeat, n),
            "encode_fast_us": 1e6 * _best(partial(fastencode.encode, msg), a.repeat, n),
        }
        rec["decode_speedup"] = rec["decode_ref_us"] / rec["decode_fast_us"]
        rec["encode_speedup"] = rec["encode_ref_us"] / rec["encode_fast_us"]
        rows.append(rec)
    head = f"{'message':<26}{'bytes':>7}{'decode ref/fast us':>22}{'x':>6}"
    head += f"{'encode ref/fast us':>22}{'x':>6}"
    print(head)
    for r in rows:
        print(
            f"{r['message']:<26}{r['bytes']:>7}"
            f"{r['decode_ref_us']:>12.1f} /{r['decode_fast_us']:>7.1f}{r['decode_speedup']:>6.1f}"
            f"{r['encode_ref_us']:>12.1f} /{r['encode_fast_us']:>7.1f}{r['encode_speedup']:>6.1f}"
        )
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
