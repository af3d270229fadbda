"""Algorithm 3: obstacle → stop, turn, resume; periodic stop-and-scan."""

from services.robot_agent.motion import MotionConfig, MotionController

DT = 0.05


def run(ctrl, t0, n, left, right):
    cmds = []
    for i in range(n):
        cmds.append(ctrl.step(t0 + i * DT, left, right))
    return cmds


def test_walks_forward_when_clear():
    ctrl = MotionController(MotionConfig(scan_every_steps=1000))
    cmds = run(ctrl, 0.0, 20, None, 2.0)
    assert all(c.action == "Forwards" and c.vx_mps > 0 for c in cmds)
    assert all(c.head_pitch_rad > 0 for c in cmds)  # looking down at the floor


def test_obstacle_stops_then_turns_away_then_resumes():
    cfg = MotionConfig(scan_every_steps=1000)
    ctrl = MotionController(cfg)
    first = ctrl.step(0.0, 0.4, 1.5)  # obstacle on the left
    assert first.action == "Stop" and first.vx_mps == 0.0
    assert ctrl.turn_after_obstacle
    cmds = run(ctrl, DT, 40, 0.4, 1.5)
    turning = [c for c in cmds if c.action.startswith("Turn")]
    assert turning and all(c.action == "TurnRight" and c.wz_radps < 0 for c in turning)
    assert all(c.vx_mps == 0.0 for c in cmds)
    resumed = run(ctrl, 3.0, 10, 2.0, 2.0)
    assert resumed[-1].action == "Forwards"
    assert not ctrl.turn_after_obstacle


def test_periodic_scan_sweeps_head_and_returns_to_walking():
    cfg = MotionConfig(scan_every_steps=10, scan_duration_s=1.0, scan_yaw_rad=0.8)
    ctrl = MotionController(cfg)
    cmds = run(ctrl, 0.0, 60, 2.0, 2.0)
    actions = [c.action for c in cmds]
    assert actions[:10] == ["Forwards"] * 10
    assert actions[10] == "Stop"
    scan = [c for c in cmds if c.action == "Scan"]
    assert scan and max(c.head_yaw_rad for c in scan) > 0.5 and min(c.head_yaw_rad for c in scan) < -0.5
    assert all(c.vx_mps == 0.0 for c in scan)
    first_scan = actions.index("Scan")
    last_scan_of_first = first_scan + actions[first_scan:].index("Forwards")
    assert last_scan_of_first - first_scan <= int(1.0 / DT) + 1  # back to walking after 1 s


def test_obstacle_during_scan_interrupts_it():
    ctrl = MotionController(MotionConfig(scan_every_steps=1, scan_duration_s=5.0))
    run(ctrl, 0.0, 3, 2.0, 2.0)
    assert ctrl.mode.name == "SCAN"
    assert ctrl.step(1.0, 2.0, 0.3).action == "Stop"
