"""A home with many robot starts for the scaling curve (benchmarks/sim_speed.py --robots ... 32):
the given scenario's own starts first, then new ones on its free floor, each clear of the
furniture (as the scenario format demands), of objects and hazards, and ``spacing_m`` from
every other start, spread over the rooms in turn.

    PYTHONPATH=. python benchmarks/fleet_scenario.py [--base scenarios/apartment_10rooms.toml]
        [--robots 32] [--out scenarios/fleet_32.toml]
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from shared.scenario import (  # noqa: E402
    RobotStart,
    Scenario,
    free_space,
    load_scenario,
)


def with_starts(sc: Scenario, n: int, spacing_m: float = 0.85, clear_m: float = 0.55) -> Scenario:
    """``sc`` with ``n`` robot starts (nao1..naoN); raises ValueError when they do not fit."""
    free, xx, yy, label = free_space(sc)
    res = float(xx[0, 1] - xx[0, 0])
    # Keep a margin beyond the reach disc: a start must leave room to turn.
    from scipy import ndimage

    room_to_walls = ndimage.distance_transform_edt(free) * res
    ok = free & (room_to_walls >= clear_m)
    starts = list(sc.robots[:n])
    taken = [r.start_m for r in starts]
    avoid = [o.center_m for o in sc.objects] + [h.position_m for h in sc.hazards]
    cands: list[list[tuple[float, float]]] = []
    for k in range(len(sc.rooms)):
        iy, ix = np.nonzero(ok & (label == k))
        pts = [
            (round(float(xx[i, j]), 2), round(float(yy[i, j]), 2))
            for i, j in zip(iy, ix, strict=True)
        ]
        # Deterministic order: from the room's middle outwards.
        if pts:
            cx, cy = np.mean([p[0] for p in pts]), np.mean([p[1] for p in pts])
            pts.sort(key=lambda p: (math.hypot(p[0] - cx, p[1] - cy), p))
        cands.append(pts)
    k = 0
    stuck = 0
    while len(starts) < n:
        room_i = k % len(sc.rooms)
        k += 1
        placed = False
        for p in cands[room_i]:
            if all(math.dist(p, q) >= spacing_m for q in taken) and all(
                math.dist(p, q) >= 0.6 for q in avoid
            ):
                rid = f"nao{len(starts) + 1}"
                yaw = float((37 * len(starts)) % 360)  # varied headings
                starts.append(RobotStart(rid, sc.rooms[room_i].name, p, yaw))
                taken.append(p)
                placed = True
                break
        stuck = 0 if placed else stuck + 1
        if stuck >= len(sc.rooms):
            raise ValueError(f"only {len(starts)} starts fit {spacing_m} m apart")
    return replace(sc, robots=starts, name=f"{sc.name}-fleet{n}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--base", type=Path, default=REPO / "scenarios" / "apartment_10rooms.toml")
    p.add_argument("--robots", type=int, default=32)
    p.add_argument("--spacing", type=float, default=0.85, help="metres between starts")
    p.add_argument("--out", type=Path, default=REPO / "scenarios" / "fleet_32.toml")
    a = p.parse_args(argv)
    sc = with_starts(load_scenario(a.base), a.robots, a.spacing)
    head = (
        f"# {a.base.name} with {a.robots} robot starts for benchmarks/sim_speed.py's scaling\n"
        f"# curve; written by `python benchmarks/fleet_scenario.py --robots {a.robots}`.\n"
    )
    a.out.write_text(head + sc.to_toml())
    load_scenario(a.out)  # validates (reach, clearances) as every run will
    print(f"wrote {a.out}: {len(sc.robots)} starts")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
