"""The scenario format: a home (rooms, walls, doors, furniture, objects), robot start poses
and the ground-truth hazard list, in one TOML file (documented in ``scenarios/README.md``).

:func:`load_scenario` validates everything and refuses a bad file with the field and the
reason. :meth:`Scenario.plan` is the part an agent may know: the home's *expected* layout
(walls, doors, furniture and objects where they belong, its own start pose), never where
things actually are and never the hazard list.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, get_args

import numpy as np

from shared import keys
from shared.codec import DecodeError, check, from_dict, to_dict
from shared.geometry import box_corners, inside_polygon, point_segment_distance, polygon_mask
from shared.robot_model import NAO

SCHEMA_VERSION = 1
REPO_ROOT = Path(__file__).resolve().parents[1]
DEFAULT_SCENARIO = REPO_ROOT / "scenarios" / "default_home.toml"

Texture = Literal[
    "wood",
    "tiles",
    "carpet",
    "plaster",
    "brick",
    "wallpaper",
    "fabric",
    "oak",
    "marble",
    "metal",
    "plain",
]
ObjectKind = Literal[
    "fire",
    "bottle",
    "plate",
    "red_box",
    "toy",
    "book",
    # Everyday floor clutter (never a hazard) and the fire's hard negatives (services/sim/
    # catalogue.py): red or orange, but static.
    "shoe",
    "bag",
    "cushion",
    "rug",
    "lampshade",
    "sweater",
    "poster",
]
# Object kinds that are never a hazard by themselves (the benchmark's hard negatives: fire
# look-alikes and clutter).
FIRE_LOOKALIKES: tuple[str, ...] = ("red_box", "rug", "lampshade", "sweater", "poster")
CLUTTER: tuple[str, ...] = ("shoe", "bag", "cushion")
PLATE_SHAPES: tuple[str, ...] = ("plate", "bowl")
FurnitureKind = Literal["sofa", "table", "shelf", "bed", "counter", "chair", "cabinet"]
HazardKind = Literal["fire", "bottle", "plate", "misplaced_object", "misaligned_furniture"]
RoomKind = Literal[
    "living", "kitchen", "bedroom", "study", "bathroom", "hallway", "dining", "other"
]
ROOM_KINDS: tuple[str, ...] = get_args(RoomKind)
Vec2 = tuple[float, float]
Vec3 = tuple[float, float, float]
Rect = tuple[float, float, float, float]  # x_min, y_min, x_max, y_max


class ScenarioError(ValueError):
    """A scenario that cannot be used; ``field`` names the offending entry."""

    def __init__(self, source: str, field: str, reason: str):
        self.field, self.reason = field, reason
        super().__init__(f"{source}: {field}: {reason}")


def _rect_ok(r: Rect) -> bool:
    return r[2] > r[0] and r[3] > r[1]


def kind_from_name(name: str) -> str:
    """A room's kind from its name: ``"bedroom-2"`` -> ``"bedroom"``, ``"hall"`` ->
    ``"hallway"``; a name that names no kind gives ``"other"``."""
    base = name.lower().rstrip("0123456789").rstrip("-_ ")
    aliases = {"hall": "hallway", "corridor": "hallway", "bath": "bathroom", "office": "study"}
    base = aliases.get(base, base)
    return base if base in ROOM_KINDS else "other"


@dataclass(frozen=True)
class Room:
    """A room's floor: ``bounds_m`` joined with the optional ``extra_bounds_m`` rectangles
    (an L-shaped room is two rectangles sharing part of an edge)."""

    name: str
    bounds_m: Rect
    floor_texture: Texture = "wood"
    extra_bounds_m: list[Rect] = field(default_factory=list)
    kind: RoomKind | None = None  # None: from the name (kind_from_name)

    def __post_init__(self) -> None:
        check(
            _rect_ok(self.bounds_m),
            "bounds_m",
            "must be [x_min, y_min, x_max, y_max] with max > min",
        )
        for i, r in enumerate(self.extra_bounds_m):
            check(
                _rect_ok(r),
                f"extra_bounds_m[{i}]",
                "must be [x_min, y_min, x_max, y_max] with max > min",
            )
        rects = self.rects
        for i, r in enumerate(self.extra_bounds_m):
            for k, o in enumerate(rects):
                check(
                    k == i + 1 or _overlap_area(r, o) < 1e-9,
                    f"extra_bounds_m[{i}]",
                    "overlaps another of the room's rectangles",
                )
            touches = any(k != i + 1 and _rects_touch(r, o) for k, o in enumerate(rects))
            check(
                touches,
                f"extra_bounds_m[{i}]",
                "must share an edge with another of the room's rectangles",
            )

    @property
    def rects(self) -> list[Rect]:
        """The floor rectangles: ``bounds_m`` first, then ``extra_bounds_m``."""
        return [self.bounds_m, *self.extra_bounds_m]

    @property
    def room_kind(self) -> str:
        """``kind`` when given, else derived from the name."""
        return self.kind if self.kind is not None else kind_from_name(self.name)

    @property
    def box_m(self) -> Rect:
        """The bounding box of all the room's rectangles."""
        r = self.rects
        return (
            min(a[0] for a in r),
            min(a[1] for a in r),
            max(a[2] for a in r),
            max(a[3] for a in r),
        )

    def _in_union(self, x: float, y: float) -> bool:
        return any(x0 <= x <= x1 and y0 <= y <= y1 for x0, y0, x1, y1 in self.rects)

    def contains(self, x: float, y: float, margin: float = 0.0) -> bool:
        """Whether (x, y) is on the room's floor, ``margin`` clear of its outline (the square
        of half-side ``margin`` around the point lies in the union of the rectangles)."""
        if not self.extra_bounds_m:
            x0, y0, x1, y1 = self.bounds_m
            return x0 + margin <= x <= x1 - margin and y0 + margin <= y <= y1 - margin
        if margin <= 0.0:
            return self._in_union(x, y)
        m = margin
        pts = [(x + dx, y + dy) for dx in (-m, 0.0, m) for dy in (-m, 0.0, m)]
        return all(self._in_union(*p) for p in pts)

    def mask(self, xx: np.ndarray, yy: np.ndarray) -> np.ndarray:
        """Boolean mask of the grid points (xx, yy) on the room's floor (edges included)."""
        m = np.zeros(np.shape(xx), bool)
        for x0, y0, x1, y1 in self.rects:
            m |= (xx >= x0) & (xx <= x1) & (yy >= y0) & (yy <= y1)
        return m

    @property
    def area_m2(self) -> float:
        return sum((x1 - x0) * (y1 - y0) for x0, y0, x1, y1 in self.rects)


