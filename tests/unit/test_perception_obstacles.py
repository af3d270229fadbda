"""Unplanned low obstacles (perception/obstacles.py): plan geometry and confirmation on synthetic
input, and the real case on images rendered by the sim's world builder: generated home seed 1,
whose book on the carpet a robot walked into (7 contacts in a 300 s run)."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

from services.robot_agent.perception.obstacles import (
    ObstacleBlob,
    ObstacleConfig,
    ObstacleDetector,
    PlanFootprints,
    RoomFloorColours,
    colour_keys,
    grow_colours,
)
from shared.codec import DecodeError
from shared.robot_model import NAO, Intrinsics
from shared.scenario import DEFAULT_SCENARIO, REPO_ROOT, load_scenario
from tests.support import require

os.environ.setdefault("MUJOCO_GL", "egl")
INTR = Intrinsics.from_fovy(320, 240, NAO.fovy_deg(320, 240))
PITCH = 0.38  # the walking head pitch (MotionConfig.walk_head_pitch_rad)


# --- pure geometry and bookkeeping -----------------------------------------------------------
def test_the_plan_explains_walls_furniture_doors_and_other_rooms():
    plan = load_scenario(DEFAULT_SCENARIO).plan()
    fp = PlanFootprints(plan)
    living = fp.room_of((2.0, 2.0))
    assert living is not None and fp.room_of((-1.0, 2.0)) is None
    assert fp.explains((2.0, 2.0), 0.15, 0.1, living) is None  # open floor
    assert fp.explains((0.08, 2.0), 0.15, 0.1, living) == "wall"
    sofa = next(f for f in plan.furniture if f.kind == "sofa")
    assert fp.explains(sofa.center_m, 0.15, 0.1, living) == "furniture"
    door = plan.doors[0]
    assert fp.explains(door.center_m, 0.15, 0.1) == "door"
    kitchen_xy = (door.center_m[0] + 1.5, door.center_m[1])
    assert fp.explains(kitchen_xy, 0.15, 0.1, living) == "other_room"
    assert fp.explains(kitchen_xy, 0.15, 0.1, fp.room_of(kitchen_xy)) is None
    assert fp.explains((-1.0, 2.0), 0.15, 0.1) == "outside"


def test_a_ray_through_a_planned_box_is_blocked_and_one_over_it_is_not():
    plan = load_scenario(DEFAULT_SCENARIO).plan()
    fp = PlanFootprints(plan)
    sofa = next(f for f in plan.furniture if f.kind == "sofa")
    cx, cy = sofa.center_m
    o = np.array([cx + 2.5, cy, 0.5])  # 1.5 m from its 2 m long front (x along the sofa)
    down = np.array([-2.5, 0.0, -0.5])  # ends on the floor at the sofa's centre
    assert fp.ray_blocked(o, down / np.linalg.norm(down), 0.98 * np.linalg.norm(down), 0.05)
    short = np.array([-1.0, 0.0, -0.5])  # ends on the floor 0.5 m in front of it
    assert not fp.ray_blocked(o, short / np.linalg.norm(short), np.linalg.norm(short), 0.05)
    # From inside a box (grown) the box itself does not block: the robot beside a wall.
    wall = plan.walls[0]
    x = 0.5 * (wall.start_m[0] + wall.end_m[0])
    y = 0.5 * (wall.start_m[1] + wall.end_m[1])
    assert not PlanFootprints(None).ray_blocked(o, down, 1.0, 0.0)
    inside = np.array([x, y + 0.08, 0.5])
    away = np.array([0.0, 1.0, -0.5]) / math.sqrt(1.25)
    assert not fp.ray_blocked(inside, away, 0.5, 0.05)


def test_grown_colours_reach_the_neighbours_and_do_not_wrap():
    lut = np.zeros(4096, bool)
    lut[(8 << 8) | (8 << 4) | 15] = True
    g = grow_colours(lut, 1).reshape(16, 16, 16)
    assert g[7:10, 7:10, 14:16].all() and g.sum() == 18  # a 3x3x2 box: level 15 is the end
    assert not g[8, 8, 0]
    assert (grow_colours(lut, 0) == lut).all()
    img = np.array([[[0x8F, 0x8F, 0xFF]]], np.uint8)
    assert colour_keys(img)[0, 0] == (8 << 8) | (8 << 4) | 15


def _blob(xy) -> ObstacleBlob:
    return ObstacleBlob((0, 0, 10, 10), (5.0, 10.0), xy, 0.03, 0.2, 80)


def test_a_candidate_is_reported_after_confirmation_only():
    det = ObstacleDetector(None, ObstacleConfig(confirm_frames=3))
    out = [det.update(0.1 * k, [_blob((1.0 + 0.01 * k, 2.0))]) for k in range(5)]
    assert out[:2] == [[], []] and all(len(o) == 1 for o in out[2:])
    assert det.new_obstacles == [] and det.confirmed_count == 1
    # One frame's blob elsewhere, never seen again, is forgotten.
    det.update(0.8, [_blob((3.0, 3.0))])
    assert det.update(3.0, []) == [] and len(det._candidates) == 0
    # The first object seen again later is confirmed again, but it is not a new obstacle.
    again = [det.update(5.0 + 0.1 * k, [_blob((1.05, 2.0))]) for k in range(3)]
    assert len(again[-1]) == 1 and det.new_obstacles == [] and det.confirmed_count == 1


def test_the_room_memory_samples_distinct_views_and_keeps_rare_colours_out():
    cfg = ObstacleConfig()
    mem = RoomFloorColours(cfg)
    floor = np.full((240, 320, 3), (120, 60, 70), np.uint8)
    inset = floor.copy()
    inset[-24:, :40] = (170, 110, 120)  # 5% of the band: an inset square of the carpet
    book = floor.copy()
    book[-24:, 100:140] = (30, 110, 60)  # a book in the band, 2 views of 100
    for _ in range(20):
        mem.update(floor, 0, (0.0, 0.0, 0.0), 0.0, 24)  # standing still: one sample only
    assert mem.views(0) == 1 and mem.views(1) == 0
    for k in range(100):
        img = book if k in (50, 51) else inset if k % 5 == 0 else floor
        mem.update(img, 0, (0.15 * (k + 1), 0.0, 0.0), 0.0, 24)
    lut = mem.lut(0)
    key = colour_keys(np.array([[[120, 60, 70], [170, 110, 120], [30, 110, 60]]], np.uint8))[0]
    assert mem.views(0) == 101 and lut[key[0]] and lut[key[1]] and not lut[key[2]]
    assert not mem.lut(1).any()


def test_config_is_validated():
    for bad in (
        {"min_area_px": 0},
        {"max_height_m": 0.0},
        {"min_strong_frac": 1.5},
        {"confirm_frames": 0},
        {"plan_margin_m": -0.1},
    ):
        with pytest.raises(DecodeError):
            ObstacleConfig(**bad)


# --- the real case: sim-rendered frames of generated home seed 1 -----------------------------
mujoco = pytest.importorskip("mujoco")
world_mod = pytest.importorskip("services.sim.world")

from services.robot_agent.perception import (  # noqa: E402
    FloorColours,
    HazardDetector,
    PerceptionConfig,
    locate_full,
)
from services.robot_agent.perception.teammates import TeammateMask  # noqa: E402

FAR = (20.0, 20.0)  # where the teammate stands when it is not part of the view


# The homes these views were made in: generated seeds 1 and 3 as the generator drew them
# before its appearance catalogue (issue 19), kept as files so the views stay where the
# book is (the generator's homes of a seed change when it does).
SCENES = REPO_ROOT / "tests" / "scenarios"


def _home(seed: int):
    sc = load_scenario(SCENES / f"generated_seed{seed}_v1.toml")
    try:
        w = world_mod.build_world(sc, ["nao1", "nao2"])
        renderer = mujoco.Renderer(w.model, 240, 320)
    except Exception as exc:  # noqa: BLE001 - no EGL on this machine
        require(False, f"cannot render: {exc}")
    yield sc, w, renderer, mujoco.MjData(w.model)
    renderer.close()


@pytest.fixture(scope="module")
def home():
    yield from _home(1)  # carpet with inset squares; the book at (2.44, 1.36)


@pytest.fixture(scope="module")
def home3():
    yield from _home(3)  # a wood floor; the book in the middle of the room, near the start


def _render(home, xy, yaw, mate=FAR, mate_yaw=0.0):
    _, w, renderer, data = home
    data.qpos[:] = 0.0
    for rid, (p, a) in (("nao1", (xy, yaw)), ("nao2", (mate, mate_yaw))):
        ri = w.robots[rid]
        data.qpos[ri.qpos["x"]], data.qpos[ri.qpos["y"]], data.qpos[ri.qpos["yaw"]] = *p, a
    data.qpos[w.robots["nao1"].qpos["head_pitch"]] = PITCH
    mujoco.mj_forward(w.model, data)
    renderer.update_scene(data, camera=w.robots["nao1"].camera)
    return renderer.render().copy()


def _walk(home, end_xy, yaw, frames=16, step_m=0.03, mate=FAR, use_mask=True, use_hazards=True):
    """Frames walking straight to ``end_xy``: the floor's colours are learnt on the way (as in
    the agent); returns (confirmed positions of the last frame, every confirmed position)."""
    sc = home[0]
    # Short walks: 5 views of the floor, 2.5 cm apart, before anything is reported (the agent
    # waits for 10, 10 cm apart; test_the_agent_keeps_clear_of_the_book_it_sees has those).
    cfg = ObstacleConfig(warmup_views=5, view_step_m=0.025)
    obst = ObstacleDetector(sc.plan("nao1"), cfg, PerceptionConfig())
    floor, hazards = FloorColours(), HazardDetector()
    mask = TeammateMask("nao1")
    found, last = [], []
    for k in range(frames):
        back = step_m * (frames - 1 - k)
        xy = (end_xy[0] - back * math.cos(yaw), end_xy[1] - back * math.sin(yaw))
        pose, t = (xy[0], xy[1], yaw), 0.1 * k
        img = _render(home, xy, yaw, mate)
        floor.update(img)
        boxes, xys = [], []
        if use_hazards:
            for d in hazards.detect(img, t):
                boxes.append(d.bbox)
                loc = locate_full(d, pose, 0.0, PITCH, INTR)
                if loc is not None:
                    xys.append(tuple(loc.xy))
        if use_mask:
            mask.update("nao2", t, mate[0], mate[1], np.diag([1e-4, 1e-4]))
            boxes += list(mask.boxes(t, pose, 0.0, PITCH, INTR).values())
        blobs = obst.find(img, floor.lut, pose, 0.0, PITCH, INTR, boxes, xys, floor.rows_px)
        last = obst.update(t, blobs)
        found += last
    return last, found


def _obj(home, name):
    return next(o for o in home[0].objects if o.name == name)


def test_the_book_ahead_is_found_within_15_cm(home):
    book = _obj(home, "book-1").center_m
    for dist_m in (1.0, 1.6):
        last, found = _walk(home, (book[0] + dist_m, book[1]), math.pi)
        assert last, f"no obstacle confirmed from {dist_m} m"
        errs = [math.dist(xy, book) for xy in found]
        assert max(errs) < 0.15, errs


def test_the_book_on_a_wood_floor_is_found_within_15_cm(home3):
    book = _obj(home3, "book-1").center_m
    last, found = _walk(home3, (book[0] - 1.2, book[1] + 0.2), -0.15)
    assert last and max(math.dist(xy, book) for xy in found) < 0.15, found


def test_the_book_seen_across_the_view_is_found(home):
    book = _obj(home, "book-1").center_m
    xy = (book[0] + 0.9, book[1] - 0.5)  # off the image centre, at an angle
    last, _ = _walk(home, xy, math.atan2(book[1] - xy[1], book[0] - xy[0]) + 0.3)
    assert last and min(math.dist(p, book) for p in last) < 0.15, last


@pytest.mark.parametrize(
    "xy,yaw",
    [
        ((4.6, 3.4), -0.3),  # open carpet with its inset squares, a wall far ahead
        ((2.0, 1.2), math.pi / 2),  # the coffee table (misaligned: 20 deg off the plan)
        ((5.2, 3.2), 0.0),  # the inner wall 1 m ahead
    ],
    ids=["empty_floor", "planned_table", "wall"],
)
def test_floor_plan_furniture_and_walls_give_no_obstacle(home, xy, yaw):
    _, found = _walk(home, xy, yaw)
    assert found == [], found


def test_a_teammate_gives_no_obstacle(home):
    _, found = _walk(home, (5.0, 3.0), math.pi, mate=(3.9, 3.0))
    assert found == [], found
    # Without its mask the teammate is still no low obstacle (it is tall), so the mask is
    # a second guard, not the only one.
    _, unmasked = _walk(home, (5.0, 3.0), math.pi, mate=(3.9, 3.0), use_mask=False)
    assert unmasked == [], unmasked


def test_hazard_classes_are_not_obstacles_even_without_the_detector(home):
    """A plate and a standing bottle ahead: their colours are the hazard detector's."""
    plate, bottle = _obj(home, "plate-2").center_m, _obj(home, "bottle-2").center_m
    _, found = _walk(home, (4.6, 1.9), math.pi, use_hazards=False)
    assert all(math.dist(p, q) > 0.4 for p in found for q in (plate, bottle)), found


