"""perception.absence on synthetic frames: when a known hazard in view but undetected is
reported gone, and when it must not be (behind a planned wall, behind an unplanned echo,
briefly occluded, out of range, seen recently)."""

from __future__ import annotations

import math

import pytest

from services.robot_agent.perception import AbsenceConfig, AbsenceMonitor, SeenBox, WatchedHazard
from shared.robot_model import NAO, Intrinsics, project_world_point
from shared.scenario import DEFAULT_SCENARIO, load_scenario

INTR = Intrinsics.from_fovy(320, 240, NAO.fovy_deg(320, 240))
PITCH = 0.35
PLAN = load_scenario(DEFAULT_SCENARIO).plan()
POSE = (1.5, 1.5, 0.0)  # living room, looking east
FIRE = WatchedHazard("fire-1", "fire", (3.5, 1.5), last_seen_t_s=1.0)  # 2 m ahead


def frames(mon, hz, t0, n, dets=lambda k: [], pose=POSE, sonar=lambda k: (None, None)):
    out = []
    for k in range(n):
        out += mon.update(t0 + 0.1 * k, pose, 0.0, PITCH, INTR, [hz], dets(k), sonar(k))
    return out


def box_at(hz, kind="fire", pose=POSE):
    u, v, _ = project_world_point((*hz.xy, 0.0), pose, 0.0, PITCH, INTR)
    return SeenBox(kind, (int(u) - 10, int(v) - 30, 20, 30), None)


def test_in_view_and_undetected_for_two_seconds_is_reported_once_per_look():
    mon = AbsenceMonitor(PLAN)
    assert frames(mon, FIRE, 5.0, 19) == []  # 1.9 s: not yet
    assert mon.last_view.status == {"fire-1": "miss"}
    (r,) = frames(mon, FIRE, 6.9, 1)
    assert (r.hazard_id, r.hazard_type, r.missed_frames) == ("fire-1", "fire", 20)
    assert r.missed_since_t_s == pytest.approx(5.0) and r.t_s == pytest.approx(6.9)
    assert frames(mon, FIRE, 7.0, 19) == []  # the count restarted


def test_detections_near_it_keep_it_even_misread_or_unlocated():
    mon = AbsenceMonitor(PLAN)
    # Every 15th frame a detection: a red object located 0.4 m off, or a box over it.
    near = [SeenBox("red_object", (0, 0, 5, 5), (3.9, 1.5))]
    assert frames(mon, FIRE, 5.0, 60, dets=lambda k: near if k % 15 == 14 else []) == []
    assert frames(mon, FIRE, 20.0, 60, dets=lambda k: [box_at(FIRE)] if k % 15 == 14 else []) == []
    # Another class at the same place does not count.
    assert frames(mon, FIRE, 40.0, 25, dets=lambda k: [box_at(FIRE, "bottle")])


def test_a_fire_briefly_occluded_by_the_other_robot_is_not_reported():
    mon = AbsenceMonitor(PLAN)
    seen = [box_at(FIRE)]
    # Seen, then 1.5 s behind the other robot (no echo: it stands beside the sonar cones),
    # then seen again: never 20 consecutive misses.
    assert frames(mon, FIRE, 5.0, 80, dets=lambda k: [] if 10 <= k < 25 else seen) == []
    # With an echo in front, frames do not count at all, however long it stands there.
    echo = lambda k: (1.0, 1.0)  # noqa: E731
    assert frames(mon, FIRE, 20.0, 100, sonar=echo) == []
    assert mon.last_view.status == {"fire-1": "echo"}


def test_hidden_by_a_planned_wall_far_or_out_of_view_is_never_a_miss():
    mon = AbsenceMonitor(PLAN)
    # bottle-2's place is behind the living/kitchen wall (x = 6, y < 2) from here.
    behind = WatchedHazard("bottle-1", "bottle", (7.4, 1.1), 0.0)
    assert mon.hidden_by_plan((5.0, 1.1), behind.xy)
    assert frames(mon, behind, 5.0, 40, pose=(5.0, 1.1, 0.0)) == []
    assert mon.last_view.status["bottle-1"] in ("hidden", "far")
    # Through the door (y in [2, 3]) it is not hidden.
    assert not mon.hidden_by_plan((4.5, 2.5), (7.0, 2.5))
    far = WatchedHazard("plate-1", "plate", (4.5, 1.5), 0.0)  # 3 m: beyond the plate range
    assert frames(mon, far, 5.0, 40) == [] and mon.last_view.status["plate-1"] == "far"
    behind_me = WatchedHazard("bottle-2", "bottle", (0.5, 1.5), 0.0)
    assert frames(mon, behind_me, 5.0, 40) == [] and mon.last_view.status["bottle-2"] == "out"
    furniture = WatchedHazard("misaligned_furniture-1", "misaligned_furniture", (3.0, 1.5), 0.0)
    assert frames(mon, furniture, 5.0, 40) == [] and mon.last_view.status == {}


def test_a_recent_sighting_delays_the_report():
    mon = AbsenceMonitor(PLAN, AbsenceConfig(min_missed_frames=10, min_missed_s=1.0))
    fresh = WatchedHazard("fire-1", "fire", FIRE.xy, last_seen_t_s=5.5)
    # Misses from t = 5.0: began before the last sighting + 1 s: no report from this look.
    assert frames(mon, fresh, 5.0, 15) == []
    mon2 = AbsenceMonitor(PLAN, AbsenceConfig(min_missed_frames=10, min_missed_s=1.0))
    assert len(frames(mon2, fresh, 6.5, 11)) == 1


def test_out_of_view_gaps_longer_than_max_gap_restart_the_count():
    mon = AbsenceMonitor(PLAN)
    away = (1.5, 1.5, math.pi)  # turned around
    assert frames(mon, FIRE, 5.0, 15) == []
    assert frames(mon, FIRE, 6.5, 10, pose=away) == []  # 1 s away from it
    assert frames(mon, FIRE, 7.5, 15) == []  # 15 + 15 misses, but not consecutive
    assert len(frames(mon, FIRE, 9.0, 5)) == 1  # 20 consecutive now


def test_forgotten_hazards_are_dropped():
    mon = AbsenceMonitor(PLAN)
    frames(mon, FIRE, 5.0, 10)
    mon.update(6.0, POSE, 0.0, PITCH, INTR, [], [])
    assert mon.last_view.status == {} and not mon._watch


def test_an_echo_the_plan_explains_does_not_hide_it():
    mon = AbsenceMonitor(PLAN)
    far_fire = WatchedHazard("fire-1", "fire", (4.5, 1.5), last_seen_t_s=1.0)  # 3 m ahead
    right_axis = -math.radians(NAO.sonar_yaw_deg)
    wall = mon.planned_echo_m(POSE, right_axis)  # the south wall, seen at the cone's edge
    assert 1.6 < wall < 2.0
    frames(mon, far_fire, 5.0, 1, sonar=lambda k: (None, wall))
    assert mon.last_view.status == {"fire-1": "miss"}
    frames(mon, far_fire, 5.1, 1, sonar=lambda k: (None, wall - 0.6))  # unplanned: in front
    assert mon.last_view.status == {"fire-1": "echo"}
