"""Keys, messages and the strict codec: round trips and clear refusals."""

import json

import numpy as np
import pytest

from shared import keys
from shared.codec import DecodeError
from shared.messages import (
    Alert,
    CameraFrame,
    ClockTick,
    Hazard,
    MotionCommand,
    PoseEstimate,
    SonarReading,
)

EYE3 = [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0]


def test_keys_are_built_and_parsed():
    assert keys.sensor("nao1", "camera") == "home/robot/nao1/sensor/camera"
    assert keys.robot_of(keys.cmd("nao2")) == "nao2"
    assert keys.robot_of(keys.truth_pose("nao2")) == "nao2"
    assert keys.hazard_id_of(keys.hazard("fire-1")) == "fire-1"
    for bad in ("a/b", "*", "", "x" * 65, "a$b"):
        with pytest.raises(ValueError):
            keys.cmd(bad)
    with pytest.raises(ValueError):
        keys.sensor("nao1", "lidar")


def test_json_message_round_trip_and_schema():
    p = PoseEstimate("nao1", 4, 0.2, 1.0, 2.0, 0.5, EYE3, 1.5)
    raw = p.encode()
    obj = json.loads(raw)
    assert obj["schema"] == "nao-home/pose" and obj["v"] == 1
    assert PoseEstimate.decode(raw) == p


@pytest.mark.parametrize(
    "payload, field",
    [
        (b"\xff\xfe", ""),
        (b"[1, 2]", ""),
        (b'{"schema": "nao-home/alert", "v": 1}', "schema"),
        (b'{"schema": "nao-home/pose", "v": 2}', "v"),
        (b'{"schema": "nao-home/pose", "v": 1, "robot_id": "nao1"}', "tick"),
    ],
)
def test_decode_refuses_with_field(payload, field):
    with pytest.raises(DecodeError) as err:
        PoseEstimate.decode(payload)
    assert err.value.field == field


def test_decode_refuses_wrong_types_and_values():
    good = PoseEstimate("nao1", 1, 0.0, 0.0, 0.0, 0.0, EYE3).to_json_dict()
    for field, value in (
        ("tick", "3"),
        ("x_m", None),
        ("cov", [1, 2, 3]),
        ("extra", 1),
        ("tick", True),
    ):
        bad = dict(good, **{field: value})
        with pytest.raises(DecodeError) as err:
            PoseEstimate.from_json_dict(bad)
        assert field in err.value.field or err.value.field == ""
    asym = dict(good, cov=[1, 0.5, 0, 0, 1, 0, 0, 0, 1])
    with pytest.raises(DecodeError, match="symmetric"):
        PoseEstimate.from_json_dict(asym)
    # within allclose's tolerance (1e-9 + 1e-5 relative) is symmetric; just beyond is not
    near = dict(good, cov=[1, 0.5, 0, 0.5 + 4e-6, 1, 0, 0, 0, 1])
    assert PoseEstimate.from_json_dict(near).cov[3] == 0.5 + 4e-6
    with pytest.raises(DecodeError, match="symmetric"):
        PoseEstimate.from_json_dict(dict(good, cov=[1, 0.5, 0, 0.5 + 6e-6, 1, 0, 0, 0, 1]))
    with pytest.raises(DecodeError, match="non-negative"):
        PoseEstimate.from_json_dict(dict(good, cov=[1, 0, 0, 0, -1e-3, 0, 0, 0, 1]))
    with pytest.raises(DecodeError):
        PoseEstimate.decode(json.dumps(dict(good, x_m=float("nan")), allow_nan=True).encode())


def test_alert_and_hazard_validation():
    a = Alert("nao1", "nao1-3", 0, 10, 0.5, "bottle", 1.0, 2.0, [0.01, 0, 0, 0.01], 0.6, 3)
    assert Alert.decode(a.encode()) == a
    with pytest.raises(DecodeError, match="hazard_type"):
        Alert.from_json_dict(dict(a.to_json_dict(), hazard_type="cat"))
    with pytest.raises(DecodeError, match="confidence"):
        Alert.from_json_dict(dict(a.to_json_dict(), confidence=1.5))
    h = Hazard(
        "bottle-1",
        "bottle",
        "confirmed",
        1,
        2,
        [0.01, 0, 0, 0.01],
        0.9,
        4,
        ["nao1", "nao2"],
        0.1,
        3.0,
    )
    assert Hazard.decode(h.encode()).robots == ["nao1", "nao2"]


def test_other_messages_round_trip():
    for m in (
        ClockTick(3, 0.15, 0.05, sensors=["imu", "odometry"]),
        SonarReading("nao1", 2, 0.1, None, 1.2),
        MotionCommand("nao1", 2, "TurnLeft", wz_radps=0.5, head_pitch_rad=0.3),
    ):
        assert type(m).decode(m.encode()) == m


def test_camera_frame_binary_round_trip_and_refusals():
    img = np.random.default_rng(0).integers(0, 255, (24, 32, 3), dtype=np.uint8)
    f = CameraFrame("nao2", 7, 0.35, 0.1, 0.3, 47.6, (0.05, 0.0, 0.52), img)
    raw = f.encode()
    g = CameraFrame.decode(raw)
    assert g.robot_id == "nao2" and g.tick == 7 and np.array_equal(g.image, img)
    assert g.cam_xyz_m == pytest.approx((0.05, 0.0, 0.52))
    for bad in (raw[:10], b"XXXX" + raw[4:], raw[:-1], raw + b"\0"):
        with pytest.raises(DecodeError):
            CameraFrame.decode(bad)
