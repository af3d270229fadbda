"""What an agent keeps does not grow with the length of the run (issue #22, item 2): one test
per bound, on synthetic data standing for a long patrol (many more frames than any bound)."""

from __future__ import annotations

import math

import numpy as np

from services.robot_agent.mapping import FloorObjects, OccupancyGrid
from services.robot_agent.perception import FeatureConfig, FeatureMap, HazardTracker
from services.robot_agent.perception.config import PerceptionConfig
from services.robot_agent.perception.placement import PlacementConfig, PlacementValidator
from shared.scenario import DEFAULT_SCENARIO, load_scenario
from tests.support.synthetic import default_intrinsics

INTR = default_intrinsics()


def test_the_feature_map_and_its_arrays_stay_within_max_points():
    cfg = FeatureConfig(max_points=150)
    fm = FeatureMap(cfg)
    rng = np.random.default_rng(0)
    for k in range(300):  # every frame new texture: 40 new points a frame, 12 000 in all
        uv = np.column_stack([rng.uniform(0, 320, 40), rng.uniform(150, 240, 40)])
        desc = rng.integers(0, 256, (40, 32), dtype=np.uint8)
        pose = (0.04 * k, 0.0, 0.0)  # a 12 m walk
        fm.update(0.1 * k, uv.astype(np.float32), desc, pose, 0.0, 0.4, INTR)
        assert len(fm.points) <= cfg.max_points
    assert len(fm.points) == cfg.max_points
    # The row arrays grow by doubling up to the cap and then stay (no growth with time).
    assert len(fm._ids) <= 2 * (cfg.max_points + 40)
    assert fm._n == len(fm.points)


def test_the_occupancy_grid_is_the_plans_size_whatever_it_sees():
    g = OccupancyGrid.for_plan(load_scenario(DEFAULT_SCENARIO).plan())
    shape = g.logodds.shape
    rng = np.random.default_rng(1)
    for k in range(100):
        pose = (rng.uniform(0.5, 5.5), rng.uniform(0.5, 4.5), rng.uniform(-math.pi, math.pi))
        ends = rng.uniform(-4, 4, (40, 2))  # far beyond the walls too
        g.update_camera(pose, ends[:10], ends, 0.1 * k)
        g.update_sonar(pose, float(rng.uniform(0.3, 2.5)), None, 0.1 * k)
    assert g.logodds.shape == g.observed.shape == g.free_since_s.shape == shape
    assert int(g.observed.max()) <= 65000  # a saturating counter, not a growing one


def test_placement_evidence_is_capped_per_piece():
    plan = load_scenario(DEFAULT_SCENARIO).plan()
    cfg = PlacementConfig(max_points_per_piece=500)
    v = PlacementValidator(plan, cfg)
    free = [f for f in plan.furniture if not v._furniture[f.name].against_wall]
    f = (free or plan.furniture)[0]
    rng = np.random.default_rng(2)
    for _ in range(400):  # 400 frames of 10 boundary points on the piece's planned outline
        t = rng.uniform(-0.5, 0.5, 10)
        pts = np.column_stack(
            [f.center_m[0] + t * f.size_m[0], f.center_m[1] + 0.5 * f.size_m[1] * np.ones(10)]
        )
        v.add_obstacle_points(pts)
    ev = v._furniture[f.name]
    held = sum(len(p) for p in ev.points)
    assert held == ev.n and 0 < held <= cfg.max_points_per_piece
    assert v.fit(f.name) is not None  # still judged on what it holds


def test_one_frame_noise_leaves_no_tracks_behind():
    cfg = PerceptionConfig()
    tr = HazardTracker(cfg, "nao1")
    cov = np.diag([0.01, 0.01])
    for k in range(1000):  # a false detection somewhere new on every frame, 100 s
        tr.update(0.1 * k, [("bottle", _place(k), cov)])
    # Only the tentative tracks of the last confirm window are kept.
    window = cfg.track_confirm_window_s
    assert len(tr.tracks()) <= window / 0.1 + 2
    # A real object seen on every frame for as long is one track, not one per frame.
    for k in range(1000, 1500):
        tr.update(0.1 * k, [("bottle", np.array([3.0, 3.0]), cov)])
    assert len([t for t in tr.tracks() if math.dist(t.xy, (3.0, 3.0)) < 0.5]) == 1


def test_tentative_floor_objects_are_forgotten():
    fo = FloorObjects()
    for k in range(2000):
        fo.observe(0.1 * k, [("bottle", tuple(_place(k)))])
    assert len(fo.objects()) <= fo.cfg.tentative_s / 0.1 + 2
    assert fo.objects(confirmed_only=True) == []
    for k in range(2000, 4000):
        fo.observe(0.1 * k, [("bottle", (3.0, 3.0))])
    assert len(fo.objects(confirmed_only=True)) == 1


