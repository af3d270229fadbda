"""The replica of the team filter (services/robot_agent/estimator/replica.py) on synthetic
data: in order it is the centralized filter; shuffled, duplicated or lost-and-repaired
packets give the same estimate; an absent teammate times out and its late data are fused;
buffers are bounded; checkpoints resume exactly; the wire message round-trips."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

from services.robot_agent.estimator.coop import CoopConfig, slam_config_for
from services.robot_agent.estimator.replica import (
    RawWindow,
    ReplicaSlam,
    WindowMaker,
    params_of,
)
from services.robot_agent.estimator.team_ekf import NB, RobotSlot, TeamFilter
from shared.codec import DecodeError
from shared.messages import TeamRawWindows

CFG = CoopConfig()
P = params_of(CFG)
SCFG = slam_config_for(CFG)
TEAM = [1, 2, 3]
W = 0.25  # window, s
T0 = 1000.0
LANDMARKS = {6 + i: (math.cos(i) * 4.0, math.sin(1.7 * i) * 3.0) for i in range(8)}


def _ms(t: float) -> float:
    return round(t * 1000.0) / 1000.0


def make_logs(seconds: float = 40.0, seed: int = 1):
    """Per robot: start pose, commands (t, v, w) at 10 Hz, sightings (t, subj, r, b)."""
    rng = np.random.default_rng(seed)
    starts = {1: (0.0, 0.0, 0.0), 2: (1.0, 1.0, 1.5), 3: (-1.0, 0.5, -2.0)}
    logs = {}
    for n in TEAM:
        logs[n] = {"cmds": [], "sights": [], "pose": [], "start": starts[n]}
    x = {n: list(starts[n]) for n in TEAM}
    for k in range(int(seconds * 10)):
        t = _ms(T0 + 0.1 * k)
        for n in TEAM:
            v = round(0.15 + 0.05 * math.sin(0.1 * k + n), 3)
            w = round(0.2 * math.sin(0.05 * k * n), 3)
            if k % 7 != 0:  # repeats: the maker sends changes only
                v, w = logs[n]["cmds"][-1][1:] if logs[n]["cmds"] else (v, w)
            logs[n]["cmds"].append((t, v, w))
            x[n][0] += v * 0.1 * math.cos(x[n][2])
            x[n][1] += v * 0.1 * math.sin(x[n][2])
            x[n][2] += w * 0.1
            logs[n]["pose"].append((t, *x[n]))
        if k % 5 == 2:
            for n in TEAM:
                px, py, th = x[n]
                targets = dict(LANDMARKS)
                targets.update({m: tuple(x[m][:2]) for m in TEAM if m != n})
                for s, (lx, ly) in sorted(targets.items()):
                    r = math.hypot(lx - px, ly - py)
                    b = math.atan2(ly - py, lx - px) - th
                    b = (b + math.pi) % (2 * math.pi) - math.pi
                    if 0.3 < r < 6.0 and abs(b) < 1.2:
                        r = round(r + rng.normal(0, 0.03), 3)
                        b = round(b + rng.normal(0, 0.01), 3)
                        logs[n]["sights"].append((t, s, r, b))
    return logs


def windows_of(logs) -> dict[int, list[RawWindow]]:
    out = {}
    n_ticks = int(math.ceil((logs[1]["cmds"][-1][0] - T0) / W)) + 1
    for n in TEAM:
        mk = WindowMaker(n, logs[n]["start"], P)
        out[n] = []
        for k in range(n_ticks):
            a, b = T0 + k * W, T0 + (k + 1) * W
            cmds = [c for c in logs[n]["cmds"] if a <= c[0] < b]
            sights = [s for s in logs[n]["sights"] if a <= s[0] < b]
            out[n].append(mk.make(k, b, cmds, sights))
    return out


@pytest.fixture(scope="module")
def data():
    logs = make_logs()
    return logs, windows_of(logs)


def centralized(logs) -> TeamFilter:
    """The team filter fed with all the data at once, rows in time order."""
    slots = {
        n: RobotSlot(NB * i, [], [], [], P.turn_bias_std_radps, P.range_model)
        for i, n in enumerate(TEAM)
    }
    for n in TEAM:
        for t, v, w in logs[n]["cmds"]:
            slots[n].append(t + P.lag_s, v, w)
    f = TeamFilter(slots, {n: logs[n]["start"] for n in TEAM}, SCFG, P.landmark_rw_m2_per_s)
    rows = [(s[0], n, *s[1:]) for n in TEAM for s in logs[n]["sights"]]
    rows.sort(key=lambda e: e[0])
    for t, n, s, r, b in rows:
        if P.min_range_m <= r <= P.max_range_m:
            f.observe(n, t, int(s), r, b)
    return f


def run(wins, order, own=1, t_begin=T0):
    rep = ReplicaSlam(P, SCFG, TEAM, own, t_begin)
    for w in order:
        rep.add(w)
    last = len(wins[1]) - 1
    rep.advance(last)
    return rep


def test_in_order_is_the_centralized_filter(data):
    logs, wins = data
    order = [wins[n][k] for k in range(len(wins[1])) for n in TEAM]
    rep = run(wins, order)
    ref = centralized(logs)
    assert rep.done == len(wins[1]) - 1
    assert len(rep.f.x) == len(ref.x) > 3 * NB  # landmarks were mapped
    np.testing.assert_array_equal(rep.f.x, ref.x)
    np.testing.assert_array_equal(rep.f.P, ref.P)
    assert rep.f.counts["robot"] > 0 and rep.f.counts["landmark"] > 0


def test_shuffled_and_duplicated_packets_give_the_same_estimate(data):
    _, wins = data
    order = [wins[n][k] for k in range(len(wins[1])) for n in TEAM]
    ref = run(wins, order)
    shuffled = order + order[::3]  # every third packet twice
    random.Random(4).shuffle(shuffled)
    rep = run(wins, shuffled)
    np.testing.assert_array_equal(rep.f.x, ref.f.x)
    np.testing.assert_array_equal(rep.f.P, ref.f.P)
    assert rep.counts["duplicates"] == len(order[::3])


def test_lost_packets_repaired_from_history_give_the_same_estimate(data):
    logs, wins = data
    ref = centralized(logs)
    rng = random.Random(7)
    rep = ReplicaSlam(P, SCFG, TEAM, 1, T0)
    for k in range(len(wins[1])):
        rep.add(wins[1][k])
        for n in (2, 3):
            if rng.random() >= 0.3:
                rep.add(wins[n][k])
        rep.advance(k)
        rep.report(T0 + (k + 1) * W)  # then the gaps are fetched (as from the queryable)
        for n in (2, 3):
            for j in rep.missing(n, k):
                rep.add(wins[n][j])
    rep.advance(len(wins[1]) - 1)
    np.testing.assert_array_equal(rep.f.x, ref.x)
    assert rep.counts["lead_reports"] > 10  # some windows were reported from the lead
    assert rep.counts["became_absent"] == 0


def test_absent_teammate_times_out_then_its_late_data_are_fused(data):
    _, wins = data
    rep = ReplicaSlam(P, SCFG, TEAM, 1, T0)
    n_t = len(wins[1])
    gone = range(40, 80)  # robot 3 silent for 10 s
    for k in range(n_t):
        rep.add(wins[1][k])
        rep.add(wins[2][k])
        if k not in gone:
            rep.add(wins[3][k])
        if k == 79:
            assert 3 in rep.absent
            assert rep.done >= 75  # the horizon went on without it
        if k == 85:  # it comes back and sends what it missed
            for j in gone:
                rep.add(wins[3][j])
        rep.advance(k)
    assert rep.done == n_t - 1
    assert 3 not in rep.absent
    assert rep.counts["became_absent"] == 1 and rep.counts["rejoined"] == 1
    assert rep.counts["late_fused"] >= len(gone)  # its own order, after the horizon
    b = rep.f.robots[3].base
    assert np.all(np.isfinite(rep.f.x)) and rep.f.P[b, b] < 1.0


def test_buffers_are_bounded(data):
    _, wins = data
    rep = ReplicaSlam(P, SCFG, TEAM, 1, T0)
    small = ReplicaSlam(type(P)(**{**P.__dict__, "max_pending_windows": 20}), SCFG, TEAM, 1, T0)
    for k in range(1, len(wins[2])):  # robot 2's first window never comes
        small.add(wins[2][k])
    assert len(small.pending[2]) == 20 and small.counts["overflow"] > 0
    order = [wins[n][k] for k in range(len(wins[1])) for n in TEAM]
    for w in order:
        rep.add(w)
        rep.advance(w.tick)
    assert all(len(b) <= 1 for b in rep.pending.values())
    assert all(len(s.v) < 100 for s in rep.f.robots.values())  # applied commands dropped


def test_checkpoint_resumes_exactly(data):
    _, wins = data
    order = [wins[n][k] for k in range(len(wins[1])) for n in TEAM]
    ref = run(wins, order)
    half = len(order) // 2
    a = ReplicaSlam(P, SCFG, TEAM, 1, T0)
    for w in order[:half]:
        a.add(w)
    a.advance(half // 3 - 2)
    import json

    b = ReplicaSlam(P, SCFG, TEAM, 1, T0)
    b.restore(json.loads(json.dumps(a.checkpoint())))
    for w in order[half:]:
        b.add(w)
    b.advance(len(wins[1]) - 1)
    np.testing.assert_array_equal(b.f.x, ref.f.x)


def test_report_is_the_replica_then_the_lead(data):
    _, wins = data
    rep = ReplicaSlam(P, SCFG, TEAM, 1, T0)
    for k in range(20):
        for n in TEAM:
            rep.add(wins[n][k])
    rep.advance(15)
    out = rep.report(T0 + 20 * W)  # 4 windows ahead of the horizon: the lead
    assert out[-1][0] == T0 + 20 * W
    ts = [r[0] for r in out]
    assert ts == sorted(ts)
    assert np.isfinite(out[-1][9])  # the lead's last record has the full covariance
    assert rep.counts["lead_reports"] == 1


def test_wire_round_trip_is_exact_and_refuses_bad_input(data):
    _, wins = data
    w = next(x for x in wins[2] if x.cmds and x.sights)
    msg = TeamRawWindows.build("robot2", w.start, [(w.tick, w.t_end_s, w.cmds, w.sights)])
    back = TeamRawWindows.decode(msg.encode())
    cmds, sights = TeamRawWindows.rows(back.windows[0])
    assert cmds == w.cmds and sights == w.sights
    assert back.windows[0].tick == w.tick and back.start == w.start
    with pytest.raises(DecodeError):
        TeamRawWindows.decode(b"\x93\x01\x02")
    bad = msg.encode().replace(b"nao-home/team-raw", b"nao-home/team-rax")
    with pytest.raises(DecodeError):
        TeamRawWindows.decode(bad)
