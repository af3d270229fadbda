"""The team map's grid merge (services/team_map/merge.py) on synthetic grids."""

from __future__ import annotations

import numpy as np
import pytest

from services.team_map.config import TeamMapConfig
from services.team_map.merge import (
    UNKNOWN,
    MapMerger,
    RobotGrid,
    cells_to_logodds,
    logodds_to_cells,
    merge,
    pose_weight,
    snapshot_arrays,
    union_lattice,
)
from shared.codec import DecodeError
from shared.messages import MergedMap

FREE, OCC = 20, 234  # P(occupied) ~ 0.08 and ~ 0.92 on the wire


def grid(rid, cells, origin=(0.0, 0.0), res=0.1, t=1.0, trace=0.0):
    return RobotGrid(rid, t, origin, res, np.asarray(cells, np.uint8), trace)


def test_disjoint_halves_give_the_union():
    a = np.full((10, 20), UNKNOWN, np.uint8)
    b = a.copy()
    a[:, :10] = FREE
    b[:, 10:] = FREE
    b[5, 15] = OCC
    m = merge([grid("a", a), grid("b", b)])
    assert m.lattice.shape == (10, 20)
    assert m.observed.all()
    cells = m.cells()
    assert (cells[:, :10] == FREE).all()  # one robot's cells come through unchanged
    assert cells[5, 15] > 200
    assert m.observed_by[0][:, :10].all() and not m.observed_by[0][:, 10:].any()
    assert m.free_by[1].sum() == 10 * 10 - 1


def test_conflicting_cells_follow_the_better_localized_robot():
    a = np.full((4, 4), OCC, np.uint8)
    b = np.full((4, 4), FREE, np.uint8)
    sure, unsure = 0.0001, 0.5  # trace of P_xy, m^2
    m = merge([grid("a", a, trace=sure), grid("b", b, trace=unsure)])
    assert (m.cells() > 127).all()
    m = merge([grid("a", a, trace=unsure), grid("b", b, trace=sure)])
    assert (m.cells() < 127).all()
    # equally sure robots that agree reinforce each other
    m = merge([grid("a", b, trace=sure), grid("b", b, trace=sure)])
    assert (m.cells() < FREE).all()


def test_weights_from_covariance():
    assert pose_weight(0.0, 0.1) == 1.0
    assert pose_weight(0.01, 0.1) == pytest.approx(0.5)
    assert pose_weight(0.03, 0.1) == pytest.approx(0.25)
    assert pose_weight(None, 0.1, missing=0.3) == 0.3
    m = merge(
        [grid("b", np.full((2, 2), FREE), trace=0.01), grid("a", np.full((2, 2), FREE), trace=None)]
    )
    assert m.robots == ["a", "b"] and m.weights == pytest.approx([0.5, 0.5])
    lo, _ = cells_to_logodds(np.full((2, 2), FREE, np.uint8))
    assert m.logodds == pytest.approx(lo * 1.0)  # 0.5 + 0.5 of the same evidence


def test_different_origins_and_resolutions():
    a = np.full((10, 10), FREE, np.uint8)  # [0,1] x [0,1]
    b = np.full((10, 10), OCC, np.uint8)  # [2,3] x [1,2]
    m = merge([grid("a", a), grid("b", b, origin=(2.0, 1.0))])
    assert m.lattice.origin_m == (0.0, 0.0)
    assert m.lattice.shape == (20, 30)
    cells = m.cells()
    assert (cells[:10, :10] == FREE).all()
    assert (cells[10:20, 20:30] > 200).all()
    assert (cells[:10, 20:] == UNKNOWN).all() and (cells[10:, :20] == UNKNOWN).all()
    # a coarser grid is sampled at the finer lattice's cell centres
    c = np.full((2, 2), OCC, np.uint8)  # 0.5 m cells over [0,1] x [0,1]
    c[0, 0] = FREE
    m = merge([grid("a", a), grid("c", c, res=0.5)])
    assert m.lattice.resolution_m == 0.1 and m.lattice.shape == (10, 10)
    assert m.observed_by[1].all()
    assert m.free_by[1][:5, :5].all() and not m.free_by[1][5:, :].any()


def test_union_lattice_with_offset_origin():
    lat = union_lattice([grid("a", np.zeros((5, 5))), grid("b", np.zeros((5, 5)), (-0.3, 0.2))])
    assert lat.origin_m == (-0.3, 0.0)
    assert lat.shape == (7, 8)


def test_encoding_round_trip():
    lo = np.array([[-3.0, 0.0], [2.5, 0.0]], np.float32)
    obs = np.array([[True, True], [True, False]])
    cells = logodds_to_cells(lo, obs)
    assert cells[1, 1] == UNKNOWN and cells[0, 1] == 127
    msg = MergedMap.from_cells(12.0, (1.0, -2.0), 0.05, cells, ["a"], [0.7], [11.5])
    back = MergedMap.decode(msg.encode())
    assert (back.cells() == cells).all() and back.observed_cells == 3
    with pytest.raises(DecodeError):
        MergedMap(1.0, 0, 0, 0.05, 2, 2, "bm90IHpsaWI=", []).cells()
    with pytest.raises(DecodeError):
        MergedMap(1.0, 0, 0, 0.05, 2, 2, "", ["a"], [], [])


def test_merger_tracks_first_free_times_and_growth():
    mm = MapMerger()
    a = np.full((4, 4), UNKNOWN, np.uint8)
    a[0, 0] = FREE
    mm.add_grid(grid("a", a, t=2.0, trace=None))
    mm.merge()
    a2 = a.copy()
    a2[0, 1] = FREE
    mm.add_grid(grid("a", a2, t=4.0, trace=None))
    mm.add_grid(grid("a", a, t=3.0, trace=None))  # late and older: ignored
    mm.add_grid(grid("b", np.full((2, 2), FREE, np.uint8), origin=(0.4, 0.0), t=5.0, trace=None))
    m = mm.merge()
    assert m.lattice.shape == (4, 6)
    ff = mm.first_free_stack(m.robots)
    assert ff[0][0, 0] == 2.0 and ff[0][0, 1] == 4.0 and np.isinf(ff[0][1, 1])
    assert ff[1][0, 4] == 5.0 and np.isinf(ff[1][0, 0])
    snap = snapshot_arrays(m, mm, 0.4)
    assert snap["first_free_s"].shape == (2, 4, 6) and list(snap["robots"]) == ["a", "b"]
    assert m.weights == [0.5, 0.5]  # no pose heard yet: missing_pose_weight
    mm.set_pose("b", 0.01)
    assert mm.merge().weights[1] == pytest.approx(0.5)


def test_config_checks():
    TeamMapConfig()
    with pytest.raises(DecodeError):
        TeamMapConfig(sigma0_m=0.0)
    with pytest.raises(DecodeError):
        TeamMapConfig(zlib_level=0)
