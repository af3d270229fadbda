"""Seeded random homes: ``generate(seed) -> Scenario`` and ``python -m services.sim.generator
--seed N --out FILE``.

Two rooms side by side joined by a door; furniture against the walls and in the middle,
one piece of any kind misaligned from its plan pose (shifted, turned or both:
:func:`misalign`); a fire, a red cushion (not fire), bottles, plates, a misplaced toy (its
place anywhere in the home) and a book, each drawn from the appearance catalogue
(services/sim/catalogue.py); floor clutter and the fire's hard negatives (:func:`place_extras`).
Nothing overlaps (footprints rasterised on a
5 cm grid with clearances), the door stays clear, and every hazard is reachable: a robot
disc can drive from a start to within 0.6 m of it (breadth-first search on the grid).
"""

from __future__ import annotations

import argparse
import math
import sys
from collections import deque
from dataclasses import replace
from pathlib import Path
from typing import cast

import numpy as np

from services.sim import catalogue
from shared.codec import to_dict
from shared.robot_model import NAO
from shared.scenario import (
    Door,
    Furniture,
    FurnitureKind,
    HazardTruth,
    ObjectKind,
    RobotStart,
    Room,
    Scenario,
    SceneObject,
    Texture,
    Wall,
    parse_scenario,
)

RES_M = 0.05  # grid cell
REACH_M = 0.6  # a hazard counts as reachable when the robot's centre gets this close
_Range = tuple[float, float]
# (room, name, kind, size range (l, w, h), texture, against a wall)
FURNITURE: list[tuple[str, str, FurnitureKind, tuple[_Range, _Range, _Range], Texture, bool]] = [
    ("living", "sofa", "sofa", ((1.6, 2.2), (0.7, 0.9), (0.7, 0.9)), "fabric", True),
    ("living", "coffee-table", "table", ((0.9, 1.3), (0.5, 0.7), (0.4, 0.5)), "oak", False),
    ("living", "bookshelf", "shelf", ((0.9, 1.4), (0.3, 0.45), (1.0, 1.6)), "oak", True),
    ("living", "armchair", "chair", ((0.6, 0.8), (0.6, 0.8), (0.8, 1.0)), "fabric", False),
    ("kitchen", "counter", "counter", ((2.0, 3.0), (0.55, 0.65), (0.85, 0.95)), "marble", True),
    ("kitchen", "dining-table", "table", ((1.1, 1.5), (0.7, 0.9), (0.7, 0.8)), "wood", False),
    ("kitchen", "cabinet", "cabinet", ((0.6, 1.0), (0.4, 0.5), (0.8, 1.2)), "metal", True),
]
OBJECTS: list[tuple[str, ObjectKind]] = [
    ("fire-1", "fire"),
    ("red-cushion", "red_box"),
    ("bottle-1", "bottle"),
    ("bottle-2", "bottle"),
    ("plate-1", "plate"),
    ("plate-2", "plate"),
    ("toy-1", "toy"),
    ("book-1", "book"),
]


class _Grid:
    def __init__(self, x1: float, y1: float):
        self.nx, self.ny = int(math.ceil(x1 / RES_M)), int(math.ceil(y1 / RES_M))
        self.occ = np.zeros((self.nx, self.ny), dtype=bool)
        xs = (np.arange(self.nx) + 0.5) * RES_M
        ys = (np.arange(self.ny) + 0.5) * RES_M
        self.X, self.Y = np.meshgrid(xs, ys, indexing="ij")

    def rect(
        self, cx: float, cy: float, lx: float, ly: float, yaw: float, pad: float = 0.0
    ) -> np.ndarray:
        c, s = math.cos(yaw), math.sin(yaw)
        dx, dy = self.X - cx, self.Y - cy
        u, v = c * dx + s * dy, -s * dx + c * dy
        return (np.abs(u) <= lx / 2 + pad) & (np.abs(v) <= ly / 2 + pad)

    def disc(self, cx: float, cy: float, r: float) -> np.ndarray:
        return (self.X - cx) ** 2 + (self.Y - cy) ** 2 <= r * r

    def cell(self, x: float, y: float) -> tuple[int, int]:
        return min(self.nx - 1, max(0, int(x / RES_M))), min(self.ny - 1, max(0, int(y / RES_M)))


