"""Feature mapping (the reference paper's Algorithm 1): grayscale -> FAST keypoints -> ORB
descriptors -> world coordinates -> a map of merged feature points.

Where a keypoint is in the world: a single camera gives a ray, not a point. We assume the
keypoint lies on the floor (z = 0) and intersect its ray with the floor using the camera
geometry of shared.robot_model, in the *robot* frame (pose (0, 0, 0)). That gives the
paper's relative position (dx, dy) from kinematics alone, i.e. a range/bearing measurement
the estimator may use without circularity; the world position is then exactly Algorithm 1:
x = x_k + dx cos(theta) - dy sin(theta), y = y_k + dx sin(theta) + dy cos(theta).
The assumption holds for floor texture, rug and tile corners and the bases of walls and
furniture; corners higher up project too far. Those are rejected by the range limit and by
the merge step: a point on a wall 0.5 m high projects to different floor points from
different distances, so it never gathers ``confirm_sightings`` consistent sightings.

Merging: an observation joins the map point within ``merge_radius_m`` whose descriptor is
nearest (within ``merge_hamming`` bits); it updates a running mean of the position and
keeps the first descriptor. A point is announced ("New feature detected at (x, y)") when
it is confirmed.

Repetitive texture: a wooden floor's rings repeat every ~8 cm, closer than the position
gate, and their corners look alike. Taking the nearest descriptor there picks the ring
next to the right one about as often as the right one, and every sighting of a frame is off
by the same period, so the estimator's joint gate accepts the shift (a robot walking along
the rings was held back 3.4 m in 30 s). So when a second descriptor-compatible map point
lies inside the gate and its descriptor is not ``repeat_margin_bits`` worse than the best,
the sighting is refused: it neither updates a point nor makes a new one (``refused``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from shared.codec import check
from shared.robot_model import Intrinsics, camera_in_base


@dataclass(frozen=True)
class FeatureConfig:
    fast_threshold: int = 20  # FAST intensity threshold (8-bit); 20 finds 50-200 on sim textures
    max_keypoints: int = 150  # strongest kept per frame: bounds ORB and map cost
    max_range_m: float = 3.0  # floor points farther than this are too sensitive to head pitch
    min_range_m: float = 0.2  # nearer than the feet is the robot itself
    merge_radius_m: float = 0.04  # position gate for "same point": its upper bound (half the
    # ~8 cm ring period of a wooden floor; 0.12 before, see the module docstring)
    # The gate grows with range like the projection error (a small camera pitch error moves a
    # floor point by ~ r^2 / h): gate_base_m + gate_per_m2 * r^2, at most merge_radius_m. Near
    # points get a gate tighter than a wooden floor's ring period; 0 per m2: a fixed gate.
    gate_base_m: float = 0.03
    gate_per_m2: float = 0.01
    merge_hamming: int = 48  # descriptor gate, bits out of 256 (ORB; same point from new views)
    confirm_sightings: int = 2  # sightings before a point is announced and used as landmark
    max_points: int = 3000  # map size cap; the least seen unconfirmed points go first
    # A sighting whose second-best compatible point in the gate is fewer than this many bits
    # worse than the best is ambiguous (repetitive texture) and refused; 0 turns it off.
    repeat_margin_bits: int = 12

    def __post_init__(self) -> None:
        check(self.fast_threshold >= 1, "fast_threshold", "must be >= 1")
        check(self.max_keypoints >= 1, "max_keypoints", "must be >= 1")
        check(0 <= self.min_range_m < self.max_range_m, "max_range_m", "must exceed min_range_m")
        check(0 <= self.merge_hamming <= 256, "merge_hamming", "must be within 0..256")
        check(self.gate_base_m > 0, "gate_base_m", "must be > 0")
        check(self.gate_per_m2 >= 0, "gate_per_m2", "must be >= 0")
        check(0 <= self.repeat_margin_bits <= 256, "repeat_margin_bits", "must be within 0..256")


REFUSED = -2  # _match's mark of an ambiguous sighting (repetitive texture)
_POPCOUNT = np.array([bin(i).count("1") for i in range(256)], np.uint8)  # bits set per byte


class FeatureExtractor:
    def __init__(self, cfg: FeatureConfig | None = None):
        self.cfg = cfg or FeatureConfig()
        self._fast = cv2.FastFeatureDetector.create(self.cfg.fast_threshold, True)
        self._orb = cv2.ORB.create(nfeatures=self.cfg.max_keypoints, edgeThreshold=15, patchSize=15)

    def extract(self, rgb_or_gray: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(uv (N, 2) float32, descriptors (N, 32) uint8) of the strongest FAST corners."""
        gray = (
            rgb_or_gray if rgb_or_gray.ndim == 2 else cv2.cvtColor(rgb_or_gray, cv2.COLOR_RGB2GRAY)
        )
        kps = self._fast.detect(gray, None)
        kps = sorted(kps, key=lambda k: -k.response)[: self.cfg.max_keypoints]
        kps, desc = self._orb.compute(gray, kps)
        if desc is None or not kps:
            return np.zeros((0, 2), np.float32), np.zeros((0, 32), np.uint8)
        return np.array([k.pt for k in kps], np.float32), desc


