"""`mrmap certs`: every certificate chains to the fleet CA, its common name is its identity,
the router's names are its SANs, usages fit each role, keys are 0600; `--add` extends a
fleet with the same CA; bad input is one line and a non-zero exit."""

import ipaddress
import stat

import pytest
from cryptography import x509
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID
from cryptography.x509.verification import (
    DNSName,
    IPAddress,
    PolicyBuilder,
    Store,
    VerificationError,
)

from mrmap.deploy.certs import CertsError, add_robots, create_fleet, load_fleet
from mrmap.deploy.cli import main

ROBOTS = ["r0", "r1", "r2"]


def _cert(d, name) -> x509.Certificate:
    return x509.load_pem_x509_certificate((d / f"{name}.pem").read_bytes())


def _cn(cert) -> str:
    return cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value


def _usages(cert) -> set:
    return set(cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value)


@pytest.fixture(scope="module")
def fleet_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("fleet")
    create_fleet(d, ROBOTS, hosts=["fleet-router", "10.0.0.1"])
    return d


def test_every_identity_chains_to_the_ca_with_its_common_name(fleet_dir):
    ca = _cert(fleet_dir, "ca")
    verifier = PolicyBuilder().store(Store([ca])).build_client_verifier()
    for identity in [*ROBOTS, "center", "viewer", "router"]:
        cert = _cert(fleet_dir, identity)
        assert _cn(cert) == identity
        verified = verifier.verify(cert, [])
        assert DNSName(identity).value in [s.value for s in verified.subjects]
        assert ExtendedKeyUsageOID.CLIENT_AUTH in _usages(cert)


def test_router_serves_tls_under_its_host_names_and_clients_cannot(fleet_dir):
    builder = PolicyBuilder().store(Store([_cert(fleet_dir, "ca")]))
    router = _cert(fleet_dir, "router")
    for name in (DNSName("fleet-router"), DNSName("localhost"),
                 IPAddress(ipaddress.ip_address("127.0.0.1")),
                 IPAddress(ipaddress.ip_address("10.0.0.1"))):
        builder.build_server_verifier(name).verify(router, [])
    assert ExtendedKeyUsageOID.SERVER_AUTH in _usages(router)
    with pytest.raises(VerificationError):  # not one of its names
        builder.build_server_verifier(DNSName("other-host")).verify(router, [])
    with pytest.raises(VerificationError):  # a robot's certificate cannot serve as a router
        builder.build_server_verifier(DNSName("r0")).verify(_cert(fleet_dir, "r0"), [])


def test_keys_are_private_and_the_ca_is_a_ca(fleet_dir):
    for key in fleet_dir.glob("*.key"):
        assert stat.S_IMODE(key.stat().st_mode) == 0o600, key.name
    ca = _cert(fleet_dir, "ca")
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    leaf = _cert(fleet_dir, "r0")
    assert not leaf.extensions.get_extension_for_class(x509.BasicConstraints).value.ca


def test_a_certificate_from_another_fleet_does_not_verify(fleet_dir, tmp_path):
    create_fleet(tmp_path / "other", ["r0"])
    verifier = PolicyBuilder().store(Store([_cert(fleet_dir, "ca")])).build_client_verifier()
    with pytest.raises(VerificationError):
        verifier.verify(_cert(tmp_path / "other", "r0"), [])


def test_add_extends_the_fleet_under_the_same_ca(tmp_path):
    create_fleet(tmp_path, ["r0"])
    ca_before = (tmp_path / "ca.pem").read_bytes()
    fleet = add_robots(tmp_path, ["r3"])
    assert fleet.robots == ("r0", "r3") and load_fleet(tmp_path) == fleet
    assert (tmp_path / "ca.pem").read_bytes() == ca_before
    verifier = PolicyBuilder().store(Store([_cert(tmp_path, "ca")])).build_client_verifier()
    verifier.verify(_cert(tmp_path, "r3"), [])
    verifier.verify(_cert(tmp_path, "r3-router"), [])  # its host's router, and its folder
    assert (tmp_path / "hosts" / "r3" / "r3-router.key").exists()
    assert load_fleet(tmp_path / "hosts" / "r0").robots == ("r0", "r3")  # the new roster
    with pytest.raises(CertsError, match="already holds a fleet CA"):
        create_fleet(tmp_path, ["r9"])


@pytest.mark.parametrize("argv, says", [
    (["--robots", "r0,a/b"], "must match"),
    (["--robots", "center"], "reserved"),
    (["--robots", "r0,r1-router"], "reserved"),
    ([], "either --robots"),
    (["--add", "r3"], "create it with"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, argv, says):
    assert main(["certs", "--out", str(tmp_path / "f"), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert says in err and err.startswith("mrmap certs: ") and "\n" not in err


def test_keep_existing_leaves_a_fleet_as_it_is(tmp_path, capsys):
    argv = ["certs", "--out", str(tmp_path), "--robots", "r0", "--keep-existing"]
    assert main(argv) == 0
    ca = (tmp_path / "ca.pem").read_bytes()
    assert main(argv) == 0  # a container started again: same CA, no error
    assert (tmp_path / "ca.pem").read_bytes() == ca


def test_each_host_folder_holds_only_its_own_keys(fleet_dir):
    # a robot host gets its robot's and its own router's key, never router.key or ca.key
    hosts = fleet_dir / "hosts"
    keys = {h.name: sorted(p.name for p in h.glob("*.key")) for h in hosts.iterdir()}
    assert keys["fleet"] == ["center.key", "router.key"]
    assert keys["viewer"] == ["viewer.key"]
    for robot in ROBOTS:
        assert keys[robot] == [f"{robot}-router.key", f"{robot}.key"]
    for host in hosts.iterdir():
        assert (host / "ca.pem").read_bytes() == (fleet_dir / "ca.pem").read_bytes()
        assert load_fleet(host).robots == tuple(ROBOTS)
        assert all(stat.S_IMODE(k.stat().st_mode) == 0o600 for k in host.glob("*.key"))


def test_a_robot_hosts_router_serves_localhost_and_is_a_client_too(fleet_dir):
    cert = x509.load_pem_x509_certificate((fleet_dir / "r0-router.pem").read_bytes())
    assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == "r0-router"
    usages = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
    assert ExtendedKeyUsageOID.SERVER_AUTH in usages and ExtendedKeyUsageOID.CLIENT_AUTH in usages
    sans = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert "localhost" in sans.get_values_for_type(x509.DNSName)