def _walls(
    width_l: float, width_k: float, depth: float, door_y: float, door_w: float
) -> list[Wall]:
    x1 = width_l + width_k
    return [
        Wall((0.0, 0.0), (x1, 0.0), texture="wallpaper"),
        Wall((x1, 0.0), (x1, depth), texture="brick"),
        Wall((x1, depth), (0.0, depth), texture="wallpaper"),
        Wall((0.0, depth), (0.0, 0.0), texture="brick"),
        # rounded as the TOML file keeps them (a round trip gives the same home)
        Wall((width_l, 0.0), (width_l, round(door_y - door_w / 2, 6)), texture="plaster"),
        Wall((width_l, round(door_y + door_w / 2, 6)), (width_l, depth), texture="plaster"),
    ]


def _wall_mask(grid: _Grid, walls: list[Wall]) -> np.ndarray:
    m = np.zeros_like(grid.occ)
    for w in walls:
        (ax, ay), (bx, by) = w.start_m, w.end_m
        m |= grid.rect(
            (ax + bx) / 2,
            (ay + by) / 2,
            math.hypot(bx - ax, by - ay) + w.thickness_m,
            w.thickness_m,
            math.atan2(by - ay, bx - ax),
        )
    return m


def _reachable(free: np.ndarray, start: tuple[int, int]) -> np.ndarray:
    seen = np.zeros_like(free)
    if not free[start]:
        return seen
    q = deque([start])
    seen[start] = True
    while q:
        i, j = q.popleft()
        for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            a, b = i + di, j + dj
            if 0 <= a < free.shape[0] and 0 <= b < free.shape[1] and free[a, b] and not seen[a, b]:
                seen[a, b] = True
                q.append((a, b))
    return seen