def _overlap_area(a: Rect, b: Rect) -> float:
    w = min(a[2], b[2]) - max(a[0], b[0])
    h = min(a[3], b[3]) - max(a[1], b[1])
    return max(w, 0.0) * max(h, 0.0)


def _rects_touch(a: Rect, b: Rect) -> bool:
    """Whether two rectangles share a piece of edge (not just a corner)."""
    w = min(a[2], b[2]) - max(a[0], b[0])
    h = min(a[3], b[3]) - max(a[1], b[1])
    return (abs(w) < 1e-9 and h > 1e-6) or (abs(h) < 1e-9 and w > 1e-6)


def door_graph(rooms: list[Room], doors: list[Door]) -> dict[str, list[tuple[Door, str]]]:
    """Per room name: the (door, room on its other side) pairs (every room has an entry)."""
    graph: dict[str, list[tuple[Door, str]]] = {r.name: [] for r in rooms}
    for d in doors:
        a, b = d.rooms
        graph.setdefault(a, []).append((d, b))
        graph.setdefault(b, []).append((d, a))
    return graph


def home_bounds(rooms: list[Room]) -> Rect:
    """The bounding box of every room's rectangles."""
    boxes = [r.box_m for r in rooms]
    return (
        min(b[0] for b in boxes),
        min(b[1] for b in boxes),
        max(b[2] for b in boxes),
        max(b[3] for b in boxes),
    )


