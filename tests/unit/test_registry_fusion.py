"""Unit tests of the registry's pure fusion: gating, fusion, track replacement, lifecycle."""

from __future__ import annotations

import numpy as np
import pytest
from msgspec.structs import replace

from services.hazard_registry.fusion import FusionParams, HazardFusion
from shared.codec import DecodeError
from shared.messages import Alert, cov_matrix


def alert(
    robot="r1",
    aid=None,
    seq=0,
    x=1.0,
    y=2.0,
    var=0.01,
    kind="fire",
    obs=1,
    status="seen",
    t=1.0,
    conf=0.8,
) -> Alert:
    return Alert(
        robot_id=robot,
        alert_id=aid or f"{robot}-1",
        seq=seq,
        tick=int(t * 20),
        t_s=t,
        hazard_type=kind,
        x_m=x,
        y_m=y,
        cov=[var, 0.0, 0.0, var],
        confidence=conf,
        observations=obs,
        status=status,
    )


def test_two_robots_same_object_fuse_into_one_confirmed_hazard():
    f = HazardFusion()
    r1 = f.ingest(alert("r1", x=1.0, var=0.01))
    r2 = f.ingest(alert("r2", x=1.1, var=0.04, t=2.0))
    assert r1.outcome == "new" and r2.outcome == "updated"
    [h] = f.hazards()
    assert h.hazard_id == "fire-1" and h.state == "confirmed" and h.robots == ["r1", "r2"]
    # Information form with the floor: weights 1/(0.0125) and 1/(0.0425).
    w1, w2 = 1 / 0.0125, 1 / 0.0425
    assert h.x_m == pytest.approx((w1 * 1.0 + w2 * 1.1) / (w1 + w2))
    assert cov_matrix(h.cov)[0, 0] == pytest.approx(1 / (w1 + w2))
    assert h.observations == 2 and h.first_seen_t_s == 1.0 and h.last_seen_t_s == 2.0
    assert h.confidence == pytest.approx(1 - 0.2 * 0.2)


def test_gating_uses_type_and_mahalanobis_distance():
    f = HazardFusion()
    f.ingest(alert("r1", x=1.0, var=0.01))
    # Same place, other type: its own hazard.
    assert f.ingest(alert("r2", kind="bottle")).outcome == "new"
    # 1 m away with 10 cm std: d^2 = 1/(0.0125+0.0125) = 40 > 9.21 -> new hazard.
    assert f.ingest(alert("r2", aid="r2-2", x=2.0)).outcome == "new"
    # 0.4 m from fire-1 with 1 m std: within its gate and nearer to it than to fire-2.
    assert f.ingest(alert("r3", x=1.4, var=1.0)).outcome == "updated"
    ids = sorted(h.hazard_id for h in f.hazards())
    assert ids == ["bottle-1", "fire-1", "fire-2"]
    assert f.hazard("fire-1").robots == ["r1", "r3"]


def test_gate_picks_the_nearest_hazard():
    f = HazardFusion(FusionParams(gate_chi2=100.0))
    f.ingest(alert("r1", aid="r1-1", x=0.0))
    f.ingest(alert("r1", aid="r1-2", x=3.0, var=0.0001))  # far enough even for a wide gate
    assert len(f.hazards()) == 2
    res = f.ingest(alert("r2", x=2.6))
    assert res.changed[0].hazard_id == "fire-2"


def test_covariance_floor_keeps_zero_covariance_usable():
    f = HazardFusion()
    f.ingest(alert("r1", var=0.0))
    res = f.ingest(alert("r2", var=0.0, x=1.05))  # 5 cm apart, both "exact"
    assert res.outcome == "updated"
    assert np.all(np.isfinite(cov_matrix(res.changed[0].cov)))


