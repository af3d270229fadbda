"""Sonar readings predicted from the home's plan: the expected minimum range in a chest sonar
cone from a pose, with its Jacobian, for an EKF update against mapped walls and furniture.

The plan (shared/scenario.py Plan: walls with their thickness, furniture at its expected
pose) becomes a list of wall and furniture faces, each a segment with its outward normal.
A cone (NAO geometry: +/-25 deg, 60 deg wide, from the chest 5 cm ahead of the base) reports
the nearest echo inside it. For a continuous cone that nearest point is, per face, the point
of the face (clipped to the cone's two edge rays) closest to the sonar: the foot of the
perpendicular when it lies inside ("perp"), else where a cone edge crosses the face ("edge"),
else a face end ("vertex"). The minimum over the faces needs no occlusion test: a hidden
point is always farther than the face that hides it, which is in the cone too.

Why these cases matter for an EKF: "perp" and "edge" ranges are smooth in the pose and a
sensor sampling its cone with a fan of rays reproduces them to < 0.1 % (an edge ray is in
every fan); at a "vertex" (a convex corner, a wall's end at a door) the range depends on
which rays happen to graze the corner, and when two different surfaces are nearly equally
near, a small pose change switches the minimum between them (a kink the linearisation does
not know). :meth:`SonarMap.predict` reports the case and the second-nearest surface so the
caller can skip such readings. Pure numpy; no zenoh.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shared.codec import check
from shared.robot_model import NAO, NaoGeometry

PERP, EDGE, VERTEX, NONE = "perp", "edge", "vertex", "none"


@dataclass(frozen=True)
class SonarUpdateConfig:
    """How sonar readings enter the agent's EKF (fitted on sim traces: see the report)."""

    # Use the sonar at all (an update against the plan's walls/furniture).
    enabled: bool = True
    # Furniture faces too (they may be misaligned: the plan is then wrong there); walls
    # are always used.
    use_furniture: bool = True
    # Range noise std: constant part and the part proportional to the range.
    range_std_m: float = 0.01
    range_std_frac: float = 0.01
    # Readings whose nearest surface is a corner/face end are not used (see module doc).
    allow_vertex: bool = False
    # A second, different surface within this range margin of the nearest (m) plus
    # ``ambiguity_sigmas`` predicted-range stds: the minimum may switch, reading skipped.
    ambiguity_m: float = 0.05
    ambiguity_sigmas: float = 3.0
    # Chi-square gate (1 dof) of a reading's innovation: an unplanned object (another robot,
    # a fire, moved furniture) echoes nearer (or farther) than the plan predicts.
    gate_chi2: float = 6.63
    # A piece of furniture whose readings keep failing the gate is not where the plan says
    # (misaligned): after this many refused readings, if they are more than this share of
    # its readings, it is doubted for good: no reading is used that it may have echoed, i.e.
    # with its planned faces in the cone less than ``doubt_margin_m`` beyond the prediction.
    distrust_rejects: int = 10
    # Wall readings refused for echoing from beyond the wall, this many with none used in
    # between: the pose, not the walls, is taken to be wrong (a push, a slip) and its
    # covariance grows by these stds so that the walls can pull it back; 0 disables. (An
    # unplanned object only shortens readings: it cannot trigger this.)
    lost_after_rejects: int = 40
    lost_inflate_m: float = 0.15
    lost_inflate_rad: float = 0.05
    distrust_fraction: float = 0.2
    doubt_margin_m: float = 0.5
    # Readings this close to the sonar's limits are clipped or missing: not used.
    min_margin_m: float = 0.02
    max_margin_m: float = 0.1
    # A wide prior (a robot put down by hand): a reading whose predicted range is more
    # uncertain than this std (m, from the pose covariance) is not fused alone, where the
    # gate would let an unplanned echo through, but pooled until a pose correction that
    # ``consensus_min_inliers`` readings and ``consensus_min_fraction`` of the pool agree on
    # (within ``consensus_tol_m`` plus 3 noise stds) is found (sonar_consensus.py). None is
    # taken when a hypothesis ``consensus_distinct_m`` away does nearly as well (a symmetric
    # room). Pooled readings expire after ``consensus_window_s`` (long enough for a half turn
    # in place, so that opposite walls are in it); the pool keeps the latest
    # ``consensus_max_readings``. 0 for consensus_std_m: every reading is fused alone.
    consensus_std_m: float = 0.10
    consensus_min_inliers: int = 6
    consensus_min_fraction: float = 0.6
    consensus_tol_m: float = 0.05
    consensus_distinct_m: float = 0.15
    consensus_window_s: float = 6.0
    consensus_max_readings: int = 60
    # A hypothesis counts only when it is credible under the prior (chi-square 3 dof below
    # ``consensus_prior_chi2``, 99 %), when its agreeing readings look in more than one
    # direction (``consensus_min_spread``: smallest eigenvalue of their unit gradients'
    # mean outer product, 0.1 is about 18 degrees apart; off by default: a robot facing one
    # wall is then corrected along that wall's normal only, the prior keeping the rest, and
    # 0.1 left a hand-placed robot uncorrected, and worse, on the traces it was tried on:
    # the default home's and seed 3's, then seed 11's) and, when it moves the pose more
    # than ``consensus_two_sided_m``, when it is seen from both sides (readings it shortens
    # and readings it lengthens: an unplanned object only shortens them).
    consensus_prior_chi2: float = 11.34
    consensus_min_spread: float = 0.0
    consensus_two_sided_m: float = 0.1

    def __post_init__(self) -> None:
        for name in (
            "range_std_m",
            "range_std_frac",
            "ambiguity_m",
            "ambiguity_sigmas",
            "gate_chi2",
            "min_margin_m",
            "max_margin_m",
            "distrust_fraction",
            "doubt_margin_m",
            "lost_inflate_m",
            "lost_inflate_rad",
            "consensus_std_m",
            "consensus_tol_m",
            "consensus_distinct_m",
            "consensus_window_s",
            "consensus_prior_chi2",
            "consensus_min_spread",
            "consensus_two_sided_m",
        ):
            check(
                math.isfinite(getattr(self, name)) and getattr(self, name) >= 0,
                name,
                "must be a finite number >= 0",
            )
        check(self.range_std_m > 0 and self.gate_chi2 > 0, "range_std_m", "must be > 0")
        check(self.consensus_min_inliers >= 2, "consensus_min_inliers", "must be >= 2")
        check(
            0.0 < self.consensus_min_fraction <= 1.0,
            "consensus_min_fraction",
            "must be in (0, 1]",
        )
        check(
            self.consensus_max_readings >= self.consensus_min_inliers,
            "consensus_max_readings",
            "must be >= consensus_min_inliers",
        )

    def std_m(self, r_m: float) -> float:
        return self.range_std_m + self.range_std_frac * r_m