def _try_generate(rng: np.random.Generator, seed: int) -> Scenario | None:
    wl, wk, depth = rng.uniform(4.5, 6.5), rng.uniform(4.0, 5.5), rng.uniform(4.0, 5.5)
    door_w = 1.0
    door_y = round(float(rng.uniform(1.0 + door_w / 2, depth - 1.0 - door_w / 2)), 3)
    rooms = [
        Room(
            "living",
            (0.0, 0.0, round(wl, 2), round(depth, 2)),
            cast(Texture, str(rng.choice(["wood", "carpet"]))),
        ),
        Room("kitchen", (round(wl, 2), 0.0, round(wl + wk, 2), round(depth, 2)), "tiles"),
    ]
    wl, depth = rooms[0].bounds_m[2], rooms[0].bounds_m[3]
    x1 = rooms[1].bounds_m[2]
    walls = _walls(wl, x1 - wl, depth, door_y, door_w)
    grid = _Grid(x1, depth)
    wall_mask = _wall_mask(grid, walls)
    keep_clear = grid.disc(wl, door_y, 1.0)  # the door and its approach
    occupied = wall_mask.copy()
    furniture: list[Furniture] = []
    for room_name, name, furniture_kind, sizes, tex, against_wall in FURNITURE:
        room = rooms[0] if room_name == "living" else rooms[1]
        rx0, ry0, rx1, ry1 = room.bounds_m
        for _ in range(60):
            lx, ly, lz = (round(float(rng.uniform(*r)), 2) for r in sizes)
            if against_wall:  # back to one of the room's walls, facing into the room
                side = int(rng.integers(4))
                yaw = (0.0, 90.0, 180.0, 270.0)[side]
                inset = 0.05 + ly / 2 + 0.02
                if side == 0:
                    cx, cy = rng.uniform(rx0 + lx / 2 + 0.1, rx1 - lx / 2 - 0.1), ry0 + inset
                elif side == 1:
                    cx, cy = rx1 - inset, rng.uniform(ry0 + lx / 2 + 0.1, ry1 - lx / 2 - 0.1)
                elif side == 2:
                    cx, cy = rng.uniform(rx0 + lx / 2 + 0.1, rx1 - lx / 2 - 0.1), ry1 - inset
                else:
                    cx, cy = rx0 + inset, rng.uniform(ry0 + lx / 2 + 0.1, ry1 - lx / 2 - 0.1)
            else:
                yaw = float(rng.choice([0.0, 90.0]))
                cx, cy = rng.uniform(rx0 + 1.2, rx1 - 1.2), rng.uniform(ry0 + 1.2, ry1 - 1.2)
            fp = grid.rect(cx, cy, lx, ly, math.radians(yaw))
            clear = grid.rect(cx, cy, lx, ly, math.radians(yaw), pad=0.6)  # a NAO passes between
            if (clear & (occupied & ~wall_mask)).any() or (fp & (wall_mask | keep_clear)).any():
                continue
            cx, cy = round(float(cx), 3), round(float(cy), 3)
            f = Furniture(name, furniture_kind, (cx, cy), (lx, ly, lz), yaw, tex)
            if all(room.contains(*c) for c in f.footprint()):
                furniture.append(f)
                occupied |= fp
                break
    if len(furniture) < len(FURNITURE) - 1:
        return None
    # One piece of any kind is misaligned: shifted, turned or both from its plan pose.
    found = misalign(rng, furniture, rooms, grid, wall_mask, occupied, keep_clear)
    if found is None:
        return None
    i, moved, occupied = found
    furniture[i] = moved
    objects: list[SceneObject] = []
    obj_mask = np.zeros_like(occupied)
    for name, kind in OBJECTS:
        for _ in range(100):
            room = rooms[int(rng.integers(2))] if kind != "fire" else rooms[1]
            rx0, ry0, rx1, ry1 = room.bounds_m
            x, y = rng.uniform(rx0 + 0.5, rx1 - 0.5), rng.uniform(ry0 + 0.5, ry1 - 0.5)
            o = object_at(rng, name, kind, (x, y), rooms, grid, occupied, obj_mask | keep_clear)
            if o is None:
                continue
            objects.append(o)
            obj_mask |= grid.disc(x, y, o.radius_m)
            break
        else:
            return None
    extras = place_extras(rng, rooms, walls, grid, occupied, wall_mask, obj_mask, keep_clear)
    if extras is None:
        return None
    objects += extras
    # Robots: one start per room, clear of everything.
    robots: list[RobotStart] = []
    inflate = NAO.body_radius_m + 0.1
    for rid, room in (("nao1", rooms[0]), ("nao2", rooms[1])):
        rx0, ry0, rx1, ry1 = room.bounds_m
        for _ in range(200):
            x, y = rng.uniform(rx0 + 0.5, rx1 - 0.5), rng.uniform(ry0 + 0.5, ry1 - 0.5)
            near = grid.disc(x, y, inflate + 0.4)
            if not (near & (occupied | obj_mask)).any() and all(
                math.dist((x, y), r.start_m) > 1.0 for r in robots
            ):
                robots.append(
                    RobotStart(
                        rid,
                        room.name,
                        (round(float(x), 3), round(float(y), 3)),
                        round(float(rng.uniform(-180, 180)), 1),
                    )
                )
                break
        else:
            return None
    hazards = truth_hazards(objects, moved)
    # Reachability: the robot disc (inflated obstacles) reaches within REACH_M of each hazard.
    blocked = occupied | obj_mask
    radius_cells = int(math.ceil(inflate / RES_M))
    free = ~_dilate(blocked, radius_cells)
    reach = _reachable(free, grid.cell(*robots[0].start_m))
    if not reach[grid.cell(*robots[1].start_m)]:
        return None
    for h in hazards:
        if not (reach & grid.disc(*h.position_m, REACH_M)).any():
            return None
    sc = Scenario(
        1,
        f"generated-{seed}",
        rooms,
        walls,
        robots,
        [Door("hall-door", (wl, door_y), door_w, ("living", "kitchen"))],
        furniture,
        objects,
        hazards,
        f"Generated home (seed {seed}).",
        seed,
    )
    return parse_scenario(to_dict(sc), f"generated-{seed}")  # the loader's own validation


