"""Floor objects located by the camera: newest sighting, tentative entries dropped, sizes."""

import pytest

from services.robot_agent.mapping import FloorObjects, FloorObjectsConfig
from shared.codec import DecodeError


def test_sightings_merge_and_follow_recent_positions():
    fo = FloorObjects()
    fo.observe(0.0, [("plate", (2.0, 1.0))])
    assert len(fo.objects()) == 1 and fo.objects(confirmed_only=True) == []
    fo.observe(0.1, [("plate", (2.2, 1.1))])  # within merge_m: the same plate, newer place
    (o,) = fo.objects(confirmed_only=True)
    a = fo.cfg.newest_weight  # an average that weighs the newest sighting most
    assert (o.x_m, o.y_m, o.observations) == pytest.approx((2.0 + 0.2 * a, 1.0 + 0.1 * a, 2))
    fo.observe(0.2, [("bottle", (2.2, 1.1))])  # another family at the same place: new entry
    assert len(fo.objects()) == 2


def test_tentative_entry_is_dropped_but_confirmed_one_kept():
    fo = FloorObjects(FloorObjectsConfig(tentative_s=3.0))
    fo.observe(0.0, [("toy", (1.0, 1.0)), ("bottle", (3.0, 1.0))])
    fo.observe(0.5, [("toy", (1.02, 1.0))])
    fo.observe(10.0, [])
    assert [o.kind for o in fo.objects()] == ["toy"]


def test_red_family_majority_and_larger_contact_radius():
    fo = FloorObjects()
    for t in range(3):
        fo.observe(t * 0.1, [("red_object", (1.0, 1.0))])
    fo.observe(0.3, [("fire", (1.0, 1.0))])
    fo.observe(0.4, [("plate", (3.0, 1.0))])
    red, plate = fo.objects()
    assert red.kind == "red_object"  # one fire frame does not outvote three
    assert fo.contact_radius_m(red) > fo.contact_radius_m(plate) > 0.16 + 0.12


def test_config_is_validated():
    with pytest.raises(DecodeError):
        FloorObjectsConfig(confirm_observations=0)
