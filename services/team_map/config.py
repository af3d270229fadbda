"""The team map service's one frozen config (TOML section ``[team_map]``)."""

from __future__ import annotations

from dataclasses import dataclass

from shared.codec import check


@dataclass(frozen=True)
class TeamMapConfig:
    """Merge weights, publishing and snapshot periods of the team map."""

    # Position spread (m) at which a robot's grid counts half: w = 1 / (1 + tr(P_xy)/sigma0^2).
    # 0.1 m: the EKF's usual ~0.05 m std per axis (tr ~ 0.005 m^2) gives w ~ 0.67.
    sigma0_m: float = 0.1
    # Weight of a robot whose pose estimate was never heard (its grid still counts).
    missing_pose_weight: float = 0.5
    # |log-odds| at which a cell is known (the agents' GridConfig.known_logodds default).
    known_logodds: float = 0.4
    # The merged map is rebuilt and published at most this often (sim s, from the grids' t_s;
    # agents publish their grids every ~2 s).
    publish_period_sim_s: float = 2.0
    # A snapshot (team_map/map_<t>.npz) is written this often (sim s), and one at the stop.
    snapshot_period_sim_s: float = 10.0
    # zlib level of the published cells (1 fast .. 9 small; 6 is zlib's default).
    zlib_level: int = 6
    # Run folder; snapshots go to <out_dir>/team_map/ (empty: no snapshots).
    out_dir: str = ""

    def __post_init__(self) -> None:
        check(self.sigma0_m > 0, "sigma0_m", "must be > 0")
        check(0.0 < self.missing_pose_weight <= 1.0, "missing_pose_weight", "must be in (0, 1]")
        check(self.known_logodds > 0, "known_logodds", "must be > 0")
        check(self.publish_period_sim_s >= 0, "publish_period_sim_s", "must be >= 0")
        check(self.snapshot_period_sim_s > 0, "snapshot_period_sim_s", "must be > 0")
        check(1 <= self.zlib_level <= 9, "zlib_level", "must be in 1..9")
