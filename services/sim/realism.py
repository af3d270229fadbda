"""Realism profiles: how far the simulated NAO's sensors, surfaces and start are from ideal.

A profile is one frozen :class:`Realism` of per-sensor-group dataclasses. ``ideal`` is the
sim as it was before profiles existed (every value here is "off", the sensor noise of
services/sim/sensors.py still applies); ``nao`` aims at a real NAO v6 in a lit home;
``harsh`` at a dim home with plain walls and a worn robot. A scenario can override single
values (``[[realism]]`` rows with ``param = "camera.read_noise_dn"`` and ``value``), checked
by :func:`with_params`, which refuses an unknown group or field, or a bad value, with the
field and the reason.

Sources of the ``nao`` numbers (where no source was found the comment says "assumed"):

* Camera: NAO v6 CameraTop is an OmniVision OV5640 (Aldebaran NAO v6 datasheet, "Video
  camera" section). OV5640 datasheet: max SNR 36 dB, i.e. shot-noise std at full scale of
  ~255/63 = 4 DN -> ``shot_gain_dn`` = 4^2/255 = 0.063 DN per DN of signal; read noise of a
  few DN after the ISP at indoor gain: assumed 1.5 DN. Exposure at 30 fps indoors is capped
  at ~33 ms; auto-exposure picks ~10-30 ms in a lit room: 20 ms assumed. AE/AWB convergence
  of a phone-class ISP: several frames, time constant 0.3 s assumed. Vignetting (relative
  illumination at the image corner) and radial distortion of the fixed-focus module: not in
  the datasheet, assumed 25 % and k1 = -0.06 (a mild barrel, typical of a 60 deg lens).
  Calibration error (std of k1 as a checkerboard calibration leaves it): assumed 0.01. The
  frame is JPEG-compressed (NAOqi's video streams offer JPEG): quality 80 assumed. Dropped
  frames over Wi-Fi: 2 % assumed.
* Sonar: NAO v6 sonars (datasheet: 40 kHz, resolution 1 cm, detection range 0.20-0.80 m
  reliable (up to 2.55 m reported), effective cone 60 deg; below the minimum range only
  "something is close", reported here at the blind zone's edge, 0.25 m). Ultrasonic echoes from smooth walls are specular: beyond ~30-40 deg
  of incidence the return is weak (assumed 35 deg, 70 % missed). Cross-talk between the
  two transducers firing together: assumed 3 %; ghost (multipath) echoes: assumed 1 %.
* Odometry: NAO's walking engine has no foot-slip sensing; slips on smooth floors in
  bursts of a few steps (assumed 1 per 60 s, 1.5 s long, 30 % of the step lost); a stumble
  (a sudden heading change the odometry misses): assumed 1 per 5 min, 5 deg std.
* Head encoders: NAO v6 MRE magnetic rotary encoders, 12 bit (0.1 deg) (datasheet), plus
  backlash: noise 0.2 deg assumed; camera extrinsic error after a typical calibration: 0.5
  deg per axis assumed.
* Start pose: a person puts the robot down by eye: 0.10 m and 3 deg std assumed.
* Lighting: per room a lamp level (relative to the sim's rendered light) and colour
  temperature, from warm 2700 K bulbs to 5000 K daylight-like LEDs (lamp datasheets span
  2700-6500 K); levels assumed. Applied in image space to the room the camera is in (MuJoCo's
  renderer has one global light set here; per-room lights would cost a render pass each).
* Surfaces: homes mostly have plain painted walls and uniform floors: 60 % plain assumed for
  ``nao``, 90 % for ``harsh``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np

from shared.codec import DecodeError, check
from shared.scenario import Scenario


@dataclass(frozen=True)
class CameraRealism:
    read_noise_dn: float = 0.0  # read noise std, 8-bit DN (additive, signal independent)
    shot_gain_dn: float = 0.0  # shot noise: variance = shot_gain_dn * signal (DN)
    exposure_s: float = 0.0  # exposure time: motion blur length = camera motion during it
    ae_tau_s: float = 0.0  # auto-exposure / white balance lag (time constant); 0: no AE/AWB
    ae_target_dn: float = 110.0  # mean level the auto-exposure drives the image to
    vignetting: float = 0.0  # illumination lost at the image corner (0: none, 0.25: 25 %)
    distortion_k1: float = 0.0  # radial distortion, normalised image coordinates
    distortion_k2: float = 0.0
    calib_k1_std: float = 0.0  # std of the k1 error of the robot's calibration file
    jpeg_quality: int = 0  # JPEG quality of the published frame (0: raw, no compression)
    drop_prob: float = 0.0  # chance that a frame is lost (not published)

    def __post_init__(self) -> None:
        for name in ("read_noise_dn", "shot_gain_dn", "exposure_s", "ae_tau_s", "calib_k1_std"):
            check(getattr(self, name) >= 0.0, name, "must be >= 0")
        check(self.exposure_s <= 0.1, "exposure_s", "must be <= 0.1 s (a 10 Hz frame)")
        check(0.0 < self.ae_target_dn < 255.0, "ae_target_dn", "must be within (0, 255)")
        check(0.0 <= self.vignetting < 1.0, "vignetting", "must be within [0, 1)")
        check(abs(self.distortion_k1) <= 0.5, "distortion_k1", "must be within [-0.5, 0.5]")
        check(abs(self.distortion_k2) <= 0.5, "distortion_k2", "must be within [-0.5, 0.5]")
        check(
            self.jpeg_quality == 0 or 5 <= self.jpeg_quality <= 100,
            "jpeg_quality",
            "must be 0 (raw) or within [5, 100]",
        )
        check(0.0 <= self.drop_prob < 1.0, "drop_prob", "must be within [0, 1)")

    @property
    def active(self) -> bool:
        return self != CameraRealism()


@dataclass(frozen=True)
class SonarRealism:
    oblique_deg: float = 90.0  # rays hitting a surface beyond this incidence are weak echoes
    oblique_miss_prob: float = 0.0  # chance that a weak (oblique) echo is missed
    crosstalk_prob: float = 0.0  # chance that a side reports the other side's echo
    ghost_prob: float = 0.0  # chance of a ghost echo at a random range
    blind_zone_m: float = 0.0  # closer than this: reported at this range (presence, no distance)

    def __post_init__(self) -> None:
        check(0.0 < self.oblique_deg <= 90.0, "oblique_deg", "must be within (0, 90]")
        for name in ("oblique_miss_prob", "crosstalk_prob", "ghost_prob"):
            check(0.0 <= getattr(self, name) < 1.0, name, "must be within [0, 1)")
        check(0.0 <= self.blind_zone_m < 0.5, "blind_zone_m", "must be within [0, 0.5) m")

    @property
    def active(self) -> bool:
        return self != SonarRealism()


@dataclass(frozen=True)
class OdometryRealism:
    slip_bursts_per_min: float = 0.0  # foot-slip bursts per minute of walking
    slip_burst_s: float = 1.5  # duration of one burst
    slip_loss_frac: float = 0.3  # fraction of the true step the odometry over-reports
    stumbles_per_min: float = 0.0  # sudden heading changes the odometry does not see
    stumble_std_deg: float = 5.0  # heading error of a stumble (1 sigma)

    def __post_init__(self) -> None:
        for name in ("slip_bursts_per_min", "stumbles_per_min", "stumble_std_deg"):
            check(getattr(self, name) >= 0.0, name, "must be >= 0")
        check(self.slip_burst_s > 0.0, "slip_burst_s", "must be > 0")
        check(0.0 <= self.slip_loss_frac < 1.0, "slip_loss_frac", "must be within [0, 1)")

    @property
    def active(self) -> bool:
        return self.slip_bursts_per_min > 0 or self.stumbles_per_min > 0


@dataclass(frozen=True)
class HeadRealism:
    encoder_noise_deg: float = 0.0  # white noise on the reported head yaw/pitch
    extrinsic_error_deg: float = 0.0  # per-robot constant error of the camera mount (1 sigma)

    def __post_init__(self) -> None:
        for name in ("encoder_noise_deg", "extrinsic_error_deg"):
            check(0.0 <= getattr(self, name) <= 10.0, name, "must be within [0, 10] deg")


@dataclass(frozen=True)
class StartRealism:
    xy_std_m: float = 0.0  # the robot is put down this far (1 sigma) from the plan's start
    yaw_std_deg: float = 0.0

    def __post_init__(self) -> None:
        check(0.0 <= self.xy_std_m <= 0.5, "xy_std_m", "must be within [0, 0.5] m")
        check(0.0 <= self.yaw_std_deg <= 20.0, "yaw_std_deg", "must be within [0, 20] deg")


@dataclass(frozen=True)
class SurfaceRealism:
    plain_frac: float = 0.0  # fraction of walls, floors and furniture painted plain

    def __post_init__(self) -> None:
        check(0.0 <= self.plain_frac <= 1.0, "plain_frac", "must be within [0, 1]")


@dataclass(frozen=True)
class LightingRealism:
    level_min: float = 1.0  # per-room light level (factor on the rendered irradiance)...
    level_max: float = 1.0  # ...drawn per room within [min, max] with the run's seed
    cct_min_k: float = 6500.0  # per-room colour temperature (2700 K lamps ... 6500 K daylight)
    cct_max_k: float = 6500.0

    def __post_init__(self) -> None:
        check(
            0.05 <= self.level_min <= self.level_max <= 3.0,
            "level_min",
            "need 0.05 <= min <= max <= 3",
        )
        check(
            1500.0 <= self.cct_min_k <= self.cct_max_k <= 10000.0,
            "cct_min_k",
            "need 1500 <= min <= max <= 10000 K",
        )

    @property
    def active(self) -> bool:
        return self != LightingRealism()


# Approximate sRGB white of a black body (blackbody colour tables), normalised to 6500 K:
# what a camera white-balanced for daylight sees of a white wall under that light.
_CCT_K = (1500.0, 2700.0, 4000.0, 5000.0, 6500.0, 10000.0)
_CCT_RGB = (
    (1.0, 0.43, 0.05),
    (1.0, 0.68, 0.34),
    (1.0, 0.84, 0.64),
    (1.0, 0.91, 0.81),
    (1.0, 1.0, 1.0),
    (0.79, 0.86, 1.0),
)


def cct_rgb(kelvin: float) -> np.ndarray:
    """(3,) channel factors of a light of this colour temperature (interpolated table)."""
    rgb = np.array(_CCT_RGB)
    return np.array([np.interp(kelvin, _CCT_K, rgb[:, c]) for c in range(3)])


def room_lights(r: LightingRealism, rooms: list, seed: int) -> dict[str, np.ndarray]:
    """Per room name: its light's channel factors (level x colour), drawn with the seed."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 7002]))
    out = {}
    for room in rooms:
        level = rng.uniform(r.level_min, r.level_max)
        out[room.name] = level * cct_rgb(rng.uniform(r.cct_min_k, r.cct_max_k))
    return out


