"""``JsonMessage.encode()`` (msgspec) writes what the json module wrote before, for every message
type, nested structs, numpy scalars and tuples: the same keys in the same order ("schema" and
"v" first), numbers of the same value, and it decodes back to an equal message with every float
exact. Non-finite numbers are refused (ValueError), as ``json.dumps(allow_nan=False)`` did."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from shared.messages import (
    Alert,
    AlertAck,
    ClockTick,
    DetectionBox,
    FeatureMap,
    FrameDetections,
    Hazard,
    ImuBatch,
    LogLine,
    MapPoint,
    MotionCommand,
    OccupancyGrid,
    OdometryIncrement,
    PoseEstimate,
    SonarReading,
    TruthObject,
    TruthObjects,
    TruthPose,
)


def _same(msg) -> None:
    raw = msg.encode()
    ref = json.dumps(msg.to_json_dict(), separators=(",", ":"), allow_nan=False)
    assert list(json.loads(raw).items()) == list(json.loads(ref).items())
    assert raw.startswith(b'{"schema":"%s","v":1,' % msg.SCHEMA.encode())
    back = type(msg).decode(raw)
    assert back == msg and json.loads(back.encode()) == json.loads(raw)


COV3 = [0.01, 0, 0, 0, 0.01, 0, 0, 0, 0.002]
MESSAGES = [
    ClockTick(3, 0.15, 0.05, robots=["nao1", "nao2"], sensors=["imu"], final=True),
    ImuBatch(
        "nao1",
        3,
        0.15,
        [0.1, 0.15],
        [(0, 0, 0.2), (0, 0.1, 0)],
        [(0, 0, 9.8)] * 2,
        0.01,
        -0.02,
        1.5,
    ),
    SonarReading("nao1", 4, 0.2, 1.2, None),
    OdometryIncrement("nao2", 3, 0.15, 1.0, 2.0, 0.3, 0.01, 0.0, 0.02),
    TruthPose("nao1", 3, 0.15, 1.0, 2.0, 0.3, 1.57),
    TruthObjects(3, 0.15, [TruthObject("b1", "bottle", 1.0, 2.0, 0.1)]),
    MotionCommand("nao1", 7, "Forwards", 0.1, 0.0, np.float64(0.2), head_pitch_rad=0.3),
    PoseEstimate("nao1", 3, 0.15, 1.0, 2.0, 0.3, COV3, 0.5),
    FeatureMap(
        "nao1", 3, 0.15, [MapPoint(1, 1.0, 1.0), MapPoint(2, np.float64(3.0), 4.0, 5)], ["h1"]
    ),
    FeatureMap("nao1", 3, 0.15, []),
    FrameDetections("nao1", 4, 0.2, [DetectionBox("fire", 10.0, 20.0, 30.0, 40.0, 0.9)]),
    OccupancyGrid.from_cells(
        "nao1", 3, 0.15, (0.0, -1.0), 0.05, np.arange(12).reshape(3, 4), "explore", "kitchen"
    ),
    LogLine("nao1", 3, 0.15, "WARNING", 'Fire "detected" \u00e9\n'),
    Alert("nao1", "nao1-1", 0, 3, 0.15, "fire", 4.0, 1.0, [0.01, 0, 0, 0.01], 0.9, 3),
    Hazard("h1", "fire", "confirmed", 4.0, 1.0, [0.01, 0, 0, 0.01], 0.9, 3, ["nao1"], 1.0, 2.0),
    AlertAck("nao1", [("nao1-1", 0), ("nao1-2", 3)]),
]


@pytest.mark.parametrize("msg", MESSAGES, ids=lambda m: type(m).__name__)
def test_same_json_as_the_json_module(msg):
    _same(msg)


@settings(max_examples=200, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.integers(0, 10**6),
            st.floats(allow_nan=False, allow_infinity=False),
            st.floats(-1e3, 1e3),
            st.integers(1, 50),
        ),
        max_size=30,
    ),
    st.lists(st.text(max_size=6), max_size=3),
)
def test_feature_maps_of_any_content(points, hazards):
    msg = FeatureMap("nao1", 1, 0.05, [MapPoint(*p) for p in points], hazards)
    _same(msg)


def test_non_finite_numbers_are_refused():
    for bad in (float("nan"), float("inf"), np.float64("-inf")):
        msg = TruthObjects(3, 0.15, [TruthObject("b1", "bottle", bad, 2.0, 0.1)])
        with pytest.raises(ValueError, match="x_m"):
            msg.encode()
    # a null that is a value (no sonar echo) is not a non-finite number
    assert SonarReading.decode(SonarReading("nao1", 4, 0.2, None, None).encode()).left_m is None


def test_floats_round_trip_exactly():
    for x in (0.1, 1e-05, 2.5e-05, 1e16, 1e22, 5e-324, 1.7976931348623157e308, -0.0, 1 / 3):
        m = TruthPose("nao1", 3, x, x, -x, x, x)
        back = TruthPose.decode(m.encode())
        assert [back.t_s, back.x_m, back.y_m, back.z_m] == [x, x, -x, x]
        assert json.loads(m.encode())["x_m"] == json.loads(json.dumps(x))
