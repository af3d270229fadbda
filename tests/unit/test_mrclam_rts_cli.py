"""``nao-home mrclam --cooperative --json`` carries the smoothed team method
(``ekf_team_rts``) per robot with the same fields as the others, and the position NEES of
every method that has covariances: synthetic two-robot logs written as an MR.CLAM folder."""

from __future__ import annotations

import json

import numpy as np
from test_mrclam_team import LANDMARKS, _logs

from evaluation.mrclam import runner as mrclam

FIELDS = ("ate_rmse_m", "max_error_m", "final_error_m", "path_length_m", "runtime_s")


def _write_dataset(folder):
    logs = _logs()
    barcode = {s: 100 + s for s in (*logs, *LANDMARKS)}
    np.savetxt(folder / "Barcodes.dat", [[s, b] for s, b in barcode.items()], fmt="%d")
    np.savetxt(
        folder / "Landmark_Groundtruth.dat",
        [[s, x, y, 0.001, 0.001] for s, (x, y) in LANDMARKS.items()],
    )
    for n, log in logs.items():
        meas = log.meas.copy()
        meas[:, 1] = [barcode[int(s)] for s in meas[:, 1]]
        np.savetxt(folder / f"Robot{n}_Odometry.dat", log.odom)
        np.savetxt(folder / f"Robot{n}_Measurement.dat", meas)
        np.savetxt(folder / f"Robot{n}_Groundtruth.dat", log.gt)


def test_cli_json_has_the_smoothed_team_method(tmp_path):
    _write_dataset(tmp_path)
    out = tmp_path / "out.json"
    argv = [str(tmp_path), "--robot", "1", "--robot", "2", "--cooperative", "--lag-s", "0.18"]
    assert mrclam.main([*argv, "--methods", "ekf,gtsam", "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert "ekf_team_rts" in doc["methods"]
    for robot in ("1", "2"):
        res = doc["robots"][robot]
        assert {"ekf_team", "ekf_team_rts", "gtsam_team"} <= set(res)
        for m in ("ekf_team", "ekf_team_rts", "gtsam_team"):
            assert all(np.isfinite(res[m][f]) for f in FIELDS), m
            assert res[m]["nees_pos"] > 0 and len(res[m]["nees_pos_bounds_95"]) == 2
        rts, team = res["ekf_team_rts"], res["ekf_team"]
        assert rts["ate_rmse_m"] < team["ate_rmse_m"] < 0.1
        assert rts["runtime_s"] > team["runtime_s"]  # forward + backward pass
        assert rts["evaluated_poses"] == team["evaluated_poses"]
