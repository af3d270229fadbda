"""Message codec speed, old against new in the same run: the hand-written fast paths of before
issue #24 (``shared/fastencode.py``, ``shared/fastcodec.py`` on dataclass messages) against
msgspec (``Message.encode`` / ``Message.decode``), per message kind.

The old code is not in the tree: its four modules (codec, messages, fastcodec, fastencode) are
read from git history (``--rev``, default the last commit that had ``shared/fastcodec.py``)
into a temporary package, so both run in this process on the same machine state. Each kind
is checked first: the old encoder's bytes decode with the new codec to an equal message and
the new bytes decode with the old codec to an equal message (JSON content and float values
the same both ways).

Times are thread CPU seconds, best of ``--repeat`` batches, so other processes on the machine
count for little; ``machine_ref_ms`` (benchmarks/sim_speed.py's reference workload) says how
fast this machine was.

    python -m benchmarks.codec [--rev REV] [--repeat 7] [--json OUT]
"""

from __future__ import annotations

import argparse
import importlib
import json
import subprocess
import sys
import tempfile
import time
from functools import partial
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from benchmarks.sim_speed import machine_reference_ms  # noqa: E402
from shared import messages as new  # noqa: E402

OLD_MODULES = ("codec", "messages", "fastcodec", "fastencode")


def _git(*args: str) -> str:
    return subprocess.run(
        ["git", *args], cwd=REPO, check=True, capture_output=True, text=True
    ).stdout


def last_rev_with_fastcodec() -> str:
    """The newest commit whose tree still holds shared/fastcodec.py."""
    rev = _git("rev-list", "-1", "HEAD", "--", "shared/fastcodec.py").strip()
    has = subprocess.run(
        ["git", "cat-file", "-e", f"{rev}:shared/fastcodec.py"], cwd=REPO, capture_output=True
    )
    return rev if has.returncode == 0 else _git("rev-parse", f"{rev}^").strip()


def load_old(rev: str, into: Path):
    """The old codec modules of ``rev`` as package ``oldcodec`` (imports of ``shared.codec``
    and friends pointed at it; ``shared.keys`` is the tree's, unchanged since)."""
    pkg = into / "oldcodec"
    pkg.mkdir()
    (pkg / "__init__.py").write_text('"""Codec modules of an older revision."""\n')
    for name in OLD_MODULES:
        src = _git("show", f"{rev}:shared/{name}.py")
        for mod in OLD_MODULES:
            src = src.replace(f"from shared.{mod} import", f"from oldcodec.{mod} import")
        (pkg / f"{name}.py").write_text(src)
    sys.path.insert(0, str(into))
    return (
        importlib.import_module("oldcodec.messages"),
        importlib.import_module("oldcodec.fastcodec"),
        importlib.import_module("oldcodec.fastencode"),
    )


def messages(m) -> dict[str, object]:
    """One of each measured kind, built from module ``m`` (old or new: the same arguments)."""
    cov3 = [1e-4, 0.0, 0.0, 0.0, 1e-4, 0.0, 0.0, 0.0, 1e-5]
    ts = [0.15 + 0.01 * i for i in range(5)]  # one tick of the sim's 100 Hz IMU
    return {
        "MotionCommand": m.MotionCommand("nao1", 3, "Forwards", 0.12, 0.0, 0.31, 0.2, 0.35),
        "PoseEstimate": m.PoseEstimate("nao1", 3, 0.15, 1.0, 2.0, 0.5, cov3, 3.2),
        "ImuBatch (5 samples)": m.ImuBatch(
            "nao1",
            3,
            0.15,
            ts,
            [(0.01 * i, -0.02, 0.3) for i in range(5)],
            [(0.1, 0.2 * i, 9.81) for i in range(5)],
            0.01,
            0.02,
            0.5,
        ),
        "FeatureMap (3000 points)": m.FeatureMap(
            "nao1",
            3,
            0.15,
            [m.MapPoint(i, 0.01 * i - 7.3, 1.0 / (i + 1), 1 + i % 9) for i in range(3000)],
            ["fire-1", "bottle-2"],
        ),
        "Hazard": m.Hazard(
            "fire-1",
            "fire",
            "confirmed",
            4.125,
            1.0e-5,
            [0.01, 0.0, 0.0, 0.012],
            0.93,
            7,
            ["nao1", "nao2"],
            12.35,
            31.4,
            3,
            "seen by 2 robots",
        ),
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
    p.add_argument("--rev", help="revision of the old codecs (default: the last that had them)")
    p.add_argument("--repeat", type=int, default=7, help="batches per measurement (best is kept)")
    p.add_argument("--json", metavar="OUT", help="also write the records as JSON")
    a = p.parse_args(argv)
    rev = a.rev or last_rev_with_fastcodec()
    with tempfile.TemporaryDirectory() as tmp:
        old, fastcodec, fastencode = load_old(rev, Path(tmp))
        ref_ms = machine_reference_ms()
        rows = []
        olds, news = messages(old), messages(new)
        for kind, msg in news.items():
            o, cls, ocls = olds[kind], type(msg), type(olds[kind])
            old_bytes, new_bytes = fastencode.encode(o), msg.encode()
            assert json.loads(old_bytes) == json.loads(new_bytes), kind
            assert cls.decode(old_bytes) == msg and fastcodec.decode(ocls, new_bytes) == o, kind
            n = max(1, 200_000 // len(new_bytes))
            rec = {
                "message": kind,
                "bytes_old": len(old_bytes),
                "bytes_new": len(new_bytes),
                "decode_old_us": 1e6
                * _best(partial(fastcodec.decode, ocls, old_bytes), a.repeat, n),
                "decode_new_us": 1e6 * _best(partial(cls.decode, new_bytes), a.repeat, n),
                "encode_old_us": 1e6 * _best(partial(fastencode.encode, o), a.repeat, n),
                "encode_new_us": 1e6 * _best(msg.encode, a.repeat, n),
            }
            rec["decode_speedup"] = rec["decode_old_us"] / rec["decode_new_us"]
            rec["encode_speedup"] = rec["encode_old_us"] / rec["encode_new_us"]
            rows.append(rec)
    print(f"old: fastcodec/fastencode at {rev[:10]}; new: msgspec; machine_ref_ms {ref_ms:.1f}")
    head = f"{'message':<26}{'bytes':>7}{'decode old/new us':>21}{'x':>6}"
    head += f"{'encode old/new us':>21}{'x':>6}"
    print(head)
    for r in rows:
        print(
            f"{r['message']:<26}{r['bytes_new']:>7}"
            f"{r['decode_old_us']:>11.1f} /{r['decode_new_us']:>7.1f}{r['decode_speedup']:>6.1f}"
            f"{r['encode_old_us']:>11.1f} /{r['encode_new_us']:>7.1f}{r['encode_speedup']:>6.1f}"
        )
    if a.json:
        out = {"old_rev": rev, "machine_ref_ms": ref_ms, "rows": rows}
        Path(a.json).write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
