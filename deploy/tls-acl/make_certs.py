#!/usr/bin/env python3
"""Generate a private CA and one certificate per bioimp identity, for mutual TLS with Zenoh.

    python deploy/tls-acl/make_certs.py --out /etc/bioimp/tls [--host router.lan] [--ip 10.0.0.5]

Writes ``ca.pem`` (the CA certificate every node trusts), ``router.pem``/``router.key`` (the
router's server identity, valid for the given host names and addresses) and, for each service
identity, ``<name>.pem``/``<name>.key`` whose certificate common name is the identity the
router's access-control list matches (``cert_common_names``). The CA's private key is written
as ``ca.key`` only with ``--keep-ca-key``; without it no further certificate can be signed.

Keys are ECDSA P-256 in PKCS#8; certificates are valid for ``--days`` days. Keep every
``.key`` file private to the host that uses it (mode 0600 is set). Needs the ``cryptography``
package (``pip install cryptography``, part of bioimp's dev extra).
"""

from __future__ import annotations

import argparse
import datetime
import ipaddress
import os
from collections.abc import Sequence
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

SERVICE_IDENTITIES = ("controller", "robot", "supervisor", "recorder")
"""Common names the example ACL knows; the robot side (sim or gateway) is ``robot``."""


def _name(common_name: str) -> x509.Name:
    return x509.Name(
        [
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, "bioimp"),
            x509.NameAttribute(NameOID.COMMON_NAME, common_name),
        ]
    )


def _write_key(path: Path, key: ec.EllipticCurvePrivateKey) -> None:
    data = key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as out:
        out.write(data)


def _write_cert(path: Path, cert: x509.Certificate) -> None:
    path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))


class Authority:
    """A self-signed CA that signs leaf certificates."""

    def __init__(self, days: int, name: str = "bioimp test CA") -> None:
        self.days = days
        self.key = ec.generate_private_key(ec.SECP256R1())
        now = datetime.datetime.now(datetime.UTC)
        self.cert = (
            x509.CertificateBuilder()
            .subject_name(_name(name))
            .issuer_name(_name(name))
            .public_key(self.key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(
                x509.KeyUsage(
                    digital_signature=True,
                    key_cert_sign=True,
                    crl_sign=True,
                    content_commitment=False,
                    key_encipherment=False,
                    data_encipherment=False,
                    key_agreement=False,
                    encipher_only=False,
                    decipher_only=False,
                ),
                critical=True,
            )
            .sign(self.key, hashes.SHA256())
        )

    def issue(
        self,
        common_name: str,
        *,
        hosts: Sequence[str] = (),
        ips: Sequence[str] = (),
        server: bool = False,
    ) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
        key = ec.generate_private_key(ec.SECP256R1())
        now = datetime.datetime.now(datetime.UTC)
        usages = [ExtendedKeyUsageOID.CLIENT_AUTH]
        if server:
            usages.append(ExtendedKeyUsageOID.SERVER_AUTH)
        alt_names: list[x509.GeneralName] = [x509.DNSName(h) for h in hosts]
        alt_names += [x509.IPAddress(ipaddress.ip_address(ip)) for ip in ips]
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

    def write_leaf(self, out: Path, common_name: str, **kwargs: object) -> None:
        cert, key = self.issue(common_name, **kwargs)  # type: ignore[arg-type]
        _write_cert(out / f"{common_name}.pem", cert)
        _write_key(out / f"{common_name}.key", key)


def make_certs(
    out: Path,
    identities: Sequence[str] = SERVICE_IDENTITIES,
    *,
    hosts: Sequence[str] = ("localhost",),
    ips: Sequence[str] = ("127.0.0.1",),
    days: int = 365,
    keep_ca_key: bool = False,
) -> Authority:
    """Write ca.pem, router.{pem,key} and <identity>.{pem,key} into ``out``; return the CA."""
    out.mkdir(parents=True, exist_ok=True)
    authority = Authority(days)
    _write_cert(out / "ca.pem", authority.cert)
    if keep_ca_key:
        _write_key(out / "ca.key", authority.key)
    authority.write_leaf(out, "router", hosts=hosts, ips=ips, server=True)
    for identity in identities:
        authority.write_leaf(out, identity)
    return authority


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, required=True, help="directory to write into")
    parser.add_argument(
        "--host",
        action="append",
        help="DNS name the router is reached by (repeatable; default localhost)",
    )
    parser.add_argument(
        "--ip", action="append", help="IP address the router is reached by (default 127.0.0.1)"
    )
    parser.add_argument(
        "--identity",
        action="append",
        help=f"client identity (common name), repeatable (default {', '.join(SERVICE_IDENTITIES)})",
    )
    parser.add_argument("--days", type=int, default=365, help="validity, days (default 365)")
    parser.add_argument(
        "--keep-ca-key", action="store_true", help="also write ca.key to sign more later"
    )
    args = parser.parse_args(argv)
    make_certs(
        args.out,
        args.identity or SERVICE_IDENTITIES,
        hosts=args.host or ["localhost"],
        ips=args.ip or ["127.0.0.1"],
        days=args.days,
        keep_ca_key=args.keep_ca_key,
    )
    print(f"certificates written to {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
