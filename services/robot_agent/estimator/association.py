"""Data association for range-bearing EKF-SLAM with unknown correspondences (pure numpy).

Used by :class:`~.slam.EkfSlam` (single robot, the agent) and by the team filter of
``evaluation/mrclam/team.py``; each filter builds a :class:`JointModel` from its own state
layout and calls the functions here.

- **Gates from the innovation covariance**: every test is a chi-square quantile of the
  Mahalanobis distance (``chi2_gate``), with a probability, never a distance in metres: the
  same setting means the same thing on any log, at any range and any pose uncertainty.
- **Joint compatibility** (``jcbb``, Neira & Tardos 2001): the sightings of one instant are
  paired with landmarks together. One-at-a-time nearest neighbour checks each pairing alone;
  the pose error is common to all of them, so two pairings that each pass may be impossible
  together (a cluster seen with a rotated pose). Branch and bound over the individually
  compatible pairings keeps the hypothesis with the most pairings whose stacked innovation
  passes the chi-square gate of its dimension (ties: the smaller joint distance).
- **Ambiguity** (``ambiguous``): a pairing is used only if it is ``min_likelihood_ratio``
  times more likely (Gaussian likelihood of the joint innovation, its determinant included)
  than the same hypothesis with that sighting given to a free rival landmark.
- **Failure detection** (:class:`FailureMonitor`): the mean NIS of the last sightings against
  its chi-square bound, runs of sightings nothing accepted, and the rate at which new
  landmarks are started; the filter reports when it is lost and stops feeding the map.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from scipy.stats import chi2

from shared.codec import check


@lru_cache(maxsize=256)
def chi2_gate(dof: int, prob: float) -> float:
    """The ``prob`` quantile of the chi-square distribution with ``dof`` degrees of freedom."""
    return float(chi2.ppf(prob, dof))


@dataclass(frozen=True)
class AssociationConfig:
    """Unknown-correspondence association: probabilities and counts, no distances."""

    # Probability of the individual and joint compatibility gates (chi-square quantiles).
    gate_prob: float = 0.99
    # A sighting is a new landmark candidate only if it is outside this gate of every landmark
    # (a far tail: a sighting of a mapped landmark starts a duplicate once in a million).
    new_prob: float = 1.0 - 1e-6
    # A pairing must be this many times more likely than the same one given to any free rival.
    min_likelihood_ratio: float = 10.0
    # Single-robot filter: a pairing must also be this many times more likely than the sighting
    # being of a landmark not in the map (density: the map's own landmarks per area of their
    # bounding box, see ``unmapped``); 0 disables. A pose too uncertain to tell landmarks
    # apart gives a vague prediction whose likelihood loses to that rival, so it pairs (and
    # relocalises) only on the joint geometry of several sightings.
    min_new_ratio: float = 0.0
    # Single-robot filter: a sighting ambiguous between confirmed landmarks (a tight cluster)
    # still updates the pose, not the map, against the likelihood-weighted mean of its
    # candidates' innovations with their spread added to its noise (probabilistic data
    # association, PDA): a robot that sees only a cluster for minutes does not drift blind.
    pda_ambiguous: bool = False
    # Single-robot filter: a pairing is also ambiguous when the best joint hypothesis that
    # forbids it pairs as many sightings and is within min_likelihood_ratio of it (a row of
    # alike landmarks seen with a pose too uncertain to tell a shift by one; ``ambiguous``
    # tries only rivals that no other sighting took). One extra JCBB per paired sighting
    # with more than one candidate.
    joint_rivals: bool = False
    # Branch-and-bound nodes per instant (bounds the cost of a crowded instant).
    max_nodes: int = 2000
    # Merge two confirmed landmarks never seen at the same instant whose difference passes
    # this gate (chi-square, 2 dof) ...
    merge_prob: float = 0.9
    # ... and whose difference's std is below this fraction of their distance to every other
    # landmark: two close, vague landmarks are not merged on a guess.
    merge_sharpness: float = 0.25

    def __post_init__(self) -> None:
        for name in ("gate_prob", "new_prob", "merge_prob"):
            v = getattr(self, name)
            check(0.0 < v < 1.0, name, "must be a probability in (0, 1)")
        check(self.new_prob >= self.gate_prob, "new_prob", "must be >= gate_prob")
        check(self.min_likelihood_ratio >= 1.0, "min_likelihood_ratio", "must be >= 1")
        check(self.max_nodes >= 1, "max_nodes", "must be >= 1")
        check(self.min_new_ratio >= 0.0, "min_new_ratio", "must be >= 0")
        check(self.merge_sharpness > 0.0, "merge_sharpness", "must be > 0")


@dataclass
class JointModel:
    """Innovations of candidate pairings over a compact state: the pose and the candidate
    landmarks (covariance ``P``, d x d); pairing (i, j) has innovation ``y[i, j]`` (2) and
    Jacobian ``A[i, j]`` (2 x d); sighting i has noise ``R[i]``."""

    P: np.ndarray
    R: list[np.ndarray]
    y: dict[tuple[int, int], np.ndarray] = field(default_factory=dict)
    A: dict[tuple[int, int], np.ndarray] = field(default_factory=dict)

    def _all(self):
        """Every candidate pairing's innovation and their joint covariance, once per
        instant (one product); a hypothesis' covariance is then an index selection."""
        if not hasattr(self, "_G"):
            keys = list(self.A)
            self._row = {k: 2 * n for n, k in enumerate(keys)}
            A = np.vstack([self.A[k] for k in keys])
            self._G = A @ self.P @ A.T
            self._Y = np.concatenate([self.y[k] for k in keys])
        return self._row, self._G, self._Y

    def stacked(self, pairs) -> tuple[np.ndarray, np.ndarray]:
        """Stacked innovation and its covariance for a set of pairings."""
        row, G, Y = self._all()
        idx = np.array([row[p] + d for p in pairs for d in (0, 1)])
        S = G[np.ix_(idx, idx)]
        for k, (i, _) in enumerate(pairs):
            S[2 * k : 2 * k + 2, 2 * k : 2 * k + 2] += self.R[i]
        return Y[idx], S

    def _single(self):
        """(d2, log det S) of every single pairing, batched (most instants have one)."""
        if not hasattr(self, "_one"):
            keys = list(self.A)
            A = np.array([self.A[k] for k in keys])
            y = np.array([self.y[k] for k in keys])
            S = A @ self.P @ A.transpose(0, 2, 1) + np.array([self.R[i] for i, _ in keys])
            d2 = np.einsum("ki,ki->k", y, np.linalg.solve(S, y[:, :, None])[:, :, 0])
            logdet = np.linalg.slogdet(S)[1]
            self._one = {k: (float(a), float(b)) for k, a, b in zip(keys, d2, logdet, strict=True)}
        return self._one

    def d2(self, pairs) -> float:
        """Joint Mahalanobis distance squared of a set of pairings."""
        if len(pairs) == 1:
            return self._single()[pairs[0]][0]
        y, S = self.stacked(pairs)
        return float(y @ np.linalg.solve(S, y))

    def nll2(self, pairs) -> float:
        """Twice the negative log-likelihood of the joint innovation (constant dropped)."""
        if len(pairs) == 1:
            return sum(self._single()[pairs[0]])
        y, S = self.stacked(pairs)
        sign, logdet = np.linalg.slogdet(S)
        return float(y @ np.linalg.solve(S, y)) + (logdet if sign > 0 else math.inf)


