"""The registry's one frozen config (TOML section ``[registry]``)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from services.hazard_registry.fusion import FusionParams
from services.hazard_registry.guard import GuardParams
from shared.codec import check


@dataclass(frozen=True)
class RegistryConfig:
    """Gating, lifecycle, batching and storage of the hazard registry."""

    # Squared Mahalanobis gate; 9.21 = chi-square 99 % quantile, 2 degrees of freedom.
    gate_chi2: float = 9.21
    # Covariance floor added to every alert's diagonal (m^2; 0.0025 = 5 cm std).
    cov_floor_m2: float = 0.0025
    # Summed observations that confirm a hazard.
    confirm_observations: int = 3
    # Distinct robots whose sightings confirm a hazard at once.
    confirm_robots: int = 2
    # A "gone" report clears a hazard only if its misses began this long after the last
    # sighting of any robot (s; a track is re-published at most every second).
    gone_after_seen_s: float = 1.0
    # Hazard types that need corroboration: only confirm_robots distinct robots confirm them
    # (e.g. ["fire"]); empty (off) by default.
    corroborate_types: tuple[str, ...] = ()
    # --- defences against a misbehaving robot (guard.py) ---
    # Alerts per second one robot may send on average, and at once; the excess is dropped
    # unacknowledged (the robot's outbox resends it).
    alert_rate_per_s: float = 200.0
    alert_burst: int = 400
    # Tracks of one robot feeding hazards that are not cleared; new tracks beyond are dropped.
    max_open_tracks_per_robot: int = 256
    # Distinct robots the registry keeps quotas for; further senders are refused.
    max_robots: int = 64
    # Alerts whose t_s is this far ahead of the sim clock are refused (s).
    future_tolerance_s: float = 2.0
    # Positions this far outside the home's bounding box are still taken (m; needs scenario).
    home_margin_m: float = 0.5
    # Alerts with a variance above this on either axis are refused (m^2; 9 = 3 m std).
    max_cov_m2: float = 9.0
    # Alerts validated but not yet fused, at most; beyond, they are dropped unacknowledged.
    max_queue_alerts: int = 50000
    # Cleared hazards last seen longer ago than this (sim s) are forgotten with their tracks,
    # in memory and in the database (checked once a sim minute; ids are never reused).
    retention_cleared_s: float = 3600.0
    # Scenario TOML whose home bounds positions are checked against; empty: not checked.
    scenario: str = ""
    # Most alerts fused and committed in one SQLite transaction.
    max_batch: int = 512
    # Most alerts of one robot in a batch (the worker takes the senders round-robin).
    batch_per_robot: int = 64
    # Payloads of recently stored alerts kept to ack byte-identical resends without decoding.
    dedup_cache_alerts: int = 20000
    # ... and none older than this (wall s): resends come within the outbox's retry or after
    # a partition heals; an older one is still found a duplicate, after a decode.
    dedup_cache_s: float = 600.0
    # SQLite synchronous mode: NORMAL survives a killed process (WAL), FULL also power loss.
    sqlite_synchronous: Literal["NORMAL", "FULL"] = "NORMAL"
    # Output folder (hazards.json at stop; the database unless db_file is set).
    out_dir: str = "out/registry"
    # SQLite file; empty means <out_dir>/registry.sqlite.
    db_file: str = ""

    def __post_init__(self) -> None:
        self.fusion_params()  # runs FusionParams' own checks
        self.guard_params()  # and GuardParams'
        check(self.retention_cleared_s > 0, "retention_cleared_s", "must be > 0")
        check(self.max_queue_alerts >= 1, "max_queue_alerts", "must be >= 1")
        check(self.max_batch >= 1, "max_batch", "must be >= 1")
        check(self.batch_per_robot >= 1, "batch_per_robot", "must be >= 1")
        check(self.dedup_cache_alerts >= 1, "dedup_cache_alerts", "must be >= 1")
        check(
            math.isfinite(self.dedup_cache_s) and self.dedup_cache_s > 0,
            "dedup_cache_s",
            "must be a finite number > 0",
        )
        check(bool(self.out_dir), "out_dir", "must not be empty")

    def fusion_params(self) -> FusionParams:
        return FusionParams(
            gate_chi2=self.gate_chi2,
            cov_floor_m2=self.cov_floor_m2,
            confirm_observations=self.confirm_observations,
            confirm_robots=self.confirm_robots,
            gone_after_seen_s=self.gone_after_seen_s,
            corroborate_types=tuple(self.corroborate_types),
        )

    def guard_params(self) -> GuardParams:
        return GuardParams(
            alert_rate_per_s=self.alert_rate_per_s,
            alert_burst=self.alert_burst,
            max_open_tracks_per_robot=self.max_open_tracks_per_robot,
            max_robots=self.max_robots,
            future_tolerance_s=self.future_tolerance_s,
            home_margin_m=self.home_margin_m,
            max_cov_m2=self.max_cov_m2,
        )
