"""The camera frame's stages (frame_pipeline) and the safety geometry (safety) in isolation,
on synthetic inputs: alerts from tracker events (a retraction as "gone"), the misplaced toy's
republish cadence, the teammate line's cadence, virtual sonar and keep-out discs."""

import math

import numpy as np
import pytest

from services.robot_agent import safety
from services.robot_agent.frame_pipeline import (
    Console,
    FrameContext,
    MisplacedPublication,
    PlacementStage,
    TeammateStage,
    make_alert,
    robot_to_world,
    track_alert,
)
from services.robot_agent.mapping.objects import FloorObjectsConfig
from services.robot_agent.perception import PlacementEvent, Track, TrackEvent
from services.robot_agent.perception.teammates import TeammateMask
from shared.messages import CameraFrame, Hazard
from shared.robot_model import NAO


def camera_frame(tick: int, t_s: float) -> CameraFrame:
    img = np.zeros((24, 32, 3), np.uint8)
    return CameraFrame("nao1", tick, t_s, 0.0, 0.38, NAO.fovy_deg(32, 24), (0.05, 0.0, 0.52), img)


def event(kind="fire", seq=0, retract=False, console=()):
    return TrackEvent(
        alert_id="nao1-3",
        seq=seq,
        hazard_type=kind,
        xy=(1.5, 2.5),
        cov=np.diag([0.01, 0.02]),
        confidence=0.8,
        observations=6,
        is_new=seq == 0,
        console=console,
        t_s=4.0,
        retract=retract,
    )


# --- tracks -----------------------------------------------------------------------------
def test_a_track_event_becomes_a_seen_alert_of_its_frame():
    a = track_alert("nao1", camera_frame(80, 4.0), event(seq=2))
    assert a is not None
    assert (a.robot_id, a.alert_id, a.seq, a.tick, a.t_s) == ("nao1", "nao1-3", 2, 80, 4.0)
    assert (a.hazard_type, a.x_m, a.y_m, a.status) == ("fire", 1.5, 2.5, "seen")
    assert a.cov == [0.01, 0.0, 0.0, 0.02] and a.confidence == 0.8 and a.observations == 6


def test_a_retraction_withdraws_the_alert_and_a_red_object_gives_none():
    line = "Fire hazard nao1-3 withdrawn: texture analysis says red object"
    a = track_alert("nao1", camera_frame(90, 4.5), event(seq=3, retract=True, console=(line,)))
    assert a is not None
    assert (a.alert_id, a.seq, a.status) == ("nao1-3", 3, "gone")
    assert a.confidence == 0.0 and a.info == line
    assert track_alert("nao1", camera_frame(90, 4.5), event(kind="red_object")) is None


def test_make_alert_symmetrises_the_covariance():
    a = make_alert(
        "nao1",
        camera_frame(1, 0.05),
        "nao1-p1",
        0,
        "misplaced_object",
        (1, 2),
        np.array([[1.0, 0.2], [0.0, 1.0]]),
        0.7,
        1,
        info="x",
    )
    assert a.cov == [1.0, 0.1, 0.1, 1.0] and a.info == "x"


# --- placement --------------------------------------------------------------------------
def test_misplaced_publication_waits_for_new_evidence_and_the_period():
    pub = MisplacedPublication("nao1-p1", "toy far from its place")
    assert pub.due(1.0, 3, 2.0)  # never published: now
    assert pub.publish(1.0, 3) == 0
    assert not pub.due(1.5, 3, 2.0)  # no new observation
    assert not pub.due(2.5, 4, 2.0)  # new evidence, but within the period
    assert pub.due(3.0, 4, 2.0)
    assert pub.publish(3.0, 4) == 1 and (pub.last_t_s, pub.observations) == (3.0, 4)


class FakeTracker:
    def __init__(self, tracks):
        self._tracks = tracks

    def tracks(self, kind=None, confirmed_only=False):
        return [t for t in self._tracks if kind is None or t.kind == kind]