def jcbb(cands: list[list[int]], model: JointModel, prob: float, max_nodes: int) -> list[int]:
    """Joint compatibility branch and bound: ``cands[i]`` are the landmarks individually
    compatible with sighting i (best first). Returns the landmark of each sighting, -1 for
    none: the jointly compatible hypothesis with the most pairings, then the smallest joint
    distance. Landmarks are used at most once (two sightings of one instant are two things)."""
    m = len(cands)
    best: list = [[-1] * m, 0, math.inf]
    if not any(cands):
        return best[0]
    row, G, Y = model._all()
    nodes = 0
    assign = [-1] * m
    used: set[int] = set()

    def rec(i: int, k: int, d2: float, Si: np.ndarray, idx: np.ndarray) -> None:
        """``Si``: inverse of the current hypothesis' covariance, ``idx`` its rows in G;
        a pairing is added by block inversion (exact, O(k) per step)."""
        nonlocal nodes
        nodes += 1
        if i == m:
            if k > best[1] or (k == best[1] and k > 0 and d2 < best[2]):
                best[:] = [assign.copy(), k, d2]
            return
        if nodes > max_nodes:
            return
        g = chi2_gate(2 * k + 2, prob)
        for j in cands[i]:
            if j in used:
                continue
            n = row[i, j]
            Snn = G[n : n + 2, n : n + 2] + model.R[i]
            yn = Y[n : n + 2]
            if k:
                c = G[idx, n : n + 2]
                u = Si @ c
                Z = Snn - c.T @ u
                w = yn - u.T @ Y[idx]
            else:
                Z, w = Snn, yn
            det = Z[0, 0] * Z[1, 1] - Z[0, 1] * Z[1, 0]
            if det <= 0.0:
                continue
            Zi = np.array([[Z[1, 1], -Z[0, 1]], [-Z[1, 0], Z[0, 0]]]) / det  # 2x2 inverse
            dj = d2 + float(w @ Zi @ w)
            if dj > g:
                continue
            if k:
                uZ = u @ Zi
                Sn = np.empty((2 * k + 2, 2 * k + 2))
                Sn[: 2 * k, : 2 * k] = Si + uZ @ u.T
                Sn[: 2 * k, 2 * k :] = -uZ
                Sn[2 * k :, : 2 * k] = -uZ.T
                Sn[2 * k :, 2 * k :] = Zi
            else:
                Sn = Zi
            assign[i] = j
            used.add(j)
            rec(i + 1, k + 1, dj, Sn, np.r_[idx, n, n + 1])
            used.discard(j)
            assign[i] = -1
        if k + (m - i - 1) > best[1]:  # the empty branch can still beat the best
            rec(i + 1, k, d2, Si, idx)

    rec(0, 0, 0.0, np.zeros((0, 0)), np.zeros(0, int))
    return best[0]