def test_the_doorway_shows_the_other_floor_but_gives_no_obstacle(home):
    """From the kitchen tiles, the living room's carpet through the door is all not-floor."""
    door = home[0].plan().doors[0].center_m
    _, found = _walk(home, (door[0] + 0.9, door[1]), math.pi)
    assert found == [], found


def test_the_agent_keeps_clear_of_the_book_it_sees(home):
    """AgentCore end to end on rendered frames: the book becomes a confirmed floor object of
    kind "obstacle", a keep-out disc for the planner and a virtual echo ahead for Algorithm 3."""
    from services.robot_agent.config import AgentConfig
    from services.robot_agent.core import AgentCore
    from shared.messages import CameraFrame, OdometryIncrement

    book = _obj(home, "book-1").center_m
    xy = (book[0] + 0.8, book[1])
    step, n = 0.105, 20  # a walk of 2 m to 0.8 m from the book (10 warm-up views first)
    start = (xy[0] + step * (n - 1), xy[1])
    core = AgentCore("nao1", AgentConfig(), start, math.pi, home[0].plan("nao1"))
    assert core._object_virtual_sonar(None, None, True) == (None, None)
    for k in range(n):
        here = (start[0] - step * k, start[1])
        if k:
            core.on_odometry(
                OdometryIncrement("nao1", 2 * k, 0.1 * k, step, 0.0, 0.0, 0.0, 0.0, 0.0)
            )
        frame = CameraFrame(
            "nao1",
            2 * k,
            0.1 * k,
            0.0,
            PITCH,
            NAO.fovy_deg(320, 240),
            (0.05, 0.0, 0.52),
            _render(home, here, math.pi),
        )
        core.on_camera(frame)
    objs = [o for o in core.floor_objects.objects(confirmed_only=True) if o.kind == "obstacle"]
    assert len(objs) == 1 and math.dist((objs[0].x_m, objs[0].y_m), book) < 0.15, objs
    assert any(math.dist(d[:2], book) < 0.15 for d in core.keep_out_discs())
    left, right = core._object_virtual_sonar(None, None, True)
    # An echo in the walking corridor, nearer than the book's centre (its edge and margin).
    assert min(r for r in (left, right) if r is not None) < math.dist(xy, book)
    assert any("Unplanned obstacle" in line for line in core._pending_info)
