"""Placement validation against the home's plan (what the agent is allowed to know).

Objects (toys, books): a located, tracked object of a kind the plan places is *misplaced*
when it is farther than ``misplaced_distance_m`` from every expected position of that kind.
Each misplaced object is reported once (later sightings within ``dedup_radius_m`` of a
reported one are the same object).

Furniture: obstacle boundary points in the world frame (sonar echoes, edge-map floor
boundaries) are accumulated per piece of furniture (points within ``furniture_margin_m``
of its planned footprint and nearer to it than to any other piece's, and not within
``wall_margin_m`` of a wall). Once a piece has
``furniture_min_points``, its outline is fitted by a grid search over yaw (and a small
centre shift) maximising the number of points within ``outline_tol_m`` of the rectangle's
edges. If the best yaw differs from the plan by more than ``yaw_tol_deg`` (modulo the
rectangle's 180 deg symmetry), the best fit explains clearly more points than the plan pose
(``min_gain``, ``min_gain_points``) and a good part of all the evidence
(``min_explained_frac``), a misaligned_furniture event is raised at the fitted centre.
Issue #19: any piece may be shifted (0.1-0.6 m), turned or both, so the search covers
shifts up to ``search_shift_m`` (coarse grid, then a fine one around the best, a penalty
per metre of shift) and a turned piece is reported at its fitted, shifted centre; a pure
shift is still not reported (it gave only false reports in a whole-system run). Pieces standing against a wall are still not judged: judging them (a
sofa pulled out, a shelf slid along its wall) gave three false reports in one default-home
e2e run (their outline is mostly hidden against the wall), so such a move is not found.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from shared.codec import check
from shared.scenario import Plan, PlanFurniture


@dataclass(frozen=True)
class PlacementConfig:
    misplaced_distance_m: float = 0.6  # farther than this from its place: misplaced
    dedup_radius_m: float = 0.6  # one report per object
    # Points this close to a planned footprint belong to it: the largest shift (0.6 m) plus
    # the outline tolerance, or a far-moved piece's evidence would be thrown away.
    furniture_margin_m: float = 0.7
    wall_margin_m: float = 0.15  # points this close to a wall are the wall's
    # Points this close to a confirmed hazard/object track (any class) are that object's
    # outline, not furniture (frame_pipeline.PlacementStage): the catalogue's floor objects
    # are at most ~0.34 m long (a bag, a lying bottle 0.31 m), so 0.25 m from their tracked
    # centre covers them while a table's edge 0.3 m away still counts.
    object_clear_m: float = 0.25
    # A piece whose planned footprint is this close to a wall stands against it: it cannot
    # turn by more than a few degrees without going through the wall, so it is not judged.
    wall_contact_m: float = 0.2
    furniture_min_points: int = 60  # evidence needed before judging a piece of furniture
    outline_tol_m: float = 0.06  # a point within this of an edge is explained by the outline
    yaw_tol_deg: float = 10.0  # misaligned beyond this rotation
    min_gain: float = 1.2  # best fit must explain this many times the plan's inliers ...
    min_gain_points: int = 12  # ... and this many more points
    # ... and at least this fraction of all the piece's points: floor texture and clutter
    # near a piece are spread out, an outline seen from the floor is not.
    min_explained_frac: float = 0.3
    search_yaw_deg: float = 45.0  # yaw search range around the plan, step below
    search_yaw_step_deg: float = 5.0
    # Centre search range (the generator shifts up to 0.6 m; wider fits slid onto other
    # pieces' points). Coarse steps, then a
    # fine search of one coarse step around the best.
    search_shift_m: float = 0.4
    search_shift_step_m: float = 0.1
    search_fine_shift_step_m: float = 0.025
    search_fine_yaw_step_deg: float = 1.25
    # A shift alone is not reported: fits shifted 0.18 and 0.56 m onto the outline points of
    # two pieces in place were reported in the seed-12 benchmark home (2 false, 0 found); the
    # search range still finds a piece turned *and* shifted at its new centre.
    max_fit_points: int = 400  # coarse search on at most this many points (cost bound)
    # A shifted fit must explain this share of the points more per metre of shift: the wide
    # search otherwise slid a table turned in place 0.7 m along its own outline points
    # (default-home e2e run), off the 0.5 m match radius.
    shift_penalty_frac_per_m: float = 0.15
    # Evidence kept per piece (the oldest frames' points go first): memory and the fit's
    # cost stay bounded on a long patrol; a judgement needs far fewer points.
    max_points_per_piece: int = 6000

    def __post_init__(self) -> None:
        check(self.furniture_min_points >= 3, "furniture_min_points", "must be >= 3")
        check(
            self.outline_tol_m > 0 and self.search_yaw_step_deg > 0, "outline_tol_m", "must be > 0"
        )
        check(self.search_shift_step_m > 0, "search_shift_step_m", "must be > 0")
        check(
            self.max_points_per_piece >= self.furniture_min_points,
            "max_points_per_piece",
            "must be >= furniture_min_points",
        )
        check(0.0 <= self.min_explained_frac <= 1.0, "min_explained_frac", "must be within [0, 1]")


@dataclass(frozen=True)
class PlacementEvent:
    hazard_type: str  # "misplaced_object" | "misaligned_furniture"
    name: str  # the plan object kind or the furniture name
    xy: tuple[float, float]
    info: str
    console: str


def _rect_distance(pts: np.ndarray, centre, size_xy, yaw: float) -> np.ndarray:
    """Distance of points (N, 2) to the outline of a rectangle (0 on its edges)."""
    c, s = math.cos(yaw), math.sin(yaw)
    d = pts - np.asarray(centre)
    lx, ly = d[:, 0] * c + d[:, 1] * s, -d[:, 0] * s + d[:, 1] * c
    hx, hy = size_xy[0] / 2, size_xy[1] / 2
    qx, qy = np.abs(lx) - hx, np.abs(ly) - hy
    outside = np.hypot(np.maximum(qx, 0), np.maximum(qy, 0))
    inside = np.minimum(np.maximum(qx, qy), 0.0)
    return np.abs(outside + inside)


def _seg_distance(pts: np.ndarray, a, b) -> np.ndarray:
    a, b = np.asarray(a, float), np.asarray(b, float)
    ab = b - a
    t = np.clip(((pts - a) @ ab) / max(ab @ ab, 1e-12), 0, 1)
    return np.hypot(*(pts - a - t[:, None] * ab).T)


@dataclass
class _FurnitureEvidence:
    plan: PlanFurniture
    points: list[np.ndarray] = field(default_factory=list)
    reported: bool = False
    n: int = 0  # points held (sum of the arrays' lengths)
    judged_n: int = 0  # evidence size at the last fit (refit only when it grew by half)
    against_wall: bool = False  # see PlacementConfig.wall_contact_m


class PlacementValidator:
    def __init__(self, plan: Plan, cfg: PlacementConfig | None = None):
        self.cfg = cfg or PlacementConfig()
        self.plan = plan
        self._reported_objects: list[tuple[str, np.ndarray]] = []
        self._furniture = {
            f.name: _FurnitureEvidence(f, against_wall=self._against_wall(f))
            for f in plan.furniture
        }

    def evidence(self) -> dict[str, dict]:
        """Per judged piece: its evidence points, and the best fit's yaw and inliers against
        the plan pose's (the stats file's account of what the check saw)."""
        out: dict[str, dict] = {}
        for name, ev in self._furniture.items():
            if ev.against_wall:
                continue
            n = sum(len(p) for p in ev.points)
            fit = self.fit(name) if n else None
            out[name] = {"points": n, "reported": bool(ev.reported)}
            if fit is not None:
                out[name].update(yaw_deg=round(fit[1], 1), inliers=fit[2], plan_inliers=fit[3])
        return out

    def free_standing(self) -> list[PlanFurniture]:
        """The plan's furniture this validator judges (not standing against a wall)."""
        return [e.plan for e in self._furniture.values() if not e.against_wall]

    def _against_wall(self, f: PlanFurniture) -> bool:
        corners = _rect_corners(f.center_m, f.size_m[:2], math.radians(f.yaw_deg))
        return any(
            float(_seg_distance(corners, w.start_m, w.end_m).min()) - w.thickness_m / 2
            <= self.cfg.wall_contact_m
            for w in self.plan.walls
        )

    # --- objects ------------------------------------------------------------------------------
    def check_object(self, kind: str, xy) -> PlacementEvent | None:
        cfg = self.cfg
        places = [o.center_m for o in self.plan.objects if o.kind == kind]
        if not places:
            return None  # the plan says nothing about where this kind belongs
        xy = np.asarray(xy, float)
        dist = min(math.dist(xy, p) for p in places)
        if dist <= cfg.misplaced_distance_m:
            return None
        if any(
            k == kind and math.dist(xy, p) <= cfg.dedup_radius_m for k, p in self._reported_objects
        ):
            return None
        self._reported_objects.append((kind, xy.copy()))
        home = min(places, key=lambda p: math.dist(xy, p))
        return PlacementEvent(
            "misplaced_object",
            kind,
            (float(xy[0]), float(xy[1])),
            f"{kind} belongs at ({home[0]:.2f}, {home[1]:.2f}), {dist:.2f} m away",
            f"WARNING: Misplaced {kind} detected at ({xy[0]:.2f}, {xy[1]:.2f})",
        )

    # --- furniture ----------------------------------------------------------------------------
    def add_obstacle_points(self, pts_world: np.ndarray) -> list[PlacementEvent]:
        """Feed world-frame obstacle points; returns misaligned_furniture events (once each)."""
        cfg = self.cfg
        pts = np.asarray(pts_world, float).reshape(-1, 2)
        if not len(pts):
            return []
        near_wall = np.zeros(len(pts), bool)
        for w in self.plan.walls:
            near_wall |= (
                _seg_distance(pts, w.start_m, w.end_m) <= w.thickness_m / 2 + cfg.wall_margin_m
            )
        pts = pts[~near_wall]
        events = []
        pieces = list(self._furniture.values())
        # Each point is evidence for one piece only: the one whose planned outline is nearest
        # (0 inside its footprint). With the wide margin, an armchair 0.6 m beside a coffee
        # table gave the table its outline points, and the fit turned the table onto them
        # (seed-11 tuning run: two false coffee-table reports, the table in place).
        dist = np.full((len(pieces), len(pts)), np.inf)
        for i, ev in enumerate(pieces):
            f = ev.plan
            d = _rect_distance(pts, f.center_m, f.size_m[:2], math.radians(f.yaw_deg))
            inside = _inside_rect(pts, f.center_m, f.size_m[:2], math.radians(f.yaw_deg))
            dist[i] = np.where(inside, 0.0, d)
        owner = np.argmin(dist, axis=0) if len(pieces) and len(pts) else np.zeros(0, int)
        for i, ev in enumerate(pieces):
            mine = pts[(owner == i) & (dist[i] <= cfg.furniture_margin_m)]
            if len(mine):
                ev.points.append(mine)
                ev.n += len(mine)
                while ev.n > cfg.max_points_per_piece and len(ev.points) > 1:
                    ev.n -= len(ev.points.pop(0))
            if not ev.reported:
                e = self._judge(ev)
                if e is not None:
                    events.append(e)
        return events

    def fit(self, name: str) -> tuple[tuple[float, float], float, int, int] | None:
        """Best (centre, yaw_deg, inliers) and the plan pose's inliers for one furniture."""
        ev = self._furniture[name]
        if not ev.points:
            return None
        cfg, f = self.cfg, ev.plan
        pts = np.vstack(ev.points)
        plan_in = int(
            (
                _rect_distance(pts, f.center_m, f.size_m[:2], math.radians(f.yaw_deg))
                <= cfg.outline_tol_m
            ).sum()
        )
        best = (f.center_m, f.yaw_deg, plan_in)

        def search(c0, yaw0, shift_m, shift_step, yaw_m, yaw_step, sample):
            # Vectorised over all shifts of one yaw: points in the piece's frame minus each
            # shift (rotated into that frame), the outline distance of every pair at once.
            nonlocal best
            p = sample - np.asarray(c0)
            g = np.arange(-shift_m, shift_m + 1e-9, shift_step)
            sx, sy = (a.ravel() for a in np.meshgrid(g, g))
            hx, hy = f.size_m[0] / 2, f.size_m[1] / 2
            for dyaw in np.arange(-yaw_m, yaw_m + 1e-9, yaw_step):
                yaw = math.radians(yaw0 + dyaw)
                c, s_ = math.cos(yaw), math.sin(yaw)
                lx = (p[:, 0] * c + p[:, 1] * s_)[None, :] - (sx * c + sy * s_)[:, None]
                ly = (-p[:, 0] * s_ + p[:, 1] * c)[None, :] - (-sx * s_ + sy * c)[:, None]
                qx, qy = np.abs(lx) - hx, np.abs(ly) - hy
                out = np.hypot(np.maximum(qx, 0), np.maximum(qy, 0))
                d = np.abs(out + np.minimum(np.maximum(qx, qy), 0.0))
                counts = (d <= cfg.outline_tol_m).sum(axis=1) * (len(pts) / len(sample))
                shift = np.hypot(c0[0] + sx - f.center_m[0], c0[1] + sy - f.center_m[1])
                counts = counts - cfg.shift_penalty_frac_per_m * len(pts) * shift
                k = int(np.argmax(counts))
                if counts[k] > best[2]:
                    best = ((c0[0] + sx[k], c0[1] + sy[k]), yaw0 + float(dyaw), int(counts[k]))

        # The coarse search on at most max_fit_points evenly taken points (its cost is
        # shifts x yaws x points), the fine one on all of them.
        step = max(1, len(pts) // cfg.max_fit_points)
        search(
            f.center_m,
            f.yaw_deg,
            cfg.search_shift_m,
            cfg.search_shift_step_m,
            cfg.search_yaw_deg,
            cfg.search_yaw_step_deg,
            pts[::step],
        )
        best = (best[0], best[1], -1)  # the fine search recounts (on up to 2x as many points)
        search(
            best[0],
            best[1],
            cfg.search_shift_step_m,
            cfg.search_fine_shift_step_m,
            cfg.search_yaw_step_deg,
            cfg.search_fine_yaw_step_deg,
            pts[:: max(1, len(pts) // (2 * cfg.max_fit_points))],
        )
        n_fit = int(
            (
                _rect_distance(pts, best[0], f.size_m[:2], math.radians(best[1]))
                <= cfg.outline_tol_m
            ).sum()
        )
        best = (best[0], best[1], n_fit)  # the exact count on every point
        if best[2] < plan_in:
            best = (f.center_m, f.yaw_deg, plan_in)
        return best[0], best[1], best[2], plan_in

    def _judge(self, ev: _FurnitureEvidence) -> PlacementEvent | None:
        cfg, f = self.cfg, ev.plan
        n = ev.n
        if ev.against_wall or n < cfg.furniture_min_points or n < 1.5 * ev.judged_n:
            return None  # the grid search costs ~tens of ms: run it as evidence grows
        ev.judged_n = n
        fitted = self.fit(f.name)
        assert fitted is not None  # n >= furniture_min_points: there are points to fit
        centre, yaw, n_best, n_plan = fitted
        dyaw = abs((yaw - f.yaw_deg + 90.0) % 180.0 - 90.0)
        shift = math.dist(centre, f.center_m)
        if (
            dyaw <= cfg.yaw_tol_deg
            or n_best < cfg.min_gain * n_plan
            or n_best - n_plan < cfg.min_gain_points
            or n_best < cfg.min_explained_frac * n
        ):
            return None
        ev.reported = True
        return PlacementEvent(
            "misaligned_furniture",
            f.name,
            (float(centre[0]), float(centre[1])),
            f"{f.name}: yaw {yaw:.0f} deg (plan {f.yaw_deg:.0f}), shift {shift:.2f} m",
            f"WARNING: Misaligned furniture detected: {f.name} "
            f"at ({centre[0]:.2f}, {centre[1]:.2f})",
        )


def _rect_corners(centre, size_xy, yaw) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    hx, hy = size_xy[0] / 2, size_xy[1] / 2
    loc = np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy]])
    return np.asarray(centre) + loc @ np.array([[c, s], [-s, c]])


def _inside_rect(pts, centre, size_xy, yaw) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    d = pts - np.asarray(centre)
    lx, ly = d[:, 0] * c + d[:, 1] * s, -d[:, 0] * s + d[:, 1] * c
    return (np.abs(lx) <= size_xy[0] / 2) & (np.abs(ly) <= size_xy[1] / 2)