@dataclass(frozen=True)
class Wall:
    start_m: Vec2
    end_m: Vec2
    thickness_m: float = 0.1
    height_m: float = 1.0
    texture: Texture = "plaster"

    def __post_init__(self) -> None:
        check(math.dist(self.start_m, self.end_m) > 1e-3, "end_m", "wall has zero length")
        check(0.01 <= self.thickness_m <= 1.0, "thickness_m", "must be within [0.01, 1.0] m")
        check(0.2 <= self.height_m <= 4.0, "height_m", "must be within [0.2, 4.0] m")


@dataclass(frozen=True)
class Door:
    name: str
    center_m: Vec2
    width_m: float
    rooms: tuple[str, str]

    def __post_init__(self) -> None:
        check(
            0.5 <= self.width_m <= 3.0,
            "width_m",
            "must be within [0.5, 3.0] m (a NAO is 0.3 m wide)",
        )


@dataclass(frozen=True)
class Furniture:
    name: str
    kind: FurnitureKind
    center_m: Vec2
    size_m: Vec3  # length along its own x, width, height
    yaw_deg: float = 0.0
    texture: Texture = "oak"
    # Where the home's plan says it stands; misaligned furniture differs from it.
    expected_center_m: Vec2 | None = None
    expected_yaw_deg: float | None = None

    def __post_init__(self) -> None:
        check(
            all(0.05 <= s <= 5.0 for s in self.size_m),
            "size_m",
            "each side must be within [0.05, 5] m",
        )

    @property
    def plan_center_m(self) -> Vec2:
        return self.expected_center_m if self.expected_center_m is not None else self.center_m

    @property
    def plan_yaw_deg(self) -> float:
        return self.expected_yaw_deg if self.expected_yaw_deg is not None else self.yaw_deg

    def footprint(self, center: Vec2 | None = None, yaw_deg: float | None = None) -> list[Vec2]:
        return box_corners(
            center if center is not None else self.center_m,
            self.size_m,
            math.radians(self.yaw_deg if yaw_deg is None else yaw_deg),
        )


@dataclass(frozen=True)
class SceneObject:
    name: str
    kind: ObjectKind
    center_m: Vec2
    yaw_deg: float = 0.0
    lying: bool = False  # bottles: standing (False) or lying on the floor (True)
    # Where the plan says it belongs (None: it has no fixed place); a misplaced object differs.
    expected_center_m: Vec2 | None = None
    # Appearance (services/sim/catalogue.py draws them; absent: the classic look). ``variant``
    # names the catalogue entry (e.g. "bowl", "blaze", "clear"), ``rgb`` the main colour
    # (0..1), ``scale`` the size relative to the classic object, ``alpha`` < 1 a translucent
    # body, ``pattern`` a second colour's layout ("plain", "rim", "centre", "stripes", ...),
    # ``rgb2`` that colour, ``intensity`` a fire's strength (flame height factor).
    variant: str = ""
    rgb: Vec3 | None = None
    rgb2: Vec3 | None = None
    scale: float = 1.0
    alpha: float = 1.0
    pattern: str = ""
    intensity: float = 1.0

    def __post_init__(self) -> None:
        check(0.3 <= self.scale <= 3.0, "scale", "must be within [0.3, 3]")
        check(0.05 <= self.alpha <= 1.0, "alpha", "must be within [0.05, 1]")
        check(0.1 <= self.intensity <= 3.0, "intensity", "must be within [0.1, 3]")
        for name in ("rgb", "rgb2"):
            c = getattr(self, name)
            check(c is None or all(0.0 <= v <= 1.0 for v in c), name, "components within [0, 1]")

    @property
    def radius_m(self) -> float:
        """Footprint radius (reachability, clearances); flat things a robot walks over and
        wall posters take no floor (0)."""
        base = {
            "fire": 0.2,
            "bottle": 0.12 if self.lying else 0.05,
            "plate": 0.12 if self.variant != "bowl" else 0.09,
            "red_box": 0.18,
            "toy": 0.1,
            "book": 0.12,
            "shoe": 0.15,
            "bag": 0.2,
            "cushion": 0.18,
            "rug": 0.0,
            "lampshade": 0.2,
            "sweater": 0.0,
            "poster": 0.0,
        }[self.kind]
        return base * self.scale