@dataclass(frozen=True)
class SonarPrediction:
    """The expected reading of one cone from one pose."""

    range_m: float  # nearest planned surface in the cone (inf: none)
    H: np.ndarray  # d range / d (x, y, theta), shape (3,)
    kind: str  # PERP, EDGE, VERTEX or NONE
    face: int  # index of the nearest face (-1: none)
    second_m: float  # nearest point of any other surface (not on the same line)
    doubtful_m: float = math.inf  # nearest point of an object marked doubtful


def rectangle_faces(center, half_x: float, half_y: float, yaw_rad: float):
    """The four faces of a rectangle as (a, b, outward normal) rows."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    ex, ey = np.array([c, s]), np.array([-s, c])
    o = np.asarray(center, float)
    out = []
    for n, h_n, t, h_t in (
        (ex, half_x, ey, half_y),
        (ey, half_y, -ex, half_x),
        (-ex, half_x, -ey, half_y),
        (-ey, half_y, ex, half_x),
    ):
        mid = o + h_n * n
        out.append((mid - h_t * t, mid + h_t * t, n))
    return out


class SonarMap:
    """Planned faces and the two cones' geometry; :meth:`predict` is vectorised over faces."""

    def __init__(self, faces, kinds, geom: NaoGeometry = NAO, groups=None):
        """``faces``: (a, b, outward normal) rows; ``kinds``: "wall" or "furniture" each;
        ``groups``: the object each face belongs to (default: one per four faces)."""
        f = np.asarray([[*a, *b, *n] for a, b, n in faces], float).reshape(-1, 6)
        self.A, self.B, self.N = f[:, 0:2], f[:, 2:4], f[:, 4:6]
        self.N = self.N / np.linalg.norm(self.N, axis=1, keepdims=True)
        self.D = self.B - self.A
        self.L2 = np.maximum(np.sum(self.D * self.D, axis=1), 1e-12)
        self.kinds = np.asarray(kinds)
        self.is_wall = self.kinds == "wall"
        names = list(groups) if groups is not None else [f"object/{i // 4}" for i in range(len(f))]
        self.group_names = sorted(set(names), key=names.index)
        self.group = np.array([self.group_names.index(g) for g in names], int)
        # Faces on one line (same normal and offset) are one surface for the ambiguity test.
        off = np.sum(self.N * self.A, axis=1)
        key = np.round(np.column_stack([self.N, off]) / 1e-3).astype(np.int64)
        _, self.surface = np.unique(key, axis=0, return_inverse=True)
        self.surface = self.surface.ravel()
        self.geom = geom
        half = math.radians(geom.sonar_cone_deg) / 2
        yaw = math.radians(geom.sonar_yaw_deg)
        # Cone edges (robot frame) of the left (+yaw) and right (-yaw) sonar.
        self.edges = {"left": (yaw - half, yaw + half), "right": (-yaw - half, -yaw + half)}

    @classmethod
    def from_plan(cls, plan, geom: NaoGeometry = NAO) -> SonarMap:
        """Walls as rectangles (their thickness, capped at both ends as built) and furniture
        taller than the sonar at its planned pose."""
        faces: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # (a, b, outward normal)
        kinds: list[str] = []
        groups: list[str] = []
        for w in plan.walls:
            (ax, ay), (bx, by) = w.start_m, w.end_m
            if w.height_m < geom.sonar_height_m:
                continue
            length = math.hypot(bx - ax, by - ay)
            rect = rectangle_faces(
                ((ax + bx) / 2, (ay + by) / 2),
                length / 2 + w.thickness_m / 2,
                w.thickness_m / 2,
                math.atan2(by - ay, bx - ax),
            )
            faces += rect
            kinds += ["wall"] * 4
            groups += [f"wall/{len(groups) // 4}"] * 4
        for f in plan.furniture:
            if f.size_m[2] < geom.sonar_height_m:
                continue
            faces += rectangle_faces(
                f.center_m, f.size_m[0] / 2, f.size_m[1] / 2, math.radians(f.yaw_deg)
            )
            kinds += ["furniture"] * 4
            groups += [f"furniture/{f.name}"] * 4
        return cls(faces, kinds, geom, groups)

    def origin(self, pose) -> np.ndarray:
        x, y, th = (float(v) for v in pose[:3])
        f = self.geom.sonar_forward_m
        return np.array([x + f * math.cos(th), y + f * math.sin(th)])

    def face_ranges(self, pose, sides=("left", "right"), mask: np.ndarray | None = None):
        """Per cone (rows, in ``sides`` order) and face (columns): the nearest distance in the
        cone (inf if none), the parameter s of that point on the face and its case code
        (0 perp, 1 edge a0, 2 edge a1, 3 vertex)."""
        th = float(pose[2])
        o = self.origin(pose)
        a = np.array([[th + e for e in self.edges[side]] for side in sides])  # (k, 2)
        AO = self.A - o
        k, m = len(sides), len(self.A)
        lo, hi = np.zeros((k, m)), np.ones((k, m))
        code_lo = np.full((k, m), 3)
        code_hi = np.full((k, m), 3)
        # Inside the cone: cross(u0, p - o) >= 0 and cross(u1, p - o) <= 0 (width < 180 deg);
        # each is linear in s along the face: c + s * g.
        for col, sign, edge_code in ((0, 1.0, 1), (1, -1.0, 2)):
            ux, uy = np.cos(a[:, col])[:, None], np.sin(a[:, col])[:, None]
            c = sign * (ux * AO[:, 1] - uy * AO[:, 0])
            g = sign * (ux * self.D[:, 1] - uy * self.D[:, 0])
            with np.errstate(divide="ignore", invalid="ignore"):
                s0 = -c / g
            new_lo = (g > 0) & (s0 > lo)  # c + s g >= 0  <=>  s >= s0
            lo = np.where(new_lo, s0, lo)
            code_lo = np.where(new_lo, edge_code, code_lo)
            new_hi = (g < 0) & (s0 < hi)  # s <= s0
            hi = np.where(new_hi, s0, hi)
            code_hi = np.where(new_hi, edge_code, code_hi)
            lo = np.where((g == 0) & (c < 0), np.inf, lo)  # parallel and outside
        facing = np.sum(self.N * (o - self.A), axis=1) > 0.0  # back faces are never nearest
        ok = facing & (lo <= hi)
        if mask is not None:
            ok &= mask
        sp = -np.sum(AO * self.D, axis=1) / self.L2
        s = np.clip(sp, lo, hi)
        code = np.where(sp <= lo, code_lo, np.where(sp >= hi, code_hi, 0))
        px = self.A[:, 0] + s * self.D[:, 0] - o[0]
        py = self.A[:, 1] + s * self.D[:, 1] - o[1]
        d = np.where(ok, np.hypot(px, py), np.inf)
        return d, s, code

    def predict(
        self, pose, side: str, use_furniture: bool = True, doubtful: np.ndarray | None = None
    ) -> SonarPrediction:
        """Expected reading of the ``side`` ("left"/"right") cone and its pose Jacobian.
        ``doubtful``: a boolean per object (group) that may not be where the plan says; its
        faces still hide what is behind them, and the nearest distance to any of them in the
        cone is reported (``doubtful_m``)."""
        return self.predict_cones(pose, (side,), use_furniture, doubtful)[0]

    def predict_cones(
        self,
        pose,
        sides=("left", "right"),
        use_furniture: bool = True,
        doubtful: np.ndarray | None = None,
    ) -> list[SonarPrediction]:
        """:meth:`predict` of several cones from one pose in one vectorised pass."""
        mask = None if use_furniture else self.is_wall
        dd, ss, cc = self.face_ranges(pose, sides, mask)
        dm = doubtful[self.group] if doubtful is not None and doubtful.any() else None
        out = []
        for side, d, s, code in zip(sides, dd, ss, cc, strict=True):
            j = int(np.argmin(d)) if len(d) else -1
            if j < 0 or not math.isfinite(d[j]):
                out.append(SonarPrediction(math.inf, np.zeros(3), NONE, -1, math.inf))
                continue
            other = self.surface != self.surface[j]
            second = float(d[other].min()) if other.any() else math.inf
            doubt = float(d[dm].min()) if dm is not None else math.inf
            r = float(d[j])
            kind = (PERP, EDGE, EDGE, VERTEX)[int(code[j])]
            H = self._jacobian(pose, side, j, int(code[j]), r, float(s[j]))
            out.append(SonarPrediction(r, H, kind, j, second, doubt))
        return out

    def _jacobian(self, pose, side: str, j: int, code: int, r: float, s: float) -> np.ndarray:
        th = float(pose[2])
        f = self.geom.sonar_forward_m
        do = np.array([-f * math.sin(th), f * math.cos(th)])  # d origin / d theta
        n = self.N[j]
        if code == 0:
            # Perpendicular distance to the face's line (the nearest ray turns with it).
            return np.array([n[0], n[1], float(n @ do)])
        if code in (1, 2):
            # Along the cone's edge ray u (fixed in the robot frame): r = (c - n.o) / (n.u).
            a = th + self.edges[side][code - 1]
            u = np.array([math.cos(a), math.sin(a)])
            up = np.array([-u[1], u[0]])
            nu = float(n @ u)
            if abs(nu) < 1e-6:
                return np.zeros(3)
            return np.array([-n[0] / nu, -n[1] / nu, -float(n @ do) / nu - r * float(n @ up) / nu])
        # A face end: the distance to a fixed point.
        e = (self.origin(pose) - (self.A[j] + s * self.D[j])) / max(r, 1e-9)
        return np.array([e[0], e[1], float(e @ do)])


__all__ = [
    "EDGE",
    "NONE",
    "PERP",
    "VERTEX",
    "SonarMap",
    "SonarPrediction",
    "SonarUpdateConfig",
    "rectangle_faces",
]
