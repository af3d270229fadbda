"""Unplanned low obstacles on the floor (a book, a shoe): seen by the camera, from pixels only.

The sonars sit 0.3 m up and the hazard detector only knows its colour classes, so a flat
object of any other colour is invisible to both and the robot walks into it. This module
finds such objects in one frame and confirms them over a few frames:

1. *Not floor*: pixels whose coarse colour is not among the floor's colours, opened to drop
   grout lines and speckles, grouped into connected blobs. The floor's colours are those of
   :class:`perception.edges.FloorColours` (the band just in front of the feet over the last
   few seconds) and of this room's long memory (:class:`RoomFloorColours`: the same band,
   sampled only when the view has changed, so that standing still in front of one plain
   patch does not forget the carpet's insets or the tiles' grout).
2. *Low and compact*: the blob's lowest pixel is where it meets the floor; that pixel is
   projected onto the floor with the camera pose (:func:`perception.locate.floor_point`).
   The ray through the blob's top pixel, followed to the contact point's distance, gives
   the blob's height there: walls, furniture, teammates and the far floor of another room
   rise far above ``max_height_m`` (the sonar sees what is taller). The floor width of the
   blob bounds it too.
3. *Not in the plan*: a contact point near a planned wall, furniture footprint (grown by
   ``plan_margin_m``: the plan can be off, e.g. misaligned furniture) or door is the plan's.
4. *Not a pattern*: a blob with several others of its mean colour in view is a floor pattern
   whose colours the band has not sampled yet (the carpet's inset squares).
5. *Not someone else's*: blobs mostly of a hazard class's colour (red/orange, white, blue,
   yellow: the hazard detector's HSV ranges), blobs on a hazard detection or near its floor
   position, and blobs on a teammate (the boxes of :class:`perception.teammates.TeammateMask`)
   are left to those.
6. *Confirmed*: a candidate must be seen in ``confirm_frames`` frames within
   ``confirm_window_s`` (one frame's odd floor colour is not an obstacle), and nothing is
   reported in a room before its floor was sampled from ``warmup_views`` distinct views.

Heuristic limits (documented, measured in the tests): an obstacle of the floor's colours is
missed, and so is one that touches something tall in the image (its blob is taken as tall),
lies within the plan margin of a planned piece, shares its colour with two other blobs in
view, or lies in another room than the floor under the robot's feet (until it walks in).
Nothing is found in the robot's first 10 distinct views of a room. Pure numpy/OpenCV.

Measurements: docs/experiments-robot_agent.md.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from shared.codec import check
from shared.robot_model import Intrinsics, pixel_ray_world
from shared.scenario import Plan
from shared.vision import colour_keys

from .config import PerceptionConfig
from .locate import floor_point

Box = tuple[int, int, int, int]  # x, y, w, h in pixels


@dataclass(frozen=True)
class ObstacleConfig:
    """Thresholds of the unplanned-obstacle detector (see the module docstring)."""

    enabled: bool = True  # off: the agent skips the detector
    # Run the detector on every Nth camera frame (1: every frame). At 10 Hz and N=2 a book
    # still gets its confirm_frames sightings within confirm_window_s; it halves the
    # detector's ~0.6-1.2 ms a frame (benchmarks/frame_budget.py).
    every_frames: int = 2
    open_px: int = 3  # opening kernel on the not-floor mask: drops 1-2 px lines and speckles
    min_area_px: int = 40  # smaller blobs are noise (a 0.2 m book at 2.5 m is ~150 px)
    max_range_m: float = 2.0  # farther contact points are not used (range error grows ~r^2)
    # Blobs are cut from the not-floor mask (whole: a piece of furniture stays one tall
    # blob), but most of a blob's pixels must be this many levels (of 16 per channel) beyond
    # the floor's colours: carpet insets and the far floor's shading are 1 level off, a book 4.
    colour_margin_levels: int = 1
    min_strong_frac: float = 0.5  # share of a blob's pixels beyond that margin
    # A floor pattern not learnt yet (carpet insets, tile inserts) repeats: a blob with this
    # many others of its mean colour (within a level), each >= pattern_min_area_px, is one.
    pattern_count: int = 2
    pattern_min_area_px: int = 12
    max_height_m: float = 0.22  # taller at the contact distance: a wall, furniture, a robot
    max_width_m: float = 0.7  # wider on the floor: not one compact object
    plan_margin_m: float = 0.15  # contact this near a planned wall/furniture/door: the plan's
    wall_plan_margin_m: float = 0.1  # the same beyond a wall's half thickness
    surface_margin_m: float = 0.05  # a contact ray through a planned box grown by this: its face
    hazard_colour_frac: float = 0.35  # this share of hazard-class colour: the hazard detector's
    hazard_near_m: float = 0.35  # this near a hazard detection's floor position: that object
    centre_offset_m: float = 0.07  # the contact pixel is the front edge; the centre is behind
    confirm_frames: int = 3  # sightings before a candidate is reported
    confirm_window_s: float = 1.5  # ... within this long (then a candidate is forgotten)
    merge_m: float = 0.3  # a sighting this near a candidate is that candidate
    # The room's floor memory: a band sample when the view moved >= view_step_m or turned
    # >= view_turn_rad (body + head yaw); samples fade by view_decay each; a colour is floor
    # with >= view_min_frac of the memory; nothing is reported before warmup_views samples.
    view_step_m: float = 0.1
    view_turn_rad: float = 0.2
    view_decay: float = 0.99  # ~100 samples: 10 m of walk (a book in the band 0.3 m: ~0.4%)
    view_min_frac: float = 0.006
    warmup_views: int = 10

    def __post_init__(self) -> None:
        check(self.open_px >= 1, "open_px", "must be >= 1")
        check(self.every_frames >= 1, "every_frames", "must be >= 1")
        check(self.min_area_px >= 1, "min_area_px", "must be >= 1")
        check(self.colour_margin_levels >= 0, "colour_margin_levels", "must be >= 0")
        check(self.pattern_count >= 1, "pattern_count", "must be >= 1")
        for name in ("max_range_m", "max_height_m", "max_width_m", "merge_m", "confirm_window_s"):
            check(getattr(self, name) > 0, name, "must be > 0")
        for name in (
            "plan_margin_m",
            "wall_plan_margin_m",
            "surface_margin_m",
            "hazard_near_m",
            "centre_offset_m",
        ):
            check(getattr(self, name) >= 0, name, "must be >= 0")
        check(0.0 <= self.min_strong_frac <= 1.0, "min_strong_frac", "must be in [0, 1]")
        check(0.0 < self.hazard_colour_frac <= 1.0, "hazard_colour_frac", "must be in (0, 1]")
        check(self.confirm_frames >= 1, "confirm_frames", "must be >= 1")
        check(self.warmup_views >= 0, "warmup_views", "must be >= 0")
        check(0.0 < self.view_decay <= 1.0, "view_decay", "must be in (0, 1]")
        check(0.0 < self.view_min_frac < 1.0, "view_min_frac", "must be in (0, 1)")
        check(self.view_step_m > 0 and self.view_turn_rad > 0, "view_step_m", "must be > 0")


@dataclass(frozen=True)
class ObstacleBlob:
    """One frame's candidate: a low, compact, unplanned not-floor blob."""

    bbox: Box
    contact_px: tuple[float, float]  # (u, v) of its lowest pixels
    xy: tuple[float, float]  # its centre on the floor, world frame (metres)
    height_m: float  # the blob's top above the floor at the contact distance
    width_m: float  # its width on the floor at the contact distance
    area_px: int