@dataclass(frozen=True)
class RobotStart:
    id: str
    room: str
    start_m: Vec2
    start_yaw_deg: float = 0.0
    # The robot was put down by hand: its start is known to decimetres, not centimetres
    # (the agent then starts with its own wide prior). Written by the run for a realism
    # profile with a start error; never the error itself.
    start_rough: bool = False
    # The robot's camera calibration file: radial distortion coefficients (normalised image
    # coordinates) as a calibration measured them, the agent undistorts with them.
    camera_k1: float = 0.0
    camera_k2: float = 0.0

    def __post_init__(self) -> None:
        check(keys.valid_id(self.id), "id", "must be 1-64 letters, digits, '_' or '-'")
        for name in ("camera_k1", "camera_k2"):
            v = getattr(self, name)
            check(math.isfinite(v) and abs(v) <= 0.5, name, "must be within [-0.5, 0.5]")


@dataclass(frozen=True)
class RealismParam:
    """One override of the run's realism profile (services/sim/realism.py), e.g.
    ``param = "camera.read_noise_dn"``, ``value = 3.0``."""

    param: str
    value: float

    def __post_init__(self) -> None:
        group, dot, name = self.param.partition(".")
        check(
            bool(dot) and group.isidentifier() and name.isidentifier(),
            "param",
            f"{self.param!r} is not GROUP.FIELD like 'camera.read_noise_dn'",
        )
        check(math.isfinite(self.value), "value", "must be a finite number")


@dataclass(frozen=True)
class HazardTruth:
    id: str
    type: HazardKind
    position_m: Vec2
    source: str  # the object or furniture it comes from


class _HomeLayout:
    """Room look-ups shared by :class:`Scenario` and :class:`Plan` (both hold ``rooms`` and
    ``doors``)."""

    rooms: list[Room]
    doors: list[Door]

    def room(self, name: str) -> Room:
        for r in self.rooms:
            if r.name == name:
                return r
        raise KeyError(name)

    def room_at(self, x: float, y: float) -> Room | None:
        """The room whose floor holds (x, y) (L-shapes included), or None."""
        for r in self.rooms:
            if r.contains(x, y):
                return r
        return None

    @property
    def home_bounds_m(self) -> Rect:
        """Bounding box of the home's floor (all rooms' rectangles)."""
        return home_bounds(self.rooms)

    def door_graph(self) -> dict[str, list[tuple[Door, str]]]:
        """Per room name: the (door, room on its other side) pairs."""
        return door_graph(self.rooms, self.doors)


