"""The robot agent: one process per robot (EKF-SLAM, perception, hazards, motion control)."""