MISALIGN_TURN_DEG = (5.0, 35.0)  # from barely noticeable to large
MISALIGN_SHIFT_M = (0.1, 0.6)
MISPLACED_MIN_M = 0.8  # a misplaced object's place is at least this far (up to the whole home)


def misaligned(f: Furniture, rng: np.random.Generator) -> Furniture:
    """``f`` shifted (0.1-0.6 m any way), turned (5-35 degrees either way) or both; the plan
    keeps its old pose. The caller checks that the new pose fits the room."""
    mode = str(rng.choice(["shift", "turn", "both"]))
    turn = shift = 0.0
    if mode in ("turn", "both"):
        turn = float(rng.choice([-1, 1]) * rng.uniform(*MISALIGN_TURN_DEG))
    if mode in ("shift", "both"):
        shift = float(rng.uniform(*MISALIGN_SHIFT_M))
    a = float(rng.uniform(-math.pi, math.pi))
    cx, cy = f.center_m[0] + shift * math.cos(a), f.center_m[1] + shift * math.sin(a)
    return Furniture(
        f.name,
        f.kind,
        (round(cx, 3), round(cy, 3)),
        f.size_m,
        round(f.yaw_deg + turn, 1),
        f.texture,
        expected_center_m=f.center_m,
        expected_yaw_deg=f.yaw_deg,
    )


def misalign(
    rng: np.random.Generator,
    furniture: list[Furniture],
    rooms: list[Room],
    grid: _Grid,
    wall_mask: np.ndarray,
    occupied: np.ndarray,
    keep_clear: np.ndarray,
) -> tuple[int, Furniture, np.ndarray] | None:
    """Pick any piece and move it (:func:`misaligned`) to a pose clear of walls, doors and the
    other pieces (0.4 m: a NAO still passes), inside its room; returns (index, moved piece,
    new occupancy) or None."""
    for _ in range(80):
        i = int(rng.integers(len(furniture)))
        f = furniture[i]
        own = grid.rect(*f.center_m, f.size_m[0], f.size_m[1], math.radians(f.yaw_deg))
        others = occupied & ~own & ~wall_mask
        moved = misaligned(f, rng)
        yaw = math.radians(moved.yaw_deg)
        fp = grid.rect(*moved.center_m, moved.size_m[0], moved.size_m[1], yaw)
        pad = grid.rect(*moved.center_m, moved.size_m[0], moved.size_m[1], yaw, pad=0.4)
        room = next((r for r in rooms if r.contains(*f.center_m)), None)
        if room is None or not all(room.contains(*c, margin=0.06) for c in moved.footprint()):
            continue
        if (fp & (wall_mask | keep_clear)).any() or (pad & others).any():
            continue
        return i, moved, (occupied & ~own) | fp
    return None


def object_at(
    rng: np.random.Generator,
    name: str,
    kind: ObjectKind,
    at: tuple[float, float],
    rooms: list[Room],
    grid: _Grid,
    occupied: np.ndarray,
    keep_off: np.ndarray,
) -> SceneObject | None:
    """An object of ``kind`` drawn from the catalogue at ``at``, 0.35 m clear of furniture
    and of ``keep_off`` (other objects, door zones), or None; a toy also gets the place it
    belongs to (anywhere else in the home). Both generators place their objects with it."""
    x, y = at
    o = SceneObject(
        name,
        kind,
        (round(float(x), 3), round(float(y), 3)),
        round(float(rng.uniform(0, 180)), 1),
        **catalogue.appearance(rng, kind),
    )
    if (grid.disc(x, y, o.radius_m + 0.35) & (occupied | keep_off)).any():
        return None
    if kind == "toy":  # misplaced: it belongs anywhere else in the home, any distance
        exp = misplaced_home(rng, rooms, (x, y), grid, occupied)
        if exp is None:
            return None
        o = replace(o, expected_center_m=exp)
    return o


