"""The feature map on a repetitive floor. A wooden floor's rings repeat every ~8 cm and their
corners look alike. With the old fixed 0.12-m gate and the nearest descriptor, a sighting seen
a few centimetres off (a small pose or projection error) often joined the ring next to its own,
so a whole frame shifted by one period. The new gate (under half the period, growing with
range up to ``merge_radius_m``) and the refusal of a sighting with two look-alike points in its
gate keep it from joining a neighbouring ring."""

from __future__ import annotations

import numpy as np
import pytest

from services.robot_agent.perception.features import (
    FeatureConfig,
    FeatureMap,
    MapPoint,
    pixels_to_robot_floor,
)
from shared.codec import DecodeError
from shared.robot_model import Intrinsics

PERIOD_M = 1 / 12  # the sim's wood ring period (services/sim/textures.py)
INTR = Intrinsics.from_fovy(160, 120, 47.6)
PITCH = 0.4
OLD = FeatureConfig(merge_radius_m=0.12, gate_base_m=0.12, gate_per_m2=0.0, repeat_margin_bits=0)


def _noisy(rng, proto: np.ndarray, bits: int) -> np.ndarray:
    d = proto.copy()
    for b in rng.choice(256, bits, replace=False):
        d[b // 8] ^= np.uint8(1 << (b % 8))
    return d


def _keypoints(rng, n: int = 80):
    """Pixels whose floor points (pose 0) lie 0.4-2.5 m ahead, and those floor points."""
    uv = np.column_stack([rng.uniform(10, 150, 600), rng.uniform(40, 118, 600)]).astype(np.float32)
    rel, ok = pixels_to_robot_floor(uv, 0.0, PITCH, INTR)
    r = np.hypot(*rel.T)
    keep = np.nonzero(ok & (r > 0.4) & (r < 2.5))[0][:n]
    return uv[keep], rel[keep]


def _add(fm: FeatureMap, xy, desc) -> int:
    p = MapPoint(fm._next, np.asarray(xy, float).copy(), desc)
    fm._next += 1
    fm.points[p.id] = p
    fm._append(p)
    return p.id


def _walk_over_rings(cfg: FeatureConfig, offset_m: float, repetitive: bool, seed: int = 5):
    """Each keypoint's corner and its rings 1 and 2 periods before and after it (along x, the
    walking direction) are in the map; the frame is seen from a pose estimate ``offset_m``
    ahead. Counts of sightings joined to their own point, to another ring, and refused."""
    rng = np.random.default_rng(seed)
    uv, rel = _keypoints(rng)
    own, wrong, refused = 0, 0, 0
    for k in range(len(uv)):
        fm = FeatureMap(cfg)
        proto = rng.integers(0, 256, 32, dtype=np.uint8)
        mine = _add(fm, rel[k], _noisy(rng, proto, 8))
        rings = set()
        for j in (-2, -1, 1, 2):
            d = _noisy(rng, proto, 8) if repetitive else rng.integers(0, 256, 32, dtype=np.uint8)
            rings.add(_add(fm, rel[k] + (j * PERIOD_M, 0.0), d))
        obs = fm.update(
            1.0, uv[k : k + 1], _noisy(rng, proto, 8)[None], (offset_m, 0, 0), 0.0, PITCH, INTR
        )
        refused += fm.refused
        if obs and obs[0].point_id == mine:
            own += 1
        elif obs and obs[0].point_id in rings:
            wrong += 1
    return own, wrong, refused, len(uv)


@pytest.mark.parametrize("offset_m", [0.02, 0.03])
def test_old_gate_joins_the_next_ring_on_a_repetitive_floor(offset_m):
    own, wrong, _, n = _walk_over_rings(OLD, offset_m, repetitive=True)
    assert wrong > 0.3 * n  # the failure the new rules remove: this geometry exercises it


@pytest.mark.parametrize("offset_m", [0.0, 0.02, 0.03])
def test_new_rules_never_join_another_ring(offset_m):
    # Beyond half a period off, the nearest ring is the wrong one and no local rule can tell;
    # that is the estimator's gate's job. Under it, the old rule already went wrong.
    own, wrong, _, n = _walk_over_rings(FeatureConfig(), offset_m, repetitive=True)
    assert wrong == 0
    if offset_m == 0.0:
        assert own > 0.8 * n  # an exact re-sighting still finds its own point


def test_unique_texture_still_matches_at_range():
    # Unrelated neighbours: the nearest descriptor is the right one, nothing refused.
    own, wrong, refused, n = _walk_over_rings(FeatureConfig(), 0.0, repetitive=False)
    assert own == n and wrong == 0 and refused == 0


def test_two_look_alike_points_in_the_gate_refuse_the_sighting():
    rng = np.random.default_rng(9)
    uv, rel = _keypoints(rng)
    far = np.nonzero(np.hypot(*rel.T) > 1.5)[0][0]  # the gate there is wider than 2 cm
    uv, rel = uv[far : far + 1], rel[far : far + 1]
    proto = rng.integers(0, 256, 32, dtype=np.uint8)
    fm = FeatureMap()
    _add(fm, rel[0], _noisy(rng, proto, 6))
    _add(fm, rel[0] + (0.02, 0.0), _noisy(rng, proto, 6))
    assert fm.update(1.0, uv, _noisy(rng, proto, 6)[None], (0, 0, 0), 0.0, PITCH, INTR) == []
    assert fm.refused == 1 and len(fm.points) == 2  # neither updated nor a new point
    # One of them clearly better (the other near the descriptor gate): matched, not refused.
    fm = FeatureMap()
    best = _add(fm, rel[0], _noisy(rng, proto, 4))
    _add(fm, rel[0] + (0.02, 0.0), _noisy(rng, proto, 40))
    obs = fm.update(1.0, uv, proto[None], (0, 0, 0), 0.0, PITCH, INTR)
    assert [o.point_id for o in obs] == [best] and fm.refused == 0


def test_gate_grows_with_range_and_is_capped():
    cfg = FeatureConfig()
    # Under half the ring period at every range, wider far away than near the feet.
    assert cfg.gate_base_m + cfg.gate_per_m2 * 0.5**2 < cfg.merge_radius_m < PERIOD_M / 2
    with pytest.raises(DecodeError, match="gate_base_m"):
        FeatureConfig(gate_base_m=0.0)
    with pytest.raises(DecodeError, match="repeat_margin_bits"):
        FeatureConfig(repeat_margin_bits=-1)