@dataclass
class _Candidate:
    xy: tuple[float, float]
    first_t_s: float
    last_t_s: float
    sightings: int = 1
    reported: bool = False


@dataclass
class FrameStats:
    """Why blobs were dropped in the last frame (for tests and tuning)."""

    blobs: int = 0
    reasons: dict[str, int] = field(default_factory=dict)

    def drop(self, reason: str) -> None:
        self.reasons[reason] = self.reasons.get(reason, 0) + 1


class PlanFootprints:
    """The plan's walls, furniture footprints and doors as floor geometry for point queries
    (numpy arrays: one query tests every piece at once)."""

    def __init__(self, plan: Plan | None):
        walls = [] if plan is None else plan.walls
        furniture = [] if plan is None else plan.furniture
        doors = [] if plan is None else plan.doors
        rooms = [] if plan is None else plan.rooms
        self.rooms = [r.name for r in rooms]
        # (room index, rectangle) per floor rectangle: an L-shaped room has two.
        self._rects = [(i, tuple(b)) for i, r in enumerate(rooms) for b in r.rects]
        self._wa = np.array([w.start_m for w in walls], float).reshape(-1, 2)
        self._wd = np.array([w.end_m for w in walls], float).reshape(-1, 2) - self._wa
        self._wn = np.maximum((self._wd**2).sum(axis=1), 1e-12)
        self._wh = np.array([0.5 * w.thickness_m for w in walls], float)
        self._fc = np.array([f.center_m for f in furniture], float).reshape(-1, 2)
        yaw = np.radians([f.yaw_deg for f in furniture])
        self._fcos, self._fsin = np.cos(yaw), np.sin(yaw)
        self._fh = np.array([(f.size_m[0] / 2, f.size_m[1] / 2) for f in furniture], float).reshape(
            -1, 2
        )
        self._dc = np.array([d.center_m for d in doors], float).reshape(-1, 2)
        self._dh = np.array([0.5 * d.width_m for d in doors], float)
        # Every planned solid as an upright box: centre (x, y), yaw, half extents (x, y), height.
        boxes = [
            (
                (f.center_m[0], f.center_m[1]),
                math.radians(f.yaw_deg),
                f.size_m[0] / 2,
                f.size_m[1] / 2,
                f.size_m[2],
            )
            for f in furniture
        ]
        for w in walls:
            (ax, ay), (bx, by) = w.start_m, w.end_m
            boxes.append(
                (
                    ((ax + bx) / 2, (ay + by) / 2),
                    math.atan2(by - ay, bx - ax),
                    math.hypot(bx - ax, by - ay) / 2 + w.thickness_m / 2,
                    w.thickness_m / 2,
                    w.height_m,
                )
            )
        self._bc = np.array([b[0] for b in boxes], float).reshape(-1, 2)
        self._bcos = np.cos([b[1] for b in boxes])
        self._bsin = np.sin([b[1] for b in boxes])
        self._bh = np.array([(b[2], b[3]) for b in boxes], float).reshape(-1, 2)
        self._bz = np.array([b[4] for b in boxes], float)

    def ray_blocked(self, origin, direction, t_max: float, margin_m: float) -> bool:
        """Whether the ray ``origin + t direction`` (0 < t < ``t_max``) passes through a planned
        wall or piece of furniture (grown by ``margin_m`` sideways): what a pixel on that ray
        shows is the plan's, not something on the floor behind it (slab test, every box)."""
        if not len(self._bz):
            return False
        o = np.asarray(origin, float)
        d = np.asarray(direction, float)
        rel = o[:2] - self._bc
        # The ray in each box's frame (x along its length, y across, z up).
        ou = self._bcos * rel[:, 0] + self._bsin * rel[:, 1]
        ov = -self._bsin * rel[:, 0] + self._bcos * rel[:, 1]
        du = self._bcos * d[0] + self._bsin * d[1]
        dv = -self._bsin * d[0] + self._bcos * d[1]
        t0 = np.zeros(len(self._bz))
        t1 = np.full(len(self._bz), float(t_max))
        # A box the camera is in (grown by the margin, beside it) would block every ray.
        around = (np.abs(ou) <= self._bh[:, 0] + margin_m) & (
            np.abs(ov) <= self._bh[:, 1] + margin_m
        )
        t1[around & (o[2] <= self._bz)] = -1.0
        for oc, dc, lo, hi in (
            (ou, du, -self._bh[:, 0] - margin_m, self._bh[:, 0] + margin_m),
            (ov, dv, -self._bh[:, 1] - margin_m, self._bh[:, 1] + margin_m),
            (np.full_like(ou, o[2]), np.full_like(ou, d[2]), 0.0 * self._bz, self._bz),
        ):
            with np.errstate(divide="ignore", invalid="ignore"):
                ta, tb = (lo - oc) / dc, (hi - oc) / dc
            par = np.abs(dc) < 1e-12  # parallel to the slab: inside it or never
            inside = (oc >= lo) & (oc <= hi)
            ta = np.where(par, np.where(inside, -np.inf, np.inf), ta)
            tb = np.where(par, np.inf, tb)  # outside: both +inf, so t0 = inf (no hit)
            t0 = np.maximum(t0, np.minimum(ta, tb))
            t1 = np.minimum(t1, np.maximum(ta, tb))
        return bool((t0 < t1).any())

    def wall_distance(self, p: np.ndarray) -> np.ndarray:
        """Distance of ``p`` to each wall's face (centre line minus half thickness)."""
        t = np.clip(((p - self._wa) * self._wd).sum(axis=1) / self._wn, 0.0, 1.0)
        return np.hypot(*(p - self._wa - t[:, None] * self._wd).T) - self._wh

    def furniture_distance(self, p: np.ndarray) -> np.ndarray:
        """Distance of ``p`` to each furniture footprint (0 inside)."""
        d = p - self._fc
        u = self._fcos * d[:, 0] + self._fsin * d[:, 1]
        v = -self._fsin * d[:, 0] + self._fcos * d[:, 1]
        return np.hypot(
            np.maximum(np.abs(u) - self._fh[:, 0], 0.0), np.maximum(np.abs(v) - self._fh[:, 1], 0.0)
        )

    def room_of(self, xy) -> int | None:
        """Index of the plan room holding floor point ``xy`` (None: outside every room)."""
        for i, (x0, y0, x1, y1) in self._rects:
            if x0 <= xy[0] <= x1 and y0 <= xy[1] <= y1:
                return i
        return None

    def near_other_room(self, p, room: int, margin_m: float) -> bool:
        """Whether ``p`` is within ``margin_m`` of a room other than ``room`` (a doorway's
        threshold: the other floor seen through the door starts there)."""
        for i, (x0, y0, x1, y1) in self._rects:
            if (
                i != room
                and math.hypot(max(x0 - p[0], 0.0, p[0] - x1), max(y0 - p[1], 0.0, p[1] - y1))
                <= margin_m
            ):
                return True
        return False

    def explains(
        self, xy, margin_m: float, wall_margin_m: float, room: int | None = None
    ) -> str | None:
        """What of the plan lies at floor point ``xy`` (within the margins), or None. With
        ``room`` (the viewer's room index), a point in another room is "other_room": that
        floor's colours are not the ones learnt under the robot's feet."""
        p = np.asarray(xy, float)
        if self.rooms:
            at = self.room_of(p)
            if at is None:
                return "outside"
            if room is not None and (at != room or self.near_other_room(p, room, margin_m)):
                return "other_room"
        if len(self._wh) and float(self.wall_distance(p).min()) <= wall_margin_m:
            return "wall"
        if len(self._fh) and float(self.furniture_distance(p).min()) <= margin_m:
            return "furniture"
        if len(self._dh) and bool((np.hypot(*(p - self._dc).T) <= self._dh + margin_m).any()):
            return "door"  # another room's floor seen through the doorway
        return None


