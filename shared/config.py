"""Config loading: one typed, frozen dataclass per service, read from a TOML file.

Each service declares its own ``@dataclass(frozen=True)`` with units in the field names and
a comment on every default; :func:`load` reads ``[<section>]`` of a TOML file (or nothing:
all defaults), refuses unknown keys and wrong types with the field path, and runs the
class's ``__post_init__`` checks. The shared ``[zenoh]`` table is :class:`ZenohConfig`.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Literal, TypeVar

from shared.codec import DecodeError, check, from_dict

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

C = TypeVar("C", bound="DataclassInstance")

DEFAULT_ROUTER_ENDPOINT = "tcp/127.0.0.1:7447"


class ConfigError(ValueError):
    """A config file that cannot be used: names the file, the field and the reason."""


@dataclass(frozen=True)
class ZenohConfig:
    """How a service joins the Zenoh network. Defaults: a client of the local router."""

    # client: talk only through the router (peers behind a router do not reach each other).
    # Services are never routers: only deploy/router.py opens one.
    mode: Literal["client", "peer"] = "client"
    # Endpoints to connect to; the supervisor's router listens on loopback by default.
    connect: list[str] = field(default_factory=lambda: [DEFAULT_ROUTER_ENDPOINT])
    # Endpoints to listen on; empty for clients (nothing listens unless configured to).
    listen: list[str] = field(default_factory=list)
    # A zenoh json5 config file merged first (credentials, TLS); set by the supervisor.
    config_file: str = ""
    # User/password file for the router's usrpwd authentication ("user:password" on one line).
    credentials_file: str = ""

    def __post_init__(self) -> None:
        for i, ep in enumerate(self.connect + self.listen):
            check(
                "/" in ep,
                f"endpoints[{i}]",
                f"{ep!r} is not a Zenoh locator like tcp/127.0.0.1:7447",
            )


def read_toml(path: str | Path) -> dict:
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{p}: file not found")
    try:
        return tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML ({exc})") from None


def load(cls: type[C], path: str | Path | None, section: str) -> C:
    """The ``[section]`` table of ``path`` as ``cls``; all defaults when ``path`` is None."""
    if path is None:
        return cls()
    data = read_toml(path).get(section, {})
    try:
        return from_dict(cls, data, section)
    except DecodeError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def with_overrides(cfg: C, **changes) -> C:
    """A copy with the non-None ``changes`` applied (command-line flags over the file)."""
    return replace(cfg, **{k: v for k, v in changes.items() if v is not None})