class FakeValidator:
    """Every toy is misplaced (once checked); no furniture evidence."""

    def __init__(self):
        from services.robot_agent.perception.placement import PlacementConfig

        self.cfg = PlacementConfig()
        self.checked = 0

    def check_object(self, kind, xy):
        self.checked += 1
        return PlacementEvent("misplaced_object", kind, tuple(xy), "toy misplaced", "WARNING: toy")

    def add_obstacle_points(self, world):
        return []


def test_the_misplaced_toy_is_checked_once_and_republished_as_evidence_grows():
    toy = Track(7, "toy", np.array([3.0, 1.0]), np.eye(2) * 0.01, 0.0, 0.0, {"toy": 3})
    validator = FakeValidator()
    stage = PlacementStage("nao1", validator, FakeTracker([toy]), republish_s=2.0)
    none = np.zeros((0, 2))

    def run(tick, t_s):
        ctx = FrameContext.of(camera_frame(tick, t_s), np.zeros(3), np.eye(3) * 1e-4)
        return stage.run(ctx, none, np.eye(3) * 1e-4)

    first = run(20, 1.0)
    assert [(a.alert_id, a.seq, a.info) for a in first.alerts] == [("nao1-p1", 0, "toy misplaced")]
    assert first.console == Console((("WARNING", "WARNING: toy"),), ("toy misplaced",))
    assert not run(30, 1.5).alerts  # no new evidence
    toy.counts["toy"] = 5
    assert not run(40, 2.0).alerts  # new evidence within the period
    later = run(60, 3.0)
    assert [(a.alert_id, a.seq, a.observations) for a in later.alerts] == [("nao1-p1", 1, 5)]
    assert later.console == Console() and validator.checked == 1


def test_robot_points_turn_into_the_world_frame():
    pts = np.array([[1.0, 0.0], [0.0, 2.0]])
    world = robot_to_world((1.0, 1.0, math.pi / 2), pts)
    assert world == pytest.approx(np.array([[1.0, 2.0], [-1.0, 1.0]]))


# --- teammates --------------------------------------------------------------------------
def test_a_teammate_detection_is_counted_and_logged_every_30_s():
    stage = TeammateStage(TeammateMask("nao1"))
    assert stage.seen("nao2", "fire", 1.0) == [
        ("INFO", "Teammate nao2 in view: a fire detection on its body is not a hazard")
    ]
    assert stage.seen("nao2", "fire", 20.0) == []
    assert len(stage.seen("nao3", "plate", 20.0)) == 1
    assert len(stage.seen("nao2", "fire", 31.0)) == 1
    assert stage.detections == 4


# --- safety -----------------------------------------------------------------------------
def hazard(kind, x, y):
    return Hazard(
        f"{kind}-1", kind, "confirmed", x, y, [0.01, 0, 0, 0.01], 0.9, 3, ["nao1"], 0.0, 1.0
    )


def test_a_hazard_ahead_left_shortens_the_left_sonar_only():
    fire = hazard("fire", 1.2, 0.3)  # 1.24 m away, 14 deg left
    left, right = safety.hazard_virtual_sonar((None, 2.0), (0.0, 0.0, 0.0), [fire], 0.55, 1.0)
    assert left == pytest.approx(math.hypot(1.2, 0.3) - 1.0 + 0.55) and right == 2.0
    # Behind the robot, beyond the margin, or not in the way: no echo.
    far = [hazard("fire", -1.0, 0.0), hazard("plate", 3.0, 0.0), hazard("misplaced_object", 0.5, 0)]
    assert safety.hazard_virtual_sonar((None, None), (0, 0, 0), far, 0.55, 1.0) == (None, None)


def test_keep_out_discs_use_each_kind_s_margin_and_never_less_than_contact():
    hz = [hazard("fire", 1, 1), hazard("plate", 2, 2), hazard("misaligned_furniture", 3, 3)]
    objs = [("fire", 4.0, 4.0, 0.3), ("obstacle", 5.0, 5.0, 0.4), ("bottle", 6.0, 6.0, 0.1)]
    discs = safety.keep_out_discs(hz, objs, 1.0, 0.45, 0.25)
    want = [(1, 1, 1.0), (2, 2, 0.45), (4, 4, 1.0), (5, 5, 0.43), (6, 6, 0.25)]
    assert np.array(discs) == pytest.approx(np.array(want, float))