def grow_colours(lut: np.ndarray, levels: int) -> np.ndarray:
    """The (4096,) colour set grown by ``levels`` in every direction of the 16^3 colour cube
    (a box: diagonal neighbours too), without wrapping from level 15 to 0."""
    cube = lut.reshape(16, 16, 16).copy()
    for _ in range(levels):
        for axis in range(3):
            a = np.moveaxis(cube, axis, 0)
            grown = a.copy()
            grown[1:] |= a[:-1]
            grown[:-1] |= a[1:]
            cube = np.moveaxis(grown, 0, axis)
    return cube.ravel()


def _in_ranges(hsv: np.ndarray, ranges) -> np.ndarray:
    m = np.zeros(hsv.shape[:2], np.uint8)
    for h0, h1, s0, s1, v0, v1 in ranges:
        m |= np.asarray(cv2.inRange(hsv, (h0, s0, v0), (h1, s1, v1)), np.uint8)
    return m > 0


def _overlap(a: Box, b: Box) -> float:
    """Share of box ``a`` inside box ``b``."""
    ix = max(0, min(a[0] + a[2], b[0] + b[2]) - max(a[0], b[0]))
    iy = max(0, min(a[1] + a[3], b[1] + b[3]) - max(a[1], b[1]))
    return ix * iy / max(1, a[2] * a[3])


