"""The camera degradation chain (services/sim/imaging.py) on synthetic images, and the
agent's undistortion (perception/undistort.py) as its inverse."""

from __future__ import annotations

import numpy as np

from services.robot_agent.perception.undistort import Undistorter
from services.sim import imaging as im
from services.sim.realism import CameraRealism

W, H, FOVY = 320, 240, 47.6


def _checker(w: int = W, h: int = H, cell: int = 16) -> np.ndarray:
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    g = np.where(((u // cell) + (v // cell)) % 2 == 0, 200, 50).astype(np.uint8)
    return np.repeat(g[..., None], 3, axis=2)


def test_barrel_distortion_pulls_the_corners_in_and_the_calibration_undoes_it():
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    smooth = 128 + 100 * np.sin(u / 9.0) * np.cos(v / 11.0)  # interpolation barely blurs it
    img = np.repeat(smooth.astype(np.uint8)[..., None], 3, axis=2)
    f = im.focal_px(W, H, FOVY)
    dist = im.remap(img, im.distortion_maps(W, H, f, -0.06))
    assert not np.array_equal(dist, img)
    mx, _ = im.distortion_maps(W, H, f, -0.06)
    # A distorted corner pixel shows a pinhole point farther out (barrel: r_u > r_d).
    assert mx[0, 0] < 0.0 and abs(mx[H // 2, W // 2] - (W - 1) / 2) < 0.51
    inner = (slice(30, H - 30), slice(40, W - 40))

    def err(k1: float) -> float:
        back = Undistorter(k1).image(dist, FOVY)
        return float(np.abs(back[inner].astype(float) - img[inner]).mean())

    good, off = err(-0.06), err(-0.02)
    assert good < 0.35 * off, (good, off)
    assert err(-0.05) < off  # a small calibration error leaves a small residual


def test_vignetting_darkens_the_corners_by_the_loss():
    v = im.vignette_map(W, H, 0.25)
    assert v[H // 2, W // 2, 0] > 0.999
    assert abs(v[0, 0, 0] - 0.75) < 1e-6 and abs(v[-1, -1, 0] - 0.75) < 1e-6


def test_motion_blur_smears_an_edge_over_the_motion():
    img = np.zeros((40, 80, 3), np.float32)
    img[:, 40:] = 200.0
    assert im.motion_blur(img, 0.3, 0.0) is img  # under half a pixel: untouched
    row = im.motion_blur(img, 10.0, 0.0)[20, :, 0]
    ramp = np.flatnonzero((row > 5) & (row < 195))
    assert 8 <= len(ramp) <= 12, len(ramp)
    col = im.motion_blur(img, 0.0, 10.0)[:, 30, 0]  # vertical motion leaves a vertical edge
    assert np.all(col == 0)


def test_sensor_noise_has_shot_and_read_parts():
    rng = np.random.default_rng(0)
    for level in (20.0, 150.0):
        flat = np.full((H, W, 3), level, np.float32)
        out = im.sensor_noise(flat, 0.25, 2.0, rng).astype(float)
        want = np.sqrt(0.25 * level + 4.0)
        assert abs(out.std() - want) < 0.1 * want, (level, out.std(), want)
        assert abs(out.mean() - level) < 0.2
    pool = rng.standard_normal(3 * H * W * 3, dtype=np.float32)
    a = im.sensor_noise(np.full((H, W, 3), 100.0, np.float32), 0.25, 2.0, rng, pool)
    b = im.sensor_noise(np.full((H, W, 3), 100.0, np.float32), 0.25, 2.0, rng, pool)
    assert abs(a.astype(float).std() - np.sqrt(29.0)) < 0.6 and not np.array_equal(a, b)


def test_jpeg_keeps_shape_and_loses_little_on_a_smooth_image():
    u = np.linspace(0, 255, W)[None, :, None] * np.ones((H, 1, 3))
    img = u.astype(np.uint8)
    out = im.jpeg(img, 80)
    assert out.shape == img.shape and out.dtype == np.uint8
    assert np.abs(out.astype(float) - img).mean() < 3.0
    assert not np.array_equal(im.jpeg(_checker(), 30), _checker())


def test_auto_exposure_settles_with_its_lag():
    p = CameraRealism(ae_tau_s=0.5, ae_target_dn=110.0)
    d = im.CameraDegrader(p, W, H, FOVY, np.random.default_rng(1))
    bright = np.full((H, W, 3), 100, np.uint8)
    first = d.apply(bright, 0.0, (0.0, 0.0))
    assert abs(first.mean() - 110.0) < 1.5  # settled at the start
    dark = np.full((H, W, 3), 40, np.uint8)
    after = d.apply(dark, 0.1, (0.0, 0.0))  # the room went dark: the gain lags behind
    a = 1 - np.exp(-0.1 / 0.5)
    g = 1.1 + a * (110.0 / 40.0 - 1.1)
    assert abs(after.mean() - 40 * g) < 1.5, (after.mean(), 40 * g)
    for k in range(2, 40):
        late = d.apply(dark, 0.1 * k, (0.0, 0.0))
    assert abs(late.mean() - 110.0) < 2.0


def test_white_balance_is_partial_a_red_scene_stays_red():
    red = np.zeros((H, W, 3), np.uint8)
    red[..., 0], red[..., 1], red[..., 2] = 180, 40, 40
    gains = im.ae_awb_target(red.astype(np.float32), 110.0)
    out = red * gains
    assert out[0, 0, 0] > 1.5 * out[0, 0, 1]


def test_degrader_blur_from_camera_motion():
    p = CameraRealism(exposure_s=0.02)
    d = im.CameraDegrader(p, W, H, FOVY, np.random.default_rng(0))
    dx, dy = d.blur_px(np.array([0.0, 1.0, 0.0]), np.zeros(3))  # 1 rad/s yaw
    assert abs(abs(dx) - 0.02 * d.f_px) < 1e-9 and dy == 0.0
