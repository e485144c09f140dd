"""The bus secured: a private CA, one certificate per identity, mutual TLS and the router's ACL.

    bioimp certs --out /etc/bioimp/tls --host router.lan --ip 10.0.0.5

writes one directory per identity (``router``, ``controller``, ``robot``, ``supervisor``,
``recorder``, ``operator``), each with ``ca.pem`` (the CA every node trusts), ``cert.pem`` and
``key.pem`` (mode 0600; the certificate's common name is the identity) and ``zenoh.json5``,
the Zenoh config that uses them: the router's listens on ``tls/0.0.0.0:7447`` with client
certificates required and the access-control list below; each service's connects with its
own certificate. Copy a directory only to the host that runs that identity:

    bioimp router --zenoh-config /etc/bioimp/tls/router/zenoh.json5
    bioimp controller --zenoh-config /etc/bioimp/tls/controller/zenoh.json5 --connect tls/router.lan:7447

The CA's private key is not kept unless --keep-ca-key (then no further certificate can be
signed). The ACL (``ACL``, docs/deploy.md has it as a table) is least privilege by role: only
the controller publishes commands, only the robot side states, only the supervisor asks for
gains, limits and e-stop resets; every identity may engage the e-stop; a certificate with any
other common name gets nothing.
"""

from __future__ import annotations

import argparse
import datetime
import ipaddress
import json
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID
from pydantic import Field

from bioimp.runtime.cli import settings_from_args
from bioimp.runtime.settings import CommandSettings
from schemas.access import IDENTITIES, Identity

ROUTER = "router"
CONFIG = "zenoh.json5"
ROUTER_LISTEN = "tls/0.0.0.0:7447"
ROUTER_RUST_LOG = "info,zenoh_link_tls=debug"
"""The secured router's log: each TLS connection accepted, with the peer's address and
certificate common name; a peer without a certificate (``peer sent no certificates``, a
warning); a certificate whose common name the ACL does not know (``did not match any
configured ACL subject``)."""
ACL_LOG = "zenoh::net::routing::interceptor::access_control=trace"
"""zenoh 1.10 logs each message the ACL refuses only at trace (``<zid> ... is unauthorized to
Put (ingress) on bioimp/...``), and every message it lets through with it: an investigation's
log level, too verbose to leave on beside a 1 kHz loop."""
ACL_TRACE_RUST_LOG = f"{ROUTER_RUST_LOG},{ACL_LOG}"

_ALL: list[str] = list(IDENTITIES)
_ZENOH_MESSAGES = [
    "put", "delete", "declare_subscriber", "query", "declare_queryable", "reply",
    "liveliness_token", "declare_liveliness_subscriber", "liveliness_query",
]  # fmt: skip


def _rule(rule_id: str, flow: str, messages: list[str], key_exprs: list[str]) -> dict[str, Any]:
    return {
        "id": rule_id,
        "permission": "allow",
        "flows": [flow],
        "messages": messages,
        "key_exprs": key_exprs,
    }


def _own(service: str, puts: list[str], serves: list[str], asks: list[str]) -> list[dict[str, Any]]:
    """A role's ingress rules: what it publishes, the queryables it serves (and their
    replies), the queries it sends, and its own status and liveliness token."""
    rules = [
        _rule(f"{service}-publish", "ingress", ["put"], [*puts, f"bioimp/*/status/{service}"]),
        _rule(f"{service}-alive", "ingress", ["liveliness_token"], [f"bioimp/*/health/{service}"]),
    ]
    if serves:
        rules.append(_rule(f"{service}-serve", "ingress", ["declare_queryable", "reply"], serves))
    if asks:
        rules.append(_rule(f"{service}-ask", "ingress", ["query"], asks))
    return rules


_ROLE_RULES: dict[str, list[dict[str, Any]]] = {
    "controller": _own(
        "controller",
        puts=["bioimp/*/joint_command", "bioimp/*/adaptation", "bioimp/*/telemetry/adaptation"],
        serves=["bioimp/*/gains", "bioimp/*/limits", "bioimp/*/estop", "bioimp/*/estop/reset"],
        asks=[],
    ),
    "robot": _own(
        "robot",
        puts=["bioimp/*/joint_state", "bioimp/*/telemetry/joint_state", "bioimp/*/scenario"],
        serves=["bioimp/*/limits", "bioimp/*/estop", "bioimp/*/estop/reset"],
        asks=[],
    ),
    "supervisor": _own(
        "supervisor",
        puts=[],
        serves=["bioimp/*/estop"],
        asks=["bioimp/*/gains", "bioimp/*/limits", "bioimp/*/estop/reset"],
    ),
    "recorder": _own("recorder", puts=[], serves=[], asks=[]),
    "operator": [_rule("operator-perturb", "ingress", ["put"], ["bioimp/*/scenario/perturb"])],
}
_SHARED_RULES = [
    # Everything reaches every identity: what it may receive is what it subscribed to or
    # asked for, and those are what the ingress rules allow.
    _rule("deliver", "egress", _ZENOH_MESSAGES, ["bioimp/**"]),
    _rule(
        "read",
        "ingress",
        ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"],
        ["bioimp/**"],
    ),
    # Safety first: anyone may engage the e-stop (a put) and read it (a query without a
    # payload; a set on this key can only engage, the sides refuse a reset there). Resetting
    # is a query on estop/reset, which only the supervisor may send.
    _rule("estop-engage", "ingress", ["put", "query"], ["bioimp/*/estop"]),
]


