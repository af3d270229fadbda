"""The Zenoh session helper every service uses: common flags, explicit endpoints, multicast
scouting off, credentials, and a session that is always closed on exit, SIGTERM and SIGINT.

A process that declared a callback never exits unless its session is closed, so services
run as ``with ServiceContext(...) as ctx: ... ctx.wait()``; the context closes everything.
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from shared import keys
from shared.codec import DecodeError
from shared.config import ConfigError, ZenohConfig, load, with_overrides
from shared.messages import JSON_ENCODING, LogLevel, LogLine

log = logging.getLogger("nao_home.session")


def add_zenoh_args(parser: argparse.ArgumentParser) -> None:
    """The flags every service shares (zenoh-python examples' shape)."""
    g = parser.add_argument_group("zenoh")
    g.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help="endpoint to connect to (repeatable), e.g. tcp/127.0.0.1:7447",
    )
    g.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help="endpoint to listen on (repeatable); none by default",
    )
    g.add_argument("--mode", choices=["client", "peer"], help="zenoh mode (default client)")
    g.add_argument("--config", metavar="FILE", help="service config (TOML) with a [zenoh] table")
    g.add_argument(
        "--zenoh-config", metavar="FILE", help="zenoh json5 file merged first (auth, TLS)"
    )
    g.add_argument("--log-level", default="INFO", help="python logging level")


def zenoh_config_from_args(args: argparse.Namespace) -> ZenohConfig:
    cfg = load(ZenohConfig, args.config, "zenoh")
    return with_overrides(
        cfg, connect=args.connect, listen=args.listen, mode=args.mode, config_file=args.zenoh_config
    )


def build_config(cfg: ZenohConfig) -> zenoh.Config:
    if cfg.config_file:
        if not Path(cfg.config_file).is_file():
            raise ConfigError(f"zenoh.config_file: {cfg.config_file} not found")
        zc = zenoh.Config.from_file(cfg.config_file)
    else:
        zc = zenoh.Config()
    zc.insert_json5("mode", json.dumps(cfg.mode))
    zc.insert_json5("connect/endpoints", json.dumps(cfg.connect))
    zc.insert_json5("listen/endpoints", json.dumps(cfg.listen))
    zc.insert_json5("scouting/multicast/enabled", "false")
    if cfg.credentials_file:
        user, _, password = Path(cfg.credentials_file).read_text().strip().partition(":")
        zc.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
        zc.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
    return zc


def open_session(cfg: ZenohConfig, timeout_s: float = 20.0) -> zenoh.Session:
    """Open a session, retrying while the router is not up yet (a client fails at once)."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return zenoh.open(build_config(cfg))
        except zenoh.ZError as exc:
            if time.monotonic() > deadline:
                raise ConnectionError(
                    f"cannot reach zenoh router at {cfg.connect}: {exc}"
                ) from None
            time.sleep(0.2)


@dataclass
class BadInput:
    """Counts and logs malformed messages per key, rate-limiting the log lines."""

    service: str
    counts: dict[str, int] = field(default_factory=dict)

    def record(self, key: str, exc: Exception) -> None:
        n = self.counts.get(key, 0) + 1
        self.counts[key] = n
        if n <= 5 or n % 100 == 0:
            log.warning("%s: malformed message #%d on %s: %s", self.service, n, key, exc)

    @property
    def total(self) -> int:
        return sum(self.counts.values())


class ServiceContext:
    """A service's Zenoh session, liveliness token, stop event and signal handling."""

    def __init__(self, name: str, cfg: ZenohConfig, alive_key: str | None = None):
        self.name = name
        self.cfg = cfg
        self.stop_event = threading.Event()
        self.bad_input = BadInput(name)
        self._alive_key = alive_key or keys.service_alive(name)
        self._closers: list[Callable[[], None]] = []
        self.session: zenoh.Session | None = None
        self._token: zenoh.LivelinessToken | None = None
        self._log_pub: zenoh.Publisher | None = None

    def __enter__(self) -> ServiceContext:
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, lambda *_: self.stop_event.set())
        self.session = open_session(self.cfg)
        return self

    def announce(self) -> None:
        """Declare the liveliness token: the supervisor treats the service as ready from here."""
        assert self.session is not None
        self._token = self.session.liveliness().declare_token(self._alive_key)

    def on_close(self, fn: Callable[[], None]) -> None:
        self._closers.append(fn)

    def subscribe(
        self, key_expr: str, handler: Callable[[str, bytes], None], indirect: bool = True
    ):
        """Subscribe with a callback that never lets an exception escape: DecodeError is
        counted as bad input; anything else is logged with its traceback.

        ``indirect=False`` runs the callback on Zenoh's receive thread instead of one thread
        per subscriber: samples of different keys then keep their arrival order (the handler
        must be quick, or it holds up the session)."""
        assert self.session is not None

        def _cb(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            try:
                handler(key, sample.payload.to_bytes())
            except DecodeError as exc:
                self.bad_input.record(key, exc)
            except Exception:  # logged: a service must outlive one bad callback
                log.exception("%s: handler for %s failed", self.name, key)

        if indirect:
            return self.session.declare_subscriber(key_expr, _cb)
        return self.session.declare_subscriber(
            key_expr, zenoh.handlers.Callback(_cb, indirect=False)
        )

    def publisher(
        self, key_expr: str, encoding: str = JSON_ENCODING, reliable: bool = True
    ) -> zenoh.Publisher:
        assert self.session is not None
        return self.session.declare_publisher(
            key_expr,
            encoding=zenoh.Encoding(encoding),
            reliability=zenoh.Reliability.RELIABLE if reliable else zenoh.Reliability.BEST_EFFORT,
            congestion_control=zenoh.CongestionControl.BLOCK
            if reliable
            else zenoh.CongestionControl.DROP,
        )

    def console(self, key_expr: str, tick: int, t_s: float, level: LogLevel, text: str) -> None:
        """Print a console line and publish it as a LogLine on ``key_expr``."""
        print(text, flush=True)
        assert self.session is not None
        if self._log_pub is None:
            self._log_pub = self.publisher(key_expr)
        self._log_pub.put(LogLine(self.name, tick, t_s, level, text).encode())

    def wait(self, poll_s: float = 0.5) -> None:
        while not self.stop_event.wait(poll_s):
            pass

    def __exit__(self, *exc) -> None:
        self.stop_event.set()
        for fn in reversed(self._closers):
            try:
                fn()
            except Exception:  # logged: closing must reach the session
                log.exception("%s: closing failed", self.name)
        if self._token is not None:
            self._token.undeclare()
        if self.session is not None:
            self.session.close()


def setup_logging(level: str) -> None:
    logging.basicConfig(
        level=getattr(logging, level.upper(), logging.INFO),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
