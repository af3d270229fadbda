"""FeatureMap matching (sorted-window candidates, array mirror of the map) gives exactly what
the plain observation x map-point matrix gives, including ties, pruning and reuse rules; the
array pruning drops exactly what a stable sort of the MapPoints would."""

from __future__ import annotations

import math

import numpy as np

from services.robot_agent.perception.features import FeatureConfig, FeatureMap
from shared.robot_model import Intrinsics

# The plain matrix form below has the fixed gate and no repeat refusal (the rule it was
# written against); the repetitive-texture rules are tested in test_perception_features_repeat.
FIXED_GATE = {"gate_base_m": 0.15, "gate_per_m2": 0.0, "repeat_margin_bits": 0}


def reference_match(fm: FeatureMap, world, desc, robot_xy) -> np.ndarray:
    """The matrix form the array version replaced (from the map's MapPoint objects)."""
    cfg = fm.cfg
    out = np.full(len(world), -1, np.int64)
    if not fm.points or not len(world):
        return out
    ids = np.fromiter(fm.points, np.int64, len(fm.points))
    pos = np.array([fm.points[i].xy for i in ids])
    near = np.hypot(*(pos - np.asarray(robot_xy)).T) <= cfg.max_range_m + cfg.merge_radius_m
    ids, pos = ids[near], pos[near]
    if not len(ids):
        return out
    d2 = ((world[:, None, :] - pos[None, :, :]) ** 2).sum(-1)
    oi, mi = np.nonzero(d2 <= cfg.merge_radius_m**2)
    dsc = np.array([fm.points[i].descriptor for i in ids[mi]]).reshape(-1, 32)
    ham = np.unpackbits(dsc ^ desc[oi], axis=1).sum(1)
    keep = ham <= cfg.merge_hamming
    oi, mi, ham = oi[keep], mi[keep], ham[keep]
    used: set[int] = set()
    for j in np.argsort(ham, kind="stable"):
        if out[oi[j]] < 0 and mi[j] not in used:
            out[oi[j]] = ids[mi[j]]
            used.add(int(mi[j]))
    return out


def _frame(rng, base_desc, n=120):
    """Keypoints over a small patch of floor, descriptors near a few shared prototypes (so
    that ties in Hamming distance and several candidates per observation are common)."""
    uv = np.column_stack([rng.uniform(0, 160, n), rng.uniform(70, 120, n)]).astype(np.float32)
    desc = base_desc[rng.integers(0, len(base_desc), n)].copy()
    flips = rng.integers(0, 256, (n, 4))
    for i in range(n):
        for b in flips[i]:
            desc[i, b // 8] ^= np.uint8(1 << (b % 8))
    return uv, desc


def test_array_matching_equals_matrix_matching_over_a_walk():
    rng = np.random.default_rng(7)
    intr = Intrinsics.from_fovy(160, 120, 47.6)
    fm = FeatureMap(FeatureConfig(max_points=400, merge_radius_m=0.15, **FIXED_GATE))
    base = rng.integers(0, 256, (6, 32), dtype=np.uint8)
    checked = matched = 0
    for k in range(60):
        pose = (0.02 * k, 0.01 * k, 0.05 * math.sin(k / 7))
        uv, desc = _frame(rng, base)
        # Capture what _match sees, and compare with the reference on the same map state.
        seen = {}
        orig = fm._match

        def spy(world, d, robot_xy, gate=None, orig=orig, seen=seen):
            seen["ref"] = reference_match(fm, world, d, robot_xy)
            seen["got"] = orig(world, d, robot_xy, gate)
            return seen["got"]

        fm._match = spy
        fm.update(0.1 * k, uv, desc, pose, 0.0, 0.4, intr)
        del fm._match
        np.testing.assert_array_equal(seen["got"], seen["ref"])
        checked += len(seen["got"])
        matched += int((seen["got"] >= 0).sum())
        # The array mirror stays equal to the MapPoints (positions, descriptors, order).
        n = fm._n
        assert list(fm._ids[:n]) == list(fm.points)
        np.testing.assert_array_equal(fm._pos[:n], np.array([p.xy for p in fm.points.values()]))
        np.testing.assert_array_equal(
            fm._desc[:n], np.array([p.descriptor for p in fm.points.values()])
        )
        assert list(fm._sight[:n]) == [p.sightings for p in fm.points.values()]
        assert list(fm._last[:n]) == [p.last_t_s for p in fm.points.values()]
    assert len(fm.points) <= 400  # pruning ran and the mirror followed it
    assert checked > 2000 and 0.2 * checked < matched < checked  # both outcomes exercised


def test_array_pruning_drops_what_a_stable_sort_of_the_points_drops():
    rng = np.random.default_rng(11)
    intr = Intrinsics.from_fovy(160, 120, 47.6)
    fm = FeatureMap(FeatureConfig(max_points=150, merge_radius_m=0.15, **FIXED_GATE))
    base = rng.integers(0, 256, (6, 32), dtype=np.uint8)
    drops: list[int] = []
    orig = fm._prune
    for k in range(40):

        def spy(orig=orig):
            # The reference: every point after this frame's update, weakest first by a stable
            # sort on (sightings, last seen), the excess dropped, the rest in map order.
            extra = len(fm.points) - fm.cfg.max_points
            weak = sorted(fm.points.values(), key=lambda p: (p.sightings, p.last_t_s))
            dropped = {p.id for p in weak[: max(extra, 0)]}
            expected = [pid for pid in fm.points if pid not in dropped]
            orig()
            assert list(fm.points) == expected
            assert list(fm._ids[: fm._n]) == expected
            assert fm._row == {pid: i for i, pid in enumerate(expected)}
            np.testing.assert_array_equal(
                fm._pos[: fm._n], np.array([fm.points[i].xy for i in expected])
            )
            drops.append(len(dropped))

        fm._prune = spy
        uv, desc = _frame(rng, base, n=60)
        fm.update(0.1 * (k // 3), uv, desc, (0.03 * k, 0.0, 0.0), 0.0, 0.4, intr)  # tied times
        del fm._prune
    assert sum(d > 0 for d in drops) > 20  # the cap was hit on most frames