@dataclass(frozen=True)
class Realism:
    name: str = "ideal"
    camera: CameraRealism = field(default_factory=CameraRealism)
    sonar: SonarRealism = field(default_factory=SonarRealism)
    odometry: OdometryRealism = field(default_factory=OdometryRealism)
    head: HeadRealism = field(default_factory=HeadRealism)
    start: StartRealism = field(default_factory=StartRealism)
    surfaces: SurfaceRealism = field(default_factory=SurfaceRealism)
    lighting: LightingRealism = field(default_factory=LightingRealism)


NAO_PROFILE = Realism(
    "nao",
    CameraRealism(
        read_noise_dn=1.5,
        shot_gain_dn=0.063,
        exposure_s=0.02,
        ae_tau_s=0.3,
        vignetting=0.25,
        distortion_k1=-0.06,
        calib_k1_std=0.01,
        jpeg_quality=80,
        drop_prob=0.02,
    ),
    SonarRealism(
        oblique_deg=35.0,
        oblique_miss_prob=0.7,
        crosstalk_prob=0.03,
        ghost_prob=0.01,
        blind_zone_m=0.25,
    ),
    OdometryRealism(slip_bursts_per_min=1.0, stumbles_per_min=0.2),
    HeadRealism(encoder_noise_deg=0.2, extrinsic_error_deg=0.5),
    StartRealism(xy_std_m=0.10, yaw_std_deg=3.0),
    SurfaceRealism(plain_frac=0.6),
    LightingRealism(level_min=0.7, level_max=1.1, cct_min_k=2700.0, cct_max_k=5000.0),
)

