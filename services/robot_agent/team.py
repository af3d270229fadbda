"""The team protocol without transport: claims, coverage summaries and the yielding rule.

Every agent runs the same code on the same messages, so the team needs no coordinator:

- **Claims.** Each robot publishes what it goes for (:class:`shared.messages.TeamClaim`): a
  frontier goal and the room it opens (explore: a *room claim*, cost = the path cost to
  enter that room, 0 inside it) or a room to visit (patrol, cost = the path cost to it). A
  room is taken for me when a teammate's claim of it of the same mode beats my cost to it
  (:meth:`TeamState.room_taken`); the explorer then leaves it to that teammate. A goal within
  ``claim_radius_m`` of a teammate's claimed goal (or the same room) is *taken* when the
  teammate's ``(cost_m, robot_id)`` is lower than mine (:func:`beats`): every robot that
  sees both claims decides the same way. A taken goal costs ``claim_penalty_m`` more in my
  planner, so I take the best untaken one and fall back to a taken one only when nothing
  else is left. A claim expires ``claim_expiry_s`` after its sim time and is dropped at once
  when its robot's liveliness token goes away (:meth:`TeamState.on_alive`).
- **Coverage.** Each robot publishes the cells it has observed, pooled to a coarse grid
  (:func:`pool_seen`, :func:`encode_seen`), with the sim time it last stood in each room.
  Teammates' seen cells count as seen in my frontier search (:meth:`TeamState.seen_on`):
  they are not re-explored; my own occupancy grid stays my own.
- **Yielding** (:func:`must_yield`): a static total order (the lower robot id has right of
  way) decides who gives way when two robots are near each other and a door: the robot of
  lower priority backs out of the other's path corridor (:func:`yield_discs`) and waits,
  at most ``yield_timeout_s`` (25 s), then drops that goal and re-plans elsewhere (the same
  teammate is not yielded to again for ``yield_cooldown_s``). Only a teammate whose route
  goes through the door is given way, and one that explores the room it stands in only for
  ``yield_in_room_s`` (:func:`yield_limit_s`): then I keep my goal and go on. The robot of higher priority
  never yields to it, and nobody waits for a robot that has no route, so one of the two
  always makes progress: no livelock, and no wait reaches the timeout's bound.

Pure: messages, arrays and sim times in, decisions out; the service wires it to Zenoh.
"""

from __future__ import annotations

import base64
import binascii
import math
import zlib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from shared.codec import check
from shared.messages import TEAM_PATH_MAX, TeamClaim, TeamCoverage

XY = tuple[float, float]


@dataclass(frozen=True)
class TeamConfig:
    # Off: the agent ignores teammates' claims and coverage (and publishes none).
    enabled: bool = True
    # A claim is republished this often (and at once when the goal changes).
    claim_period_s: float = 1.0
    # A teammate's claim older than this (sim time) is void: 3 x the claim period.
    claim_expiry_s: float = 3.0
    # The coverage summary is published this often.
    coverage_period_s: float = 4.0
    # Cell side of the coverage summary (the grid's 0.05 m cells pooled: any observed).
    coverage_resolution_m: float = 0.2
    # A frontier candidate this near a winning teammate's claimed goal is taken.
    claim_radius_m: float = 1.5
    # A taken candidate costs this much more (metres): chosen only when nothing else is left.
    claim_penalty_m: float = 25.0
    # A teammate's pose older than this says nothing (no keep-out, no yielding).
    pose_max_age_s: float = 2.0
    # Teammate body as a keep-out disc for the planner (centre to centre: two bodies + margin).
    body_keepout_m: float = 0.45
    # Teammate body as a virtual sonar echo: contact radius centre to centre.
    body_contact_m: float = 0.4
    # Yielding: a higher-priority teammate this near, and a door this near both robots' paths.
    conflict_distance_m: float = 2.2
    door_radius_m: float = 1.6
    # ... and the teammate's route goes *through* that door (passes this near it): a teammate
    # that only works near a door (its room's frontier by the door) is not waited for.
    door_pass_m: float = 0.6
    # ... or it is this near me (face to face by the door: one of us must back out).
    block_distance_m: float = 1.0
    # Half width of the higher-priority robot's path corridor the yielding robot leaves.
    corridor_half_width_m: float = 0.55
    # Only the path's first this many metres count (the stretch through the door).
    corridor_length_m: float = 2.5
    # A yield lasts at most this long; then the yielding robot drops its goal and re-plans
    # elsewhere (the bound is 30 s: a robot never waits it out).
    yield_timeout_s: float = 25.0
    # A yield also ends (as if timed out) when the teammate has not moved 0.3 m for this
    # long: it is stuck or waiting itself, so waiting on would only run into the bound.
    yield_stall_s: float = 8.0
    # After a timed-out yield, the same teammate is not yielded to for this long.
    yield_cooldown_s: float = 15.0
    # A teammate whose explore claim is the room it stands in works there and stays near the
    # door: it is given way this long only, and I keep my goal (two robots that start in one
    # room: the second went out of its only door 25 s late and gave that frontier up).
    yield_in_room_s: float = 4.0

    def __post_init__(self) -> None:
        check(self.claim_period_s > 0, "claim_period_s", "must be > 0")
        check(self.claim_expiry_s >= self.claim_period_s, "claim_expiry_s", ">= claim_period_s")
        check(self.coverage_period_s > 0, "coverage_period_s", "must be > 0")
        check(self.coverage_resolution_m > 0, "coverage_resolution_m", "must be > 0")
        check(self.claim_radius_m >= 0, "claim_radius_m", "must be >= 0")
        check(self.yield_timeout_s > 0, "yield_timeout_s", "must be > 0")
        check(self.door_pass_m > 0, "door_pass_m", "must be > 0")
        check(
            0 < self.yield_in_room_s <= self.yield_timeout_s,
            "yield_in_room_s",
            "must be > 0 and <= yield_timeout_s",
        )