def misplaced_home(
    rng: np.random.Generator, rooms: list[Room], xy, grid: _Grid, occupied: np.ndarray
) -> tuple[float, float] | None:
    """Where a misplaced object belongs: any free floor point of any room at least
    MISPLACED_MIN_M from where it lies (so from just beyond the detector's tolerance to the
    other end of the home)."""
    for _ in range(50):
        room = rooms[int(rng.integers(len(rooms)))]
        x0, y0, x1, y1 = room.bounds_m
        ex, ey = rng.uniform(x0 + 0.6, x1 - 0.6), rng.uniform(y0 + 0.6, y1 - 0.6)
        if math.hypot(ex - xy[0], ey - xy[1]) < MISPLACED_MIN_M:
            continue
        if not room.contains(ex, ey) or (grid.disc(ex, ey, 0.15) & occupied).any():
            continue
        return round(float(ex), 3), round(float(ey), 3)
    return None


def place_extras(
    rng: np.random.Generator,
    rooms: list[Room],
    walls: list[Wall],
    grid: _Grid,
    occupied: np.ndarray,
    wall_mask: np.ndarray,
    obj_mask: np.ndarray,
    keep_clear: np.ndarray,
    required: bool = True,
) -> list[SceneObject] | None:
    """Two pieces of clutter and the four hard negatives (rug, lamp, sweater, poster), each
    somewhere free; obj_mask is updated in place. None when something does not fit (with
    ``required`` False, what does not fit is left out: small crowded apartments)."""
    kinds = [str(k) for k in rng.choice(catalogue.CLUTTER_KINDS, size=2)]
    kinds += list(catalogue.HARD_NEGATIVES)
    out: list[SceneObject] = []
    for n, kind in enumerate(kinds):
        look = catalogue.appearance(rng, kind)
        for _ in range(150):
            if kind == "poster":
                pose = _poster_pose(rng, rooms, walls, grid, occupied & ~wall_mask)
                if pose is None:
                    continue
                (x, y), yaw = pose
            else:
                room = rooms[int(rng.integers(len(rooms)))]
                rx0, ry0, rx1, ry1 = room.rects[int(rng.integers(len(room.rects)))]
                if rx1 - rx0 < 1.8 or ry1 - ry0 < 1.8:
                    continue
                x, y = rng.uniform(rx0 + 0.8, rx1 - 0.8), rng.uniform(ry0 + 0.8, ry1 - 0.8)
                yaw = float(rng.uniform(0, 180))
                if not room.contains(x, y, margin=0.7):
                    continue
            o = SceneObject(
                f"{kind}-{n + 1}",
                cast(ObjectKind, kind),
                (round(float(x), 3), round(float(y), 3)),
                round(yaw, 1),
                **look,
            )
            if kind == "rug":
                foot = grid.rect(x, y, 1.4, 0.9, math.radians(yaw), pad=0.3)
            else:
                foot = grid.disc(x, y, max(o.radius_m, 0.2) + 0.3)
            if kind != "poster" and (foot & (occupied | obj_mask | keep_clear)).any():
                continue
            if kind != "poster":
                obj_mask |= foot if kind == "rug" else grid.disc(x, y, max(o.radius_m, 0.2))
            out.append(o)
            break
        else:
            if required:
                return None
    return out