class RoomFloorColours:
    """Each room's floor colours over a long walk: the bottom band's coarse colours, sampled
    only from views that differ (moved or turned), fading slowly, thresholded and grown by a
    level (as FloorColours does, for the lighting gradient)."""

    def __init__(self, cfg: ObstacleConfig):
        self.cfg = cfg
        self._hist: dict[int | None, np.ndarray] = {}
        self._views: dict[int | None, int] = {}
        self._luts: dict[int | None, np.ndarray] = {}
        self._last: tuple[float, float, float] | None = None

    def update(self, rgb: np.ndarray, room: int | None, pose, head_yaw: float, rows_px: int):
        cfg = self.cfg
        view = (pose[0], pose[1], pose[2] + head_yaw)
        if self._last is not None:
            moved = math.hypot(view[0] - self._last[0], view[1] - self._last[1])
            turned = abs((view[2] - self._last[2] + math.pi) % (2 * math.pi) - math.pi)
            if moved < cfg.view_step_m and turned < cfg.view_turn_rad:
                return
        self._last = view
        hist = self._hist.setdefault(room, np.zeros(4096))
        hist *= cfg.view_decay
        hist += np.bincount(colour_keys(rgb[-rows_px:]).ravel(), minlength=4096)
        self._views[room] = self._views.get(room, 0) + 1
        self._luts[room] = grow_colours(hist >= cfg.view_min_frac * hist.sum(), 1)

    def views(self, room: int | None) -> int:
        return self._views.get(room, 0)

    def lut(self, room: int | None) -> np.ndarray:
        return self._luts.get(room, np.zeros(4096, bool))