# A dim home (gain up: 4x the noise, longer exposure), plain surfaces, a worn robot.
HARSH_PROFILE = Realism(
    "harsh",
    replace(
        NAO_PROFILE.camera,
        read_noise_dn=4.0,
        shot_gain_dn=0.25,
        exposure_s=0.04,
        ae_tau_s=0.6,
        vignetting=0.4,
        distortion_k1=-0.1,
        calib_k1_std=0.02,
        jpeg_quality=60,
        drop_prob=0.05,
    ),
    replace(
        NAO_PROFILE.sonar,
        oblique_deg=30.0,
        crosstalk_prob=0.08,
        ghost_prob=0.03,
        blind_zone_m=0.30,
    ),
    OdometryRealism(slip_bursts_per_min=3.0, slip_loss_frac=0.4, stumbles_per_min=0.5),
    HeadRealism(encoder_noise_deg=0.4, extrinsic_error_deg=1.0),
    StartRealism(xy_std_m=0.20, yaw_std_deg=6.0),
    SurfaceRealism(plain_frac=0.9),
    LightingRealism(level_min=0.35, level_max=0.8, cct_min_k=2400.0, cct_max_k=4000.0),
)

PROFILES: dict[str, Realism] = {"ideal": Realism(), "nao": NAO_PROFILE, "harsh": HARSH_PROFILE}
GROUPS = ("camera", "sonar", "odometry", "head", "start", "surfaces", "lighting")


