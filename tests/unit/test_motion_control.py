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
    assert (
        scan
        and max(c.head_yaw_rad for c in scan) > 0.5
        and min(c.head_yaw_rad for c in scan) < -0.5
    )
    assert all(c.vx_mps == 0.0 for c in scan)
    first_scan = actions.index("Scan")
    last_scan_of_first = first_scan + actions[first_scan:].index("Forwards")
    assert last_scan_of_first - first_scan <= int(1.0 / DT) + 1  # back to walking after 1 s


def test_obstacle_during_scan_interrupts_it():
    ctrl = MotionController(MotionConfig(scan_every_steps=1, scan_duration_s=5.0))
    run(ctrl, 0.0, 3, 2.0, 2.0)
    assert ctrl.mode.name == "SCAN"
    assert ctrl.step(1.0, 2.0, 0.3).action == "Stop"


def test_object_in_the_corridor_reads_as_an_echo_and_stops_the_walk():
    from services.robot_agent.motion import corridor_ranges

    pose = (0.0, 0.0, 0.0)
    # A plate 0.8 m ahead, 0.1 m to the left: contact disc 0.36 m -> about 0.45 m of walk.
    left, right = corridor_ranges(pose, [(0.8, 0.1, 0.36)], 0.32)
    assert right is None and 0.32 + 0.35 < left < 0.32 + 0.5
    # Beside the body (not in the corridor) or behind it: no echo (turning cannot touch it).
    assert corridor_ranges(pose, [(0.3, 0.5, 0.36), (-0.2, 0.0, 0.36)], 0.32) == (None, None)
    # Walking towards it, the controller stops before the body reaches the contact disc.
    ctrl = MotionController(MotionConfig(scan_every_steps=1000))
    x, stopped_at = 0.0, None
    for i in range(200):
        vl, vr = ctrl.object_ranges((x, 0.0, 0.0), [(0.8, 0.1, 0.36)], driven=True)
        cmd = ctrl.step(i * DT, vl, vr, drive=(0.15, 0.0, 0.0))
        if cmd.action == "Stop":
            stopped_at = x
            break
        x += cmd.vx_mps * DT
    assert stopped_at is not None and 0.8 - stopped_at > 0.33


def test_object_found_inside_the_contact_disc_turns_the_robot_away():
    import math

    ctrl = MotionController(MotionConfig(scan_every_steps=1000))
    obj = (0.2, 0.05, 0.36)
    x, y, th, acts, dists = 0.0, 0.0, 0.0, [], []
    for i in range(300):
        vl, vr = ctrl.object_ranges((x, y, th), [obj], driven=True)
        cmd = ctrl.step(i * DT, vl, vr, drive=(0.15, 0.0, 0.0))
        acts.append(cmd.action)
        th += cmd.wz_radps * DT
        x += cmd.vx_mps * DT * math.cos(th)
        y += cmd.vx_mps * DT * math.sin(th)
        dists.append(math.dist((x, y), obj[:2]))
    assert acts[0] == "Stop" and "TurnRight" in acts  # the object is on the left
    assert acts[-1] == "Forwards"  # walks on once the object is out of its corridor
    assert min(dists) >= math.dist((0, 0), obj[:2]) - 1e-3  # never nearer than found
    assert dists[-1] > obj[2]  # and out of the disc
