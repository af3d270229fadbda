"""Tracking located detections over frames: one physical object -> one track -> one alert.

Each observation (a :class:`~.locate.Location`, or a plain (xy, 2x2 cov)) is associated with
the nearest track of its family (fire and red_object share the "red" family, so a flame that
texture analysis misreads in a frame does not start a second object; bottle and plate the
"floor" family) inside a Mahalanobis
gate and a hard distance gate; unmatched observations open tentative tracks.

Fusion with correlated errors. A location's error is a frame part w_i (pixel, head angles,
roll: independent from frame to frame, covariance W_i) plus the robot pose error mapped by
J_i; the pose error of frames seen from (nearly) one pose is the same, so n frames do not
shrink it by n. The track's position is the mean weighted by the frame parts only,
x = S^-1 sum W_i^-1 z_i with S = sum W_i^-1, and its covariance assumes the pose errors of
all its frames are fully correlated (e_i = L_i eps, L_i = J_i chol(P_i), one eps):

    cov = S^-1 + (S^-1 G)(S^-1 G)^T,   G = sum W_i^-1 L_i

so it never drops below the pose error the frames share (conservative when the robot has
walked and relocalized between sightings). A floor (``track_min_sigma_m``) stands for
detection biases the model does not have (contact pixel vs the object's footprint). A plain
(xy, cov) observation is all frame noise (L = 0).

A track is announced (``is_new``) once it has ``track_confirm_observations`` observations
of its class within ``track_confirm_window_s`` (a fire: ``fire_confirm_observations``); that is when the paper's console lines are
produced, once per object. Afterwards it is re-published (seq + 1) with growing confidence
at most every ``track_republish_s`` while new evidence arrives. red_object and toy tracks
never produce TrackEvents: red objects only print their console line, toys are kept for
placement validation (:meth:`HazardTracker.tracks`).

Not filterpy: its Kalman update would give x and S^-1 (independent frames) but G still needs
each W_i^-1, so it only adds cost (46-77 vs 36-39 us thread CPU per frame update, and 1e-15 m
differences that the in-process digest would see).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from .config import PerceptionConfig
from .locate import Location

HAZARD_KINDS = ("fire", "bottle", "plate")
# An announced hazard is withdrawn when its track's majority class has changed with at least
# this many observations, and this many times the announced class's own count.
RETRACT_MIN_OBSERVATIONS = 10
RETRACT_RATIO = 2.0
# Bottles and plates share a family too (issue #19): found by shape in any colour, a lying
# bottle seen end-on can pass as a plate and a far plate as a bottle; one object is one
# track, its class the majority (default-home e2e run: 3 of 4 false reports were the other
# class on a true object).
_FAMILY = {"fire": "red", "red_object": "red", "bottle": "floor", "plate": "floor", "toy": "toy"}
_WARN = {
    "fire": "WARNING: Fire detected - hazard!",
    "bottle": "WARNING: Bottle detected on the floor - hazard!",
    "plate": "WARNING: Plate detected on the floor - hazard!",
}
RED_OBJECT_LINE = "Red object detected, but not fire (based on texture analysis)"


def console_level(line: str) -> str:
    """Log level of a console line: the paper's warnings start with 'WARNING:'."""
    return "WARNING" if line.startswith("WARNING:") else "INFO"


@dataclass(frozen=True)
class TrackEvent:
    alert_id: str  # "<robot>-<n>", unique per robot and object
    seq: int  # 0 when new, +1 at each re-publication
    hazard_type: str  # "fire" | "bottle" | "plate"
    xy: tuple[float, float]  # world frame, metres
    cov: np.ndarray  # 2x2, m^2
    confidence: float  # 0..1
    observations: int
    is_new: bool
    console: tuple[str, ...]  # the paper's lines (only on the new event)
    t_s: float
    # The track was announced as a hazard and its evidence now says otherwise (a fire that
    # texture analysis, over many more frames, calls a red object): withdraw the alert.
    retract: bool = False


@dataclass
class Track:
    track_id: int
    family: str
    xy: np.ndarray
    cov: np.ndarray
    first_t_s: float
    last_t_s: float
    counts: dict[str, int]
    info: np.ndarray = field(default_factory=lambda: np.zeros((2, 2)))  # S = sum W_i^-1
    info_z: np.ndarray = field(default_factory=lambda: np.zeros(2))  # sum W_i^-1 z_i
    info_l: np.ndarray = field(default_factory=lambda: np.zeros((2, 3)))  # G = sum W_i^-1 L_i
    announced: str | None = None  # the class it was announced as
    alert_id: str = ""
    seq: int = -1
    last_emit_t_s: float = -np.inf
    last_emit_n: int = 0

    @property
    def observations(self) -> int:
        return sum(self.counts.values())

    @property
    def kind(self) -> str:
        """Majority class (fire wins ties against red_object: missing a fire costs more)."""
        return max(self.counts, key=lambda k: (self.counts[k], k == "fire"))