def profile(name: str) -> Realism:
    check(name in PROFILES, "realism", f"unknown profile {name!r} (one of {', '.join(PROFILES)})")
    return PROFILES[name]


def with_params(base: Realism, params: list[tuple[str, Any]], where: str = "realism") -> Realism:
    """``base`` with single ``group.field`` values replaced; raises DecodeError naming
    ``where[i].param`` or ``where[i].value`` and the reason."""
    groups = {g: getattr(base, g) for g in GROUPS}
    for i, (param, value) in enumerate(params):
        group, _, name = str(param).partition(".")
        check(
            group in groups,
            f"{where}[{i}].param",
            f"{param!r}: unknown group (one of {', '.join(GROUPS)})",
        )
        known = {f.name: f for f in fields(groups[group])}
        check(name in known, f"{where}[{i}].param", f"{param!r}: no such field in {group!r}")
        kind = type(getattr(groups[group], name))
        ok = isinstance(value, int | float) and not isinstance(value, bool)
        check(ok and math.isfinite(float(value)), f"{where}[{i}].value", "must be a finite number")
        if kind is int:
            check(float(value).is_integer(), f"{where}[{i}].value", "must be a whole number")
            value = int(value)
        try:
            groups[group] = replace(groups[group], **{name: kind(value)})
        except DecodeError as exc:
            raise DecodeError(f"{where}[{i}].value", f"{param}: {exc.reason}") from None
    return replace(base, **groups)


def plain_surfaces(sc: Scenario, frac: float, seed: int) -> Scenario:
    """The scenario with a ``frac`` share of its floors, walls and furniture repainted
    ``plain`` (drawn per surface with the run's seed): real homes are mostly plain."""
    if frac <= 0.0:
        return sc
    rng = np.random.default_rng(np.random.SeedSequence([seed, 7001]))

    def paint(items: list, attr: str) -> list:
        return [replace(x, **{attr: "plain"}) if rng.random() < frac else x for x in items]

    return replace(
        sc,
        rooms=paint(sc.rooms, "floor_texture"),
        walls=paint(sc.walls, "texture"),
        furniture=paint(sc.furniture, "texture"),
    )


def for_scenario(sc: Scenario, name: str | None, source: str = "<scenario>") -> Realism:
    """The run's realism: ``name`` (the run's flag), else the scenario's own profile, else
    ``ideal``, with the scenario's ``[[realism]]`` overrides; ScenarioError on a bad one."""
    from shared.scenario import ScenarioError

    chosen = name or sc.realism_profile or "ideal"
    try:
        base = profile(chosen)
        return with_params(base, [(r.param, r.value) for r in sc.realism])
    except DecodeError as exc:
        raise ScenarioError(source, exc.field, exc.reason) from None


def robot_rng(seed: int, index: int, stream: int) -> np.random.Generator:
    """The realism generators of robot ``index`` (streams apart from the sensor models')."""
    return np.random.default_rng(np.random.SeedSequence([seed, index, 1000 + stream]))


def calibration(r: Realism, seed: int, index: int) -> tuple[float, float]:
    """The robot's calibration file (k1, k2): the true distortion plus a calibration error."""
    if r.camera.distortion_k1 == 0.0 and r.camera.distortion_k2 == 0.0:
        return 0.0, 0.0
    err = robot_rng(seed, index, 6).normal(0.0, r.camera.calib_k1_std)
    return float(r.camera.distortion_k1 + err), float(r.camera.distortion_k2)


def start_is_rough(r: Realism) -> bool:
    return r.start.xy_std_m > 0.0 or r.start.yaw_std_deg > 0.0