def test_republished_track_replaces_its_contribution():
    f = HazardFusion(FusionParams(confirm_observations=10))
    f.ingest(alert("r1", seq=0, x=1.0, obs=2))
    h = f.ingest(alert("r1", seq=1, x=1.2, obs=3, t=3.0)).changed[0]
    assert h.observations == 3  # replaced, not 2 + 3
    assert h.x_m == pytest.approx(1.2) and h.robots == ["r1"] and h.state == "tentative"
    assert f.ingest(alert("r1", seq=1, x=5.0)).outcome == "duplicate"  # a resend
    assert f.ingest(alert("r1", seq=0, x=5.0)).outcome == "duplicate"  # stale
    assert f.hazard("fire-1").x_m == pytest.approx(1.2)
    assert len(f.hazards()) == 1


def test_lifecycle_confirm_by_count_then_clear_by_observer():
    f = HazardFusion(FusionParams(confirm_observations=3))
    assert f.ingest(alert("r1", seq=0, obs=1)).changed[0].state == "tentative"
    assert f.ingest(alert("r1", seq=1, obs=2)).changed[0].state == "tentative"
    assert f.ingest(alert("r1", seq=2, obs=3)).changed[0].state == "confirmed"
    # A robot that never saw it cannot clear it.
    assert f.ingest(alert("r9", status="gone")).outcome == "ignored"
    assert f.hazard("fire-1").state == "confirmed"
    h = f.ingest(alert("r1", seq=3, status="gone", t=9.0)).changed[0]
    assert h.state == "cleared" and h.last_seen_t_s == 9.0
    # A cleared hazard takes no new track: a new fire there is a new hazard.
    assert f.ingest(alert("r2", x=1.0)).outcome == "new"
    # Its own track seeing it again re-opens it.
    assert f.ingest(alert("r1", seq=4, obs=4)).changed[0].state == "confirmed"


def test_gone_from_another_observing_robot_by_gating():
    f = HazardFusion()
    f.ingest(alert("r1"))
    f.ingest(alert("r2", x=1.05))
    res = f.ingest(alert("r2", aid="r2-7", status="gone"))
    assert res.outcome == "updated" and res.changed[0].state == "cleared"


def test_retyped_track_moves_to_another_hazard():
    f = HazardFusion()
    f.ingest(alert("r1", kind="fire"))
    res = f.ingest(alert("r1", seq=1, kind="plate"))
    assert [h.hazard_id for h in res.changed] == ["fire-1", "plate-1"]
    assert f.hazard("fire-1").state == "cleared" and f.hazard("plate-1").robots == ["r1"]


def test_ids_are_deterministic_per_type_and_restore_continues_numbering():
    alerts = [
        alert("r1", aid=f"r1-{i}", x=3.0 * i, kind=k)
        for i, k in enumerate(["fire", "bottle", "fire", "misplaced_object"])
    ]
    a, b = HazardFusion(), HazardFusion()
    for al in alerts:
        a.ingest(al)
        b.ingest(al)
    assert [h.hazard_id for h in a.hazards()] == [
        "fire-1",
        "bottle-1",
        "fire-2",
        "misplaced_object-1",
    ]
    assert a.hazards() == b.hazards()
    c = HazardFusion()
    c.restore(a.hazards(), list(a.tracks().values()))
    assert c.ingest(alert("r2", x=50.0)).changed[0].hazard_id == "fire-3"
    assert c.ingest(alert("r1", aid="r1-0", seq=0)).outcome == "duplicate"


def test_params_are_validated():
    with pytest.raises(DecodeError):
        FusionParams(cov_floor_m2=0.0)
    with pytest.raises(DecodeError):
        FusionParams(confirm_observations=0)


def gone(robot, hid, since, t, kind="fire", n=1):
    return Alert(
        robot_id=robot,
        alert_id=f"{robot}-g{n}",
        seq=0,
        tick=int(t * 20),
        t_s=t,
        hazard_type=kind,
        x_m=1.0,
        y_m=2.0,
        cov=[0.01, 0.0, 0.0, 0.01],
        confidence=0.9,
        observations=25,
        status="gone",
        hazard_id=hid,
        missed_since_t_s=since,
    )


