"""Offline evaluation: everything that reads ground truth or scores a run. Never imported by a
service (tests/unit/test_import_rules.py checks it); deploy and benchmarks call it.

- :mod:`evaluation.trajectory`: ATE/RPE/drift/NEES maths on trajectories.
- :mod:`evaluation.coverage`: ground-truth rasters of a scenario and occupancy-grid scores.
- :mod:`evaluation.metrics`: a run folder's metrics.json.
- :mod:`evaluation.report`: the run report (SLAM plots, report.md).
- :mod:`evaluation.mrclam`: the offline MR.CLAM comparison and its GTSAM baselines.
"""