def _poster_pose(rng, rooms, walls, grid, occupied):
    """A point just off a wall's face (inside a room) with nothing standing in front of it
    within 0.6 m; yaw along the wall."""
    w = walls[int(rng.integers(len(walls)))]
    (ax, ay), (bx, by) = w.start_m, w.end_m
    length = math.hypot(bx - ax, by - ay)
    if length < 1.4:
        return None
    t = rng.uniform(0.6 / length, 1 - 0.6 / length)
    ux, uy = (bx - ax) / length, (by - ay) / length
    off = w.thickness_m / 2 + 0.012
    for side in (1.0, -1.0):
        x = ax + t * (bx - ax) - side * uy * off
        y = ay + t * (by - ay) + side * ux * off
        if any(r.contains(x, y) for r in rooms) and not (grid.disc(x, y, 0.6) & occupied).any():
            return (x, y), math.degrees(math.atan2(uy, ux))
    return None


def truth_hazards(objects: list[SceneObject], moved: Furniture) -> list[HazardTruth]:
    """The ground-truth hazards of a generated home: fires, bottles and plates where they lie,
    the objects away from their expected place, and the one misaligned piece of furniture."""
    hazards = [
        HazardTruth(f"h-{o.name}", o.kind, o.center_m, o.name)
        for o in objects
        if o.kind in ("fire", "bottle", "plate")
    ]
    hazards += [
        HazardTruth(f"h-{o.name}", "misplaced_object", o.center_m, o.name)
        for o in objects
        if o.expected_center_m is not None
    ]
    hazards.append(
        HazardTruth(f"h-{moved.name}", "misaligned_furniture", moved.center_m, moved.name)
    )
    return hazards


def _dilate(mask: np.ndarray, r: int) -> np.ndarray:
    """Binary dilation by a disc of ``r`` cells (numpy only)."""
    out = mask.copy()
    padded = np.pad(mask, r)
    for di in range(-r, r + 1):
        for dj in range(-r, r + 1):
            if di * di + dj * dj <= r * r:
                out |= padded[r + di : r + di + mask.shape[0], r + dj : r + dj + mask.shape[1]]
    return out


def generate(seed: int) -> Scenario:
    """A valid random home for ``seed`` (the same seed gives the same home)."""
    rng = np.random.default_rng(seed)
    for _ in range(200):
        sc = _try_generate(rng, seed)
        if sc is not None:
            return sc
    raise RuntimeError(f"no valid home found for seed {seed}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m services.sim.generator", description="write a random home"
    )
    p.add_argument("--seed", type=int, required=True)
    p.add_argument(
        "--rooms",
        type=int,
        default=2,
        help="rooms, 2-10 (default 2 with --robots 2: the classic two-room home; otherwise "
        "an apartment from services/sim/apartment.py, a hallway from 5 rooms on)",
    )
    p.add_argument("--robots", type=int, default=2, help="robot starts (default 2)")
    p.add_argument("--out", type=Path, required=True, help="scenario TOML to write")
    args = p.parse_args(argv)
    if args.rooms == 2 and args.robots == 2:
        sc = generate(args.seed)
        header = f"# Generated by services.sim.generator --seed {args.seed}\n"
    else:
        from services.sim import apartment

        if not apartment.MIN_ROOMS <= args.rooms <= apartment.MAX_ROOMS:
            p.error(f"--rooms must be within [{apartment.MIN_ROOMS}, {apartment.MAX_ROOMS}]")
        if not 1 <= args.robots <= 16:
            p.error("--robots must be within [1, 16]")
        sc = apartment.generate(args.seed, args.rooms, args.robots)
        header = (
            f"# Generated by nao-home scenario generate --seed {args.seed} --rooms {args.rooms}"
            f" --robots {args.robots}\n"
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(
        header + "schema_version = 1\n" + sc.to_toml().replace("schema_version = 1\n", "", 1)
    )
    print(
        f"wrote {args.out}: {len(sc.rooms)} rooms, {len(sc.doors)} doors, "
        f"{len(sc.furniture)} furniture, {len(sc.objects)} objects, {len(sc.hazards)} hazards, "
        f"{len(sc.robots)} robots"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