@dataclass(frozen=True)
class Scenario(_HomeLayout):
    schema_version: int
    name: str
    rooms: list[Room]
    walls: list[Wall]
    robots: list[RobotStart]
    doors: list[Door] = field(default_factory=list)
    furniture: list[Furniture] = field(default_factory=list)
    objects: list[SceneObject] = field(default_factory=list)
    hazards: list[HazardTruth] = field(default_factory=list)
    description: str = ""
    seed: int = 0  # default noise seed (the run's --seed overrides it)
    # Realism profile (ideal, nao, harsh; "" leaves it to the run's --realism) and single
    # overrides of its values; the sim checks the names against its profile.
    realism_profile: Literal["", "ideal", "nao", "harsh"] = ""
    realism: list[RealismParam] = field(default_factory=list)

    def robot(self, robot_id: str) -> RobotStart:
        for r in self.robots:
            if r.id == robot_id:
                return r
        raise KeyError(robot_id)

    def plan(self, robot_id: str | None = None) -> Plan:
        """What an agent may know: the expected layout and (optionally) its own start."""
        return Plan(
            name=self.name,
            rooms=list(self.rooms),
            walls=list(self.walls),
            doors=list(self.doors),
            furniture=[
                PlanFurniture(f.name, f.kind, f.plan_center_m, f.size_m, f.plan_yaw_deg)
                for f in self.furniture
            ],
            objects=[
                PlanObject(o.name, o.kind, o.expected_center_m)
                for o in self.objects
                if o.expected_center_m is not None
            ],
            robots=[r for r in self.robots if robot_id is None or r.id == robot_id],
        )

    def to_toml(self) -> str:
        return dump_toml(_without_unset(to_dict(self)))


# Optional fields written only when set, so that a file without them reads and writes back
# byte for byte as before they existed.
_UNSET_TOP = {"realism_profile": ""}
_UNSET_ROBOT = {"start_rough": False, "camera_k1": 0.0, "camera_k2": 0.0}


def _without_unset(d: dict) -> dict:
    out = {k: v for k, v in d.items() if k not in _UNSET_TOP or v != _UNSET_TOP[k]}
    out["robots"] = [
        {k: v for k, v in r.items() if k not in _UNSET_ROBOT or v != _UNSET_ROBOT[k]}
        for r in d.get("robots", [])
    ]
    return out


@dataclass(frozen=True)
class PlanFurniture:
    name: str
    kind: FurnitureKind
    center_m: Vec2
    size_m: Vec3
    yaw_deg: float

    def footprint(self) -> list[Vec2]:
        """Where the plan says it stands."""
        return box_corners(self.center_m, self.size_m, math.radians(self.yaw_deg))


@dataclass(frozen=True)
class PlanObject:
    name: str
    kind: ObjectKind
    center_m: Vec2


@dataclass(frozen=True)
class Plan(_HomeLayout):
    """The home as it should be: all an agent knows before it looks."""

    name: str
    rooms: list[Room]
    walls: list[Wall]
    doors: list[Door]
    furniture: list[PlanFurniture]
    objects: list[PlanObject]
    robots: list[RobotStart]

    def to_toml(self) -> str:
        return dump_toml(_without_unset({"schema_version": SCHEMA_VERSION, **to_dict(self)}))


