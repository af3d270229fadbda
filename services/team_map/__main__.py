"""``python -m services.team_map``: the team's merged occupancy map.

Subscribes to every robot's occupancy grid (``home/robot/*/grid``) and pose estimate
(``home/robot/*/pose``), merges the grids in the world frame weighted by each robot's position
covariance (``merge``), publishes the merged map on ``home/map`` every few sim seconds and
answers queries there with the latest one. Writes snapshots (``team_map/map_<t>.npz``) to
``--out-dir`` every ``snapshot_period_sim_s`` and a last one when stopped (SIGTERM, SIGINT).
"""

from __future__ import annotations

import argparse
import logging
import sys

from services.team_map.config import TeamMapConfig
from services.team_map.service import SERVICE, TeamMap
from shared import keys
from shared.config import ConfigError, load, with_overrides
from shared.session import ServiceContext, add_zenoh_args, setup_logging, zenoh_config_from_args

log = logging.getLogger("nao_home.team_map")


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="python -m services.team_map",
        description="Merge the robots' occupancy grids into one map of the home.",
    )
    add_zenoh_args(p)
    p.add_argument("--out-dir", metavar="DIR", help="run folder (snapshots in DIR/team_map/)")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    setup_logging(args.log_level)
    try:
        cfg = with_overrides(load(TeamMapConfig, args.config, "team_map"), out_dir=args.out_dir)
        zcfg = zenoh_config_from_args(args)
    except ConfigError as exc:
        print(f"team_map: {exc}", file=sys.stderr)
        return 2
    with ServiceContext(SERVICE, zcfg) as ctx:
        tm = TeamMap(ctx, cfg)
        tm.start()
        assert ctx.session is not None
        subs = [
            ctx.subscribe(keys.grid_all(), tm.on_grid),
            ctx.subscribe(keys.pose_all(), tm.on_pose),
        ]
        qbl = ctx.session.declare_queryable(keys.team_map(), tm.on_query)
        ctx.announce()
        ctx.wait()
        for s in subs:
            s.undeclare()
        qbl.undeclare()
        tm.stop()
        tm.write_stats()
        log.info("team_map: stopped; %s", tm.stats)
    return 0


if __name__ == "__main__":
    sys.exit(main())
