"""Optional TLS for a run: the local CA's files and the Zenoh config blocks that use them.

``deploy/tls_make_ca.sh`` (openssl) makes a local certificate authority and a router
certificate for given names and addresses; :func:`make_ca` runs it. The router then listens
on ``tls/...`` only, with its certificate and key (``transport.link.tls.listen_certificate``
and ``listen_private_key``); every client connects with ``tls/...`` and trusts that CA alone
(``root_ca_certificate``), checking that the address it dials is named in the certificate.
TLS encrypts and authenticates the router; the user/password login and the ACL of
:mod:`deploy.security` still decide who may do what.
"""

from __future__ import annotations

import ipaddress
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

SCRIPT = Path(__file__).with_name("tls_make_ca.sh")
# A run on one machine: the router is reached as 127.0.0.1 or localhost.
DEFAULT_HOSTS = ("127.0.0.1", "localhost")


class TlsError(ValueError):
    """TLS files that cannot be made or used; the message names the file or the reason."""


@dataclass(frozen=True)
class TlsFiles:
    """A CA certificate and the router certificate and key it signed (absolute paths)."""

    ca_cert: Path
    router_cert: Path
    router_key: Path

    @classmethod
    def in_dir(cls, folder: str | Path) -> TlsFiles:
        """The files ``tls_make_ca.sh`` wrote into ``folder`` (ca.pem, router.pem, router.key)."""
        d = Path(folder).resolve()
        files = cls(d / "ca.pem", d / "router.pem", d / "router.key")
        missing = [
            p.name for p in (files.ca_cert, files.router_cert, files.router_key) if not p.is_file()
        ]
        if missing:
            raise TlsError(
                f"{d}: missing {', '.join(missing)} (make them with deploy/tls_make_ca.sh {d})"
            )
        return files

    def names(self) -> set[str]:
        """The names and addresses the router certificate is valid for (its SAN entries)."""
        proc = subprocess.run(
            ["openssl", "x509", "-in", str(self.router_cert), "-noout", "-ext", "subjectAltName"],
            capture_output=True,
            text=True,
            check=False,
        )
        if proc.returncode != 0:
            raise TlsError(f"{self.router_cert}: not a readable certificate")
        entries = "".join(proc.stdout.splitlines()[1:]).split(",")
        return {_canonical(e.strip().partition(":")[2]) for e in entries if ":" in e}

    def check_serves(self, endpoint: str) -> None:
        """Refuse a certificate that clients dialling ``endpoint`` would reject."""
        host = _canonical(endpoint_host(endpoint))
        names = self.names()
        if host not in names and host not in ("0.0.0.0", "::"):
            raise TlsError(
                f"{self.router_cert} is for {', '.join(sorted(names))}, not {host}: "
                f"make one with deploy/tls_make_ca.sh {self.router_cert.parent} {host}"
            )

    def router_link(self) -> dict:
        """``transport.link.tls`` of the router: the certificate it presents."""
        return {
            "listen_certificate": str(self.router_cert),
            "listen_private_key": str(self.router_key),
        }

    def client_link(self) -> dict:
        """``transport.link.tls`` of a client: trust this CA only, and check the name."""
        return {"root_ca_certificate": str(self.ca_cert), "verify_name_on_connect": True}


def _canonical(host: str) -> str:
    """One spelling per address (openssl writes ::1 as 0:0:0:0:0:0:0:1)."""
    try:
        return str(ipaddress.ip_address(host))
    except ValueError:
        return host.lower()


def make_ca(
    out_dir: str | Path,
    hosts: list[str] | tuple[str, ...] = DEFAULT_HOSTS,
    keep_ca_key: bool = True,
) -> TlsFiles:
    """Run ``tls_make_ca.sh`` into ``out_dir`` for ``hosts`` (names or IP addresses).

    ``keep_ca_key=False`` deletes the CA's key once the router certificate is signed: a CA
    made for one run signs nothing else, so nobody can later mint a certificate it trusts."""
    if shutil.which("openssl") is None:
        raise TlsError("openssl not found: install it or pass certificates made elsewhere")
    proc = subprocess.run(
        ["bash", str(SCRIPT), str(out_dir), *hosts], capture_output=True, text=True, check=False
    )
    if proc.returncode != 0:
        raise TlsError(f"{SCRIPT.name} failed: {proc.stderr.strip() or proc.stdout.strip()}")
    if not keep_ca_key:
        (Path(out_dir) / "ca.key").unlink()
    return TlsFiles.in_dir(out_dir)


def tls_endpoint(endpoint: str) -> str:
    """The TLS form of a router endpoint: ``tcp/H:P`` becomes ``tls/H:P``; ``tls/`` is kept."""
    scheme, sep, address = endpoint.partition("/")
    if not sep or scheme not in ("tcp", "tls"):
        raise TlsError(f"{endpoint!r}: TLS needs a tcp/ or tls/ endpoint like tls/127.0.0.1:7447")
    return f"tls/{address}"


def endpoint_host(endpoint: str) -> str:
    """The host of ``scheme/host:port`` (IPv6 brackets removed), for the certificate's names."""
    address = endpoint.partition("/")[2].split("#")[0].split("?")[0]
    host = address.rsplit(":", 1)[0]
    return host[1:-1] if host.startswith("[") and host.endswith("]") else host


def hosts_for(endpoint: str) -> list[str]:
    """The default names plus the endpoint's own host (a router on another address); a
    wildcard listen address names no host a client could dial, so it adds nothing."""
    hosts = list(DEFAULT_HOSTS)
    host = endpoint_host(endpoint)
    if host and host not in hosts and host not in ("0.0.0.0", "::"):
        hosts.append(host)
    return hosts
