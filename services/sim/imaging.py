"""What a real camera does to the rendered pinhole image (pure numpy/cv2, no MuJoCo).

The order follows the light: lens (radial distortion, vignetting), the sensor integrating
during the exposure (motion blur), the ISP (auto-exposure and white balance with a lag,
quantisation after shot and read noise), the link (JPEG). :class:`CameraDegrader` keeps
one camera's state (the AE/AWB gains) and applies a :class:`CameraRealism`; each function
is usable alone (unit tests run them on synthetic images).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from services.sim.realism import CameraRealism

AE_GAIN_LIMITS = (0.5, 3.0)  # the ISP's analogue+digital gain range (assumed)
AWB_RATIO_LIMITS = (0.8, 1.25)  # how far white balance pulls one channel (assumed)
AWB_STRENGTH = 0.5  # partial grey-world: a red scene stays red


def focal_px(width: int, height: int, fovy_deg: float) -> float:
    return (height / 2) / math.tan(math.radians(fovy_deg) / 2)


def distortion_maps(
    width: int, height: int, f_px: float, k1: float, k2: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """cv2.remap maps that turn a pinhole image into the radially distorted one: output
    pixel p_d shows the pinhole point p_u with p_d = p_u (1 + k1 r_u^2 + k2 r_u^4) in
    normalised coordinates (r_u solved by fixed-point iteration)."""
    cx, cy = (width - 1) / 2, (height - 1) / 2
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    xd, yd = (u - cx) / f_px, (v - cy) / f_px
    rd = np.hypot(xd, yd)
    ru = rd.copy()
    for _ in range(20):
        ru = rd / (1 + k1 * ru**2 + k2 * ru**4)
    s = np.where(rd > 0, ru / np.maximum(rd, 1e-12), 1.0)
    return (
        (xd * s * f_px + cx).astype(np.float32),
        (yd * s * f_px + cy).astype(np.float32),
    )


def undistortion_maps(
    width: int, height: int, f_px: float, k1: float, k2: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """The inverse of :func:`distortion_maps` (what the agent applies with its calibration):
    output pinhole pixel p_u reads the distorted image at p_u (1 + k1 r_u^2 + k2 r_u^4)."""
    cx, cy = (width - 1) / 2, (height - 1) / 2
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    xu, yu = (u - cx) / f_px, (v - cy) / f_px
    r2 = xu**2 + yu**2
    s = 1 + k1 * r2 + k2 * r2**2
    return (xu * s * f_px + cx).astype(np.float32), (yu * s * f_px + cy).astype(np.float32)


def remap(img: np.ndarray, maps: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    return cv2.remap(img, maps[0], maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def vignette_map(width: int, height: int, loss_at_corner: float) -> np.ndarray:
    """(H, W, 1) float32 gain: 1 at the centre, 1 - loss at the corners (cos^4-like fall-off
    approximated by a quadratic in the squared radius)."""
    cx, cy = (width - 1) / 2, (height - 1) / 2
    u, v = np.meshgrid(np.arange(width), np.arange(height))
    r2 = ((u - cx) ** 2 + (v - cy) ** 2) / (cx**2 + cy**2)
    return (1.0 - loss_at_corner * r2).astype(np.float32)[..., None]


def motion_blur(img: np.ndarray, dx_px: float, dy_px: float) -> np.ndarray:
    """Average of the image over a straight smear of (dx, dy) pixels (the image motion
    during the exposure); under half a pixel the image is returned as it is."""
    length = math.hypot(dx_px, dy_px)
    if length < 0.5:
        return img
    n = int(math.ceil(length)) + 1
    size = 2 * (n // 2) + 1
    k = np.zeros((size, size), np.float32)
    c = size // 2
    for t in np.linspace(-0.5, 0.5, 2 * n + 1):
        k[int(round(c + t * dy_px)), int(round(c + t * dx_px))] += 1.0
    k /= k.sum()
    return cv2.filter2D(img, -1, k, borderType=cv2.BORDER_REPLICATE)


def sensor_noise(
    img: np.ndarray,
    shot_gain_dn: float,
    read_noise_dn: float,
    rng: np.random.Generator,
    normals: np.ndarray | None = None,
) -> np.ndarray:
    """Shot noise (variance proportional to the signal) plus read noise, clipped and
    quantised to uint8. ``normals``: a pool of standard normal draws (at least twice the
    image's size) to take a randomly placed window from, instead of drawing per pixel (a
    fifth of the cost; the window moves every frame, so no pattern stays in place)."""
    s = img.astype(np.float32, copy=False)
    n = s.size
    if normals is not None and normals.size >= 2 * n:
        start = int(rng.integers(0, normals.size - n))
        z = normals[start : start + n].reshape(s.shape)
    else:
        z = rng.standard_normal(s.shape, dtype=np.float32)
    sigma = np.sqrt(np.maximum(s, 0.0) * np.float32(shot_gain_dn) + np.float32(read_noise_dn**2))
    noisy = s + sigma * z
    return np.clip(noisy + 0.5, 0, 255).astype(np.uint8)  # round half up, then saturate


def jpeg(img: np.ndarray, quality: int) -> np.ndarray:
    """Round trip through JPEG at ``quality`` (RGB in, RGB out)."""
    ok, buf = cv2.imencode(".jpg", img[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    assert ok, "cv2.imencode failed"
    dec = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    assert dec is not None, "cv2.imdecode failed"
    return dec[..., ::-1].copy()


def ae_awb_target(img: np.ndarray, target_dn: float) -> np.ndarray:
    """The per-channel gains (3,) the ISP would settle at for this image: one exposure gain
    that brings the mean to ``target_dn``, times a partial grey-world white balance."""
    mean = np.asarray(cv2.mean(img)[:3], np.float64) + 1e-3
    lum = float(mean.mean())
    gain = float(np.clip(target_dn / lum, *AE_GAIN_LIMITS))
    wb = np.clip((lum / mean) ** AWB_STRENGTH, *AWB_RATIO_LIMITS)
    return gain * wb


class CameraDegrader:
    """One robot camera's degradation chain with its AE/AWB state."""

    def __init__(
        self,
        p: CameraRealism,
        width: int,
        height: int,
        fovy_deg: float,
        rng: np.random.Generator,
    ):
        self.p, self.rng = p, rng
        self.f_px = focal_px(width, height, fovy_deg)
        k1, k2 = p.distortion_k1, p.distortion_k2
        self.dist_maps = distortion_maps(width, height, self.f_px, k1, k2) if k1 or k2 else None
        self.vignette = vignette_map(width, height, p.vignetting) if p.vignetting else None
        self.normals = rng.standard_normal(3 * width * height * 3, dtype=np.float32)
        self.gains: np.ndarray | None = None  # AE/AWB gains in use (None: not settled yet)
        self.last_t_s: float | None = None

    def blur_px(self, omega_cam: np.ndarray, v_cam: np.ndarray, depth_m: float = 2.0) -> tuple:
        """Image smear (dx, dy) in pixels during the exposure from the camera's angular
        velocity (rad/s) and linear velocity (m/s) in its own frame (x right, y up, looking
        along -z); the linear part over a nominal scene depth."""
        t, f = self.p.exposure_s, self.f_px
        dx = (-omega_cam[1] + v_cam[0] / depth_m) * t * f
        dy = (omega_cam[0] - v_cam[1] / depth_m) * t * f
        return float(dx), float(dy)

    def apply(
        self,
        img: np.ndarray,
        t_s: float,
        blur: tuple[float, float],
        light: np.ndarray | None = None,
    ) -> np.ndarray:
        """``light``: (3,) channel factors of the room's lamp (level and colour) on the
        rendered irradiance (an image-space stand-in for per-room MuJoCo lights)."""
        p = self.p
        out = remap(img, self.dist_maps) if self.dist_maps is not None else img
        f = out.astype(np.float32)
        if self.vignette is not None:
            f = f * self.vignette
        if light is not None:
            f = f * np.asarray(light, np.float32)
        if p.exposure_s > 0:
            f = motion_blur(f, *blur)
        if p.ae_tau_s > 0:
            target = ae_awb_target(f, p.ae_target_dn)
            if self.gains is None or self.last_t_s is None:
                self.gains = target  # settled at start
            else:
                a = 1.0 - math.exp(-max(t_s - self.last_t_s, 0.0) / p.ae_tau_s)
                self.gains = self.gains + a * (target - self.gains)
            f = f * self.gains.astype(np.float32)
        self.last_t_s = t_s
        out = sensor_noise(f, p.shot_gain_dn, p.read_noise_dn, self.rng, self.normals)
        if p.jpeg_quality:
            out = jpeg(out, p.jpeg_quality)
        return out