# --- the steps of ObstacleDetector.find (numbered as in the module docstring) --------------
# find() runs the cheap tests first: the image-extent part of step 2 and the box part of
# step 5 before any projection, then 2, 3 (surface), 1 (faint), 4, 3 (footprints), 5. A
# dropped blob is counted under the first reason (FrameStats), so this order is kept.
def band_room(
    plan: PlanFootprints,
    pose: tuple[float, float, float],
    head_yaw: float,
    head_pitch: float,
    intr: Intrinsics,
    size: tuple[int, int],
    band_rows_px: int,
) -> tuple[bool, int | None]:
    """Step 1's floor memory: (ok, room) of the floor the bottom band shows. The band's
    corners must all be in one room (a band across a doorway mixes two floors: not ok)."""
    h, w = size
    rooms: set[int | None] = set()
    for u, v in ((0.0, h), (w, h), (0.0, h - band_rows_px), (w, h - band_rows_px)):
        q = floor_point(u, v, pose, head_yaw, head_pitch, intr)
        rooms.add(None if q is None else plan.room_of(q))
    if len(rooms) > 1 or None in rooms and plan.rooms:
        return False, None
    return True, rooms.pop()


def image_row(depression_rad: float, head_pitch: float, intr: Intrinsics) -> float:
    """Image row (centre column) of a ray this far below the horizontal."""
    return intr.cy + intr.fy * math.tan(max(-1.5, min(depression_rad - head_pitch, 1.5)))


def cut_rows(
    cam_z: float, head_pitch: float, intr: Intrinsics, cfg: ObstacleConfig
) -> tuple[float, int]:
    """Step 2's reach in the image: ``v_far``, the row above which the floor (centre column:
    the nearest along any row) is beyond the range even from the camera, which is at most a
    head's length off the base; and ``v0``, the row a blob reaching it is taller than
    ``max_height_m`` within the range: the mask is cut there (what touches the cut is tall)."""
    reach = cfg.max_range_m + 0.15
    v_far = image_row(math.atan2(cam_z, reach), head_pitch, intr)
    v0 = max(0, int(image_row(math.atan2(cam_z - cfg.max_height_m, reach), head_pitch, intr)) - 2)
    return v_far, v0


@dataclass(frozen=True, eq=False)
class NotFloor:
    """Step 1 on the cut image: its coarse colours, the floor's colours grown by the margin,
    and the connected components of the opened not-floor mask (cv2's n, labels, stats)."""

    keys: np.ndarray
    near_floor: np.ndarray
    n: int
    labels: np.ndarray
    stats: np.ndarray


def not_floor_blobs(
    rgb_cut: np.ndarray, lut: np.ndarray, kernel: np.ndarray, colour_margin_levels: int
) -> NotFloor:
    """Step 1, *not floor*: pixels whose coarse colour is not among the floor's colours
    (``lut``), opened (``kernel``) to drop grout lines and speckles, grouped into blobs."""
    keys = colour_keys(rgb_cut)
    mask = (~lut[keys]).astype(np.uint8)
    near_floor = grow_colours(lut, colour_margin_levels)
    mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, kernel)
    n, labels, st, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    return NotFloor(keys, near_floor, n, labels, st)


def faint(blob_keys: np.ndarray, near_floor: np.ndarray, min_strong_frac: float) -> bool:
    """Step 1, strongly not floor: fewer than ``min_strong_frac`` of the blob's pixels beyond
    the floor's colours grown by the margin (an inset, the far floor's shading)."""
    return bool((~near_floor[blob_keys]).mean() < min_strong_frac)