def test_object_discs_and_the_nearer_ranges():
    cfg = FloorObjectsConfig()
    discs = safety.object_discs([(1.0, 1.0, 0.4)], [("fire", 2.0, 0.0), ("plate", 0.0, 2.0)], cfg)
    r = NAO.body_radius_m + cfg.red_radius_m + cfg.safety_margin_m
    assert discs[:2] == [(1.0, 1.0, 0.4), (2.0, 0.0, r)]
    assert discs[2][2] == NAO.body_radius_m + cfg.object_radius_m + cfg.safety_margin_m
    assert safety.nearer_ranges((None, 1.0), (0.5, None)) == (0.5, 1.0)
    assert safety.nearer_ranges((0.4, 1.0), (0.5, 0.7)) == (0.4, 0.7)


# --- placement evidence -------------------------------------------------------------------
class RecordingValidator(FakeValidator):
    def __init__(self):
        super().__init__()
        self.points = []

    def add_obstacle_points(self, world):
        self.points.append(np.asarray(world))
        return []


class LearntFloor:
    def __init__(self, learnt):
        self.learnt = learnt


def _placement_run(stage, pts, t_s=5.0):
    ctx = FrameContext.of(camera_frame(50, t_s), np.zeros(3), np.eye(3) * 1e-4)
    return stage.run(ctx, np.asarray(pts, float), np.eye(3) * 1e-4)


def test_boundary_points_on_a_teammate_are_not_furniture_evidence():
    """A teammate standing beside the dining table: the boundary points on its body (inside
    its disc, TeammateMask.discs) do not reach the furniture fit; the table's edge does."""
    mask = TeammateMask("nao1")
    mask.update("nao2", 5.0, 8.0, 1.75, [1e-4, 0.0, 0.0, 1e-4])
    validator = RecordingValidator()
    stage = PlacementStage(
        "nao1", validator, FakeTracker([]), republish_s=2.0, teammates=mask, floor=None
    )
    body = [(8.0 + 0.15 * math.cos(a), 1.75 + 0.15 * math.sin(a)) for a in (0.5, 1.0, 1.5)]
    table = [(8.3, 2.0), (8.6, 2.0), (8.9, 2.0)]
    _placement_run(stage, body + table)  # pose (0, 0, 0): robot frame = world frame
    assert np.vstack(validator.points) == pytest.approx(np.array(table))
    assert stage.dropped_points == 3
    # An old teammate pose (beyond max_age_s) says nothing: every point is evidence.
    _placement_run(stage, body, t_s=5.0 + mask.cfg.max_age_s + 0.5)
    assert len(validator.points[-1]) == 3


def test_boundary_points_on_a_tracked_floor_object_are_not_furniture_evidence():
    """A bottle lying 0.3 m from the table's edge: its outline points (within
    object_clear_m of its confirmed track) are the bottle's; the table's edge still counts."""
    bottle = Track(3, "floor", np.array([8.6, 1.6]), np.eye(2) * 0.01, 0.0, 0.0, {"bottle": 4})
    validator = RecordingValidator()
    stage = PlacementStage("nao1", validator, FakeTracker([bottle]), republish_s=2.0)
    own = [(8.6 + 0.12 * math.cos(a), 1.6 + 0.05 * math.sin(a)) for a in (0.0, 1.5, 3.0)]
    table = [(8.3, 2.0), (8.6, 2.0), (8.9, 2.0)]
    _placement_run(stage, own + table)
    assert np.vstack(validator.points) == pytest.approx(np.array(table))
    assert stage.dropped_points == 3