def pixels_to_robot_floor(
    uv: np.ndarray, head_yaw: float, head_pitch: float, intr: Intrinsics
) -> tuple[np.ndarray, np.ndarray]:
    """Robot-frame floor points (N, 2) of pixels (N, 2) and a mask of those below the horizon.
    Vectorised form of shared.robot_model.pixel_to_floor at pose (0, 0, 0)."""
    r_bc, t_bc = camera_in_base(head_yaw, head_pitch)
    uv = np.asarray(uv, float).reshape(-1, 2)
    d_c = np.stack(
        [(uv[:, 0] - intr.cx) / intr.fx, (uv[:, 1] - intr.cy) / intr.fy, np.ones(len(uv))], axis=1
    )
    d_b = d_c @ r_bc.T
    ok = d_b[:, 2] < -1e-6
    s = np.where(ok, -t_bc[2] / np.where(ok, d_b[:, 2], -1.0), 0.0)
    return t_bc[None, :2] + s[:, None] * d_b[:, :2], ok


@dataclass
class MapPoint:
    id: int
    xy: np.ndarray
    descriptor: np.ndarray
    sightings: int = 1
    last_t_s: float = 0.0


@dataclass(frozen=True)
class FeatureObservation:
    """One keypoint of this frame matched to (or creating) a map point."""

    point_id: int
    range_m: float  # robot frame, from the camera geometry only
    bearing_rad: float
    descriptor: np.ndarray = field(repr=False)
    confirmed: bool = False