def contact_in_image(top_in_cut: int, bottom: int, h: int, v_far: float) -> str | None:
    """Step 2 in the image (why not, or None): its floor contact is below the image ("cut"),
    it goes up out of the image or the cut ("tall"), its bottom is beyond the range."""
    if bottom >= h:
        return "cut"
    if top_in_cut <= 0:
        return "tall"
    if bottom < v_far:
        return "range"
    return None


@dataclass(frozen=True, eq=False)
class Contact:
    """Step 2's measure of a blob: where it meets the floor, its height and width there."""

    px: tuple[float, float]  # (u, v): the bottom edge of its lowest pixel row
    xy: np.ndarray  # that point on the floor, world frame
    height_m: float  # the blob's top above the floor at the contact's distance
    width_m: float  # its width on the floor at that distance


def low_and_compact(
    sub: np.ndarray,
    box: Box,
    pose: tuple[float, float, float],
    head_yaw: float,
    head_pitch: float,
    intr: Intrinsics,
    cam: np.ndarray,
    cfg: ObstacleConfig,
) -> Contact | str:
    """Step 2, *low and compact* (or why not): the blob's lowest pixel projected onto the
    floor (``sub``: its mask in ``box``; ``cam``: the camera's world position); the ray
    through its top pixel, followed to the contact's distance, gives its height there."""
    x, ya, bw, _ = box
    rows = np.nonzero(sub.any(axis=1))[0]
    v_low = int(rows[-1])
    us = np.nonzero(sub[max(0, v_low - 1) : v_low + 1].any(axis=0))[0]
    u_c = x + 0.5 * (us[0] + us[-1]) + 0.5
    v_c = ya + v_low + 1.0  # the bottom edge of the lowest pixel row
    contact = floor_point(u_c, v_c, pose, head_yaw, head_pitch, intr)
    if contact is None:
        return "horizon"
    dist = float(np.hypot(*(contact - cam[:2])))
    if math.dist(contact, pose[:2]) > cfg.max_range_m:
        return "range"
    # Height of the blob's top at the contact's distance from the camera.
    tops = np.nonzero(sub[int(rows[0])])[0]
    o, d = pixel_ray_world(x + tops.mean() + 0.5, ya + rows[0], pose, head_yaw, head_pitch, intr)
    height = float(o[2] + d[2] * dist / max(1e-9, float(np.hypot(d[0], d[1]))))
    if height > cfg.max_height_m:
        return "tall"
    left = floor_point(x, v_c, pose, head_yaw, head_pitch, intr)
    right = floor_point(x + bw, v_c, pose, head_yaw, head_pitch, intr)
    width = float(np.hypot(*(right - left))) if left is not None and right is not None else math.inf
    if width > cfg.max_width_m:
        return "wide"
    return Contact((u_c, v_c), contact, height, width)


def on_planned_surface(
    plan: PlanFootprints,
    contact_px: tuple[float, float],
    pose: tuple[float, float, float],
    head_yaw: float,
    head_pitch: float,
    intr: Intrinsics,
    margin_m: float,
) -> bool:
    """Step 3, *not in the plan*, by the view: the ray to the contact passes through a
    planned wall or piece of furniture: a mark on its face."""
    o, d = pixel_ray_world(contact_px[0], contact_px[1] - 0.5, pose, head_yaw, head_pitch, intr)
    return plan.ray_blocked(o, d, 0.98 * (o[2] / -d[2]), margin_m)


def blob_colours(rgb: np.ndarray, labels: np.ndarray, n: int) -> np.ndarray:
    """(n, 3) mean colour of each connected component, in 16 levels per channel (from every
    other row and column: a mean needs no more, at a quarter of the cost)."""
    lab = labels[::2, ::2].ravel()
    count = np.maximum(np.bincount(lab, minlength=n), 1)
    flat = rgb[::2, ::2].reshape(-1, 3)
    return (
        np.stack([np.bincount(lab, flat[:, c], minlength=n) / count for c in range(3)], axis=1)
        / 16.0
    )


def floor_pattern(
    colours: np.ndarray, stats: np.ndarray, i: int, min_area_px: int, count: int
) -> bool:
    """Step 4, *not a pattern*: blob ``i`` has ``count`` others of its mean colour (within a
    level, each of ``min_area_px`` and not touching the cut) in view."""
    like = np.abs(colours[1:] - colours[i]).max(axis=1) <= 1.0
    like &= (stats[1:, cv2.CC_STAT_AREA] >= min_area_px) & (stats[1:, 1] > 0)
    return int(like.sum()) - 1 >= count


