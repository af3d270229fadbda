"""The team map service: every robot's occupancy grid merged in the world frame (``home/map``)."""
