"""Offline evaluation on the UTIAS MR.CLAM data sets: the loader (:mod:`.data`), single-robot
runs (:mod:`.runs`), the team EKF-SLAM (:mod:`.team`) with its RTS smoother (:mod:`.rts`),
the GTSAM baselines (:mod:`.gtsam_batch`) and the ``nao-home mrclam`` runner
(:mod:`.runner`). The estimators come from the agent's code (services.robot_agent.estimator).
"""
