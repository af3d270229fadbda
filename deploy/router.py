"""The Zenoh router the services connect to, opened from Python (there is no zenohd here).

It listens on loopback only unless another endpoint is configured, with multicast scouting
off: nothing on the network can reach a run unless the user says so.
"""

from __future__ import annotations

import json

import zenoh


def router_config(listen: list[str], config_file: str | None = None) -> zenoh.Config:
    zc = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
    zc.insert_json5("mode", '"router"')
    zc.insert_json5("listen/endpoints", json.dumps(listen))
    zc.insert_json5("connect/endpoints", "[]")
    zc.insert_json5("scouting/multicast/enabled", "false")
    zc.insert_json5("scouting/gossip/enabled", "false")
    return zc


def open_router(listen: list[str], config_file: str | None = None) -> zenoh.Session:
    return zenoh.open(router_config(listen, config_file))
