"""Rerun's own native viewer, headless, draws a recording into a PNG: the maps' plan and the
camera image are visible (not a blank or "failed to load" window). Needs a Vulkan driver
(Mesa's software one on a machine without GPU); skipped with the reason where there is none."""

from __future__ import annotations

import glob

import numpy as np
import pytest
import rerun as rr
from matplotlib import image as mpimg

from services.viewer.blueprint import build_blueprint
from services.viewer.config import ViewerConfig
from services.viewer.recorder import Recorder
from services.viewer.screenshot import ScreenshotError, take_screenshot
from shared.messages import CameraFrame, PoseEstimate
from shared.scenario import DEFAULT_SCENARIO, load_scenario
from tests.support import require

pytestmark = [pytest.mark.integration, pytest.mark.slow]
ICDS = "/usr/share/vulkan/icd.d/*.json"


def test_headless_screenshot_shows_the_recording(tmp_path):
    require(glob.glob(ICDS), "no Vulkan driver (apt-get install mesa-vulkan-drivers)")
    scenario = load_scenario(DEFAULT_SCENARIO)
    path = tmp_path / "s.rrd"
    rec = rr.RecordingStream("nao-home-test", recording_id="shot")
    rec.save(path, default_blueprint=build_blueprint(["nao1", "nao2"], (0.0, 0.0, 11.0, 5.0)))
    r = Recorder(rec, ViewerConfig(out_path=str(path), camera_every_n=1), scenario)
    img = np.zeros((240, 320, 3), np.uint8)
    img[:, :, 0] = 255  # a pure red camera frame: easy to find in the picture
    for k in range(20):
        r.pose(
            PoseEstimate(
                "nao1", k, 0.05 * k, 1 + 0.1 * k, 1.0, 0.0, [0.01, 0, 0, 0, 0.01, 0, 0, 0, 0.002]
            )
        )
        r.camera(CameraFrame("nao1", k, 0.05 * k, 0.0, -0.3, 47.6, (0.05, 0, 0.5), img))
    r.close()
    png = tmp_path / "shot.png"
    try:
        take_screenshot(path, png, size=(1200, 700), timeout_s=120)
    except ScreenshotError as exc:
        pytest.fail(f"a Vulkan driver is installed but no screenshot: {exc}")
    pic = mpimg.imread(png)[:, :, :3]
    assert pic.shape[0] >= 700 and pic.shape[1] >= 1200
    red = (pic[..., 0] > 0.8) & (pic[..., 1] < 0.2) & (pic[..., 2] < 0.2)
    assert red.sum() > 2000, "the camera frame is not in the picture"
    light = (pic > 0.9).all(axis=2)
    assert light.sum() > 20000, "the maps' light background is not in the picture"
