"""Seeded random apartments of 2 to 10 rooms: ``generate(seed, rooms, robots) -> Scenario``
(``nao-home scenario generate --seed N --rooms R --robots K --out FILE``).

The plan: two rows of rooms cut at random widths (2.6-6 m), with a hallway between them
when the home has 5 rooms or more (the hallway is one of the ``rooms``); the rows run
east-west, or north-south in half the homes that fit in 12 m that way. A row may hold an L-shaped room: its neighbour's far part joins it. Everything
is laid out on a 5 cm raster labelled by room; walls are the raster edges where the label
changes (outer walls where a room meets the outside), cut for doors. Doors (0.9-1.1 m)
join neighbouring rooms: a random spanning tree of the rooms that share enough wall
(mostly through the hallway) plus some extra doors. Furniture is chosen by room kind,
0.6 m apart and clear of the doors; the hazard classes are the two-room generator's
(fire, standing and lying bottles, plates, a misplaced toy, one misaligned table; plus
the red cushion and a book), in any room, counts growing mildly with the home. Robot
starts go in any rooms, >= 1 m apart. The loader's own validation (every room and hazard
reachable by a robot disc) and the patrol's (every room and start joined by gaps of at least
2 x ``PATROL_DISC_M``, every hazard within ``PATROL_SIGHT_M`` of that floor) accept the
result, or the attempt is redrawn.

Deterministic per (seed, rooms, robots).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from services.sim.generator import (
    RES_M,
    _Grid,
    _wall_mask,
    misalign,
    object_at,
    place_extras,
    truth_hazards,
)
from shared.codec import to_dict
from shared.robot_model import NAO
from shared.scenario import (
    Door,
    Furniture,
    RobotStart,
    Room,
    Scenario,
    ScenarioError,
    SceneObject,
    Wall,
    parse_scenario,
    patrol_reach_problem,
)

MIN_ROOMS, MAX_ROOMS = 2, 10
HALLWAY_FROM_ROOMS = 5  # homes of this many rooms or more get a hallway between the rows
ROOM_W_M = (2.6, 6.0)  # a room's width along its row
ROW_DEPTH_M = (3.0, 5.0)
HALL_W_M = (1.3, 1.6)
MAX_W_M = 14.0
MAX_TRANSPOSED_H_M = 12.0  # half the homes are turned by 90 deg when they fit in 12 m
L_MIN_DEPTH_M = 4.0  # a row this deep may hold an L-shaped room (arm >= 1.4 m)
L_PROB = 0.75
EXTRA_DOOR_PROB = 0.25
DOOR_CELLS = (18, 19, 20, 21, 22)  # 0.90-1.10 m
DOOR_END_CELLS = 7  # a door starts at least 0.35 m from the end of the shared wall
FREE_MARGIN_M = 1.0  # free-standing furniture centres this far inside a rectangle
CLEAR_M = 0.6  # a NAO passes between two pieces (and between a free piece and a wall)
KEEP_CLEAR_M = 1.0  # around each door centre nothing stands

# kind -> [(name, furniture kind, size ranges (l, w, h), texture, against a wall, probability)]
FURNITURE_BY_KIND: dict[str, list[tuple]] = {
    "living": [
        ("sofa", "sofa", ((1.6, 2.2), (0.7, 0.9), (0.7, 0.9)), "fabric", True, 1.0),
        ("coffee-table", "table", ((0.9, 1.3), (0.5, 0.7), (0.4, 0.5)), "oak", False, 1.0),
        ("bookshelf", "shelf", ((0.9, 1.4), (0.3, 0.45), (1.0, 1.6)), "oak", True, 1.0),
    ],
    "kitchen": [
        ("counter", "counter", ((2.0, 2.6), (0.55, 0.65), (0.85, 0.95)), "marble", True, 1.0),
        ("cabinet", "cabinet", ((0.6, 1.0), (0.4, 0.5), (0.8, 1.2)), "metal", True, 1.0),
        ("dining-table", "table", ((1.1, 1.5), (0.7, 0.9), (0.7, 0.8)), "wood", False, 1.0),
    ],
    "bedroom": [
        ("bed", "bed", ((1.9, 2.1), (0.9, 1.5), (0.45, 0.6)), "fabric", True, 1.0),
        ("wardrobe", "cabinet", ((0.8, 1.4), (0.5, 0.6), (1.6, 2.0)), "oak", True, 1.0),
        ("nightstand", "cabinet", ((0.4, 0.5), (0.35, 0.45), (0.5, 0.6)), "wood", True, 1.0),
    ],
    "study": [
        ("desk", "table", ((1.0, 1.6), (0.6, 0.8), (0.72, 0.76)), "oak", True, 1.0),
        # Against a wall: a free-standing square chair is a misalignment false alarm waiting
        # to happen (the outline fit cannot tell 48 deg from 90 deg on a square).
        ("chair", "chair", ((0.45, 0.5), (0.45, 0.5), (0.8, 0.9)), "fabric", True, 1.0),
        ("shelf", "shelf", ((0.8, 1.2), (0.3, 0.4), (1.2, 1.8)), "wood", True, 1.0),
    ],
    "dining": [
        ("table", "table", ((1.2, 1.6), (0.8, 0.9), (0.7, 0.8)), "wood", False, 1.0),
        ("sideboard", "cabinet", ((1.0, 1.6), (0.4, 0.5), (0.8, 0.9)), "oak", True, 1.0),
    ],
    "bathroom": [
        ("cabinet", "cabinet", ((0.5, 0.8), (0.35, 0.45), (0.8, 1.0)), "plain", True, 1.0),
    ],
    "hallway": [
        ("shelf", "shelf", ((0.8, 1.2), (0.25, 0.3), (0.9, 1.2)), "oak", True, 0.5),
    ],
}
FLOORS = {
    "living": ("wood", "carpet"),
    "kitchen": ("tiles",),
    "bedroom": ("carpet", "wood"),
    "study": ("wood", "carpet"),
    "dining": ("wood", "tiles"),
    "bathroom": ("tiles", "marble"),
    "hallway": ("wood", "tiles"),
}
OTHER_KINDS = ("bedroom", "study", "bedroom", "dining", "bedroom", "study", "bedroom", "dining")

CellRect = tuple[int, int, int, int]  # x0, y0, x1, y1 in cells (x1, y1 exclusive)


def _m(c: float) -> float:
    return round(c * RES_M, 3)


def _cells(m: float) -> int:
    return int(round(m / RES_M))


@dataclass
class _Layout:
    rects: list[list[CellRect]]  # per room: main rectangle first
    kinds: list[str]
    width: int
    height: int
    hallway: bool


def _split(rng: np.random.Generator, total: int, n: int, lo: int, hi: int) -> list[int] | None:
    for _ in range(50):
        w = rng.dirichlet(np.ones(n)) * (total - n * lo) + lo
        cells = [int(round(v)) for v in w[:-1]]
        cells.append(total - sum(cells))
        if all(lo <= c <= hi for c in cells):
            return cells
    return None


def _layout(rng: np.random.Generator, n_rooms: int) -> _Layout | None:
    hallway = n_rooms >= HALLWAY_FROM_ROOMS
    n = n_rooms - int(hallway)
    n_rows = [(n + 1) // 2, n // 2]
    lo_w, hi_w = ROOM_W_M
    w_lo = max(n_rows) * lo_w
    w_hi = min(min(n_rows) * hi_w, MAX_W_M, w_lo + 3.0)
    if w_hi < w_lo:
        return None
    width = _cells(rng.uniform(w_lo, w_hi))
    depths = [_cells(rng.uniform(*ROW_DEPTH_M)) for _ in range(2)]
    hall = _cells(rng.uniform(*HALL_W_M)) if hallway else 0
    rooms: list[list[CellRect]] = []
    kinds: list[str | None] = []
    y_rows = [(0, depths[0]), (depths[0] + hall, depths[0] + hall + depths[1])]
    for row, (ya, yb) in enumerate(y_rows):
        widths = _split(rng, width, n_rows[row], _cells(lo_w), _cells(hi_w))
        if widths is None:
            return None
        xs = np.concatenate([[0], np.cumsum(widths)]).astype(int)
        row_rooms = [[(int(xs[k]), ya, int(xs[k + 1]), yb)] for k in range(len(widths))]
        depth = yb - ya
        if len(row_rooms) >= 2 and depth * RES_M >= L_MIN_DEPTH_M and rng.random() < L_PROB:
            k = int(rng.integers(len(row_rooms) - 1))
            a, b = (k, k + 1) if rng.random() < 0.5 else (k + 1, k)
            near = _cells(rng.uniform(2.6, depth * RES_M - 1.4))
            bx0, _, bx1, _ = row_rooms[b][0]
            if row == 0:  # the far side of the south row is south (low y)
                far, rest = (bx0, ya, bx1, yb - near), (bx0, yb - near, bx1, yb)
            else:
                far, rest = (bx0, ya + near, bx1, yb), (bx0, ya, bx1, ya + near)
            row_rooms[b] = [rest]
            row_rooms[a] = [row_rooms[a][0], far]
        rooms += row_rooms
        kinds += [None] * len(row_rooms)
    # Kinds by size: the largest is the living room, then the kitchen; the smallest of a
    # home of four rooms or more is the bathroom; the rest bedrooms, studies, a dining room.
    area = [sum((r[2] - r[0]) * (r[3] - r[1]) for r in rs) for rs in rooms]
    order = sorted(range(len(rooms)), key=lambda i: -area[i])
    kinds[order[0]] = "living"
    if len(order) > 1:
        kinds[order[1]] = "kitchen"
    if len(order) >= 4:
        kinds[order[-1]] = "bathroom"
    others = list(OTHER_KINDS)
    rng.shuffle(others)
    for i in order:
        if kinds[i] is None:
            kinds[i] = others.pop()
    if hallway:
        rooms.append([(0, depths[0], width, depths[0] + hall)])
        kinds.append("hallway")
    height = depths[0] + hall + depths[1]
    if width * RES_M <= MAX_TRANSPOSED_H_M and rng.random() < 0.5:  # rows run north-south
        rooms = [[(y0, x0, y1, x1) for x0, y0, x1, y1 in rs] for rs in rooms]
        width, height = height, width
    return _Layout(rooms, [str(k) for k in kinds], width, height, hallway)


def _label(lay: _Layout) -> np.ndarray:
    """Room index per cell, padded by one cell of outside (-1) all round: lab[x + 1, y + 1]."""
    lab = np.full((lay.width + 2, lay.height + 2), -1, np.int32)
    for i, rs in enumerate(lay.rects):
        for x0, y0, x1, y1 in rs:
            lab[x0 + 1 : x1 + 1, y0 + 1 : y1 + 1] = i
    return lab


def _edges(lab: np.ndarray):
    """Per boundary line: (orientation, line, pairs) where pairs[k] is the (low, high) label
    pair across unit edge k ('v': the line x = line, edge k spans y in [k, k + 1]; 'h': the
    line y = line, edge k spans x in [k, k + 1])."""
    nx, ny = lab.shape[0] - 2, lab.shape[1] - 2
    out = []
    for i in range(nx + 1):
        a, b = lab[i, 1:-1], lab[i + 1, 1:-1]
        out.append(("v", i, np.minimum(a, b), np.maximum(a, b)))
    for j in range(ny + 1):
        a, b = lab[1:-1, j], lab[1:-1, j + 1]
        out.append(("h", j, np.minimum(a, b), np.maximum(a, b)))
    return out


def _runs(lo: np.ndarray, hi: np.ndarray, openings: np.ndarray | None = None):
    """Maximal runs [k0, k1) of equal (lo, hi) pairs with lo != hi (and not open)."""
    runs, k, n = [], 0, len(lo)
    while k < n:
        if lo[k] == hi[k] or (openings is not None and openings[k]):
            k += 1
            continue
        k1 = k + 1
        while (
            k1 < n
            and lo[k1] == lo[k]
            and hi[k1] == hi[k]
            and not (openings is not None and openings[k1])
        ):
            k1 += 1
        runs.append((k, k1, int(lo[k]), int(hi[k])))
        k = k1
    return runs


def _doors(rng: np.random.Generator, lay: _Layout, edges) -> list[tuple] | None:
    """(orientation, line, start, end, room_a, room_b) per door: a spanning tree + extras."""
    best: dict[tuple[int, int], tuple] = {}
    for orient, line, lo, hi in edges:
        for k0, k1, a, b in _runs(lo, hi):
            if a < 0 or k1 - k0 < max(DOOR_CELLS) + 2 * DOOR_END_CELLS:
                continue
            if (a, b) not in best or k1 - k0 > best[(a, b)][3] - best[(a, b)][2]:
                best[(a, b)] = (orient, line, k0, k1)
    hall = len(lay.rects) - 1 if lay.hallway else -1
    pairs = list(best)
    prio = {p: rng.uniform(0.0, 0.5) if hall in p else rng.uniform(0.3, 1.0) for p in sorted(pairs)}
    pairs.sort(key=lambda p: prio[p])
    parent = list(range(len(lay.rects)))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    chosen = []
    for p in pairs:
        ra, rb = root(p[0]), root(p[1])
        if ra != rb:
            parent[ra] = rb
            chosen.append(p)
        elif "bathroom" not in (lay.kinds[p[0]], lay.kinds[p[1]]) and (
            rng.random() < EXTRA_DOOR_PROB
        ):
            chosen.append(p)
    if len({root(i) for i in range(len(lay.rects))}) != 1:
        return None
    doors = []
    for a, b in chosen:
        orient, line, k0, k1 = best[(a, b)]
        w = int(rng.choice(DOOR_CELLS))
        s = int(rng.integers(k0 + DOOR_END_CELLS, k1 - DOOR_END_CELLS - w + 1))
        doors.append((orient, line, s, s + w, a, b))
    return doors


def _walls(lay: _Layout, edges, doors) -> list[Wall]:
    openings: dict[tuple[str, int], np.ndarray] = {}
    for orient, line, s, e, _, _ in doors:
        n = lay.height if orient == "v" else lay.width
        openings.setdefault((orient, line), np.zeros(n, bool))[s:e] = True
    walls = []
    for orient, line, lo, hi in edges:
        for k0, k1, a, _ in _runs(lo, hi, openings.get((orient, line))):
            if orient == "v":
                start, end = (_m(line), _m(k0)), (_m(line), _m(k1))
                walls.append(Wall(start, end, texture="brick" if a < 0 else "plaster"))
            else:
                start, end = (_m(k0), _m(line)), (_m(k1), _m(line))
                walls.append(Wall(start, end, texture="wallpaper" if a < 0 else "plaster"))
    return walls


def _along(rng: np.random.Generator, lo: float, hi: float, length: float) -> float:
    """A centre for a piece of ``length`` along a wall from ``lo`` to ``hi``, 0.1 m from both
    ends. A piece that fits exactly leaves a span that rounding can make slightly negative
    (seed 23, 4 rooms crashed on it): that span is taken as zero."""
    a, b = lo + length / 2 + 0.1, hi - length / 2 - 0.1
    return float(rng.uniform(a, max(a, b)))


def _place_furniture(
    rng: np.random.Generator,
    room: Room,
    specs: list[tuple],
    grid: _Grid,
    wall_mask: np.ndarray,
    keep_clear: np.ndarray,
    occupied: np.ndarray,
    taken: set[str],
) -> list[tuple[Furniture, bool]]:
    placed = []
    rects = room.rects
    areas = np.array([(r[2] - r[0]) * (r[3] - r[1]) for r in rects])
    for name, kind, sizes, tex, against_wall, prob in specs:
        if rng.random() >= prob:
            continue
        fname = f"{room.name}-{name}" if f"{room.name}-{name}" not in taken else None
        if fname is None:
            continue
        for _ in range(60):
            rx0, ry0, rx1, ry1 = rects[int(rng.choice(len(rects), p=areas / areas.sum()))]
            lx, ly, lz = (round(float(rng.uniform(*r)), 2) for r in sizes)
            if against_wall:
                side = int(rng.integers(4))
                yaw = (0.0, 90.0, 180.0, 270.0)[side]
                inset = 0.05 + ly / 2 + 0.02
                if (
                    side in (0, 2)
                    and rx1 - rx0 < lx + 0.2
                    or side in (1, 3)
                    and ry1 - ry0 < lx + 0.2
                ):
                    continue
                if side == 0:
                    cx, cy = _along(rng, rx0, rx1, lx), ry0 + inset
                    back = (0.0, -1.0)
                elif side == 1:
                    cx, cy = rx1 - inset, _along(rng, ry0, ry1, lx)
                    back = (1.0, 0.0)
                elif side == 2:
                    cx, cy = _along(rng, rx0, rx1, lx), ry1 - inset
                    back = (0.0, 1.0)
                else:
                    cx, cy = rx0 + inset, _along(rng, ry0, ry1, lx)
                    back = (-1.0, 0.0)
                bx, by = cx + back[0] * (ly / 2 + 0.04), cy + back[1] * (ly / 2 + 0.04)
                if not wall_mask[grid.cell(bx, by)]:  # its back must be against a real wall
                    continue
            else:
                if rx1 - rx0 < 2 * FREE_MARGIN_M or ry1 - ry0 < 2 * FREE_MARGIN_M:
                    continue
                yaw = float(rng.choice([0.0, 90.0]))
                cx = rng.uniform(rx0 + FREE_MARGIN_M, rx1 - FREE_MARGIN_M)
                cy = rng.uniform(ry0 + FREE_MARGIN_M, ry1 - FREE_MARGIN_M)
            cx, cy = round(float(cx), 3), round(float(cy), 3)
            fp = grid.rect(cx, cy, lx, ly, math.radians(yaw))
            clear = grid.rect(cx, cy, lx, ly, math.radians(yaw), pad=CLEAR_M)
            others = occupied & ~wall_mask
            if (clear & others).any() or (fp & (wall_mask | keep_clear)).any():
                continue
            if not against_wall and (clear & wall_mask).any():
                continue
            f = Furniture(fname, kind, (cx, cy), (lx, ly, lz), yaw, tex)
            if all(room.contains(*c) for c in f.footprint()):
                placed.append((f, against_wall))
                taken.add(fname)
                occupied |= fp
                break
    return placed


def _try_generate(
    rng: np.random.Generator, seed: int, n_rooms: int, n_robots: int
) -> Scenario | None:
    lay = _layout(rng, n_rooms)
    if lay is None:
        return None
    lab = _label(lay)
    edges = _edges(lab)
    doors_c = _doors(rng, lay, edges)
    if doors_c is None:
        return None
    names: list[str] = []
    count: dict[str, int] = {}
    for k in lay.kinds:
        count[k] = count.get(k, 0) + 1
        names.append(k if count[k] == 1 else f"{k}-{count[k]}")
    rooms = []
    for name, kind, rs in zip(names, lay.kinds, lay.rects, strict=True):
        m = [(_m(x0), _m(y0), _m(x1), _m(y1)) for x0, y0, x1, y1 in rs]
        rooms.append(Room(name, m[0], str(rng.choice(FLOORS[kind])), m[1:], kind))  # type: ignore[arg-type]
    walls = _walls(lay, edges, doors_c)
    doors = []
    for n, (orient, line, s, e, a, b) in enumerate(doors_c):
        c = (_m(line), _m((s + e) / 2)) if orient == "v" else (_m((s + e) / 2), _m(line))
        doors.append(Door(f"door-{n + 1}", c, _m(e - s), (names[a], names[b])))
    w_m, h_m = _m(lay.width), _m(lay.height)
    grid = _Grid(w_m, h_m)
    wall_mask = _wall_mask(grid, walls)
    keep_clear = np.zeros_like(wall_mask)
    for d in doors:
        keep_clear |= grid.disc(*d.center_m, KEEP_CLEAR_M)
    occupied = wall_mask.copy()
    furniture: list[Furniture] = []
    taken: set[str] = set()
    for room in rooms:
        specs = FURNITURE_BY_KIND[room.room_kind]
        placed = _place_furniture(rng, room, specs, grid, wall_mask, keep_clear, occupied, taken)
        if specs[0][5] >= 1.0 and f"{room.name}-{specs[0][0]}" not in taken:
            return None  # a room without its main piece (a bedroom without a bed): redraw
        furniture += [f for f, _ in placed]
    # One piece of any kind is misaligned: shifted, turned or both.
    found = misalign(rng, furniture, rooms, grid, wall_mask, occupied, keep_clear)
    if found is None:
        return None
    i, moved, occupied = found
    furniture[i] = moved
    # Objects, in any room (weighted by floor area).
    many = max(2, round(n_rooms / 3))
    specs = [("fire-1", "fire"), ("red-cushion", "red_box")]
    specs += [(f"bottle-{k + 1}", "bottle") for k in range(many)]
    specs += [(f"plate-{k + 1}", "plate") for k in range(many)]
    specs += [("toy-1", "toy"), ("book-1", "book")]
    areas = np.array([r.area_m2 for r in rooms])
    objects: list[SceneObject] = []
    obj_mask = np.zeros_like(occupied)
    for name, kind in specs:
        for _ in range(200):
            room = rooms[int(rng.choice(len(rooms), p=areas / areas.sum()))]
            rects = room.rects
            rx0, ry0, rx1, ry1 = rects[int(rng.integers(len(rects)))]
            if rx1 - rx0 < 1.0 or ry1 - ry0 < 1.0:
                continue
            x, y = rng.uniform(rx0 + 0.5, rx1 - 0.5), rng.uniform(ry0 + 0.5, ry1 - 0.5)
            if not room.contains(x, y, margin=0.45):
                continue
            o = object_at(rng, name, kind, (x, y), rooms, grid, occupied, obj_mask | keep_clear)
            if o is None:
                continue
            objects.append(o)
            obj_mask |= grid.disc(x, y, o.radius_m)
            break
        else:
            return None
    # Robot starts in any rooms (several may share one), clear of everything, >= 1 m apart.
    robots: list[RobotStart] = []
    inflate = NAO.body_radius_m + 0.1
    for n in range(n_robots):
        for _ in range(400):
            room = rooms[int(rng.integers(len(rooms)))]
            rects = room.rects
            rx0, ry0, rx1, ry1 = rects[int(rng.integers(len(rects)))]
            if rx1 - rx0 < 1.0 or ry1 - ry0 < 1.0:
                continue
            x, y = rng.uniform(rx0 + 0.5, rx1 - 0.5), rng.uniform(ry0 + 0.5, ry1 - 0.5)
            if not room.contains(x, y, margin=0.45):
                continue
            near = grid.disc(x, y, inflate + 0.4)
            if not (near & (occupied | obj_mask | keep_clear)).any() and all(
                math.dist((x, y), r.start_m) > 1.0 for r in robots
            ):
                robots.append(
                    RobotStart(
                        f"nao{n + 1}",
                        room.name,
                        (round(float(x), 3), round(float(y), 3)),
                        round(float(rng.uniform(-180, 180)), 1),
                    )
                )
                break
        else:
            return None
    # Clutter and fire look-alikes last, clear of the robot starts too (in a small crowded
    # apartment what does not fit is left out).
    starts = np.zeros_like(obj_mask)
    for r in robots:
        starts |= grid.disc(*r.start_m, inflate + 0.2)
    spare = obj_mask | starts
    objects += (
        place_extras(
            rng, rooms, walls, grid, occupied, wall_mask, spare, keep_clear, required=False
        )
        or []
    )
    obj_mask |= spare & ~starts
    hazards = truth_hazards(objects, moved)
    kinds = ", ".join(r.name for r in rooms)
    sc = Scenario(
        1,
        f"apartment-{n_rooms}r-{seed}",
        rooms,
        walls,
        robots,
        doors,
        furniture,
        objects,
        hazards,
        f"Generated apartment of {n_rooms} rooms ({kinds}), {n_robots} robot starts (seed {seed}).",
        seed,
    )
    try:
        sc = parse_scenario(to_dict(sc), sc.name)  # the loader's own validation
    except ScenarioError:
        return None
    # ...and the patrol's: a door that a turned table narrows to 0.5 m passes the body but
    # not the agent's planner, which would leave the room beyond it unvisited.
    return sc if patrol_reach_problem(sc) is None else None


def generate(seed: int, rooms: int = 6, robots: int = 2) -> Scenario:
    """A valid random apartment of ``rooms`` rooms (the hallway counts as one) with
    ``robots`` robot starts; the same arguments give the same home."""
    if not MIN_ROOMS <= rooms <= MAX_ROOMS:
        raise ValueError(f"rooms must be within [{MIN_ROOMS}, {MAX_ROOMS}], got {rooms}")
    if not 1 <= robots <= 16:
        raise ValueError(f"robots must be within [1, 16], got {robots}")
    rng = np.random.default_rng([seed, rooms, robots])
    for _ in range(300):
        sc = _try_generate(rng, seed, rooms, robots)
        if sc is not None:
            return sc
    raise RuntimeError(f"no valid apartment found for seed {seed}, {rooms} rooms, {robots} robots")