def test_no_furniture_evidence_before_the_floor_colours_are_learnt():
    from services.robot_agent.perception import FloorColours

    floor = FloorColours()
    img = np.full((24, 32, 3), 128, np.uint8)
    for _ in range(49):
        floor.update(img)
    assert not floor.learnt
    floor.update(img)
    assert floor.learnt  # after 1 / (1 - decay) = 50 frames

    validator = RecordingValidator()
    unlearnt = LearntFloor(False)
    stage = PlacementStage("nao1", validator, FakeTracker([]), republish_s=2.0, floor=unlearnt)
    _placement_run(stage, [(8.45, 1.55), (8.3, 2.0)])
    assert validator.points == [] and stage.dropped_points == 2
    unlearnt.learnt = True
    _placement_run(stage, [(8.45, 1.55), (8.3, 2.0)])
    assert len(validator.points) == 1


# nao2's boundary points near the dining table in #17's e2e run (in-process replay): its first
# five frames (t 0.0-0.4 s, the floor's colours not yet learnt, the head still rising) and
# four at t 6.0-6.3 s; most lie 0.35-0.5 m in front of the table's south edge (y = 2.0).
FIRST_FRAMES = [
    [(8.45, 1.52), (8.45, 1.55), (8.49, 1.56), (8.53, 1.57), (8.51, 1.6), (8.51, 1.63)]
    + [(8.22, 1.96), (8.27, 1.96), (8.32, 1.96), (8.37, 1.97), (8.41, 1.97), (8.45, 1.97)]
    + [(8.51, 1.96)],
    [(8.5, 1.56), (8.54, 1.57), (8.52, 1.6), (8.52, 1.63), (8.23, 1.96), (8.28, 1.96)]
    + [(8.33, 1.96), (8.41, 1.96), (8.45, 1.96), (8.49, 1.96), (8.53, 1.96)],
    [(8.42, 1.55), (8.44, 1.56), (8.48, 1.58), (8.46, 1.61), (8.46, 1.63), (8.2, 2.0)]
    + [(8.25, 2.0)],
    [(8.38, 1.54), (8.4, 1.56), (8.41, 1.58), (8.43, 1.6), (8.43, 1.62), (8.43, 1.65)],
    [(8.44, 1.54), (8.43, 1.56), (8.49, 1.56), (8.5, 1.58), (8.48, 1.61)],
]
LATER_FRAMES = [
    [(8.54, 1.5)],
    [(8.46, 1.51), (8.48, 1.53), (8.51, 1.54), (8.55, 1.56), (8.52, 1.58), (8.52, 1.61)]
    + [(8.5, 1.64)],
    [(8.38, 1.54), (8.4, 1.56), (8.4, 1.59), (8.42, 1.61), (8.42, 1.63), (8.41, 1.66)],
    [(8.38, 1.55), (8.41, 1.57), (8.43, 1.59), (8.4, 1.62), (8.4, 1.65), (8.13, 2.03)]
    + [(8.19, 2.03), (8.25, 2.03), (8.3, 2.04)],
]


def test_the_e2e_dining_table_false_alarm_needs_the_unlearnt_frames():
    from services.robot_agent.perception import PlacementValidator
    from shared.scenario import DEFAULT_SCENARIO, load_scenario

    plan = load_scenario(DEFAULT_SCENARIO).plan()

    def events(frames, learnt_from):
        floor = LearntFloor(False)
        stage = PlacementStage(
            "nao2", PlacementValidator(plan), FakeTracker([]), republish_s=2.0, floor=floor
        )
        out = []
        for i, pts in enumerate(frames):
            floor.learnt = i >= learnt_from
            out += [a.info for a in _placement_run(stage, pts).alerts]
        return out

    frames = FIRST_FRAMES + LATER_FRAMES
    # Every frame as evidence: the table "turned" by 35-40 deg (the e2e report).
    assert [i.split(":")[0] for i in events(frames, 0)] == ["dining-table"]
    # Without the frames taken before the floor was learnt: not enough evidence to judge.
    assert events(frames, len(FIRST_FRAMES)) == []