def acl() -> dict[str, Any]:
    """The router's ``access_control`` section: default deny, subjects by certificate CN."""
    rules = [*_SHARED_RULES, *(r for role in _ALL for r in _ROLE_RULES[role])]
    policies = [
        {"id": "every-identity", "rules": [r["id"] for r in _SHARED_RULES], "subjects": _ALL}
    ]
    policies += [
        {"id": f"{role}-role", "rules": [r["id"] for r in _ROLE_RULES[role]], "subjects": [role]}
        for role in _ALL
    ]
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": [{"id": role, "cert_common_names": [role]} for role in _ALL],
        "policies": policies,
    }


def router_config(tls_dir: str, listen: Sequence[str] = (ROUTER_LISTEN,)) -> dict[str, Any]:
    return {
        "mode": "router",
        "listen": {"endpoints": list(listen)},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {
            "link": {
                "tls": {
                    "root_ca_certificate": f"{tls_dir}/ca.pem",
                    "listen_certificate": f"{tls_dir}/cert.pem",
                    "listen_private_key": f"{tls_dir}/key.pem",
                    "enable_mtls": True,
                }
            }
        },
        "access_control": acl(),
    }


def service_config(tls_dir: str) -> dict[str, Any]:
    return {
        "mode": "client",
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {
            "link": {
                "tls": {
                    "root_ca_certificate": f"{tls_dir}/ca.pem",
                    "connect_certificate": f"{tls_dir}/cert.pem",
                    "connect_private_key": f"{tls_dir}/key.pem",
                    "enable_mtls": True,
                }
            }
        },
    }


# --- certificates ------------------------------------------------------------------------


def _name(common_name: str) -> x509.Name:
    return x509.Name(
        [
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, "bioimp"),
            x509.NameAttribute(NameOID.COMMON_NAME, common_name),
        ]
    )


def _private(path: Path, data: bytes) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as out:
        out.write(data)


def _key_bytes(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
    )


def _pem(cert: x509.Certificate) -> bytes:
    return cert.public_bytes(serialization.Encoding.PEM)


class Authority:
    """A self-signed CA (ECDSA P-256) that signs leaf certificates."""

    def __init__(self, days: int, name: str = "bioimp CA") -> None:
        self.days = days
        self.key = ec.generate_private_key(ec.SECP256R1())
        now = datetime.datetime.now(datetime.UTC)
        usage = x509.KeyUsage(
            digital_signature=True, key_cert_sign=True, crl_sign=True, content_commitment=False,
            key_encipherment=False, data_encipherment=False, key_agreement=False,
            encipher_only=False, decipher_only=False,
        )  # fmt: skip
        self.cert = (
            x509.CertificateBuilder()
            .subject_name(_name(name))
            .issuer_name(_name(name))
            .public_key(self.key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(usage, critical=True)
            .sign(self.key, hashes.SHA256())
        )

    def issue(
        self, common_name: str, *, hosts: Sequence[str] = (), ips: Sequence[str] = ()
    ) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
        """A leaf for ``common_name``; with host names or addresses it is also a server's."""
        key = ec.generate_private_key(ec.SECP256R1())
        now = datetime.datetime.now(datetime.UTC)
        usages = [ExtendedKeyUsageOID.CLIENT_AUTH]
        alt_names: list[x509.GeneralName] = [x509.DNSName(h) for h in hosts]
        alt_names += [x509.IPAddress(ipaddress.ip_address(ip)) for ip in ips]
        if alt_names:
            usages.append(ExtendedKeyUsageOID.SERVER_AUTH)
        builder = (
            x509.CertificateBuilder()
            .subject_name(_name(common_name))
            .issuer_name(self.cert.subject)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=self.days))
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.ExtendedKeyUsage(usages), critical=False)
        )
        if alt_names:
            builder = builder.add_extension(x509.SubjectAlternativeName(alt_names), critical=False)
        return builder.sign(self.key, hashes.SHA256()), key

    def write_identity(
        self, directory: Path, common_name: str, config: dict[str, Any], **names: Sequence[str]
    ) -> None:
        directory.mkdir(parents=True, exist_ok=True)
        cert, key = self.issue(common_name, **names)
        (directory / "ca.pem").write_bytes(_pem(self.cert))
        (directory / "cert.pem").write_bytes(_pem(cert))
        _private(directory / "key.pem", _key_bytes(key))
        (directory / CONFIG).write_text(json.dumps(config, indent=2) + "\n")


