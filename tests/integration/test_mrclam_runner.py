"""MR.CLAM runner on real data: one robot's whole log (and a slice), all three methods.

Needs the data set: $NAO_HOME_MRCLAM_DIR or ../shared/datasets/mrclam6 from the repo root.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from evaluation.mrclam import runner as mrclam
from evaluation.mrclam.data import load_dataset
from tests.support import require


def _dataset() -> Path:
    env = os.environ.get("NAO_HOME_MRCLAM_DIR")
    p = Path(env) if env else Path(__file__).resolve().parents[2].parent / "shared/datasets/mrclam6"
    require(p.is_dir(), f"MR.CLAM data set not found at {p} (set NAO_HOME_MRCLAM_DIR)")
    return p


def test_loader_maps_barcodes_and_drops_spurious_rows():
    d = load_dataset(_dataset(), [1, 3])
    assert d.barcode_to_subject[5] == 1 and d.barcode_to_subject[14] == 2
    assert len(d.landmarks) == 15
    for log in d.robots.values():
        assert set(log.meas[:, 1].astype(int)) <= set(range(1, 21))
        assert (log.odom[1:, 0] > log.odom[:-1, 0]).all()  # duplicates removed
    assert d.robots[3].dropped_barcodes > 0 and d.robots[3].duplicate_odom > 0


@pytest.mark.slow  # a whole 15-minute log through EKF, EKF twice more, and GTSAM
def test_runner_whole_log_beats_dead_reckoning(tmp_path):
    out = tmp_path / "r.json"
    rc = mrclam.main(
        [str(_dataset()), "--robot", "4", "--correspondences", "known", "--json", str(out)]
    )
    assert rc == 0
    res = json.loads(out.read_text())["robots"]["4"]
    assert set(res) == {"ekf", "ekf_calibrated", "ekf_rts", "dead_reckoning", "gtsam"}
    for m in res.values():
        assert m["evaluated_poses"] > 8000 and m["path_length_m"] > 30
    assert res["ekf"]["ate_rmse_m"] < res["dead_reckoning"]["ate_rmse_m"]
    assert res["gtsam"]["ate_rmse_m"] < res["dead_reckoning"]["ate_rmse_m"]
    # The smoothed filter (offline, as GTSAM) beats the causal one (Dataset 6 robot 4:
    # 0.545 against 0.762 m; GTSAM 0.402).
    assert res["ekf_rts"]["ate_rmse_m"] < 0.9 * res["ekf"]["ate_rmse_m"]
    assert res["ekf"]["realtime_factor"] > 100
    assert res["ekf"]["landmarks"] >= 10


def test_slice_and_unknown_correspondences_run(tmp_path):
    out = tmp_path / "s.json"
    rc = mrclam.main(
        [
            str(_dataset()),
            "--robot",
            "2",
            "--slice",
            "0",
            "120",
            "--methods",
            "ekf,dead_reckoning",
            "--correspondences",
            "unknown",
            "--json",
            str(out),
        ]
    )
    assert rc == 0
    res = json.loads(out.read_text())["robots"]["2"]
    assert 1000 < res["ekf"]["evaluated_poses"] <= 1210
    assert res["ekf"]["landmarks"] >= 1


def test_runner_refuses_missing_folder(tmp_path, capsys):
    assert mrclam.main([str(tmp_path / "nope"), "--robot", "1"]) == 2
    assert "cannot load" in capsys.readouterr().err


def test_cooperative_mode_uses_robot_sightings(tmp_path):
    out = tmp_path / "c.json"
    rc = mrclam.main(
        [
            str(_dataset()),
            "--robot",
            "3",
            "--slice",
            "0",
            "100",
            "--methods",
            "ekf",
            "--cooperative",
            "--json",
            str(out),
        ]
    )
    assert rc == 0
    res = json.loads(out.read_text())["robots"]
    assert set(res) == {"3"}
    coop = res["3"]["ekf_cooperative"]["robot_sightings"]
    assert coop["used"] > 20  # sightings of robots 1, 2, 4, 5 at their estimates
    assert res["3"]["ekf"]["robot_sightings"] == {"used": 0, "rejected": 0}
    team = res["3"]["ekf_team"]  # one filter over all five robots and their shared map
    assert team["robot_sightings"]["used"] > 100 and team["landmarks"] >= 10
    assert team["evaluated_poses"] > 900
    assert "gtsam_team" not in res["3"]  # only with the gtsam method


def test_team_gtsam_runs_on_a_slice():
    from evaluation.mrclam.gtsam_batch import gtsam_team
    from evaluation.mrclam.team import team_ekf_slam

    data = load_dataset(_dataset())
    logs = {n: mrclam.slice_log(log, 0.0, 60.0) for n, log in data.robots.items()}
    cfgs = {n: mrclam.mrclam_config(True) for n in logs}
    scfg = mrclam.slam_config(True)
    team = team_ekf_slam(logs, cfgs, scfg)
    out = gtsam_team(logs, cfgs, scfg, {n: tr.extra["calibration"] for n, tr in team.items()})
    assert set(out) == set(logs)
    assert out[1].extra["final_error"] < 0.1 * out[1].extra["initial_error"]
    for n, tr in out.items():
        assert mrclam.evaluate(tr, logs[n], cfgs[n])["ate_rmse_m"] < 0.3


@pytest.mark.slow  # all five whole logs through the team filter (~5 s CPU)
def test_team_ekf_meets_the_issue_targets_on_dataset_6():
    # Issue 9, known correspondences, whole logs, no alignment: every robot <= 0.20 m,
    # mean <= 0.15 m, >= 100x faster than real time (the whole team's CPU time against
    # one log's duration). Measured: 0.121/0.138/0.150/0.176/0.142 m, ~250x.
    from evaluation.mrclam.team import team_ekf_slam

    data = load_dataset(_dataset())
    cfgs = {n: mrclam.mrclam_config(True) for n in data.robots}
    out = team_ekf_slam(data.robots, cfgs, mrclam.slam_config(True))
    res = {n: mrclam.evaluate(out[n], data.robots[n], cfgs[n]) for n in out}
    ate = [r["ate_rmse_m"] for r in res.values()]
    assert len(ate) == 5 and max(ate) <= 0.20 and np.mean(ate) <= 0.15
    assert min(r["realtime_factor_cpu"] for r in res.values()) > 100


@pytest.mark.slow  # all five whole logs through the team filter (~13 s CPU)
def test_team_ekf_with_unknown_correspondences_on_dataset_6():
    # Issue 25 floors (the README's unknown-correspondence row): landmarks associated by
    # joint compatibility, robots by barcode, whole logs. Measured: mean 0.18 m, max 0.21 m,
    # 18 landmarks for 15; the issue's targets: mean <= 0.20, every robot <= 0.30 m.
    from evaluation.mrclam.association_score import score
    from evaluation.mrclam.team import team_ekf_slam

    data = load_dataset(_dataset())
    cfgs = {n: mrclam.mrclam_config(False) for n in data.robots}
    rw = mrclam.TEAM_LANDMARK_RW_M2_PER_S
    out = team_ekf_slam(data.robots, cfgs, mrclam.team_slam_config(False), False, rw)
    ate = [mrclam.evaluate(out[n], data.robots[n], cfgs[n])["ate_rmse_m"] for n in out]
    assert max(ate) <= 0.30 and np.mean(ate) <= 0.20
    x = out[1].extra
    assert 13 <= x["landmarks"] <= 20
    sightings = [a for tr in out.values() for a in tr.extra["association"]]
    sc = score(sightings, x["merges"], x["landmark_map"].keys())
    assert sc["error_rate"] < 0.06 and sc["missed"] == 0


def test_auto_lag_is_estimated_per_robot_without_ground_truth(tmp_path):
    out = tmp_path / "a.json"
    rc = mrclam.main(
        [
            str(_dataset()),
            "--robot",
            "2",
            "--slice",
            "0",
            "40",
            "--methods",
            "ekf,dead_reckoning",
            "--lag-s",
            "auto",
            "--json",
            str(out),
        ]
    )
    assert rc == 0
    res = json.loads(out.read_text())["robots"]["2"]
    lag = res["ekf"]["lag_s"]
    assert 0.1 <= lag <= 0.4 and res["dead_reckoning"]["lag_s"] == lag  # every method uses it
    scores = res["ekf"]["lag_nll_per_sighting"]
    assert set(scores) == {"0.1", "0.175", "0.25", "0.325", "0.4"}


def test_runner_refuses_a_bad_lag(capsys):
    with pytest.raises(SystemExit):
        mrclam.main([str(_dataset()), "--robot", "1", "--lag-s", "-1"])


def test_range_noise_grows_with_range():
    # Far sightings are noisier (Dataset 6: robust spread 0.03-0.07 m at 1-2 m, 0.1-0.3 m
    # at 3-9 m), so the runner's range std must grow with range.
    from evaluation.mrclam.runs import MrclamConfig, measurement_cov

    cfg = MrclamConfig()
    near, far = measurement_cov(cfg, 1.0), measurement_cov(cfg, 6.0)
    assert 0.05 < near[0, 0] ** 0.5 < 0.15 and far[0, 0] ** 0.5 > 0.3
    assert near[1, 1] == far[1, 1]


def test_gtsam_optimum_does_not_depend_on_its_start():
    # Started from the EKF's trajectory and map instead of dead reckoning, LM must reach
    # the same cost (the GTSAM reference is the optimum of its cost, not a local minimum).
    from evaluation.mrclam.gtsam_batch import gtsam_batch
    from evaluation.mrclam.runs import MrclamConfig, ekf_slam

    log = mrclam.slice_log(load_dataset(_dataset(), [1]).robots[1], 0.0, 120.0)
    cfg, scfg = MrclamConfig(), mrclam.slam_config(True)
    ekf = ekf_slam(log, cfg, scfg, known=True)
    a = gtsam_batch(log, cfg, scfg, calibration=ekf.extra["calibration"])
    b = gtsam_batch(log, cfg, scfg, calibration=ekf.extra["calibration"], init=ekf)
    assert a.extra["initial_error"] != b.extra["initial_error"]  # the start did change
    assert b.extra["final_error"] < b.extra["initial_error"]
    assert abs(a.extra["final_error"] - b.extra["final_error"]) < 0.02 * a.extra["final_error"]


def test_plain_and_gzipped_copies_give_the_same_result(tmp_path):
    import gzip

    plain = tmp_path / "plain"
    plain.mkdir()
    names = ["Barcodes", "Landmark_Groundtruth"] + [
        f"Robot2_{k}" for k in ("Odometry", "Measurement", "Groundtruth")
    ]
    for name in names:
        with gzip.open(_dataset() / f"{name}.dat.gz", "rb") as src:
            (plain / f"{name}.dat").write_bytes(src.read())
    out = {}
    for label, folder in (("gz", _dataset()), ("plain", plain)):
        path = tmp_path / f"{label}.json"
        argv = [str(folder), "--robot", "2", "--slice", "0", "60", "--methods", "ekf"]
        assert mrclam.main([*argv, "--json", str(path)]) == 0
        out[label] = json.loads(path.read_text())["robots"]["2"]["ekf"]
    assert out["plain"]["evaluated_poses"] == out["gz"]["evaluated_poses"] > 500
    assert out["plain"]["ate_rmse_m"] == out["gz"]["ate_rmse_m"]


@pytest.mark.slow  # five whole logs through the EKF + RTS (~18 s CPU) and GTSAM (~3 s)
def test_single_robot_smoothed_ekf_is_no_worse_than_gtsam_on_dataset_6():
    # Issue 20 item 5 (the README's ekf_rts row): the single-robot EKF-SLAM smoothed by RTS,
    # offline like GTSAM, against single-robot GTSAM on the same data. Measured (
    # after the stored-posterior fix): ekf_rts 0.195/0.281/0.171/0.541/0.378 (0.313) m,
    # gtsam 0.216/0.318/0.170/0.402/0.474 (0.316); the causal ekf 0.433.
    from evaluation.mrclam.gtsam_batch import gtsam_batch
    from evaluation.mrclam.single_rts import ekf_slam_rts

    data = load_dataset(_dataset())
    cfg, scfg = mrclam.mrclam_config(True), mrclam.slam_config(True)
    rts, gts, filt = [], [], []
    for log in data.robots.values():
        f, s = ekf_slam_rts(log, cfg, scfg)
        g = gtsam_batch(log, cfg, scfg, calibration=f.extra["calibration"])
        rts.append(mrclam.evaluate(s, log, cfg)["ate_rmse_m"])
        gts.append(mrclam.evaluate(g, log, cfg)["ate_rmse_m"])
        filt.append(mrclam.evaluate(f, log, cfg)["ate_rmse_m"])
    assert np.mean(rts) <= 0.34 and np.mean(rts) <= 1.05 * np.mean(gts)
    assert np.mean(rts) < 0.8 * np.mean(filt)


@pytest.mark.slow  # five whole logs: the IEKS (up to 8 filter + RTS passes each, ~200 s CPU)
def test_single_robot_iterated_smoother_and_causal_gtsam_on_dataset_6():
    # The README's ekf_ieks and gtsam_causal numbers (benchmarks/mrclam_single.py):
    # ekf_ieks 0.232/0.324/0.158/0.422/0.446 (0.316) m against batch gtsam 0.316;
    # gtsam_causal 0.257/0.462/0.293/0.408/0.518 (0.388) against the causal ekf 0.433.
    from evaluation.mrclam.gtsam_batch import gtsam_batch
    from evaluation.mrclam.gtsam_causal import gtsam_causal
    from evaluation.mrclam.single_ieks import ekf_slam_ieks
    from evaluation.mrclam.single_rts import ekf_slam_rts

    data = load_dataset(_dataset())
    cfg, scfg = mrclam.mrclam_config(True), mrclam.slam_config(True)
    ate: dict[str, list[float]] = {"ieks": [], "rts": [], "gtsam": [], "causal": []}
    for _, log in sorted(data.robots.items()):  # robots 1-5 in order
        f, s = ekf_slam_rts(log, cfg, scfg)
        trs = {
            "rts": s,
            "ieks": ekf_slam_ieks(log, cfg, scfg),
            "gtsam": gtsam_batch(log, cfg, scfg, calibration=f.extra["calibration"]),
            "causal": gtsam_causal(log, cfg, scfg, calibration_track=f.extra["calibration_track"]),
        }
        for k, tr in trs.items():
            ate[k].append(mrclam.evaluate(tr, log, cfg)["ate_rmse_m"])
    m = {k: float(np.mean(v)) for k, v in ate.items()}
    assert m["ieks"] <= 0.34 and m["ieks"] <= 1.05 * m["gtsam"]
    assert ate["ieks"][3] < 0.85 * ate["rts"][3]  # robot 4: the relinearised early heading
    assert m["causal"] <= 0.42


def test_runner_opt_in_iterated_smoother_and_causal_gtsam(tmp_path):
    # Robot 4, 0-180 s, where the causal filter's early heading goes wrong (measured: ekf
    # 0.666, ekf_rts 0.617, ekf_ieks 0.483, gtsam_causal 0.269 m): relinearising undoes part
    # of it, which RTS over the filter's own linearisation cannot.
    path = tmp_path / "m.json"
    argv = [str(_dataset()), "--robot", "4", "--slice", "0", "180"]
    methods = "ekf_ieks,ekf_rts,gtsam_causal,ekf"
    assert mrclam.main([*argv, "--methods", methods, "--json", str(path)]) == 0
    r = json.loads(path.read_text())["robots"]["4"]
    assert set(r) == set(methods.split(","))
    assert r["ekf_ieks"]["ate_rmse_m"] < 0.85 * r["ekf_rts"]["ate_rmse_m"]
    assert r["gtsam_causal"]["ate_rmse_m"] < r["ekf"]["ate_rmse_m"]