def ambiguous(
    assign: list[int], cands: list[list[int]], model: JointModel, min_ratio: float
) -> set[int]:
    """Sightings whose pairing is less than ``min_ratio`` times as likely as the same
    hypothesis with that sighting given to a free rival landmark."""
    pairs = [(i, j) for i, j in enumerate(assign) if j >= 0]
    if not pairs:
        return set()
    taken = {j for _, j in pairs}
    base = model.nll2(pairs)
    margin = 2.0 * math.log(min_ratio)
    out = set()
    for k, (i, _) in enumerate(pairs):
        for r in cands[i]:
            if r in taken:
                continue
            alt = pairs.copy()
            alt[k] = (i, r)
            if model.nll2(alt) < base + margin:
                out.add(i)
                break
    return out


def joint_rivals(
    assign: list[int], cands: list[list[int]], model: JointModel, cfg: AssociationConfig
) -> set[int]:
    """Sightings i whose pairing assign[i] has a rival hypothesis: the best joint
    hypothesis with that pairing forbidden pairs as many sightings and its likelihood is
    within ``min_likelihood_ratio`` of the chosen one's."""
    pairs = [(i, j) for i, j in enumerate(assign) if j >= 0]
    if not pairs:
        return set()
    base = model.nll2(pairs)
    margin = 2.0 * math.log(cfg.min_likelihood_ratio)
    out = set()
    for i, j in pairs:
        if len(cands[i]) < 2:
            continue
        alt_c = [c if k != i else [x for x in c if x != j] for k, c in enumerate(cands)]
        alt = jcbb(alt_c, model, cfg.gate_prob, cfg.max_nodes)
        ap = [(k, x) for k, x in enumerate(alt) if x >= 0]
        if len(ap) == len(pairs) and model.nll2(ap) < base + margin:
            out.add(i)
    return out


def unmapped(
    assign: list[int], model: JointModel, log_new: list[float], min_ratio: float
) -> set[int]:
    """Sightings whose pairing is less than ``min_ratio`` times as likely as that sighting
    being of an unmapped landmark, given the hypothesis' other pairings. ``log_new[i]``: log
    density of an unmapped landmark's sighting i in (range, bearing) space (a uniform density
    lambda per m^2 gives lambda * range)."""
    pairs = [(i, j) for i, j in enumerate(assign) if j >= 0]
    if not pairs or min_ratio <= 0.0:
        return set()
    full = model.nll2(pairs)
    out = set()
    for k, (i, _) in enumerate(pairs):
        rest = pairs[:k] + pairs[k + 1 :]
        # -2 log p(z_i | paired, the others): the constant of a 2-d Gaussian included.
        m2 = full - (model.nll2(rest) if rest else 0.0) + 2.0 * math.log(2.0 * math.pi)
        if -0.5 * m2 < log_new[i] + math.log(min_ratio):
            out.add(i)
    return out