def _place(k: int) -> np.ndarray:
    """A new place for every k, 1 m from any other (beyond every merge radius)."""
    return np.array([10.0 + k % 40, 10.0 + k // 40], float)


def test_teammates_out_of_view_cost_no_projection_and_change_no_box():
    """A fleet's teammates mostly stand out of view: the mask projects the rims of those that
    may reach the image only, and finds exactly the boxes of projecting every one."""
    from services.robot_agent.perception.teammates import TeammateMask

    rng = np.random.default_rng(5)
    for trial in range(20):
        mask = TeammateMask("nao1")
        for k in range(31):
            xy = rng.uniform(-6, 6, 2)
            mask.update(f"nao{k + 2}", 1.0, float(xy[0]), float(xy[1]), [0.01, 0, 0, 0.01])
        pose = (0.0, 0.0, float(rng.uniform(-math.pi, math.pi)))
        yaw, pitch = float(rng.uniform(-0.6, 0.6)), float(rng.uniform(0.0, 0.5))
        got = mask.boxes(1.2, pose, yaw, pitch, INTR)
        projected = len(mask._in_view(mask.discs(1.2), *_camera(pose, yaw, pitch), INTR))
        mask._in_view = lambda d, *a: d  # project every teammate
        assert mask.boxes(1.2, pose, yaw, pitch, INTR) == got, trial
        assert len(got) <= projected < 31  # some out of view, none in view skipped


def _camera(pose, yaw, pitch):
    """(R, t) of the optical frame in the world, as TeammateMask.boxes computes them."""
    from shared.robot_model import base_to_world, camera_in_base

    r_wb, t_wb = base_to_world(*pose)
    r_bc, t_bc = camera_in_base(yaw, pitch)
    return r_wb @ r_bc, r_wb @ t_bc + t_wb


def test_sim_timings_hold_the_newest_values_and_count_them_all():
    from services.sim.output import Timings, summary_ms

    ring = Timings(keep=100)
    for k in range(10_000):  # a long run: a hundred times the ring
        ring.append(float(k))
        assert len(ring) <= 100
    assert len(ring._a) == 100  # the storage stopped growing at the cap
    assert ring.values().tolist() == [float(k) for k in range(9_900, 10_000)]  # oldest first
    s = summary_ms(ring)
    assert s["n"] == 10_000 and s["max"] == 9_999.0 and s["mean"] == 4_999.5  # every value
    assert s["p50"] == 9_949.5  # the percentiles are of the held (newest) values
    # Below the cap a ring is the plain list it replaced.
    short = Timings(keep=100)
    vals = [0.5 * k for k in range(37)]
    for v in vals:
        short.append(v)
    assert summary_ms(short) == summary_ms(vals)


def test_sim_truth_rows_go_to_the_file_not_to_memory(tmp_path):
    from services.sim.output import TruthLog
    from shared.tum import read_tum, write_tum

    log = TruthLog(tmp_path, ["nao1"])
    rows = [(0.05 * k, 1.0 + 0.01 * k, 2.0, 0.3, 0.001 * k) for k in range(5000)]
    for r in rows:
        log.add("nao1", *r)
    assert not hasattr(log, "trajectories") and log.rows == {"nao1": 5000}
    log.close()
    # Byte for byte what the whole-run writer made from rows held in memory.
    a = np.asarray(rows)
    write_tum(tmp_path / "whole.tum", a[:, 0], a[:, 1], a[:, 2], a[:, 4], z=a[:, 3])
    assert (tmp_path / "truth_nao1.tum").read_bytes() == (tmp_path / "whole.tum").read_bytes()
    assert len(read_tum(tmp_path / "truth_nao1.tum")[0]) == 5000
    assert TruthLog(None, ["nao1"])._files == {}  # no folder: nothing kept


def test_sim_config_refuses_an_empty_timing_ring():
    import pytest

    from services.sim.config import SimConfig
    from shared.codec import DecodeError

    with pytest.raises(DecodeError, match="timing_keep_ticks"):
        SimConfig(timing_keep_ticks=0)


def test_a_viewer_far_behind_holds_at_most_a_ring_of_each_stream():
    """Through the viewer's ring channel, a stream the worker does not read for a while keeps
    its newest samples only (a real Zenoh session, local delivery, no network)."""
    import json

    import zenoh

    from services.viewer.__main__ import stream_keys
    from services.viewer.channels import ChannelPump
    from shared import keys

    assert keys.sensors_all() in stream_keys() and keys.clock() in stream_keys()
    assert keys.hazards_all() not in stream_keys()  # never dropped: FIFO
    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps("peer"))
    cfg.insert_json5("listen/endpoints", "[]")
    cfg.insert_json5("scouting/multicast/enabled", "false")
    got: list[bytes] = []
    with zenoh.open(cfg) as s:
        sub = s.declare_subscriber("home/test/stream", zenoh.handlers.RingChannel(16))
        pump = ChannelPump(lambda k, e: None)
        pump.add(sub, lambda k, p: got.append(p), ring=16)
        pub = s.declare_publisher("home/test/stream")
        for i in range(1000):  # the worker is not reading: a viewer starved for a while
            pub.put(i.to_bytes(2, "big"))
        pump.sweep()
    assert len(got) == 16  # not 1000 held
    assert [int.from_bytes(p, "big") for p in got] == list(range(984, 1000))  # the newest
    assert pump.ring_full == 1


def test_the_estimators_cost_and_history_stay_within_their_caps():
    from services.robot_agent.estimator import agent as est_mod

    rows = est_mod._Rows(keep=50, width=3)
    for k in range(500):
        rows.append([0.1 * k, 1.0, 2.0])
    assert len(rows) == 50 and rows.full and rows._a.shape == (50, 3)
    assert rows.tolist()[0] == [0.0, 1.0, 2.0] and rows.tolist()[-1][0] == 0.1 * 49  # first ones
    # The per-frame cost is a ring of the newest frames (shared.timings), bounded.
    e = _estimator()
    assert e._cost_s.keep == e._cpu_s.keep == est_mod.FRAME_COST_KEEP
    for _ in range(3):
        e._cost_s.append(0.001)
    assert e.report()["frame_cost_ms"]["max"] == 1.0


def _estimator():
    from services.robot_agent.config import AgentConfig
    from services.robot_agent.core import AgentCore

    sc = load_scenario(DEFAULT_SCENARIO)
    r = sc.robots[0]
    core = AgentCore(r.id, AgentConfig(), r.start_m, math.radians(r.start_yaw_deg), sc.plan())
    return core.ekf