class FeatureMap:
    def __init__(self, cfg: FeatureConfig | None = None):
        self.cfg = cfg or FeatureConfig()
        self.points: dict[int, MapPoint] = {}
        self._next = 1
        self.console: list[str] = []  # "New feature detected at (x, y)" lines of the last update
        # The points' ids, positions and descriptors as arrays in ``points`` order (rows
        # mirror the MapPoints): matching reads them without a Python loop over the map.
        self._n = 0
        self._ids = np.zeros(256, np.int64)
        self._pos = np.zeros((256, 2))
        self._desc = np.zeros((256, 32), np.uint8)
        self._sight = np.zeros(256, np.int64)  # sightings and last_t_s: what pruning sorts by
        self._last = np.zeros(256)
        self._row: dict[int, int] = {}
        self.refused = 0  # sightings refused as ambiguous (repetitive texture), in total

    def _append(self, p: MapPoint) -> None:
        if self._n == len(self._ids):
            cap = 2 * self._n
            self._ids = np.resize(self._ids, cap)
            self._pos = np.resize(self._pos, (cap, 2))
            self._desc = np.resize(self._desc, (cap, 32))
            self._sight = np.resize(self._sight, cap)
            self._last = np.resize(self._last, cap)
        i = self._n
        self._ids[i], self._pos[i], self._desc[i] = p.id, p.xy, p.descriptor
        self._sight[i], self._last[i] = p.sightings, p.last_t_s
        self._row[p.id] = i
        self._n += 1

    def update(
        self,
        t_s: float,
        uv: np.ndarray,
        desc: np.ndarray,
        pose_xyt,
        head_yaw: float,
        head_pitch: float,
        intr: Intrinsics,
    ) -> list[FeatureObservation]:
        cfg = self.cfg
        self.console = []
        rel, ok = pixels_to_robot_floor(uv, head_yaw, head_pitch, intr)
        rng = np.hypot(rel[:, 0], rel[:, 1])
        ok &= (rng >= cfg.min_range_m) & (rng <= cfg.max_range_m)
        x, y, th = (float(v) for v in pose_xyt)
        c, s = math.cos(th), math.sin(th)
        world = np.stack([x + rel[:, 0] * c - rel[:, 1] * s, y + rel[:, 0] * s + rel[:, 1] * c], 1)
        sel = np.nonzero(ok)[0]
        gate = np.minimum(cfg.gate_base_m + cfg.gate_per_m2 * rng[sel] ** 2, cfg.merge_radius_m)
        match = self._match(world[sel], desc[sel], (x, y), gate)
        out: list[FeatureObservation] = []
        rel_l, rng_l = rel.tolist(), rng.tolist()  # Python floats: no numpy scalars per point
        sel_l, match_l = sel.tolist(), match.tolist()
        # Running means of the matched points in one array operation (each map point is
        # matched at most once per frame, so the updates are independent).
        hit = [j for j, pid in enumerate(match_l) if pid >= 0]
        if hit:
            rows = np.array([self._row[match_l[j]] for j in hit])
            n = np.array([self.points[match_l[j]].sightings + 1 for j in hit], np.float64)
            old = self._pos[rows]
            self._pos[rows] = old + (world[sel[hit]] - old) / n[:, None]
            self._sight[rows] += 1
            self._last[rows] = t_s
        for k, pid in zip(sel_l, match_l, strict=True):
            if pid == REFUSED:
                self.refused += 1
                continue
            if pid < 0:
                pid = self._next
                self._next += 1
                p = self.points[pid] = MapPoint(pid, world[k].copy(), desc[k].copy(), 1, t_s)
                self._append(p)
            else:
                p = self.points[pid]
                p.sightings += 1
                p.xy[:] = self._pos[self._row[pid]]
                p.last_t_s = t_s
                if p.sightings == cfg.confirm_sightings:
                    self.console.append(f"New feature detected at ({p.xy[0]:.2f}, {p.xy[1]:.2f})")
            out.append(
                FeatureObservation(
                    pid,
                    rng_l[k],
                    math.atan2(rel_l[k][1], rel_l[k][0]),
                    desc[k],
                    p.sightings >= cfg.confirm_sightings,
                )
            )
        self._prune()
        return out

    def _match(
        self, world: np.ndarray, desc: np.ndarray, robot_xy, gate: np.ndarray | None = None
    ) -> np.ndarray:
        """Map point id per observation (-1: new, REFUSED: ambiguous), vectorised: position
        gate, then the smallest Hamming distance under the descriptor gate, each map point used
        at most once; an observation with two compatible points in its gate whose distances
        differ by less than ``repeat_margin_bits`` is refused.

        Candidate pairs come from the points sorted by x (a window of 2 merge radii per
        observation) instead of the full observation x point distance matrix; they are then
        put back in (observation, map order) order, so ties break exactly as over the matrix."""
        cfg = self.cfg
        out = np.full(len(world), -1, np.int64)
        if not self._n or not len(world):
            return out
        n = self._n
        ids, pos = self._ids[:n], self._pos[:n]
        near_robot = np.nonzero(
            np.hypot(*(pos - np.asarray(robot_xy)).T) <= cfg.max_range_m + cfg.merge_radius_m
        )[0]
        if not len(near_robot):
            return out
        r = cfg.merge_radius_m
        order = near_robot[np.argsort(pos[near_robot, 0], kind="stable")]
        xs = pos[order, 0]
        slack = 1e-9 + 1e-6 * r  # the window only has to contain every pair within r
        lo = np.searchsorted(xs, world[:, 0] - r - slack, "left")
        hi = np.searchsorted(xs, world[:, 0] + r + slack, "right")
        cnt = hi - lo
        total = int(cnt.sum())
        if not total:
            return out
        oi = np.repeat(np.arange(len(world)), cnt)
        start = np.repeat(lo - np.concatenate([[0], np.cumsum(cnt)[:-1]]), cnt)
        mi = order[np.arange(total) + start]  # rows of the map arrays
        d2 = ((world[oi] - pos[mi]) ** 2).sum(-1)
        hit = d2 <= (r**2 if gate is None else gate[oi] ** 2)
        oi, mi = oi[hit], mi[hit]
        if not len(oi):
            return out
        srt = np.lexsort((mi, oi))
        oi, mi = oi[srt], mi[srt]
        ham = _POPCOUNT[self._desc[mi] ^ desc[oi]].sum(1)
        keep = ham <= cfg.merge_hamming
        oi, mi, ham = oi[keep], mi[keep], ham[keep]
        if cfg.repeat_margin_bits > 0 and len(oi) > 1:
            # Per observation, its best and second-best distance (sorted by obs, then ham).
            g = np.lexsort((ham, oi))
            go, gh = oi[g], ham[g]
            second = go[1:] == go[:-1]
            first = np.r_[True, go[1:] != go[:-1]][:-1]  # row j starts its group
            amb = go[1:][second & first & (gh[1:] - gh[:-1] < cfg.repeat_margin_bits)]
            if len(amb):
                out[amb] = REFUSED
                drop = np.isin(oi, amb)
                oi, mi, ham = oi[~drop], mi[~drop], ham[~drop]
        best = np.argsort(ham, kind="stable")
        taken = [False] * len(world)
        used: set[int] = set()
        for o, m, pid in zip(
            oi[best].tolist(), mi[best].tolist(), ids[mi[best]].tolist(), strict=True
        ):
            if not taken[o] and m not in used:
                out[o] = pid
                taken[o] = True
                used.add(m)
        return out

    def _prune(self) -> None:
        """Drop the least seen points (the oldest first among equals) beyond ``max_points``.

        Once the map is full this runs on every frame, so it works on the row arrays: a stable
        lexsort by (sightings, last_t_s) in row order, which is the points' dict order, picks
        exactly what a stable sort of the MapPoints would, and the arrays are compacted in
        place of re-appending every point."""
        n = self._n
        extra = n - self.cfg.max_points
        if extra <= 0:
            return
        weak = np.lexsort((self._last[:n], self._sight[:n]))[:extra]
        for pid in self._ids[weak].tolist():
            del self.points[pid]
        keep = np.ones(n, bool)
        keep[weak] = False
        for name in ("_ids", "_pos", "_desc", "_sight", "_last"):
            arr = getattr(self, name)
            kept = arr[:n][keep]
            arr[: len(kept)] = kept
        self._n = n - extra
        self._row = {pid: i for i, pid in enumerate(self._ids[: self._n].tolist())}

    def confirmed(self) -> list[MapPoint]:
        return [p for p in self.points.values() if p.sightings >= self.cfg.confirm_sightings]
