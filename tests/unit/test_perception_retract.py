"""A track announced as fire from a few far frames is withdrawn once many more frames call it a
red object (the tracker's retraction), and the agent turns that into a "gone" alert that the
registry's fusion applies to the hazard the track fed; a real fire with a few misread frames
is not withdrawn."""

from __future__ import annotations

import numpy as np

from services.hazard_registry.fusion import HazardFusion
from services.robot_agent.perception import HazardTracker, PerceptionConfig
from services.robot_agent.perception.tracker import RETRACT_MIN_OBSERVATIONS

XY = (4.6, 4.1)
COV = np.diag([0.01, 0.01])


def _feed(tracker, kinds, t0=0.0):
    events = []
    for i, kind in enumerate(kinds):
        events += tracker.update(t0 + 0.1 * i, [(kind, XY, COV)])
    return events


def test_a_far_fire_call_is_withdrawn_when_closer_frames_say_red_object():
    tr = HazardTracker(PerceptionConfig(), "nao1")
    first = _feed(tr, ["fire"] * 3)
    assert [e.is_new for e in first] == [True] and first[0].hazard_type == "fire"
    later = _feed(tr, ["red_object"] * (RETRACT_MIN_OBSERVATIONS + 2), t0=1.0)
    retracts = [e for e in later if e.retract]
    assert len(retracts) == 1, later
    ev = retracts[0]
    assert ev.alert_id == first[0].alert_id and ev.hazard_type == "fire"
    assert ev.seq > first[0].seq
    assert "withdrawn" in ev.console[0] and "Red object detected, but not fire" in ev.console[0]
    # Nothing more is published for that track as a fire.
    assert not [e for e in _feed(tr, ["red_object"] * 20, t0=5.0) if e.hazard_type == "fire"]


def test_a_real_fire_with_a_few_misread_frames_stays():
    tr = HazardTracker(PerceptionConfig(), "nao1")
    events = _feed(tr, ["fire"] * 30 + ["red_object"] * 8 + ["fire"] * 10)
    assert not [e for e in events if e.retract]


def test_the_registry_clears_the_hazard_of_a_withdrawn_track():
    from msgspec.structs import replace

    from shared.messages import Alert

    tr = HazardTracker(PerceptionConfig(), "nao1")
    new = _feed(tr, ["fire"] * 3)[0]
    fusion = HazardFusion()

    def alert(ev):
        return Alert(
            "nao1",
            ev.alert_id,
            ev.seq,
            1,
            ev.t_s,
            ev.hazard_type,
            *ev.xy,
            [0.01, 0.0, 0.0, 0.01],
            0.5,
            ev.observations,
        )

    fusion.apply(alert(new))
    (hz,) = fusion.hazards()
    assert hz.state != "cleared"
    ev = [e for e in _feed(tr, ["red_object"] * 25, t0=1.0) if e.retract][0]
    outcome, changed = fusion.apply(replace(alert(ev), status="gone"))
    assert outcome == "updated" and changed == (hz.hazard_id,)
    assert [h.state for h in fusion.hazards()] == ["cleared"]
