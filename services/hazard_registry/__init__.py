"""The hazard registry: merges every robot's alerts into one list of physical hazards.

``fusion`` is the pure algorithm (gating, information-form fusion via filterpy's Kalman
update, lifecycle), ``store`` its SQLite persistence, ``__main__`` the Zenoh service that
wires them to keys.
"""
