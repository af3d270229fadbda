"""State estimation for the robot agent: pure numpy code, no zenoh, rerun or mujoco.

- :class:`PoseEkf` / :class:`EkfConfig`: pose EKF (filterpy based) fusing odometry, inertial
  yaw and range-bearing sightings of known landmarks; the pose-only baseline of
  ``benchmarks/slam_sim.py --replay``. The agent runs ``agent.AgentEstimator`` (EKF-SLAM).
"""

from .geometry import compose_odometry, wrap_angle
from .pose_ekf import EkfConfig, PoseEkf, odometry_noise

__all__ = ["EkfConfig", "PoseEkf", "compose_odometry", "odometry_noise", "wrap_angle"]