def test_gone_naming_the_hazard_clears_it_when_nobody_saw_it_since():
    f = HazardFusion()
    f.ingest(alert("r1", seq=0, obs=5, t=10.0))
    # r2 never saw it, but it looked for the registry's hazard: its report counts.
    res = f.ingest(gone("r2", "fire-1", since=12.0, t=14.5))
    assert res.outcome == "updated"
    h = res.changed[0]
    assert h.state == "cleared" and h.last_seen_t_s == 10.0 and "r2" in h.info
    # Resent or repeated: nothing more happens.
    assert f.ingest(gone("r2", "fire-1", since=12.0, t=14.5)).outcome == "ignored"


def test_gone_is_outweighed_by_a_sighting_since_it_began_missing():
    f = HazardFusion()
    f.ingest(alert("r1", seq=0, obs=5, t=10.0))
    f.ingest(alert("r2", aid="r2-4", seq=0, obs=3, t=12.5, x=1.02))  # r2 sees it at 12.5
    for since in (12.0, 13.0):  # began missing before it, or within the republish margin
        assert f.ingest(gone("r1", "fire-1", since=since, t=15.0)).outcome == "ignored"
    assert f.hazard("fire-1").state == "confirmed"
    assert f.ingest(gone("r1", "fire-1", since=13.6, t=16.0, n=2)).outcome == "updated"


def test_gone_for_an_unknown_hazard_or_another_type_is_ignored():
    f = HazardFusion()
    f.ingest(alert("r1", t=10.0))
    assert f.ingest(gone("r1", "fire-9", since=20.0, t=22.0)).outcome == "ignored"
    assert f.ingest(gone("r1", "fire-1", since=20.0, t=22.0, kind="bottle")).outcome == "ignored"
    assert f.hazard("fire-1").state == "tentative"


def test_only_a_sighting_newer_than_the_absence_reopens():
    f = HazardFusion()
    f.ingest(alert("r1", seq=0, obs=5, t=10.0))
    f.ingest(gone("r2", "fire-1", since=12.0, t=14.0))
    # A delayed resend of r1's sighting from before the absence window: still cleared.
    assert f.ingest(alert("r1", seq=1, obs=6, t=11.0)).changed[0].state == "cleared"
    # A sighting after it began missing: the hazard is back.
    assert f.ingest(alert("r1", seq=2, obs=7, t=12.5)).changed[0].state == "confirmed"


def test_gone_alert_fields_are_validated():
    with pytest.raises(DecodeError):
        gone("r1", "bad id!", since=1.0, t=2.0)
    a = gone("r1", "fire-1", since=1.0, t=2.0)
    assert Alert.decode(a.encode()) == a


def test_fused_position_is_the_information_form_mean_with_correlated_covariances():
    # filterpy's Kalman update folds the tracks in; the result is the information form's.
    covs = [[0.02, 0.006, 0.006, 0.01], [0.005, -0.002, -0.002, 0.03], [0.04, 0.0, 0.0, 0.04]]
    xys = [(1.0, 2.0), (1.05, 1.97), (0.98, 2.06)]
    f = HazardFusion(FusionParams(gate_chi2=100.0))
    for k, ((x, y), c) in enumerate(zip(xys, covs, strict=True)):
        f.ingest(replace(alert(f"r{k}", x=x, y=y), cov=c))
    [h] = f.hazards()
    floor = FusionParams().cov_floor_m2 * np.eye(2)
    ws = [np.linalg.inv(np.reshape(c, (2, 2)) + floor) for c in covs]
    P = np.linalg.inv(sum(ws))
    xy = P @ sum(w @ np.array(z) for w, z in zip(ws, xys, strict=True))
    assert np.allclose([h.x_m, h.y_m], xy, rtol=0, atol=1e-12)
    assert np.allclose(cov_matrix(h.cov), P, rtol=0, atol=1e-12)
    assert h.cov[1] == h.cov[2]
