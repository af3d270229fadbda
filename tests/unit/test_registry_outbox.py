"""Unit tests of shared.outbox.AlertOutbox (agent-side resend until acknowledged)."""

from __future__ import annotations

import pytest

from shared.messages import Alert, AlertAck
from shared.outbox import AlertOutbox


def _a(aid="r1-1", seq=0, robot="r1"):
    return Alert(robot, aid, seq, 1, 0.0, "fire", 0.0, 0.0, [0.01, 0, 0, 0.01], 0.5, 1)


def test_due_with_exponential_backoff_until_acked():
    box = AlertOutbox(first_backoff_s=1.0, max_backoff_s=4.0)
    box.add(_a())
    assert box.due(0.0) == [_a()]  # due at once
    assert box.due(0.5) == []
    assert box.due(1.0) == [_a()]  # +1 s
    assert box.due(2.9) == []
    assert box.due(3.0) == [_a()]  # +2 s
    assert box.due(7.0) == [_a()]  # +4 s
    assert box.due(10.9) == [] and box.due(11.0) == [_a()]  # capped at 4 s
    assert box.ack(AlertAck("r1", [("r1-1", 0)])) == 1
    assert len(box) == 0 and box.due(100.0) == [] and box.next_due_s() is None


def test_only_latest_seq_matters():
    box = AlertOutbox()
    box.add(_a(seq=1), sent_at_s=0.0)
    box.add(_a(seq=0))  # older: ignored
    assert box.pending() == [_a(seq=1)]
    assert box.due(0.1) == []  # counted as sent at 0.0
    box.add(_a(seq=2))  # newer: replaces and is due at once
    assert box.due(0.1) == [_a(seq=2)]
    # An ack of an older seq does not cover the newer pending one.
    assert box.ack(AlertAck("r1", [("r1-1", 1)])) == 0 and len(box) == 1
    assert box.ack(AlertAck("r1", [("r1-1", 5)])) == 1 and len(box) == 0


def test_acks_of_other_robots_and_alerts_are_ignored():
    box = AlertOutbox()
    box.add(_a("r1-1"))
    box.add(_a("r1-2"))
    assert box.ack(AlertAck("r2", [("r1-1", 0)])) == 0
    assert box.ack(AlertAck("r1", [("r1-9", 0), ("r1-2", 0)])) == 1
    assert [a.alert_id for a in box.pending()] == ["r1-1"]
    with pytest.raises(ValueError):
        box.add(_a(robot="r2", aid="r2-1"))