def bundle_complete(out: Path, identities: Sequence[str]) -> bool:
    return all((out / name / CONFIG).is_file() for name in (ROUTER, *identities))


def make_bundle(
    out: Path,
    identities: Sequence[str] = IDENTITIES,
    *,
    hosts: Sequence[str] = ("localhost",),
    ips: Sequence[str] = ("127.0.0.1",),
    listen: Sequence[str] = (ROUTER_LISTEN,),
    mounted_at: str | None = None,
    days: int = 365,
    keep_ca_key: bool = False,
    owner: int | None = None,
) -> Authority:
    """Write ``out/<identity>/{ca,cert,key}.pem`` and ``zenoh.json5`` for the router and each
    identity. ``mounted_at``: where each directory will be seen by its process (a container
    mount), written into the configs instead of ``out/<identity>``. ``owner``: uid that gets
    the service directories (the router's stays with the caller)."""
    authority = Authority(days)

    def where(name: str) -> str:
        return mounted_at if mounted_at else str(out.resolve() / name)

    authority.write_identity(
        out / ROUTER, ROUTER, router_config(where(ROUTER), listen), hosts=hosts, ips=ips
    )
    for identity in identities:
        authority.write_identity(out / identity, identity, service_config(where(identity)))
        if owner is not None:
            for path in (out / identity, *(out / identity).iterdir()):
                os.chown(path, owner, owner)
    if keep_ca_key:
        _private(out / "ca.key", _key_bytes(authority.key))
    return authority


# --- bioimp certs ------------------------------------------------------------------------


class CertsSettings(CommandSettings):
    out: Path = Field(description="Directory to write into (one directory per identity).")
    host: list[str] = Field(
        default_factory=lambda: ["localhost"], description="Names the router is reached by."
    )
    ip: list[str] = Field(
        default_factory=lambda: ["127.0.0.1"], description="Addresses the router is reached at."
    )
    identity: list[Identity] = Field(
        default_factory=lambda: list(IDENTITIES), description="Identities to issue."
    )
    listen: list[str] = Field(
        default_factory=lambda: [ROUTER_LISTEN], description="The router config's endpoints."
    )
    mounted_at: str | None = Field(
        default=None, description="Where each directory is seen by its process (a mount)."
    )
    owner: int | None = Field(default=None, ge=0, description="uid to own the services' files.")
    days: int = Field(default=365, ge=1, le=36500, description="Validity, days.")
    keep_ca_key: bool = Field(default=False, description="Also write ca.key.")
    if_missing: bool = Field(default=False, description="Keep a complete existing set.")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, help="directory to write into (required)")
    parser.add_argument(
        "--host", action="append", help="DNS name clients reach the router by (repeatable; "
        "default localhost)",
    )  # fmt: skip
    parser.add_argument(
        "--ip", action="append", help="address clients reach the router at (default 127.0.0.1)"
    )
    parser.add_argument(
        "--identity",
        action="append",
        choices=IDENTITIES,
        help=f"identities to issue (repeatable; default all: {', '.join(IDENTITIES)})",
    )
    parser.add_argument(
        "--listen", action="append", help=f"the router config's endpoints (default {ROUTER_LISTEN})"
    )
    parser.add_argument(
        "--mounted-at", help="the path each directory is mounted at where it is used (compose)"
    )
    parser.add_argument("--owner", type=int, help="uid to own the service directories")
    parser.add_argument("--days", type=int, help="validity, days (default 365)")
    parser.add_argument(
        "--keep-ca-key", action="store_true", default=None, help="also write ca.key"
    )
    parser.add_argument(
        "--if-missing",
        action="store_true",
        default=None,
        help="keep a complete existing set instead of refusing (compose's init runs each start)",
    )


def run(args: argparse.Namespace) -> int:
    settings = settings_from_args(CertsSettings, args)
    identities = tuple(settings.identity)
    if bundle_complete(settings.out, identities):
        if settings.if_missing:
            print(f"certificates in {settings.out} kept")
            return 0
        print(f"bioimp certs: {settings.out} already holds certificates; remove it first, or "
              "pass --if-missing to keep them", file=sys.stderr)  # fmt: skip
        return 2
    make_bundle(
        settings.out,
        identities,
        hosts=settings.host,
        ips=settings.ip,
        listen=settings.listen,
        mounted_at=settings.mounted_at,
        days=settings.days,
        keep_ca_key=settings.keep_ca_key,
        owner=settings.owner,
    )
    print(f"certificates written to {settings.out}: {', '.join((ROUTER, *identities))}")
    return 0
