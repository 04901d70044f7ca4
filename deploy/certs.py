"""A fleet's identities: one CA, one key + certificate per robot, the center, the routers and
a viewer, written with the `cryptography` library.

Layout of a fleet directory (what `protocol.tls` reads)::

    ca.pem  ca.key                 the fleet CA (ca.key never leaves the operator's host)
    <identity>.pem <identity>.key  one per identity: r0, r1, ..., center, router, viewer,
                                   and r0-router, ...: each robot host's own router
    hosts/<host>/                  what each host holds (deploy/host_certs.py): ca.pem,
                                   fleet.json and only its own identities' files
    fleet.json                     {"fleet", "robots", "hosts"}: what the routers' access
                                   control is generated from

Every certificate's subject common name is its identity (the routers' access control matches
on it). Client identities carry the clientAuth extended key usage; the router's carries
serverAuth and clientAuth (it listens, and connects to an upstream router) and its host names
as subject alternative names (DNS, or IP for addresses), checked by connecting clients;
every certificate also names its identity as a DNS SAN.
Keys are ECDSA P-256 in PKCS#8 PEM, mode 0600.
"""

from __future__ import annotations

import datetime
import ipaddress
import json
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from mrmap.protocol.errors import KeyExprError, MrmapError
from mrmap.protocol.keys import DEFAULT_FLEET, check_id

CA_NAME = "ca"
CENTER = "center"
ROUTER = "router"
VIEWER = "viewer"
# a robot host's router: its own identity (its key stays on that host), the robot's rights
ROBOT_ROUTER_SUFFIX = "-router"
FLEET_FILE = "fleet.json"
# always in the router's names: single-host runs connect to tls/localhost or tls/127.0.0.1
ROUTER_DEFAULT_HOSTS = ("localhost", "127.0.0.1")
CA_VALID_DAYS = 3650
LEAF_VALID_DAYS = 825  # the longest a publicly trusted leaf may live; reissue with --add


class CertsError(MrmapError):
    """Bad identity, missing CA, or an unwritable directory; the text says which."""


@dataclass(frozen=True)
class Fleet:
    """What a fleet directory holds besides keys: the roster the routers' rules come from."""

    fleet: str
    robots: tuple[str, ...]
    hosts: tuple[str, ...]

    def to_json(self) -> str:
        return json.dumps({"fleet": self.fleet, "robots": list(self.robots),
                           "hosts": list(self.hosts)}, indent=2) + "\n"


def load_fleet(certs_dir: str | Path) -> Fleet:
    """Read DIR/fleet.json; CertsError names the file when it is missing or malformed."""
    path = Path(certs_dir) / FLEET_FILE
    try:
        raw = json.loads(path.read_text())
        fleet = Fleet(check_id(raw["fleet"], "fleet id"),
                      tuple(check_id(r) for r in raw["robots"]),
                      tuple(str(h) for h in raw.get("hosts", [])))
    except (OSError, ValueError, KeyError, TypeError, KeyExprError) as e:
        raise CertsError(f"{path}: not a fleet file ({e}); create it with `mrmap certs`") from None
    return fleet


def create_fleet(out: str | Path, robots: Sequence[str], hosts: Sequence[str] = (),
                 fleet: str = DEFAULT_FLEET) -> Fleet:
    """A new CA in `out` and an identity for each robot, the center, the router and a viewer.
    Refuses a directory that already holds a CA (use `add_robots`)."""
    out = Path(out)
    robots = _check_robots(robots)
    if not _valid(fleet):
        raise CertsError(f"fleet id {fleet!r} must match [A-Za-z0-9_-]{{1,32}}")
    if (out / f"{CA_NAME}.key").exists():
        raise CertsError(f"{out} already holds a fleet CA; add robots with --add")
    out.mkdir(parents=True, exist_ok=True)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_cert = _ca_certificate(ca_key, f"mrmap fleet {fleet} CA")
    _write_key(out / f"{CA_NAME}.key", ca_key)
    _write_cert(out / f"{CA_NAME}.pem", ca_cert)
    router_hosts = _unique([*ROUTER_DEFAULT_HOSTS, *hosts])
    issue(out, ROUTER, server_names=router_hosts)
    for identity in (CENTER, VIEWER, *robots):
        issue(out, identity)
    for robot in robots:
        issue(out, robot_router_identity(robot), server_names=ROUTER_DEFAULT_HOSTS)
    result = Fleet(fleet, tuple(robots), tuple(router_hosts))
    (out / FLEET_FILE).write_text(result.to_json())
    _write_bundles(out, result)
    return result


def robot_router_identity(robot: str) -> str:
    """The identity of robot `robot`'s host router (it serves its local clients on
    localhost and connects to the fleet router)."""
    return f"{robot}{ROBOT_ROUTER_SUFFIX}"


def _write_bundles(out: Path, fleet: Fleet) -> None:
    from .host_certs import write_host_bundles

    write_host_bundles(out, fleet)