def on_explained_box(box: Box, boxes: Sequence[Box]) -> bool:
    """Step 5, *not someone else's*, in the image: on a hazard detection or a teammate."""
    return any(_overlap(box, b) >= 0.3 for b in boxes)


def hazard_coloured(
    rgb: np.ndarray, box: Box, sub: np.ndarray, hsv_ranges: tuple, min_frac: float
) -> bool:
    """Step 5 by colour: ``min_frac`` of the blob's pixels in a hazard class's HSV ranges."""
    x, ya, bw, bh = box
    hsv = cv2.cvtColor(np.ascontiguousarray(rgb[ya : ya + bh, x : x + bw]), cv2.COLOR_RGB2HSV)
    return bool(_in_ranges(hsv, hsv_ranges)[sub].mean() >= min_frac)


def object_centre(
    contact: np.ndarray, pose: tuple[float, float, float], offset_m: float
) -> np.ndarray:
    """The object's centre: the contact pixel is its front edge, the centre is behind it."""
    c = contact - pose[:2]
    return contact + offset_m * c / max(1e-9, float(np.hypot(*c)))


def near_explained_xy(
    centre: np.ndarray, exclude_xy: Sequence[tuple[float, float]], near_m: float
) -> bool:
    """Step 5 on the floor: this near an object already located in this frame."""
    return any(math.dist(centre, q) <= near_m for q in exclude_xy)