class HazardTracker:
    def __init__(self, cfg: PerceptionConfig | None = None, robot_id: str = "robot"):
        self.cfg = cfg or PerceptionConfig()
        self.robot_id = robot_id
        self._tracks: list[Track] = []
        self._next_id = 1
        self._next_alert = 1
        self.console: list[str] = []  # every console line of the last update (red objects too)

    def tracks(self, kind: str | None = None, confirmed_only: bool = False) -> list[Track]:
        return [
            t
            for t in self._tracks
            if (kind is None or t.kind == kind)
            and (not confirmed_only or t.observations >= self.cfg.track_confirm_observations)
        ]

    def _floor(self, cov: np.ndarray, sigma_m: float | None = None) -> np.ndarray:
        w, v = np.linalg.eigh(0.5 * (cov + cov.T))
        w = np.maximum(w, (self.cfg.track_min_sigma_m if sigma_m is None else sigma_m) ** 2)
        return (v * w) @ v.T

    def _fuse(self, tr: Track, xy: np.ndarray, frame_cov: np.ndarray, l_pose: np.ndarray) -> None:
        """Add one frame to the track's sums and recompute its position and covariance."""
        w_inv = np.linalg.inv(self._floor(frame_cov, self.cfg.track_frame_min_sigma_m))
        tr.info = tr.info + w_inv
        tr.info_z = tr.info_z + w_inv @ xy
        tr.info_l = tr.info_l + w_inv @ l_pose
        s_inv = np.linalg.inv(tr.info)
        tr.xy = s_inv @ tr.info_z
        m = s_inv @ tr.info_l
        tr.cov = self._floor(s_inv + m @ m.T)

    @staticmethod
    def _split(obs) -> tuple[str, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(kind, xy, total cov, frame cov, L) of an observation (kind, Location) or
        (kind, xy, cov)."""
        if len(obs) == 2 and isinstance(obs[1], Location):
            kind, loc = obs
            pc = loc.pose_cov
            # chol of a PSD pose covariance (a tiny jitter: a zero covariance is valid input).
            chol = np.linalg.cholesky(0.5 * (pc + pc.T) + 1e-12 * np.eye(3))
            return kind, np.asarray(loc.xy, float), loc.cov, loc.cov_frame, loc.jac_pose @ chol
        kind, xy, cov = obs
        cov = np.asarray(cov, float)
        return kind, np.asarray(xy, float), cov, cov, np.zeros((2, 3))

    def _hard_gate(self, cov: np.ndarray) -> float:
        """The distance gate of one observation: ``track_gate_max_m``, widened to the
        observation's own chi-square extent along its longest axis (a far floor point's viewing
        ray) up to ``track_gate_ray_max_m``; across the ray the Mahalanobis gate still rules."""
        cfg = self.cfg
        a, b, d = float(cov[0, 0]), 0.5 * float(cov[0, 1] + cov[1, 0]), float(cov[1, 1])
        big = 0.5 * (a + d) + math.sqrt(0.25 * (a - d) ** 2 + b * b)
        extent = math.sqrt(cfg.track_gate_chi2 * max(big, 0.0))
        return min(max(cfg.track_gate_max_m, extent), cfg.track_gate_ray_max_m)

    def _associate(self, observations) -> list[tuple[int, Track | None]]:
        cfg = self.cfg
        pairs = []
        for i, (kind, xy, cov, _w, _l) in enumerate(observations):
            gate_m = self._hard_gate(cov)
            for tr in self._tracks:
                if tr.family != _FAMILY[kind]:
                    continue
                d = np.asarray(xy) - tr.xy
                if float(np.hypot(*d)) > gate_m:
                    continue
                s = tr.cov + self._floor(cov)
                d2 = float(d @ np.linalg.solve(s, d))
                if d2 <= cfg.track_gate_chi2:
                    pairs.append((d2, i, tr))
        pairs.sort(key=lambda p: p[0])
        used_obs, used_tr = set(), set()
        out: list[tuple[int, Track | None]] = []
        for _, i, tr in pairs:
            if i in used_obs or tr.track_id in used_tr:
                continue
            used_obs.add(i)
            used_tr.add(tr.track_id)
            out.append((i, tr))
        out.extend((i, None) for i in range(len(observations)) if i not in used_obs)
        return out

    def update(self, t_s: float, observations) -> list[TrackEvent]:
        """observations: iterable of (kind, Location) or (kind, xy (2,), cov (2, 2)).
        Returns the hazard events."""
        cfg = self.cfg
        observations = [self._split(o) for o in observations if o[0] in _FAMILY]
        # Tentative tracks that never gathered enough evidence are dropped (one-frame noise).
        self._tracks = [
            tr
            for tr in self._tracks
            if tr.announced is not None
            or tr.observations >= cfg.track_confirm_observations
            or t_s - tr.first_t_s <= cfg.track_confirm_window_s
        ]
        self.console = []
        touched: list[Track] = []
        for i, tr in self._associate(observations):
            kind, xy, _cov, w, l_pose = observations[i]
            if tr is None:
                tr = Track(self._next_id, _FAMILY[kind], xy.copy(), np.eye(2), t_s, t_s, {kind: 0})
                self._next_id += 1
                self._tracks.append(tr)
            tr.counts[kind] = tr.counts.get(kind, 0) + 1
            tr.last_t_s = t_s
            self._fuse(tr, xy, w, l_pose)
            touched.append(tr)
        events = []
        for tr in touched:
            ev = self._maybe_emit(tr, t_s)
            if ev is not None:
                events.append(ev)
        return events

    def _confidence(self, tr: Track) -> float:
        n = tr.counts.get(tr.kind, 0)
        frac = n / tr.observations
        return float(frac * n / (n + self.cfg.track_confidence_half_obs))

    def _maybe_emit(self, tr: Track, t_s: float) -> TrackEvent | None:
        cfg = self.cfg
        kind = tr.kind
        n = tr.counts.get(kind, 0)
        if (
            tr.announced in HAZARD_KINDS
            and kind != tr.announced
            and n >= RETRACT_MIN_OBSERVATIONS
            and n >= RETRACT_RATIO * tr.counts.get(tr.announced, 0)
        ):
            # A few far frames called it fire; many more, closer, say it is not.
            was = tr.announced
            tr.announced, tr.seq = kind, tr.seq + 1
            line = (
                f"{RED_OBJECT_LINE}: the {was} hazard at ({tr.xy[0]:.2f}, {tr.xy[1]:.2f}) "
                "is withdrawn"
                if kind == "red_object"
                else f"The {was} hazard at ({tr.xy[0]:.2f}, {tr.xy[1]:.2f}) is a {kind}: withdrawn"
            )
            self.console.append(line)
            ev = self._event(tr, t_s, False, (line,))
            if kind in HAZARD_KINDS:
                tr.announced = None  # announced anew as its majority class (a new alert)
            return replace(ev, hazard_type=was, retract=True)
        need = cfg.fire_confirm_observations if kind == "fire" else cfg.track_confirm_observations
        if tr.announced != kind and tr.announced not in HAZARD_KINDS and n >= need:
            tr.announced = kind
            if kind == "red_object":
                self.console.append(RED_OBJECT_LINE)
                return None
            if kind not in HAZARD_KINDS:
                return None  # toys: tracked silently
            tr.alert_id = f"{self.robot_id}-{self._next_alert}"
            self._next_alert += 1
            tr.seq = 0
            lines = (f"Added {kind} hazard to map at ({tr.xy[0]:.2f}, {tr.xy[1]:.2f})", _WARN[kind])
            self.console.extend(lines)
            return self._event(tr, t_s, True, lines)
        if (
            tr.announced in HAZARD_KINDS
            and tr.observations > tr.last_emit_n
            and t_s - tr.last_emit_t_s >= cfg.track_republish_s
        ):
            tr.seq += 1
            return self._event(tr, t_s, False, ())
        return None

    def _event(self, tr: Track, t_s: float, is_new: bool, lines: tuple[str, ...]) -> TrackEvent:
        tr.last_emit_t_s, tr.last_emit_n = t_s, tr.observations
        return TrackEvent(
            tr.alert_id,
            tr.seq,
            str(tr.announced),
            (float(tr.xy[0]), float(tr.xy[1])),
            tr.cov.copy(),
            self._confidence(tr),
            tr.observations,
            is_new,
            lines,
            t_s,
        )