def merge_test(
    d: np.ndarray, C: np.ndarray, others_dist_m: float, cfg: AssociationConfig
) -> tuple[bool, float]:
    """Are two landmarks one? ``d``: the difference of their estimates, ``C`` its covariance
    (P_aa + P_bb - P_ab - P_ba), ``others_dist_m``: the distance from either to the nearest
    third landmark. Returns (merge, d2)."""
    C = C + 1e-12 * np.eye(2)  # a landmark pair copied from one sighting is singular
    d2 = float(d @ np.linalg.solve(C, d))
    sharp = math.sqrt(max(float(np.linalg.eigvalsh(C)[-1]), 0.0)) < cfg.merge_sharpness * (
        others_dist_m
    )
    return d2 <= chi2_gate(2, cfg.merge_prob) and sharp, d2


@dataclass(frozen=True)
class MonitorConfig:
    """Failure detection over the last sightings (counts and probabilities only)."""

    # Sightings in the window of the NIS test.
    window: int = 40
    # The window's summed NIS is compared with this chi-square quantile (2 dof per sighting).
    nis_prob: float = 0.999
    # A refused sighting contributes this quantile (2 dof) to the window: it was near a
    # landmark but not compatible with it.
    refused_prob: float = 0.999
    # Consecutive sightings near the map of which none was accepted: lost.
    reject_run: int = 25
    # Lost also when more than this fraction of the window started new landmark candidates
    # while the map holds confirmed ones (a robot that re-maps the same place).
    growth_frac: float = 0.5
    # Lost is cleared after this many accepted sightings in a row.
    recover_run: int = 10

    def __post_init__(self) -> None:
        check(self.window >= 2, "window", "must be >= 2")
        check(self.reject_run >= 1, "reject_run", "must be >= 1")
        check(self.recover_run >= 1, "recover_run", "must be >= 1")
        for name in ("nis_prob", "refused_prob"):
            check(0.0 < getattr(self, name) < 1.0, name, "must be a probability in (0, 1)")
        check(0.0 < self.growth_frac <= 1.0, "growth_frac", "must be in (0, 1]")


class FailureMonitor:
    """Says when a filter is lost: call ``add`` once per sighting with what became of it
    ("accepted" with its NIS, "refused": near a confirmed landmark but not compatible with
    it, or "new"), read ``lost``. Ambiguous sightings are not symptoms: not added."""

    def __init__(self, cfg: MonitorConfig | None = None):
        self.cfg = cfg or MonitorConfig()
        self._nis: deque[float] = deque(maxlen=self.cfg.window)
        self._new: deque[bool] = deque(maxlen=self.cfg.window)
        self._refused_nis = chi2_gate(2, self.cfg.refused_prob)
        self._bound = chi2_gate(2 * self.cfg.window, self.cfg.nis_prob)
        self.run = 0  # sightings near the map in a row that nothing accepted
        self.good = 0  # accepted in a row
        self.lost = False
        self.events: list[dict] = []  # {"t_s", "state": "lost"|"recovered", "reason"}
        self.lost_s = 0.0
        self._since: float | None = None
        self.max_window_nis = 0.0

    def add(self, t_s: float, outcome: str, nis: float = 0.0, mapped: bool = True) -> bool:
        """Record one sighting; returns True when this sighting made the filter lost.
        ``mapped``: the map has confirmed landmarks (growth is only a symptom then)."""
        c = self.cfg
        if outcome == "accepted":
            self._nis.append(min(nis, self._refused_nis))
            self.run, self.good = 0, self.good + 1
        elif outcome == "refused":
            self._nis.append(self._refused_nis)
            self.run, self.good = self.run + 1, 0
        self._new.append(outcome == "new" and mapped)
        reason = None
        if len(self._nis) == c.window:
            s = sum(self._nis)
            self.max_window_nis = max(self.max_window_nis, s / c.window)
            if s > self._bound:
                reason = "nis"
        if self.run >= c.reject_run:
            reason = "rejections"
        if len(self._new) == c.window and sum(self._new) > c.growth_frac * c.window:
            reason = "growth"
        if not self.lost and reason is not None:
            self.lost, self._since = True, t_s
            self.events.append({"t_s": t_s, "state": "lost", "reason": reason})
            self.run = 0
            self._nis.clear()
            self._new.clear()
            return True
        if self.lost and self.good >= c.recover_run:
            self.lost = False
            self.lost_s += t_s - (self._since if self._since is not None else t_s)
            self.events.append({"t_s": t_s, "state": "recovered", "reason": "accepted"})
        return False

    def summary(self, t_s: float) -> dict:
        lost_s = self.lost_s + (t_s - self._since if self.lost and self._since is not None else 0)
        return {
            "lost": self.lost,
            "lost_events": sum(e["state"] == "lost" for e in self.events),
            "lost_s": lost_s,
            "max_window_nis": self.max_window_nis,
            "events": self.events[:50],
        }