class ObstacleDetector:
    """Per-frame blobs (:meth:`find`) and the confirmed obstacles of this frame (:meth:`update`)."""

    def __init__(
        self,
        plan: Plan | None,
        cfg: ObstacleConfig | None = None,
        perception: PerceptionConfig | None = None,
    ):
        self.cfg = cfg or ObstacleConfig()
        p = perception or PerceptionConfig()
        # The hazard detector's colour classes: blobs of those colours are its business.
        self._hazard_hsv = (
            p.hsv_red_low,
            p.hsv_red_high,
            p.hsv_orange,
            p.hsv_white,
            p.hsv_blue,
            p.hsv_yellow,
        )
        self.plan = PlanFootprints(plan)
        k = self.cfg.open_px
        self._kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (k, k))
        self._candidates: list[_Candidate] = []
        self.rooms = RoomFloorColours(self.cfg)
        self.stats = FrameStats()
        self.last_blobs: list[ObstacleBlob] = []
        self.new_obstacles: list[tuple[float, float]] = []  # first confirmed in the last update
        self.confirmed_count = 0  # distinct obstacles confirmed so far
        self._reported: list[tuple[float, float]] = []

    def learn_floor(
        self, rgb: np.ndarray, pose, head_yaw: float, head_pitch: float, intr, band_rows_px: int
    ) -> int | None | bool:
        """Step 1's room memory only (what a frame the detector skips still teaches): the
        band's room (None: no room), or False when the band spans two floors."""
        p = (float(pose[0]), float(pose[1]), float(pose[2]))
        ok, room = band_room(self.plan, p, head_yaw, head_pitch, intr, rgb.shape[:2], band_rows_px)
        if not ok:
            return False
        self.rooms.update(rgb, room, p, head_yaw, band_rows_px)
        return room

    def find(
        self,
        rgb: np.ndarray,
        floor_lut: np.ndarray,
        pose,
        head_yaw: float,
        head_pitch: float,
        intr: Intrinsics,
        exclude_boxes: Sequence[Box] = (),
        exclude_xy: Sequence[tuple[float, float]] = (),
        band_rows_px: int = 24,
    ) -> list[ObstacleBlob]:
        """This frame's low, compact, unplanned not-floor blobs. ``exclude_boxes``: image boxes
        already explained (hazard detections, teammates); ``exclude_xy``: floor positions of
        objects already known (hazard detections located in this frame); ``band_rows_px``: the
        bottom rows the floor's colours are learnt from (FloorColours.rows_px)."""
        cfg = self.cfg
        stats = self.stats = FrameStats()
        x0, y0, th0 = (float(a) for a in pose)
        p = (x0, y0, th0)
        h, w = rgb.shape[:2]
        room = self.learn_floor(rgb, p, head_yaw, head_pitch, intr, band_rows_px)
        if room is False:
            stats.drop("mixed_floor")
            return []
        if self.rooms.views(room) < cfg.warmup_views:
            stats.drop("warmup")  # step 6: this room's floor is not known well enough yet
            return []
        cam = pixel_ray_world(intr.cx, intr.cy, p, head_yaw, head_pitch, intr)[0]
        v_far, v0 = cut_rows(cam[2], head_pitch, intr, cfg)
        if v0 >= h - 1:
            return []
        lut = np.asarray(floor_lut, bool) | self.rooms.lut(room)
        nf = not_floor_blobs(rgb[v0:], lut, self._kernel, cfg.colour_margin_levels)
        out: list[ObstacleBlob] = []
        colours = None  # mean colour (16 levels per channel) of every blob, when first needed
        for i in range(1, nf.n):
            x, y, bw, bh, area = (int(v) for v in nf.stats[i])
            if area < cfg.min_area_px:
                continue
            stats.blobs += 1
            ya = y + v0  # image row of the blob's top (y: in the cut mask)
            box = (x, ya, bw, bh)
            why = contact_in_image(y, ya + bh, h, v_far)
            if why is None and on_explained_box(box, exclude_boxes):
                why = "excluded_box"
            if why is not None:
                stats.drop(why)
                continue
            sub = nf.labels[y : y + bh, x : x + bw] == i
            low = low_and_compact(sub, box, p, head_yaw, head_pitch, intr, cam, cfg)
            if isinstance(low, str):
                stats.drop(low)
                continue
            if on_planned_surface(
                self.plan, low.px, p, head_yaw, head_pitch, intr, cfg.surface_margin_m
            ):
                stats.drop("plan_surface")  # a mark on a planned wall or piece's face
                continue
            if faint(nf.keys[y : y + bh, x : x + bw][sub], nf.near_floor, cfg.min_strong_frac):
                stats.drop("faint")  # nearly floor-coloured: an inset, the far floor's shading
                continue
            if colours is None:
                colours = blob_colours(rgb[v0:], nf.labels, nf.n)
            if floor_pattern(colours, nf.stats, i, cfg.pattern_min_area_px, cfg.pattern_count):
                stats.drop("pattern")  # one of several alike: a floor pattern not yet learnt
                continue
            why = self.plan.explains(low.xy, cfg.plan_margin_m, cfg.wall_plan_margin_m, room)
            if why is not None:
                stats.drop(why)
                continue
            if hazard_coloured(rgb, box, sub, self._hazard_hsv, cfg.hazard_colour_frac):
                stats.drop("hazard_colour")
                continue
            centre = object_centre(low.xy, p, cfg.centre_offset_m)
            if near_explained_xy(centre, exclude_xy, cfg.hazard_near_m):
                stats.drop("excluded_xy")
                continue
            out.append(
                ObstacleBlob(
                    box,
                    low.px,
                    (float(centre[0]), float(centre[1])),
                    low.height_m,
                    low.width_m,
                    area,
                )
            )
        self.last_blobs = out
        return out

    def update(self, t_s: float, blobs: list[ObstacleBlob]) -> list[tuple[float, float]]:
        """Fold one frame's blobs into the candidates; the floor positions of the confirmed
        ones seen in this frame (feed them to FloorObjects as kind "obstacle")."""
        cfg = self.cfg
        self.new_obstacles = []
        self._candidates = [c for c in self._candidates if t_s - c.last_t_s <= cfg.confirm_window_s]
        confirmed = []
        for b in blobs:
            near = [c for c in self._candidates if math.dist(c.xy, b.xy) < cfg.merge_m]
            if near:
                c = min(near, key=lambda c: math.dist(c.xy, b.xy))
                if c.last_t_s == t_s:
                    continue  # two blobs of one object in one frame
                c.xy, c.last_t_s = b.xy, t_s
                c.sightings += 1
            else:
                c = _Candidate(b.xy, t_s, t_s)
                self._candidates.append(c)
            if c.sightings >= cfg.confirm_frames:
                confirmed.append(b.xy)
                if not c.reported:
                    c.reported = True
                    # New unless an earlier candidate was confirmed there (seen again later).
                    if all(math.dist(b.xy, q) >= cfg.merge_m for q in self._reported):
                        self.confirmed_count += 1
                        self.new_obstacles.append(b.xy)
                    self._reported.append(b.xy)
        return confirmed
