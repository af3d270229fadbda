"""Our ATE equals evo's APE (translation part) on an exported TUM pair, within 1e-6 m."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from evaluation import trajectory as ev

evo_file_interface = pytest.importorskip("evo.tools.file_interface")
evo_metrics = pytest.importorskip("evo.core.metrics")
evo_sync = pytest.importorskip("evo.core.sync")


def _pair(tmp_path):
    rng = np.random.default_rng(11)
    t = 1.25e9 + np.arange(0, 60, 0.1)
    a = np.linspace(0, 3 * np.pi, len(t))
    gt = np.column_stack([2 * np.cos(a), np.sin(2 * a), a])
    est = gt + np.column_stack(
        [np.cumsum(rng.normal(0, 0.01, (len(t), 2)), axis=0), rng.normal(0, 0.01, len(t))]
    )
    c, s = np.cos(0.2), np.sin(0.2)
    est[:, :2] = est[:, :2] @ np.array([[c, -s], [s, c]]).T + [0.5, -0.3]
    est[:, 2] += 0.2
    ev.write_tum(tmp_path / "gt.tum", t, gt[:, 0], gt[:, 1], gt[:, 2])
    ev.write_tum(tmp_path / "est.tum", t, est[:, 0], est[:, 1], est[:, 2])
    return tmp_path / "est.tum", tmp_path / "gt.tum"


@pytest.mark.parametrize("align", [False, True])
def test_ate_matches_evo(tmp_path, align):
    p_est, p_gt = _pair(tmp_path)
    t_e, x_e, y_e, _ = ev.read_tum(p_est)
    t_g, x_g, y_g, _ = ev.read_tum(p_gt)
    i, j = ev.associate(t_e, t_g, max_dt=0.01)
    ours = ev.ate(np.column_stack([x_e, y_e])[i], np.column_stack([x_g, y_g])[j], align=align)

    traj_ref = evo_file_interface.read_tum_trajectory_file(str(p_gt))
    traj_est = evo_file_interface.read_tum_trajectory_file(str(p_est))
    traj_ref, traj_est = evo_sync.associate_trajectories(traj_ref, traj_est, max_diff=0.01)
    traj_est = copy.deepcopy(traj_est)
    if align:
        traj_est.align(traj_ref, correct_scale=False)
    ape = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
    ape.process_data((traj_ref, traj_est))
    theirs = ape.get_statistic(evo_metrics.StatisticsType.rmse)
    assert ours.rmse_m > 0.05  # a non-trivial error, so the comparison means something
    assert abs(ours.rmse_m - theirs) < 1e-6