def beats(cost_a: float, id_a: str, cost_b: float, id_b: str) -> bool:
    """Claim a wins over claim b: lower cost, then lower robot id (a total order)."""
    return (cost_a, id_a) < (cost_b, id_b)


def mate_stalled(ref: tuple[float, float, float], t_s: float, xy: XY, cfg: TeamConfig):
    """The yield's progress check. ``ref`` = (t, x, y) where the teammate last was 0.3 m
    from: returns (new ref, stalled) -- stalled when it has not moved that far for
    ``yield_stall_s``."""
    if math.dist(ref[1:], xy) > 0.3:
        return (t_s, xy[0], xy[1]), False
    return ref, t_s - ref[0] > cfg.yield_stall_s


def has_priority(id_a: str, id_b: str) -> bool:
    """Right of way in doors: the lower robot id (a static total order)."""
    return id_a < id_b


# --- coverage summaries ----------------------------------------------------------------------
def pool_seen(observed: np.ndarray, factor: int) -> np.ndarray:
    """(H, W) booleans pooled by ``factor`` (a coarse cell is seen if any of its cells is)."""
    h, w = observed.shape
    nh, nw = -(-h // factor), -(-w // factor)
    pad = np.zeros((nh * factor, nw * factor), bool)
    pad[:h, :w] = observed
    return np.asarray(pad.reshape(nh, factor, nw, factor).any(axis=(1, 3)))


def encode_seen(mask: np.ndarray) -> str:
    return base64.b64encode(
        zlib.compress(np.packbits(mask.astype(bool).ravel()).tobytes(), 9)
    ).decode()


def decode_seen(text: str, height: int, width: int) -> np.ndarray:
    """Inverse of :func:`encode_seen`; raises ValueError on a payload that does not fit."""
    try:
        raw = zlib.decompress(base64.b64decode(text, validate=True))
    except (binascii.Error, zlib.error, ValueError) as exc:
        raise ValueError(f"seen_b64: {exc}") from None
    n = height * width
    if len(raw) != (n + 7) // 8:
        raise ValueError(f"seen_b64 holds {len(raw)} bytes, expected {(n + 7) // 8}")
    return np.unpackbits(np.frombuffer(raw, np.uint8))[:n].reshape(height, width).astype(bool)


def coverage_message(
    robot_id: str,
    tick: int,
    t_s: float,
    origin: XY,
    res: float,
    observed: np.ndarray,
    coarse_res: float,
    room_seen: dict[str, float],
) -> TeamCoverage:
    f = max(1, int(round(coarse_res / res)))
    mask = pool_seen(observed, f)
    names = sorted(room_seen)
    return TeamCoverage(
        robot_id,
        tick,
        t_s,
        float(origin[0]),
        float(origin[1]),
        res * f,
        mask.shape[1],
        mask.shape[0],
        encode_seen(mask),
        names,
        [float(room_seen[n]) for n in names],
    )


def resample(
    mask: np.ndarray, origin: XY, res: float, to_origin: XY, to_res: float, to_shape
) -> np.ndarray:
    """``mask`` (cells of ``res`` from ``origin``) sampled at the centres of another grid."""
    h, w = to_shape
    xs = to_origin[0] + (np.arange(w) + 0.5) * to_res
    ys = to_origin[1] + (np.arange(h) + 0.5) * to_res
    ix = np.floor((xs - origin[0]) / res).astype(int)
    iy = np.floor((ys - origin[1]) / res).astype(int)
    okx = (ix >= 0) & (ix < mask.shape[1])
    oky = (iy >= 0) & (iy < mask.shape[0])
    out = np.zeros((h, w), bool)
    sub = mask[np.clip(iy, 0, mask.shape[0] - 1)][:, np.clip(ix, 0, mask.shape[1] - 1)]
    out[np.ix_(oky, okx)] = sub[np.ix_(oky, okx)]
    return out


# --- claims ------------------------------------------------------------------------------------
def make_claim(
    robot_id: str,
    tick: int,
    t_s: float,
    mode: str,
    goal: XY | None,
    room: str,
    cost_m: float,
    path: Sequence[XY],
    path_step_m: float = 0.3,
) -> TeamClaim:
    """A claim with the route's first points, thinned to ~``path_step_m`` apart."""
    pts: list[XY] = []
    for p in path:
        if not pts or math.dist(pts[-1], p) >= path_step_m:
            pts.append((round(float(p[0]), 2), round(float(p[1]), 2)))
        if len(pts) >= TEAM_PATH_MAX:
            break
    if goal is None:
        mode = "idle"
    gx, gy = goal if goal is not None else (0.0, 0.0)
    return TeamClaim(
        robot_id,
        tick,
        t_s,
        mode,  # type: ignore[arg-type]
        round(float(gx), 3),
        round(float(gy), 3),
        room,
        round(max(0.0, float(cost_m)), 3),
        pts,
    )


@dataclass
class _Mate:
    claim: TeamClaim | None = None
    seen: TeamCoverage | None = None
    seen_mask: np.ndarray | None = None
    pose: tuple[float, float, float] | None = None  # (t_s, x, y)
    alive: bool = True


class TeamState:
    """What this robot knows of its teammates: claims, coverage, poses, liveliness."""

    def __init__(self, robot_id: str, cfg: TeamConfig, rooms: Iterable[str] = ()):
        self.robot_id = robot_id
        self.cfg = cfg
        self.mates: dict[str, _Mate] = {}
        self.room_seen: dict[str, float] = {r: -1.0 for r in rooms}  # own and teammates'
        self.released: list[str] = []  # robots whose claims liveliness loss released (events)
        self.version = 0  # bumps whenever a claim arrives or is released (re-plan trigger)
        self._seen_cache: tuple | None = None
        self.received = {"claims": 0, "coverages": 0}  # teammates' messages taken in

    def _mate(self, rid: str) -> _Mate:
        return self.mates.setdefault(rid, _Mate())

    # --- inputs ------------------------------------------------------------------------------
    def on_claim(self, msg: TeamClaim) -> bool:
        """A teammate's claim. True when it differs from the last one (goal or room moved)."""
        if msg.robot_id == self.robot_id:
            return False
        self.received["claims"] += 1
        m = self._mate(msg.robot_id)
        old = m.claim
        if old is not None and msg.t_s < old.t_s:
            return False  # out of order
        m.claim, m.alive = msg, True
        changed = (
            old is None
            or old.mode != msg.mode
            or old.goal_room != msg.goal_room
            or math.dist((old.goal_x_m, old.goal_y_m), (msg.goal_x_m, msg.goal_y_m)) > 0.3
        )
        if changed:
            self.version += 1
        return changed

    def on_coverage(self, msg: TeamCoverage) -> None:
        if msg.robot_id == self.robot_id:
            return
        mask = decode_seen(msg.seen_b64, msg.height, msg.width)
        self.received["coverages"] += 1
        m = self._mate(msg.robot_id)
        m.seen, m.seen_mask = msg, mask
        self._seen_cache = None
        for name, t in zip(msg.room_names, msg.room_seen_s, strict=True):
            if name in self.room_seen:
                self.room_seen[name] = max(self.room_seen[name], t)

    def on_pose(self, rid: str, t_s: float, x: float, y: float) -> None:
        if rid != self.robot_id:
            self._mate(rid).pose = (t_s, x, y)

    def on_alive(self, rid: str, alive: bool) -> None:
        """A liveliness token appeared or went away: a dead robot's claim is void at once
        (its coverage stays: what it saw was seen)."""
        if rid == self.robot_id:
            return
        m = self._mate(rid)
        m.alive = alive
        if not alive:
            if m.claim is not None:
                self.released.append(rid)
                self.version += 1
            m.claim, m.pose = None, None

    def saw_room(self, name: str, t_s: float) -> None:
        if name in self.room_seen:
            self.room_seen[name] = max(self.room_seen[name], t_s)

    # --- queries ----------------------------------------------------------------------------
    def active_claims(self, t_s: float) -> list[TeamClaim]:
        out = []
        for m in self.mates.values():
            c = m.claim
            if c is not None and m.alive and t_s - c.t_s <= self.cfg.claim_expiry_s:
                out.append(c)
        return out

    def goal_taken(self, t_s: float, xy: XY, my_cost_m: float) -> str | None:
        """The teammate whose explore claim near ``xy`` beats mine at ``my_cost_m``, or None."""
        r = self.cfg.claim_radius_m
        for c in self.active_claims(t_s):
            if c.mode != "explore":
                continue
            if math.dist(xy, (c.goal_x_m, c.goal_y_m)) <= r and beats(
                c.cost_m, c.robot_id, my_cost_m, self.robot_id
            ):
                return c.robot_id
        return None

    def room_taken(
        self, t_s: float, room: str, my_cost_m: float, mode: str = "patrol"
    ) -> str | None:
        """The teammate whose ``mode`` claim of ``room`` beats mine, or None.

        Explore claims are room claims: their cost is the path cost to *enter* the room (0
        inside it), so of two robots in one room the lower id keeps it and the other leaves,
        and of two robots heading for an unexplored room the nearer one gets it."""
        if not room:
            return None
        for c in self.active_claims(t_s):
            if (
                c.mode == mode
                and c.goal_room == room
                and beats(c.cost_m, c.robot_id, my_cost_m, self.robot_id)
            ):
                return c.robot_id
        return None

    def rooms_claimed(self, t_s: float, mode: str = "explore") -> dict[str, str]:
        """Room -> the teammate of the best (cost, id) claim on it, among live claims."""
        best: dict[str, TeamClaim] = {}
        for c in self.active_claims(t_s):
            if c.mode != mode or not c.goal_room:
                continue
            b = best.get(c.goal_room)
            if b is None or beats(c.cost_m, c.robot_id, b.cost_m, b.robot_id):
                best[c.goal_room] = c
        return {r: c.robot_id for r, c in best.items()}

    def my_claim_loses(self, t_s: float, mine: TeamClaim | None) -> str | None:
        """The teammate whose claim beats my current one on the same goal, or None."""
        if mine is None or mine.mode == "idle":
            return None
        if mine.mode == "explore":
            return self.room_taken(t_s, mine.goal_room, mine.cost_m, "explore") or self.goal_taken(
                t_s, (mine.goal_x_m, mine.goal_y_m), mine.cost_m
            )
        return self.room_taken(t_s, mine.goal_room, mine.cost_m)

    def seen_on(self, origin: XY, res: float, shape) -> np.ndarray | None:
        """Union of the teammates' seen cells, sampled on a grid (None: nothing known)."""
        key = (origin, res, tuple(shape))
        if self._seen_cache is not None and self._seen_cache[0] == key:
            return self._seen_cache[1]
        out = None
        for m in self.mates.values():
            if m.seen is None or m.seen_mask is None:
                continue
            s = m.seen
            part = resample(
                m.seen_mask, (s.origin_x_m, s.origin_y_m), s.resolution_m, origin, res, shape
            )
            out = part if out is None else (out | part)
        self._seen_cache = (key, out)
        return out

    def mate_poses(self, t_s: float) -> list[tuple[str, float, float]]:
        """Teammates with a fresh pose: (id, x, y)."""
        out = []
        for rid, m in sorted(self.mates.items()):
            if m.pose is not None and m.alive and t_s - m.pose[0] <= self.cfg.pose_max_age_s:
                out.append((rid, m.pose[1], m.pose[2]))
        return out

    def mate_claim(self, rid: str, t_s: float) -> TeamClaim | None:
        """The teammate's live claim (None: none, expired, or its robot gone)."""
        m = self.mates.get(rid)
        if m is None or m.claim is None or not m.alive:
            return None
        return m.claim if t_s - m.claim.t_s <= self.cfg.claim_expiry_s else None

    def mate_path(self, rid: str, t_s: float) -> list[XY]:
        m = self.mates.get(rid)
        if m is None or m.claim is None or t_s - m.claim.t_s > self.cfg.claim_expiry_s:
            return []
        return [tuple(p) for p in m.claim.path]  # type: ignore[misc]


# --- yielding ----------------------------------------------------------------------------------
def _point_segment(p: XY, a: XY, b: XY) -> float:
    ax, ay = a
    dx, dy = b[0] - ax, b[1] - ay
    n = dx * dx + dy * dy
    t = 0.0 if n == 0 else max(0.0, min(1.0, ((p[0] - ax) * dx + (p[1] - ay) * dy) / n))
    return math.hypot(p[0] - ax - t * dx, p[1] - ay - t * dy)


def route(xy: XY, path: Sequence[XY], length_m: float) -> list[XY]:
    """The robot's position then its path's points, cut after ``length_m``."""
    pts = [xy]
    acc = 0.0
    for p in path:
        acc += math.dist(pts[-1], p)
        pts.append((float(p[0]), float(p[1])))
        if acc >= length_m:
            break
    return pts


def distance_to_route(p: XY, pts: Sequence[XY]) -> float:
    if len(pts) == 1:
        return math.dist(p, pts[0])
    return min(_point_segment(p, a, b) for a, b in zip(pts, pts[1:], strict=False))


def must_yield(
    my_id: str,
    my_xy: XY,
    my_path: Sequence[XY],
    mate_id: str,
    mate_xy: XY,
    mate_path: Sequence[XY],
    doors: Sequence[XY],
    cfg: TeamConfig,
) -> XY | None:
    """The door at which I must give way to ``mate_id``, or None.

    I yield only to a teammate of higher priority (:func:`has_priority`) that is within
    ``conflict_distance_m``, when a door lies within ``door_radius_m`` of my route and
    ``door_pass_m`` of its route (it goes through the door; or, within ``block_distance_m``
    of me, ``door_radius_m``: face to face by the door, one must back out) and our routes
    come within a
    corridor's width of each other (so also when I follow it through the door). Never both
    of two robots: the order is total. A teammate with no route (idle, or backing out
    itself) is not waited for: it would not clear the door."""
    if not has_priority(mate_id, my_id):
        return None
    if not mate_path:
        return None  # it stands (idle, giving way itself): waiting for it would never end
    if math.dist(my_xy, mate_xy) > cfg.conflict_distance_m:
        return None
    mine = route(my_xy, my_path, cfg.corridor_length_m)
    theirs = route(mate_xy, mate_path, cfg.corridor_length_m)
    near = 2 * cfg.corridor_half_width_m
    crossing = any(distance_to_route(p, theirs) < near for p in mine) or any(
        distance_to_route(p, mine) < near for p in theirs
    )
    if not crossing:
        return None
    close = math.dist(my_xy, mate_xy) <= cfg.block_distance_m
    for d in doors:
        near_theirs = distance_to_route(d, theirs)
        if distance_to_route(d, mine) <= cfg.door_radius_m and (
            near_theirs <= cfg.door_pass_m or (close and near_theirs <= cfg.door_radius_m)
        ):
            return d
    return None


def yield_limit_s(cfg: TeamConfig, mate_claim: TeamClaim | None, mate_room: str | None) -> float:
    """How long I give way to a teammate: ``yield_in_room_s`` when its explore claim is the
    room it stands in (it explores that room, it is not passing the door), else
    ``yield_timeout_s``. Either bound ends every yield, so waits cannot chain into a livelock
    (and the higher-priority robot never waits for me at all)."""
    if (
        mate_claim is not None
        and mate_claim.mode == "explore"
        and mate_room
        and mate_claim.goal_room == mate_room
    ):
        return cfg.yield_in_room_s
    return cfg.yield_timeout_s


def yield_discs(
    mate_xy: XY, mate_path: Sequence[XY], cfg: TeamConfig
) -> list[tuple[float, float, float]]:
    """The higher-priority robot's disc and path corridor as keep-out discs for the yielding
    robot's planner (points ~ half a corridor apart along the route)."""
    pts = route(mate_xy, mate_path, cfg.corridor_length_m)
    r = cfg.corridor_half_width_m
    out = [(pts[0][0], pts[0][1], max(r, cfg.body_keepout_m))]
    for a, b in zip(pts, pts[1:], strict=False):
        n = max(1, int(math.ceil(math.dist(a, b) / (0.5 * r))))
        for k in range(1, n + 1):
            out.append((a[0] + (b[0] - a[0]) * k / n, a[1] + (b[1] - a[1]) * k / n, r))
    return out