def _validate(sc: Scenario) -> None:
    """Cross-field checks; raises DecodeError(field, reason)."""
    check(
        sc.schema_version == SCHEMA_VERSION,
        "schema_version",
        f"unsupported version {sc.schema_version} (expected {SCHEMA_VERSION})",
    )
    check(len(sc.rooms) >= 1, "rooms", "at least one room is required")
    check(len(sc.robots) >= 1, "robots", "at least one robot start is required")
    for name, names in (
        ("rooms", [r.name for r in sc.rooms]),
        ("furniture", [f.name for f in sc.furniture]),
        ("objects", [o.name for o in sc.objects]),
        ("robots", [r.id for r in sc.robots]),
        ("hazards", [h.id for h in sc.hazards]),
    ):
        seen: set[str] = set()
        for i, it in enumerate(names):
            check(it not in seen, f"{name}[{i}]", f"duplicate name {it!r}")
            seen.add(it)
    room_names = {r.name for r in sc.rooms}
    for i, d in enumerate(sc.doors):
        for door_room in d.rooms:
            check(door_room in room_names, f"doors[{i}].rooms", f"unknown room {door_room!r}")
    for i, f in enumerate(sc.furniture):
        for j, corner in enumerate(f.footprint()):
            check(
                sc.room_at(*corner) is not None,
                f"furniture[{i}].center_m",
                f"{f.name!r} corner {j} at ({corner[0]:.2f}, {corner[1]:.2f}) is outside every room",
            )
    for i, o in enumerate(sc.objects):
        check(
            sc.room_at(*o.center_m) is not None,
            f"objects[{i}].center_m",
            f"{o.name!r} at {o.center_m} is outside every room",
        )
        for f in sc.furniture:
            check(
                not inside_polygon(o.center_m, f.footprint()),
                f"objects[{i}].center_m",
                f"{o.name!r} overlaps furniture {f.name!r}",
            )
    for i, r in enumerate(sc.robots):
        check(r.room in room_names, f"robots[{i}].room", f"unknown room {r.room!r}")
        check(
            sc.room(r.room).contains(*r.start_m, margin=0.2),
            f"robots[{i}].start_m",
            f"{r.id!r} must start inside room {r.room!r}, 0.2 m from its walls",
        )
        for f in sc.furniture:
            inflated = Furniture(
                f.name,
                f.kind,
                f.center_m,
                (f.size_m[0] + 0.5, f.size_m[1] + 0.5, f.size_m[2]),
                f.yaw_deg,
            )
            check(
                not inside_polygon(r.start_m, inflated.footprint()),
                f"robots[{i}].start_m",
                f"{r.id!r} starts within 0.25 m of furniture {f.name!r}",
            )
        for w in sc.walls:
            check(
                point_segment_distance(r.start_m, w.start_m, w.end_m) > 0.25,
                f"robots[{i}].start_m",
                f"{r.id!r} starts within 0.25 m of a wall",
            )
    sources = {o.name: o for o in sc.objects} | {f.name: f for f in sc.furniture}
    valid_source = {"fire": ("fire",), "bottle": ("bottle",), "plate": ("plate",)}
    for i, h in enumerate(sc.hazards):
        check(
            h.source in sources, f"hazards[{i}].source", f"unknown object or furniture {h.source!r}"
        )
        src = sources[h.source]
        if h.type in valid_source:
            check(
                isinstance(src, SceneObject) and src.kind in valid_source[h.type],
                f"hazards[{i}].type",
                f"{h.type!r} does not fit source {h.source!r}",
            )
        elif h.type == "misplaced_object":
            check(
                isinstance(src, SceneObject) and src.expected_center_m is not None,
                f"hazards[{i}].source",
                f"{h.source!r} has no expected_center_m to be misplaced from",
            )
        else:
            check(
                isinstance(src, Furniture)
                and (src.expected_center_m is not None or src.expected_yaw_deg is not None),
                f"hazards[{i}].source",
                f"{h.source!r} has no expected pose to be misaligned from",
            )


REACH_RES_M = 0.05  # raster cell of the reachability check
REACH_DISC_M = NAO.body_radius_m + 0.04  # the robot disc that must pass every door
HAZARD_REACH_M = 0.6  # a hazard is reachable when the robot's centre gets this close
# The disc a patrolling robot needs, not just its body: the agent's planner closes gaps
# narrower than twice its hard clearance (0.30 m, services/robot_agent/exploration.py) so
# that the sonar guard (0.32 m) does not stop it in them. The generators redraw a home
# whose rooms or hazards this disc cannot reach; a hand-made file is held only to the body.
PATROL_DISC_M = 0.32
PATROL_SIGHT_M = (
    2.0  # ...and come this close to every hazard (the head camera sees the floor to ~3 m)
)


def _box_mask(xx: np.ndarray, yy: np.ndarray, w: Wall) -> np.ndarray:
    """Cells inside a wall's box (the sim's: the segment grown by half the thickness all
    round, square ends)."""
    (ax, ay), (bx, by) = w.start_m, w.end_m
    length = math.hypot(bx - ax, by - ay)
    ux, uy = (bx - ax) / length, (by - ay) / length
    dx, dy = xx - (ax + bx) / 2, yy - (ay + by) / 2
    half = w.thickness_m / 2
    return (np.abs(dx * ux + dy * uy) <= length / 2 + half) & (np.abs(-dx * uy + dy * ux) <= half)


