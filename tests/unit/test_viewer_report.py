"""The run report draws non-trivial SLAM plots (blue trajectory, not blank) and a metrics
table from the files a run leaves, and survives missing or malformed inputs."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from matplotlib import image as mpimg

from evaluation import report
from evaluation.report import make_report, read_features, read_grid, read_hazards, read_tum
from shared.messages import Hazard
from shared.scenario import DEFAULT_SCENARIO, load_scenario


@pytest.fixture(scope="module")
def scenario():
    return load_scenario(DEFAULT_SCENARIO)


def _tum(path, cx: float, drift: float, n: int = 200) -> None:
    t = np.linspace(0.0, 40.0, n)
    a = 0.15 * t
    yaw = a + math.pi / 2
    rows = np.c_[
        t,
        cx + 1.4 * np.cos(a) + drift * t,
        2.5 + 1.4 * np.sin(a),
        np.zeros(n),
        np.zeros(n),
        np.zeros(n),
        np.sin(yaw / 2),
        np.cos(yaw / 2),
    ]
    np.savetxt(path, rows, header="t x y z qx qy qz qw")


def _run_dir(tmp_path):
    for i, rid in enumerate(("nao1", "nao2")):
        _tum(tmp_path / f"truth_{rid}.tum", 3.0 + 5 * i, 0.0)
        _tum(tmp_path / f"{rid}_est.tum", 3.0 + 5 * i, 0.004)
        pts = np.random.default_rng(i).uniform([1 + 5 * i, 0.5], [5 + 5 * i, 4.5], (25, 2))
        np.savetxt(
            tmp_path / f"features_{rid}.csv", pts, delimiter=",", header="x_m,y_m", comments=""
        )
    hz = [
        Hazard(
            "h1", "fire", "confirmed", 4.0, 1.0, [0.01, 0, 0, 0.01], 0.9, 4, ["nao1"], 3.0, 9.0
        ).to_json_dict(),
        Hazard(
            "h2", "plate", "tentative", 8.5, 3.0, [0.02, 0, 0, 0.02], 0.5, 1, ["nao2"], 5.0, 6.0
        ).to_json_dict(),
    ]
    (tmp_path / "hazards.json").write_text(json.dumps(hz))
    return tmp_path


def _blue_pixels(png) -> int:
    img = mpimg.imread(png)[:, :, :3]
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return int(np.sum((b > 0.7) & (r < 0.25) & (g < 0.45)))


def test_report_writes_plots_and_table(tmp_path, scenario):
    run = _run_dir(tmp_path)
    metrics = {
        "robots": {
            "nao1": {"distance_m": 8.8, "ate_rmse_m": 0.0812},
            "nao2": {"distance_m": 8.7, "ate_rmse_m": 0.0905},
        },
        "hazards": {"reported": 2, "truth": 5, "precision": 0.5},
        "run": {"complete": True, "sim_time_s": 40.0},
    }
    out = make_report(run, scenario, metrics)
    names = [p.name for p in out]
    assert names == ["slam_nao1.png", "slam_nao2.png", "slam_merged.png", "report.md"]
    for png in out[:3]:
        assert png.stat().st_size > 30_000
        img = mpimg.imread(png)[:, :, :3]
        assert img.shape[0] > 400 and img.shape[1] > 800
        assert img.std() > 0.05, f"{png.name} is blank"
        assert _blue_pixels(png) > 300, f"{png.name} has no blue trajectory"
    md = (run / "report.md").read_text()
    assert "| nao1 | 8.800 | 0.081 |" in md
    assert "| precision | 0.500 |" in md
    assert "![slam_merged](slam_merged.png)" in md


def test_report_without_trajectories_has_no_blue(tmp_path, scenario):
    out = make_report(tmp_path, scenario, {})
    assert [p.name for p in out][-1] == "report.md"
    for png in out[:-1]:
        assert _blue_pixels(png) < 50  # walls and furniture only: the blue check can fail
        assert mpimg.imread(png)[:, :, :3].std() > 0.02  # but the home is drawn


def test_readers_tolerate_bad_files(tmp_path):
    (tmp_path / "a.tum").write_text("not numbers\n")
    assert read_tum(tmp_path / "a.tum") is None
    assert read_tum(tmp_path / "missing.tum") is None
    (tmp_path / "f.csv").write_text("x_m,y_m\n")
    assert read_features(tmp_path / "f.csv").shape == (0, 2)
    (tmp_path / "f1.csv").write_text("x_m,y_m\n1.5,2.5\n")
    assert read_features(tmp_path / "f1.csv").tolist() == [[1.5, 2.5]]
    good = Hazard(
        "h1", "fire", "confirmed", 1.0, 1.0, [0.01, 0, 0, 0.01], 0.9, 1, ["a"], 0.0, 1.0
    ).to_json_dict()
    (tmp_path / "h.json").write_text(json.dumps([good, {"schema": "nao-home/hazard"}]))
    assert [h.hazard_id for h in read_hazards(tmp_path / "h.json")] == ["h1"]
    (tmp_path / "bad.json").write_text("{")
    assert read_hazards(tmp_path / "bad.json") == []


def test_tum_yaw_is_read_from_the_quaternion(tmp_path):
    _tum(tmp_path / "t.tum", 3.0, 0.0, n=10)
    tr = read_tum(tmp_path / "t.tum")
    a = 0.15 * tr.t_s
    err = np.angle(np.exp(1j * (tr.yaw_rad - (a + math.pi / 2))))
    assert np.max(np.abs(err)) < 1e-6


def _grid_npz(path, occupied_xy) -> None:
    """An agent-like grid_<id>.npz: 10 cm cells over the home, free where observed, one
    occupied cell at ``occupied_xy``, the rest never observed."""
    res, origin = 0.1, (0.0, 0.0)
    lo = np.zeros((50, 110), np.float32)
    observed = np.zeros_like(lo, dtype=np.uint16)
    lo[5:25, 10:40], observed[5:25, 10:40] = -3.0, 4  # a free patch around (2.5, 1.5)
    ix, iy = int(occupied_xy[0] / res), int(occupied_xy[1] / res)
    lo[iy, ix], observed[iy, ix] = 4.0, 9
    np.savez_compressed(
        path, logodds=lo, observed=observed, origin=np.asarray(origin), resolution=np.asarray(res)
    )


def test_grid_is_drawn_under_the_map_and_shared_hazards_are_shown(tmp_path, scenario):
    run = _run_dir(tmp_path)
    _grid_npz(run / "grid_nao1.npz", (3.05, 2.05))
    grid = read_grid(run / "grid_nao1.npz")
    assert grid is not None and grid.extent == (0.0, 11.0, 0.0, 5.0)
    assert np.isnan(grid.p_occ[40, 100]) and grid.p_occ[10, 20] < 0.1
    assert grid.p_occ[20, 30] > 0.9
    out = make_report(run, scenario, {}, screenshot=False)
    assert "screenshot.png" not in [p.name for p in out]
    img = mpimg.imread(run / "slam_nao1.png")[:, :, :3]
    img2 = mpimg.imread(run / "slam_nao2.png")[:, :, :3]

    # nao1 has a grid (grey cells), nao2 none: the plots differ by more than the trajectory
    def grey(a: np.ndarray) -> int:
        return int(np.sum((np.ptp(a, axis=2) < 0.03) & (a[..., 0] > 0.2) & (a[..., 0] < 0.8)))

    assert grey(img) > grey(img2) + 200


def test_each_robot_plot_shows_the_other_robots_hazards(tmp_path, scenario, monkeypatch):
    run = _run_dir(tmp_path)  # h1 reported by nao1, h2 by nao2
    texts: dict[str, list[str]] = {}
    orig = report._draw_hazards

    def spy(ax, hazards, owner=None):
        orig(ax, hazards, owner)
        texts[owner] = sorted(t.get_text() for t in ax.texts if "(" in t.get_text())

    monkeypatch.setattr(report, "_draw_hazards", spy)
    make_report(run, scenario, {}, screenshot=False)
    assert texts["nao1"] == ["fire (confirmed)", "plate (tentative) via nao2"]
    assert texts["nao2"] == ["fire (confirmed) via nao1", "plate (tentative)"]
    assert texts[None] == ["fire (confirmed)", "plate (tentative)"]  # merged: no "via"


def test_bad_grid_file_is_no_grid(tmp_path):
    (tmp_path / "g.npz").write_bytes(b"not a zip")
    assert read_grid(tmp_path / "g.npz") is None
    np.savez(tmp_path / "h.npz", logodds=np.zeros((3, 3)))  # no origin/resolution
    assert read_grid(tmp_path / "h.npz") is None


def test_report_draws_the_team_map(tmp_path, scenario):
    run = _run_dir(tmp_path)
    shape = (54, 114)
    lo = np.zeros(shape, np.float32)
    lo[:, :60], lo[:, 60:] = -2.0, -1.0
    ff = np.full((2,) + shape, np.inf, np.float32)
    ff[0][:, :60], ff[1][:, 50:] = 4.0, 6.0
    (run / "team_map").mkdir()
    np.savez_compressed(
        run / "team_map" / "map_final.npz",
        t_s=np.asarray(40.0),
        origin=np.asarray([-0.2, -0.2]),
        resolution=np.asarray(0.1),
        logodds=lo,
        observed=np.ones(shape, bool),
        robots=np.asarray(["nao1", "nao2"]),
        first_free_s=ff,
    )
    team = {"coverage": 0.97, "time_to_95_coverage_s": 6.0, "redundant_coverage": 0.08}
    team["coverage_over_time"] = [[10.0, 0.97]]
    out = make_report(run, scenario, {"team": team}, screenshot=False)
    assert "team_map.png" in [p.name for p in out]
    img = mpimg.imread(run / "team_map.png")[:, :, :3]
    assert img.shape[1] > 1000 and img.std() > 0.05
    md = (run / "report.md").read_text()
    assert "| time to 95 % coverage (s) | 6.000 |" in md and "![team_map](team_map.png)" in md
