"""MR.CLAM benchmark: dead reckoning, EKF-SLAM and GTSAM on every robot of a data set.

    PYTHONPATH=. python benchmarks/mrclam.py [DATASET_DIR] --json out/mrclam.json

DATASET_DIR defaults to $NAO_HOME_MRCLAM_DIR or ../shared/datasets/mrclam6 (from the repo
root). Prints the per-robot, per-method table and writes {robot: {method: metrics}}; the
cooperative methods (team EKF and team GTSAM) are included unless --no-cooperative.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from evaluation.mrclam import runner as mrclam


def default_dataset() -> Path:
    env = os.environ.get("NAO_HOME_MRCLAM_DIR")
    if env:
        return Path(env)
    return Path(__file__).resolve().parent.parent.parent / "shared" / "datasets" / "mrclam6"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("dataset_dir", nargs="?", type=Path, default=None)
    p.add_argument("--json", type=Path, default=Path("out/mrclam_benchmark.json"))
    p.add_argument("--correspondences", choices=("known", "unknown"), default="known")
    p.add_argument(
        "--cooperative",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="also the cooperative methods (ekf_cooperative; known: ekf_team, gtsam_team)",
    )
    args = p.parse_args(argv)
    folder = args.dataset_dir or default_dataset()
    if not folder.is_dir():
        print(f"MR.CLAM data not found at {folder} (set NAO_HOME_MRCLAM_DIR)", file=sys.stderr)
        return 2
    robots = [a for n in range(1, 6) for a in ("--robot", str(n))]
    coop = ["--cooperative"] if args.cooperative else []
    return mrclam.main(
        [str(folder), *robots, *coop, "--correspondences", args.correspondences]
        + ["--json", str(args.json)]
    )


if __name__ == "__main__":
    raise SystemExit(main())