def add_robots(out: str | Path, robots: Sequence[str]) -> Fleet:
    """Identities for more robots in an existing fleet directory (the routers' rules are fixed
    at their start: restart them to admit the new robots)."""
    out = Path(out)
    robots = _check_robots(robots)
    current = load_fleet(out)
    for robot in robots:
        issue(out, robot)
        issue(out, robot_router_identity(robot), server_names=ROUTER_DEFAULT_HOSTS)
    result = Fleet(current.fleet, tuple(_unique([*current.robots, *robots])), current.hosts)
    (out / FLEET_FILE).write_text(result.to_json())
    _write_bundles(out, result)
    return result


def issue(out: str | Path, identity: str, server_names: Sequence[str] = (),
          not_before: datetime.datetime | None = None,
          valid_days: int = LEAF_VALID_DAYS) -> Path:
    """Key + certificate `<identity>.key/.pem` in `out`, signed by its CA. With
    `server_names` the certificate also serves TLS (serverAuth, names as SANs); every one
    is a TLS client (clientAuth). Returns the certificate's path."""
    out = Path(out)
    ca_key, ca_cert = _load_ca(out)
    key = ec.generate_private_key(ec.SECP256R1())
    start = not_before or _now() - datetime.timedelta(minutes=5)
    usages = [ExtendedKeyUsageOID.CLIENT_AUTH]
    if server_names:
        usages.insert(0, ExtendedKeyUsageOID.SERVER_AUTH)
    builder = (x509.CertificateBuilder()
               .subject_name(_name(identity))
               .issuer_name(ca_cert.subject)
               .public_key(key.public_key())
               .serial_number(x509.random_serial_number())
               .not_valid_before(start)
               .not_valid_after(start + datetime.timedelta(days=valid_days))
               .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
               .add_extension(_leaf_key_usage(), critical=True)
               .add_extension(x509.ExtendedKeyUsage(usages), critical=False)
               .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()),
                              critical=False)
               .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(
                   ca_key.public_key()), critical=False))
    # a client's own name as its SAN too (verifiers require the extension in every leaf)
    names = [identity, *server_names] if identity not in server_names else list(server_names)
    builder = builder.add_extension(
        x509.SubjectAlternativeName([_general_name(n) for n in names]), critical=False)
    cert = builder.sign(ca_key, hashes.SHA256())
    _write_key(out / f"{identity}.key", key)
    path = out / f"{identity}.pem"
    _write_cert(path, cert)
    return path


def _check_robots(robots: Iterable[str]) -> list[str]:
    robots = [r.strip() for r in robots if r.strip()]
    if not robots:
        raise CertsError("no robot ids given (e.g. --robots r0,r1,r2)")
    for r in robots:
        if not _valid(r):
            raise CertsError(f"robot id {r!r} must match [A-Za-z0-9_-]{{1,32}}")
        if r in (CA_NAME, CENTER, ROUTER, VIEWER) or r.endswith(ROBOT_ROUTER_SUFFIX):
            raise CertsError(f"robot id {r!r} is reserved for the fleet's own identities")
    return _unique(robots)


def _valid(identity: str) -> bool:
    try:
        check_id(identity)
    except KeyExprError:
        return False
    return True


def _unique(items: Iterable[str]) -> list[str]:
    return list(dict.fromkeys(items))


def _now() -> datetime.datetime:
    return datetime.datetime.now(datetime.UTC)


def _name(common_name: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "mrmap"),
                      x509.NameAttribute(NameOID.COMMON_NAME, common_name)])


def _general_name(host: str) -> x509.GeneralName:
    try:
        return x509.IPAddress(ipaddress.ip_address(host))
    except ValueError:
        return x509.DNSName(host)


def _leaf_key_usage() -> x509.KeyUsage:
    return x509.KeyUsage(digital_signature=True, content_commitment=False,
                         key_encipherment=False, data_encipherment=False, key_agreement=False,
                         key_cert_sign=False, crl_sign=False, encipher_only=False,
                         decipher_only=False)


def _ca_certificate(key: ec.EllipticCurvePrivateKey, common_name: str) -> x509.Certificate:
    start = _now() - datetime.timedelta(minutes=5)
    return (x509.CertificateBuilder()
            .subject_name(_name(common_name))
            .issuer_name(_name(common_name))
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(start)
            .not_valid_after(start + datetime.timedelta(days=CA_VALID_DAYS))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, content_commitment=False,
                                         key_encipherment=False, data_encipherment=False,
                                         key_agreement=False, key_cert_sign=True,
                                         crl_sign=True, encipher_only=False,
                                         decipher_only=False), critical=True)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()),
                           critical=False)
            .sign(key, hashes.SHA256()))


def _load_ca(out: Path) -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate]:
    try:
        key = serialization.load_pem_private_key((out / f"{CA_NAME}.key").read_bytes(), None)
        cert = x509.load_pem_x509_certificate((out / f"{CA_NAME}.pem").read_bytes())
    except (OSError, ValueError) as e:
        raise CertsError(f"{out}: no readable fleet CA ({e}); create one with "
                         "`mrmap certs --out DIR --robots ...`") from None
    return key, cert


def _write_key(path: Path, key: ec.EllipticCurvePrivateKey) -> None:
    """Created 0600 (never world-readable, not even for a moment)."""
    data = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())
    path.unlink(missing_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.chmod(path, 0o600)


def _write_cert(path: Path, cert: x509.Certificate) -> None:
    path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
