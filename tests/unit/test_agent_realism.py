"""What the agent takes from its plan under a realism profile: the wide start prior when the
robot was put down by hand, and the calibration file it undistorts frames with."""

from __future__ import annotations

import math

import numpy as np

from deploy.supervisor import agent_plan
from services.robot_agent.config import AgentConfig
from services.robot_agent.core import AgentCore
from services.sim.realism import profile
from shared.scenario import DEFAULT_SCENARIO, load_scenario


def _core(name: str) -> AgentCore:
    sc = load_scenario(DEFAULT_SCENARIO)
    rs = sc.robots[0]
    plan = agent_plan(sc, rs.id, profile(name), 5, 0)
    return AgentCore(rs.id, AgentConfig(), rs.start_m, math.radians(rs.start_yaw_deg), plan)


def test_rough_start_gives_the_agents_own_wide_prior_and_calibration():
    fc = AgentConfig().estimator
    ideal, nao = _core("ideal"), _core("nao")
    assert np.allclose(
        np.sqrt(np.diag(ideal.ekf.cov)), [fc.start_std_m] * 2 + [fc.start_yaw_std_rad]
    )
    assert ideal.undistort is None
    std = np.sqrt(np.diag(nao.ekf.cov))
    assert np.allclose(std, [fc.rough_start_std_m] * 2 + [fc.rough_start_yaw_std_rad])
    # The prior covers the nao profile's start error (2-sigma clip) in position and heading.
    p = profile("nao").start
    assert 2 * p.xy_std_m <= 1.0 * fc.rough_start_std_m
    assert math.radians(2 * p.yaw_std_deg) <= 1.2 * fc.rough_start_yaw_std_rad
    assert nao.undistort is not None and nao.undistort.k1 != profile("nao").camera.distortion_k1
