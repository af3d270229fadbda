"""Hazard detection, floor location and tracking on synthetic images with known content."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from services.robot_agent.perception import (
    RED_OBJECT_LINE,
    HazardDetector,
    HazardTracker,
    PerceptionConfig,
    locate,
)
from shared.codec import DecodeError
from tests.support.synthetic import Thing, default_intrinsics, paint

INTR = default_intrinsics()
POSE = (1.0, 1.0, 0.0)
PITCH = 0.35
SCENE = [
    Thing("plate", (2.0, 1.3)),
    Thing("bottle", (2.2, 0.6)),
    Thing("fire", (3.0, 1.5)),
    Thing("red_box", (2.8, 0.3), 0.3),
    Thing("toy", (1.8, 0.9)),
    Thing("bottle_lying", (2.5, 1.0), 0.5),
]


def _frames(n: int, things=SCENE, pose=POSE, seed: int = 0):
    rng = np.random.default_rng(seed)
    return [paint(things, pose, 0.0, PITCH, INTR, rng, k) for k in range(n)]


def _detect_all(frames):
    det = HazardDetector(PerceptionConfig())
    return [det.detect(f, 0.1 * k) for k, f in enumerate(frames)]


def test_every_class_is_found_and_red_box_is_not_fire():
    dets = _detect_all(_frames(3))
    # The first frame has nothing to measure flicker against: no fire yet (issue #19: a red
    # thing is fire only if it changes), the flame is a red_object there.
    kinds = sorted(d.kind for d in dets[0])
    assert kinds == ["bottle", "bottle", "plate", "red_object", "red_object", "toy"], kinds
    for ds in dets[1:]:
        kinds = sorted(d.kind for d in ds)
        assert kinds == ["bottle", "bottle", "fire", "plate", "red_object", "toy"], kinds
    last = {d.kind: d for d in dets[-1]}
    assert last["fire"].texture["flicker_v"] > last["red_object"].texture["flicker_v"]
    assert last["fire"].score > 0.8 and last["red_object"].score < 0.4
    shapes = sorted(d.shape for d in dets[-1] if d.kind == "bottle")
    assert shapes == ["lying", "standing"]


def test_positions_match_the_projection_model():
    ds = _detect_all(_frames(2))[-1]
    truth = {
        "fire": [(3.0, 1.5)],
        "plate": [(2.0, 1.3)],
        "toy": [(1.8, 0.9)],
        "bottle": [(2.2, 0.6), (2.5, 1.0)],
    }
    for d in ds:
        if d.kind == "red_object":
            continue
        xy, cov = locate(d, POSE, 0.0, PITCH, INTR, np.diag([1e-4, 1e-4, 1e-4]))
        err = min(math.dist(xy, t) for t in truth[d.kind])
        assert err < 0.12, (d.kind, xy, err)
        # the error is within 3 sigma of the propagated covariance (range direction dominates)
        assert err < 3 * math.sqrt(np.linalg.eigvalsh(cov).max()), (d.kind, err, cov)


def _flame_noise(rng, h=80, w=60) -> np.ndarray:
    heat = rng.random((h, w))
    flame = np.stack([150 + 105 * heat, 30 + 200 * heat**2, 20 * heat], axis=-1)  # red..yellow
    return flame.astype(np.uint8)


def test_uniform_red_vs_flame_noise_vs_static_flame_picture():
    # Left: uniform red (a cushion). Middle: flame-coloured noise that changes every frame (a
    # fire). Right: the same kind of noise, frozen (a flame poster, a red-orange rug): it has
    # the texture of a flame but no flicker, so it must never be fire (issue #19).
    rng = np.random.default_rng(3)
    static = _flame_noise(np.random.default_rng(99))
    det, kinds = HazardDetector(), []
    for k in range(3):
        img = np.full((240, 320, 3), (150, 100, 60), np.uint8)
        img[60:140, 20:90] = (200, 25, 30)  # uniform red with a soft gradient
        img[60:140, 20:90, 0] = np.linspace(170, 210, 80, dtype=np.uint8)[:, None]
        img[60:140, 130:190] = _flame_noise(rng)
        img[60:140, 240:300] = static
        ds = det.detect(img, 0.1 * k)
        kinds.append([d.kind for d in sorted(ds, key=lambda d: d.bbox[0])])
        by_x = sorted(ds, key=lambda d: d.bbox[0])
        if k:
            assert by_x[2].texture["flicker_v"] < 2.0 < by_x[1].texture["flicker_v"]
    assert kinds[0] == ["red_object", "red_object", "red_object"]  # nothing to compare yet
    assert kinds[1] == kinds[2] == ["red_object", "fire", "red_object"]


def test_static_red_things_are_never_fire_over_many_frames():
    # A red sweater's knit, a lampshade's glow, a rug's stripes: textured red/orange, each
    # static; seen for 20 frames with a pixel of gait shake, none is ever fire.
    rng = np.random.default_rng(5)
    yy, xx = np.mgrid[0:70, 0:70]
    knit = np.stack([190 + 20 * np.sin(xx), 30 + 10 * np.sin(xx), 25 + 0 * xx], -1)
    stripes = np.where(((xx // 8) % 2 == 0)[..., None], (200, 40, 25), (235, 120, 30))
    glow = np.stack([250 + 0 * xx, 130 + 40 * np.cos(yy / 20), 30 + 0 * xx], -1)
    det = HazardDetector()
    for k in range(20):
        img = np.full((240, 320, 3), (150, 100, 60), np.uint8)
        img += rng.integers(0, 4, img.shape, dtype=np.uint8)  # sensor noise
        dx = k % 2  # gait shake
        for x0, tex in ((10, knit), (120, stripes), (230, glow)):
            img[80:150, x0 + dx : x0 + dx + 70] = np.clip(tex, 0, 255).astype(np.uint8)
        assert "fire" not in [d.kind for d in det.detect(img, 0.1 * k)], k


def test_bottles_and_plates_of_other_colours_are_found_by_shape():
    # Green, brown and blue bottles and cream, navy and terracotta plates: the same shapes in
    # other colours (the catalogue's families) are found as bottles and plates.
    looks = [
        ("bottle", (35, 115, 40)),
        ("bottle", (105, 55, 18)),
        ("plate", (237, 224, 190)),
        ("plate", (40, 56, 115)),
        ("plate", (199, 107, 71)),
    ]
    from tests.support.synthetic import paint_colour

    for kind, rgb in looks:
        thing = Thing(kind, (2.0, 1.0))
        img = paint_colour([thing], POSE, 0.0, PITCH, INTR, np.random.default_rng(1), rgb)
        ds = [d for d in HazardDetector().detect(img, 0.0) if d.kind in ("bottle", "plate")]
        assert [d.kind for d in ds] == [kind], (kind, rgb, [d.kind for d in ds])
        xy, _ = locate(ds[0], POSE, 0.0, PITCH, INTR, np.diag([1e-4, 1e-4, 1e-4]))
        assert math.dist(xy, (2.0, 1.0)) < 0.12, (kind, rgb, xy)


def test_shapes_the_wrong_size_on_the_floor_are_not_located():
    # A bottle-shaped blob twice as thick as any bottle (a bolster cushion) is detected by
    # shape but refused where its floor size is known.
    big = Thing("bottle", (2.0, 1.0))
    img = paint([big], POSE, 0.0, PITCH, INTR, np.random.default_rng(1))
    d = next(d for d in HazardDetector().detect(img, 0.0) if d.kind == "bottle")
    assert locate(d, POSE, 0.0, PITCH, INTR) is not None
    fat = type(d)(**{**d.__dict__, "rect_px": (d.rect_px[0], d.rect_px[1] * 2.5)})
    assert locate(fat, POSE, 0.0, PITCH, INTR) is None


def test_walls_and_tiles_are_not_plates():
    img = np.full((240, 320, 3), (150, 100, 60), np.uint8)
    img[0:100, :] = (225, 220, 205)  # a bright plaster wall across the top
    img[150:200, 40:120] = (230, 230, 225)  # one white floor tile (a rectangle)
    assert [d.kind for d in HazardDetector().detect(img, 0.0)] == []


def test_locate_above_horizon_and_pose_uncertainty():
    det = _detect_all(_frames(1))[0][0]
    sky = type(det)(det.kind, det.bbox, (160.0, 5.0), det.area_px, det.score)
    assert locate(sky, POSE, 0.0, 0.0, INTR) is None  # row 5 with a level head: above horizon
    small = locate(det, POSE, 0.0, PITCH, INTR, np.diag([1e-6, 1e-6, 1e-6]))[1]
    big = locate(det, POSE, 0.0, PITCH, INTR, np.diag([0.04, 0.04, 0.01]))[1]
    assert np.trace(big) > np.trace(small) + 0.07


def test_tracker_one_object_one_alert_growing_confidence():
    tr = HazardTracker(PerceptionConfig(), "nao1")
    cov = np.diag([0.01, 0.01])
    rng = np.random.default_rng(1)
    events = []
    for k in range(40):
        obs = [
            ("bottle", np.array([7.35, 0.0]) + rng.normal(0, 0.05, 2), cov),
            ("plate", np.array([3.4, 0.9]) + rng.normal(0, 0.05, 2), cov),
        ]
        events += tr.update(0.1 * k, obs)
    new = [e for e in events if e.is_new]
    assert sorted(e.hazard_type for e in new) == ["bottle", "plate"]
    bottle = [e for e in events if e.hazard_type == "bottle"]
    assert len({e.alert_id for e in bottle}) == 1 and bottle[0].alert_id.startswith("nao1-")
    assert [e.seq for e in bottle] == list(range(len(bottle))) and len(bottle) >= 3
    assert bottle[-1].confidence > bottle[0].confidence
    assert bottle[0].console[1] == "WARNING: Bottle detected on the floor - hazard!"
    assert bottle[0].console[0].startswith("Added bottle hazard to map at (7.3")
    assert all(e.console == () for e in bottle[1:])
    assert math.dist(bottle[-1].xy, (7.35, 0.0)) < 0.05


def test_tracker_red_object_prints_once_and_never_alerts():
    tr = HazardTracker(PerceptionConfig(), "nao1")
    lines, events = [], []
    for k in range(10):
        events += tr.update(0.1 * k, [("red_object", (4.6, 4.1), np.eye(2) * 0.01)])
        lines += tr.console
    assert events == [] and lines == [RED_OBJECT_LINE]


def test_tracker_fire_misread_once_stays_one_fire():
    tr = HazardTracker(PerceptionConfig(), "nao2")
    events = []
    for k, kind in enumerate(["fire", "red_object", "fire", "fire", "fire"]):
        events += tr.update(0.1 * k, [(kind, (10.3, 3.6), np.eye(2) * 0.01)])
    assert [e.hazard_type for e in events if e.is_new] == ["fire"]
    assert events[0].console[1] == "WARNING: Fire detected - hazard!"


def test_tracker_drops_single_frame_noise_and_separates_objects():
    tr = HazardTracker(PerceptionConfig(), "nao1")
    assert tr.update(0.0, [("bottle", (1.0, 1.0), np.eye(2) * 0.01)]) == []
    assert tr.update(5.0, [("bottle", (1.0, 1.0), np.eye(2) * 0.01)]) == []  # old one expired
    ev = tr.update(
        5.1, [("bottle", (1.0, 1.0), np.eye(2) * 0.01), ("bottle", (2.5, 1.0), np.eye(2) * 0.01)]
    )
    ev += tr.update(5.2, [("bottle", (2.5, 1.0), np.eye(2) * 0.01)])
    assert sorted(round(e.xy[0], 1) for e in ev if e.is_new) == [1.0, 2.5]
    assert len({e.alert_id for e in ev}) == 2


def test_config_is_validated():
    with pytest.raises(DecodeError):
        PerceptionConfig(hsv_blue=(130, 95, 0, 255, 0, 255))
    with pytest.raises(DecodeError):
        PerceptionConfig(fire_weight_hue=0.9)


def test_tracker_one_floor_object_one_class_by_majority():
    # Issue #19: a lying bottle seen end-on passes as a plate in some frames; one object is
    # one track whose class is the majority, never a bottle and a plate on the same spot.
    tr = HazardTracker(PerceptionConfig(), "nao1")
    events = []
    for k in range(30):
        kind = "plate" if k % 3 == 0 else "bottle"
        events += tr.update(0.1 * k, [(kind, (2.0, 1.0), np.eye(2) * 0.004)])
    new = [e for e in events if e.is_new]
    assert [e.hazard_type for e in new] == ["bottle"]
    # ... and a plate 0.9 m away is another object
    ev = tr.update(3.1, [("plate", (2.9, 1.0), np.eye(2) * 0.004)])
    ev += tr.update(3.2, [("plate", (2.9, 1.0), np.eye(2) * 0.004)])
    assert [e.hazard_type for e in ev if e.is_new] == ["plate"]


def _flame_colours(rng, h=90, w=90) -> np.ndarray:
    """A flame-like picture with the sim flame's colour ramp: hot (yellow) at the bottom, red
    tips at the top, rough noise throughout; ``rng`` draws the noise (a new draw flickers)."""
    heat = np.clip(np.linspace(0.2, 0.95, h)[:, None] + 0.5 * (rng.random((h, w)) - 0.5), 0, 1)
    r = np.clip(150 + 200 * heat, 0, 255)
    g = np.clip(255 * heat**1.3 * 1.15, 0, 255)
    b = np.clip(255 * np.clip(heat - 0.75, 0, 1) * 2.5, 0, 255)
    return np.stack([r, g, b], axis=-1).astype(np.uint8)


def test_a_static_flame_picture_shaken_by_sub_pixel_shifts_is_never_fire():
    # A flame poster (flame-coloured noise, frozen) seen through gait shake moves by fractions
    # of a pixel between frames: without motion compensation its rough texture differs
    # everywhere, like a flame. The sub-pixel step explains the shift; real flicker (the
    # noise redrawn every frame) is not explained by any shift.
    rng = np.random.default_rng(8)
    poster = cv2.GaussianBlur(_flame_colours(np.random.default_rng(98)), (3, 3), 0.5)
    det = HazardDetector()
    flick: dict[str, list[float]] = {"poster": [], "flame": []}
    for k in range(12):
        img = np.full((240, 320, 3), (150, 100, 60), np.uint8)
        dx, dy = rng.uniform(-1.5, 1.5, 2)
        m = np.float32([[1, 0, 20 + dx], [0, 1, 70 + dy]])
        cv2.warpAffine(poster, m, (320, 240), img, borderMode=cv2.BORDER_TRANSPARENT)
        flame = cv2.GaussianBlur(_flame_colours(rng), (3, 3), 0.5)
        m = np.float32([[1, 0, 200 + dx], [0, 1, 70 + dy]])
        cv2.warpAffine(flame, m, (320, 240), img, borderMode=cv2.BORDER_TRANSPARENT)
        ds = sorted(det.detect(img, 0.1 * k), key=lambda d: d.bbox[0])
        assert [d.kind for d in ds][:1] == ["red_object"], k  # the poster: never fire
        if k:
            flick["poster"].append(ds[0].texture["flicker_v"])
            flick["flame"].append(ds[1].texture["flicker_v"])
            assert ds[1].kind == "fire", (k, ds[1].texture)
    assert max(flick["poster"]) < PerceptionConfig().fire_min_flicker_v < min(flick["flame"])


def test_a_flickering_red_thing_of_one_hue_is_not_fire():
    # A red cloth with rough, changing brightness (a screen's red noise, a red knit under a
    # flickering lamp) flickers and is rough, but has one hue: a flame mixes red, orange and
    # yellow (fire_min_hue_std_deg).
    rng = np.random.default_rng(11)
    det = HazardDetector()
    for k in range(6):
        img = np.full((240, 320, 3), (150, 100, 60), np.uint8)
        v = rng.uniform(0.55, 1.0, (80, 80))
        img[80:160, 120:200] = np.stack([235 * v, 20 * v, 25 * v], -1).astype(np.uint8)
        ds = det.detect(img, 0.1 * k)
        assert [d.kind for d in ds] == ["red_object"], k
        if k:
            t = ds[0].texture
            assert t["flicker_v"] >= det.cfg.fire_min_flicker_v  # it does flicker ...
            assert t["hue_std_deg"] < det.cfg.fire_min_hue_std_deg  # ... in one hue