def free_space(sc: Scenario, res_m: float = REACH_RES_M, disc_m: float = REACH_DISC_M):
    """Where the centre of a robot disc of radius ``disc_m`` may be: a boolean raster over the
    home (cell centres ``xx``, ``yy``) of floor cells at least ``disc_m`` from every wall box,
    furniture footprint (where it actually stands), object and the outside of every room.
    Returns (free, xx, yy, room_index) with room_index -1 outside every room."""
    from scipy import ndimage

    x0, y0, x1, y1 = sc.home_bounds_m
    pad = 2 * res_m
    xs = np.arange(x0 - pad + res_m / 2, x1 + pad, res_m)
    ys = np.arange(y0 - pad + res_m / 2, y1 + pad, res_m)
    xx, yy = np.meshgrid(xs, ys)  # rows: y, columns: x
    label = np.full(xx.shape, -1, np.int32)
    for i, r in enumerate(sc.rooms):
        label[r.mask(xx, yy) & (label < 0)] = i
    blocked = label < 0

    def window(pts) -> tuple[slice, slice]:  # the raster rows and columns around some points
        p = np.asarray(pts, float)
        (ax, ay), (bx, by) = p.min(axis=0) - 2 * res_m, p.max(axis=0) + 2 * res_m
        j0, j1 = np.searchsorted(xs, [ax, bx])
        i0, i1 = np.searchsorted(ys, [ay, by])
        return slice(int(i0), int(i1)), slice(int(j0), int(j1))

    for w in sc.walls:
        half = w.thickness_m / 2
        ends = np.array([w.start_m, w.end_m], float)
        win = window(np.vstack([ends - half, ends + half]))
        blocked[win] |= _box_mask(xx[win], yy[win], w)
    for f in sc.furniture:
        win = window(f.footprint())
        blocked[win] |= polygon_mask(xx[win], yy[win], f.footprint())
    for o in sc.objects:
        (cx, cy), rad = o.center_m, o.radius_m
        win = window([(cx - rad, cy - rad), (cx + rad, cy + rad)])
        blocked[win] |= np.hypot(xx[win] - cx, yy[win] - cy) <= rad
    clearance = ndimage.distance_transform_edt(~blocked) * res_m
    return clearance > disc_m, xx, yy, label


