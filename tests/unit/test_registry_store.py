"""Unit tests of the registry's SQLite store, its config and its query filters."""

from __future__ import annotations

import pytest

from services.hazard_registry.config import RegistryConfig
from services.hazard_registry.fusion import HazardFusion, Track
from services.hazard_registry.query import QueryError, parse_filter, split_parameters
from services.hazard_registry.store import RegistryStore
from shared.codec import DecodeError
from shared.config import ConfigError, load
from shared.messages import Alert


def _alert(robot, aid, seq, x, kind="fire", status="seen"):
    return Alert(robot, aid, seq, 1, 0.5, kind, x, 0.0, [0.01, 0, 0, 0.01], 0.7, seq + 1, status)


def test_round_trip_restores_every_hazard_and_track(tmp_path):
    f = HazardFusion()
    store = RegistryStore(tmp_path / "r.sqlite")
    batches = [
        [_alert("r1", "r1-1", 0, 1.0), _alert("r2", "r2-1", 0, 1.02)],
        [_alert("r1", "r1-2", 0, 5.0, "plate"), _alert("r1", "r1-1", 1, 1.01)],
        [_alert("r2", "r2-1", 1, 1.0, status="gone")],
    ]
    for batch in batches:
        changed, tracks = {}, {}
        for a in batch:
            for h in f.ingest(a).changed:
                changed[h.hazard_id] = h
            t = f.track(a.robot_id, a.alert_id)
            tracks[(a.robot_id, a.alert_id)] = Track(t.alert, t.hazard_id)
        store.write(tracks.values(), changed.values())
    store.close()
    again = RegistryStore(tmp_path / "r.sqlite")
    hazards, tracks = again.load()
    assert hazards == f.hazards()  # same order, same content
    g = HazardFusion()
    g.restore(hazards, tracks)
    assert g.stored_seq("r1", "r1-1") == 1 and g.stored_seq("r2", "r2-1") == 1
    assert g.hazard("fire-1").state == "cleared"
    assert g.ingest(_alert("r1", "r1-1", 1, 9.0)).outcome == "duplicate"
    # A later update fuses with the restored tracks exactly as without the restart.
    assert (
        g.ingest(_alert("r1", "r1-2", 1, 5.1, "plate")).changed
        == f.ingest(_alert("r1", "r1-2", 1, 5.1, "plate")).changed
    )
    assert again._db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    again.close()


def test_failed_write_is_rolled_back(tmp_path):
    store = RegistryStore(tmp_path / "r.sqlite")
    f = HazardFusion()
    h = f.ingest(_alert("r1", "r1-1", 0, 1.0)).changed[0]
    with pytest.raises(AttributeError):
        store.write([Track(_alert("r1", "r1-1", 0, 1.0), "fire-1"), None], [h])
    assert store.load() == ([], [])


def test_query_filters():
    p = split_parameters("type=fire|plate;state=confirmed")
    assert p == {"type": "fire|plate", "state": "confirmed"}
    flt = parse_filter(p)
    assert flt.types == {"fire", "plate"} and flt.states == {"confirmed"}
    assert parse_filter({}).types == frozenset()
    for bad in ({"type": "lava"}, {"colour": "red"}, {"state": ""}):
        with pytest.raises(QueryError):
            parse_filter(bad)


def test_config_from_toml(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text('[registry]\nconfirm_observations = 5\nsqlite_synchronous = "FULL"\n')
    cfg = load(RegistryConfig, p, "registry")
    assert cfg.confirm_observations == 5 and cfg.fusion_params().confirm_observations == 5
    p.write_text("[registry]\nconfirm_robot = 5\n")
    with pytest.raises(ConfigError, match="confirm_robot"):
        load(RegistryConfig, p, "registry")
    with pytest.raises(DecodeError):
        RegistryConfig(max_batch=0)
