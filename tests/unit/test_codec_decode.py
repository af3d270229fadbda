"""``Message.decode`` (msgspec) keeps the codec's rules: valid payloads decode to the same
message; a corrupted one (a leaf replaced by a value of another type, a field dropped or added,
wrong schema or version, broken JSON) either still fits the schema and decodes to exactly what
it says, or is refused with a DecodeError (never another exception) naming the field."""

from __future__ import annotations

import json

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from shared.codec import DecodeError
from shared.messages import (
    Alert,
    ClockTick,
    DetectionBox,
    FeatureMap,
    FrameDetections,
    Hazard,
    ImuBatch,
    LogLine,
    MapPoint,
    OdometryIncrement,
    PoseEstimate,
    SonarReading,
    TruthObject,
    TruthObjects,
    TruthPose,
)

COV3 = [0.01, 0, 0, 0, 0.01, 0, 0, 0, 0.002]
VALID = [
    ClockTick(3, 0.15, 0.05, robots=["nao1", "nao2"], sensors=["imu"]),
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
    PoseEstimate("nao1", 3, 0.15, 1.0, 2.0, 0.3, COV3, 0.5),
    FeatureMap("nao1", 3, 0.15, [MapPoint(1, 1.0, 1.0), MapPoint(2, 3.0, 4.0)]),
    FrameDetections("nao1", 4, 0.2, [DetectionBox("fire", 10.0, 20.0, 30.0, 40.0, 0.9)]),
    LogLine("nao1", 3, 0.15, "WARNING", "Fire detected"),
    Alert("nao1", "nao1-1", 0, 3, 0.15, "fire", 4.0, 1.0, [0.01, 0, 0, 0.01], 0.9, 3),
    Hazard("h1", "fire", "confirmed", 4.0, 1.0, [0.01, 0, 0, 0.01], 0.9, 3, ["nao1"], 1.0, 2.0),
]
WRONG = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-3, 3),
    st.just(10**30),
    st.floats(allow_nan=False),
    st.text(max_size=4),
    st.just("NaN"),
    st.just([]),
    st.just({}),
    st.just([1.0, "x"]),
    st.just({"id": 1}),
    st.sampled_from(["fire", "seen", "INFO", "gone", "confirmed"]),
)


def _outcome(fn, cls, payload: bytes):
    try:
        return "ok", fn(cls, payload)
    except DecodeError as exc:
        return "error", str(exc)


def _paths(obj, prefix=()):
    """Every leaf and container position of a JSON value."""
    yield prefix
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _paths(v, (*prefix, i))


def _set(obj, path, value):
    if not path:
        return value
    obj = json.loads(json.dumps(obj))
    cur = obj
    for p in path[:-1]:
        cur = cur[p]
    cur[path[-1]] = value
    return obj


FIELDS = {cls: set(cls.__struct_fields__) | {"schema"} for cls in map(type, VALID)}


def _refused(cls, payload: bytes) -> DecodeError | None:
    try:
        msg = cls.decode(payload)
    except DecodeError as exc:
        return exc
    # accepted: it holds exactly what the payload says (ints of float fields as floats), and
    # the defaults of the optional fields the payload left out
    out = json.loads(msg.encode(), parse_int=float)
    assert all(out[k] == v for k, v in json.loads(payload, parse_int=float).items()), payload
    return None


@pytest.mark.parametrize("msg", VALID, ids=lambda m: type(m).__name__)
def test_valid_messages_decode_to_the_same_value(msg):
    payload = msg.encode()
    assert type(msg).decode(payload) == msg
    assert type(msg).from_json_dict(json.loads(payload)) == msg


@settings(max_examples=600, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_corrupted_messages_are_refused_naming_the_field(data):
    msg = data.draw(st.sampled_from(VALID))
    cls, obj = type(msg), msg.to_json_dict()
    how = data.draw(st.sampled_from(["replace", "replace", "drop", "add", "raw"]))
    key = None
    if how == "replace":
        path = data.draw(st.sampled_from(list(_paths(obj))))
        obj = _set(obj, path, data.draw(WRONG))
    elif how == "drop":
        key = data.draw(st.sampled_from(sorted(obj)))
        obj.pop(key)
    elif how == "add":
        key = data.draw(st.text(min_size=1, max_size=5))
        obj[key] = data.draw(WRONG)
    payload = json.dumps(obj).encode()
    if how == "raw":
        cut = data.draw(st.integers(0, len(payload)))
        payload = payload[:cut] + data.draw(st.binary(max_size=3))
    err = _refused(cls, payload)
    if err is None:
        return
    if how == "add" and key not in FIELDS[cls] | {"v"}:
        assert err.field == key and "unknown field" in err.reason
        return
    top = err.field.split(".")[0].split("[")[0]
    assert top == "" or top in FIELDS[cls], (err.field, payload)
    if how == "drop" and key in ("schema", "v"):
        assert err.field in (key, "robot_id", "tick", "source", "hazard_id"), err


def test_the_schema_version_and_the_number_rules():
    base = PoseEstimate("nao1", 3, 0.15, 1.0, 2.0, 0.3, COV3, 0.5).to_json_dict()
    for change, field in (
        ({"v": True}, "v"),
        ({"v": 1.0}, "v"),
        ({"v": 2}, "v"),
        ({"schema": "nao-home/imu"}, "schema"),
        ({"tick": True}, "tick"),
        ({"tick": 3.0}, "tick"),
        ({"x_m": True}, "x_m"),
        ({"x_m": "1"}, "x_m"),
        ({"cov": COV3[:-1]}, "cov"),
        ({"extra": 1}, "extra"),
    ):
        with pytest.raises(DecodeError) as err:
            PoseEstimate.decode(json.dumps({**base, **change}).encode())
        assert err.value.field == field, (change, err.value)
    ok = PoseEstimate.decode(json.dumps({**base, "x_m": 1}).encode())
    assert ok.x_m == 1.0 and type(ok.x_m) is float  # an integer is a number
    no_v = {k: v for k, v in base.items() if k != "v"}
    for payload, field in (
        (json.dumps(no_v).encode(), "v"),
        (json.dumps(base).replace('"x_m": 1.0', '"x_m": 1e400').encode(), "x_m"),
        (json.dumps({k: v for k, v in base.items() if k != "schema"}).encode(), "schema"),
        (b"\xff\xfe{}", ""),
        ('{"schema": "nao-home/pose"}'.encode("utf-16"), ""),
        (b'{"schema": "nao-home/pose", "v": 1, "x_m": NaN}', ""),
    ):
        with pytest.raises(DecodeError) as err:
            PoseEstimate.decode(payload)
        assert err.value.field == field, (payload, err.value)


def test_a_large_feature_map_decodes_to_the_same_message():
    # The viewer's biggest message; its speed against the old codecs is measured in
    # benchmarks/codec.py (a timed assertion here failed on a loaded CI machine).
    msg = FeatureMap("nao1", 3, 0.15, [MapPoint(i, 0.01 * i, 1.0) for i in range(3000)])
    assert FeatureMap.decode(msg.encode()) == msg