def _validate_reach(
    sc: Scenario, disc_m: float = REACH_DISC_M, hazard_reach_m: float = HAZARD_REACH_M
) -> None:
    """Every room reachable through doors by a robot disc of radius ``disc_m`` from every
    other room, every robot start on that connected floor, every hazard within
    ``hazard_reach_m`` of it."""
    from scipy import ndimage

    free, xx, yy, label = free_space(sc, disc_m=disc_m)
    comp, n = ndimage.label(free)
    res = xx[0, 1] - xx[0, 0]
    x_org, y_org = xx[0, 0] - res / 2, yy[0, 0] - res / 2

    def cell(p: Vec2) -> tuple[int, int]:
        j = int(np.clip((p[0] - x_org) / res, 0, free.shape[1] - 1))
        i = int(np.clip((p[1] - y_org) / res, 0, free.shape[0] - 1))
        return i, j

    per_room = [set(np.unique(comp[(label == k) & free]).tolist()) for k in range(len(sc.rooms))]
    for k, s in enumerate(per_room):
        check(
            bool(s),
            f"rooms[{k}]",
            f"room {sc.rooms[k].name!r} has no floor a robot disc of radius {disc_m:.2f} m fits on",
        )
    # The home's connected floor: the component of the first robot's start.
    starts = []
    for i, r in enumerate(sc.robots):
        near = np.hypot(xx - r.start_m[0], yy - r.start_m[1]) <= 0.15
        ids = set(np.unique(comp[near & free]).tolist()) - {0}
        check(
            bool(ids),
            f"robots[{i}].start_m",
            f"{r.id!r} at {r.start_m} has no room for a robot disc of radius {disc_m:.2f} m",
        )
        starts.append(ids)
    main = min(starts[0])
    for k, s in enumerate(per_room):
        check(
            main in s,
            f"rooms[{k}]",
            f"room {sc.rooms[k].name!r} is not reachable through doors from "
            f"{sc.robots[0].id!r}'s start by a robot disc of radius {disc_m:.2f} m "
            "(a door blocked or missing?)",
        )
    for i, ids in enumerate(starts):
        check(
            main in ids,
            f"robots[{i}].start_m",
            f"{sc.robots[i].id!r} cannot drive to {sc.robots[0].id!r}'s start "
            "(a door blocked or missing?)",
        )
    reach = comp == main
    furniture = {f.name: f for f in sc.furniture}
    for i, h in enumerate(sc.hazards):
        src = furniture.get(h.source)
        if src is not None:  # furniture: the robot gets close to its footprint
            fp = polygon_mask(xx, yy, src.footprint())
            dist = ndimage.distance_transform_edt(~fp) * res
        else:
            dist = np.hypot(xx - h.position_m[0], yy - h.position_m[1])
        check(
            bool((reach & (dist <= hazard_reach_m)).any()),
            f"hazards[{i}].position_m",
            f"{h.id!r} at {h.position_m} cannot be reached within {hazard_reach_m} m by a "
            f"robot disc of radius {disc_m:.2f} m from the robots' starts",
        )


def patrol_reach_problem(sc: Scenario) -> str | None:
    """Why a patrolling robot (disc PATROL_DISC_M) could not reach every room and hazard of
    ``sc`` from every start, or None when it can (the generators' acceptance test)."""
    try:
        _validate_reach(sc, PATROL_DISC_M, PATROL_SIGHT_M)
    except DecodeError as exc:
        return f"{exc.field}: {exc.reason}"
    return None


def parse_scenario(data: dict, source: str = "<scenario>") -> Scenario:
    try:
        sc = from_dict(Scenario, data)
        _validate(sc)
        _validate_reach(sc)
    except DecodeError as exc:
        raise ScenarioError(source, exc.field, exc.reason) from None
    return sc


def load_scenario(path: str | Path) -> Scenario:
    p = Path(path)
    if not p.is_file():
        raise ScenarioError(str(p), "<file>", "scenario file not found")
    try:
        data = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(str(p), "<file>", f"not valid TOML ({exc})") from None
    return parse_scenario(data, str(p))


def load_plan(path: str | Path) -> Plan:
    data = tomllib.loads(Path(path).read_text())
    version = data.pop("schema_version", None)
    if version != SCHEMA_VERSION:
        raise ScenarioError(str(path), "schema_version", f"unsupported plan version {version!r}")
    try:
        return from_dict(Plan, data)
    except DecodeError as exc:
        raise ScenarioError(str(path), exc.field, exc.reason) from None


# --- a small TOML writer (the standard library reads TOML but does not write it) -------------
def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(round(v, 6)) if isinstance(v, float) else str(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def dump_toml(data: dict) -> str:
    """Write a dict of scalars, arrays of scalars and arrays of flat tables (None and empty
    arrays are omitted)."""
    lines, tables = [], []
    for k, v in data.items():
        if v is None:
            continue
        if isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            tables.append((k, v))
        elif isinstance(v, list) and not v:
            continue
        else:
            lines.append(f"{k} = {_toml_value(v)}")
    for k, rows in tables:
        for row in rows:
            lines.append(f"\n[[{k}]]")
            lines.extend(
                f"{rk} = {_toml_value(rv)}"
                for rk, rv in row.items()
                if rv is not None and not (isinstance(rv, list) and not rv)
            )
    return "\n".join(lines) + "\n"
