"""The registry's resend cache: bounded by count and by age, oldest out first."""

from __future__ import annotations

import pytest

from services.hazard_registry.config import RegistryConfig
from services.hazard_registry.recent import RecentPayloads
from shared.codec import DecodeError


def test_entries_expire_by_age_and_the_cache_plateaus():
    c = RecentPayloads(capacity=1000, max_age_s=60.0)
    # One alert a second for an hour: the cache holds the last minute's, not the hour's.
    for k in range(3600):
        c.add(f"a{k}".encode(), ("r1", f"a{k}", 1), float(k))
        assert len(c) <= 61
    assert c.get(b"a3599") == ("r1", "a3599", 1)
    assert c.get(b"a3539") is not None and c.get(b"a3538") is None
    c.expire(3700.0)
    assert len(c) == 0


def test_count_cap_drops_the_oldest_and_a_known_payload_keeps_its_time():
    c = RecentPayloads(capacity=3, max_age_s=1e9)
    for k in range(3):
        c.add(bytes([k]), ("r", str(k), 1), 0.0)
    c.add(bytes([0]), ("r", "0", 1), 5.0)  # a resend: still the oldest
    c.add(bytes([9]), ("r", "9", 1), 6.0)
    assert c.get(bytes([0])) is None and c.get(bytes([1])) is not None and len(c) == 3


def test_config_refuses_a_bad_age():
    with pytest.raises(DecodeError, match="dedup_cache_s"):
        RegistryConfig(dedup_cache_s=0.0)
