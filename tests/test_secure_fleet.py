"""Attacks against a secure router on loopback (real Zenoh sessions, mutual TLS, the fleet's
generated access control): each attack is shown failing next to the legitimate action it
imitates succeeding, so a rule that blocks everything fails the test too."""

import datetime
import json
import threading
import time

import pytest
import zenoh

from mrmap.deploy.access_control import access_control
from mrmap.deploy.certs import create_fleet, issue, load_fleet
from mrmap.deploy.distributed import free_port
from mrmap.protocol import keys
from mrmap.protocol.tls import secure_config

F = "default"
SETTLE_S = 1.0  # [s] routing declarations propagate through the router before a put


@pytest.fixture(scope="module")
def fleet_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("fleet")
    create_fleet(d, ["r0", "r1"])
    return d


@pytest.fixture
def router(fleet_dir):
    """A secure router in this process (mode router, TLS listener, the fleet's rules)."""
    port = free_port()
    conf = secure_config({"listen": {"endpoints": [f"tcp/127.0.0.1:{port}"]}}, fleet_dir,
                         "router", router=True)
    conf["access_control"] = access_control(load_fleet(fleet_dir))
    with zenoh.open(zenoh.Config.from_json5(json.dumps(conf))) as session:
        yield f"tcp/127.0.0.1:{port}", session


def client(certs_dir, identity, endpoint) -> zenoh.Session:
    conf = secure_config({"connect": {"endpoints": [endpoint]}}, certs_dir, identity)
    return zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))


class Inbox:
    def __init__(self):
        self._lock = threading.Lock()
        self.keys: list[str] = []

    def __call__(self, sample) -> None:
        kind = "PUT" if sample.kind == zenoh.SampleKind.PUT else "DELETE"
        text = sample.payload.to_bytes().decode(errors="replace")
        with self._lock:
            self.keys.append(f"{kind}:{sample.key_expr}:{text}")

    def wait_for(self, n: int, timeout_s: float = 10.0) -> list[str]:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self._lock:
                if len(self.keys) >= n:
                    break
            time.sleep(0.05)
        with self._lock:
            return list(self.keys)


def _refused(conf: dict) -> bool:
    try:
        session = zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))
    except zenoh.ZError:
        return True
    session.close()
    return False


def test_clients_without_a_fleet_certificate_are_refused(router, fleet_dir, tmp_path):
    endpoint, _ = router
    plain = {"mode": "client", "connect": {"endpoints": [endpoint]},
             "scouting": {"multicast": {"enabled": False}}}
    assert _refused(plain)
    no_client_cert = secure_config({"connect": {"endpoints": [endpoint]}}, fleet_dir, "r0")
    tls = no_client_cert["transport"]["link"]["tls"]
    for k in ("connect_certificate", "connect_private_key"):
        del tls[k]
    tls["enable_mtls"] = False
    assert _refused(no_client_cert)
    create_fleet(tmp_path / "other", ["r0"])  # another CA, the same robot name
    assert _refused(secure_config({"connect": {"endpoints": [endpoint]}}, tmp_path / "other",
                                  "r0"))
    expired_dir = tmp_path / "expired"
    create_fleet(expired_dir, ["r9"])
    for f in ("ca.pem", "ca.key"):  # the real fleet's CA, an expired leaf
        (expired_dir / f).write_bytes((fleet_dir / f).read_bytes())
    issue(expired_dir, "r0", not_before=datetime.datetime(2020, 1, 1, tzinfo=datetime.UTC),
          valid_days=30)
    assert _refused(secure_config({"connect": {"endpoints": [endpoint]}}, expired_dir, "r0"))
    # the legitimate robot connects
    assert not _refused(secure_config({"connect": {"endpoints": [endpoint]}}, fleet_dir, "r0"))


def test_a_robot_cannot_publish_another_robots_registrations(router, fleet_dir):
    endpoint, _ = router
    inbox = Inbox()
    with client(fleet_dir, "center", endpoint) as center, \
            client(fleet_dir, "r0", endpoint) as r0, client(fleet_dir, "r1", endpoint) as r1:
        center.declare_subscriber(keys.robots_wildcard_key(F, keys.KeyKind.REGISTER), inbox)
        time.sleep(SETTLE_S)
        forged = r1.declare_publisher(keys.register_key(F, "r0"))
        own = r0.declare_publisher(keys.register_key(F, "r0"))
        time.sleep(SETTLE_S)
        for _ in range(3):
            forged.put(b"forged")
            r1.put(keys.register_key(F, "r0"), b"forged")
            own.put(b"own")
        got = inbox.wait_for(3)
        time.sleep(0.5)
        got = inbox.wait_for(99, 0.0)
    assert got == [f"PUT:{keys.register_key(F, 'r0')}:own"] * 3


def test_a_robot_cannot_publish_tiles_acks_or_stats(router, fleet_dir):
    endpoint, _ = router
    inbox = Inbox()
    with client(fleet_dir, "center", endpoint) as center, \
            client(fleet_dir, "r0", endpoint) as r0, client(fleet_dir, "r1", endpoint) as r1:
        r0.declare_subscriber(keys.map_query_key(F), inbox)
        r0.declare_subscriber(keys.ack_key(F, "r0"), inbox)
        time.sleep(SETTLE_S)
        for key in (keys.tile_key(F, 0, 1, 2), keys.ack_key(F, "r0"),
                    keys.center_stats_key(F), keys.map_meta_key(F)):
            r1.put(key, b"forged")
        center.put(keys.tile_key(F, 0, 1, 2), b"real")
        center.put(keys.ack_key(F, "r0"), b"real")
        inbox.wait_for(2)
        time.sleep(0.5)
        got = inbox.wait_for(99, 0.0)
    assert sorted(got) == sorted([f"PUT:{keys.tile_key(F, 0, 1, 2)}:real",
                                  f"PUT:{keys.ack_key(F, 'r0')}:real"])


def test_a_robot_cannot_declare_the_centers_token(router, fleet_dir):
    endpoint, _ = router
    inbox = Inbox()
    with client(fleet_dir, "r0", endpoint) as r0, client(fleet_dir, "r1", endpoint) as r1:
        r0.liveliness().declare_subscriber(keys.alive_center_key(F), inbox, history=True)
        time.sleep(SETTLE_S)
        fake = r1.liveliness().declare_token(keys.alive_center_key(F))
        time.sleep(SETTLE_S)
        assert inbox.wait_for(1, 0.5) == []
        assert list(r0.liveliness().get(keys.alive_center_key(F), timeout=1.0)) == []
        fake.undeclare()
        with client(fleet_dir, "center", endpoint) as center:
            token = center.liveliness().declare_token(keys.alive_center_key(F))
            got = inbox.wait_for(1)
            token.undeclare()
    assert got == [f"PUT:{keys.alive_center_key(F)}:"]


def test_a_viewer_reads_but_cannot_write(router, fleet_dir):
    endpoint, _ = router
    inbox = Inbox()
    with client(fleet_dir, "center", endpoint) as center, \
            client(fleet_dir, "r0", endpoint) as r0, \
            client(fleet_dir, "viewer", endpoint) as viewer:
        r0.declare_subscriber(keys.map_query_key(F), inbox)
        seen = Inbox()
        viewer.declare_subscriber(keys.fleet_wildcard_key(F), seen)
        time.sleep(SETTLE_S)
        viewer.put(keys.tile_key(F, 0, 5, 5), b"forged")
        center.put(keys.tile_key(F, 0, 5, 5), b"real")
        inbox.wait_for(1)
        # the viewer reads the center's tile (its own put it sees only locally)
        assert f"PUT:{keys.tile_key(F, 0, 5, 5)}:real" in seen.wait_for(2)
        time.sleep(0.5)
        got = inbox.wait_for(99, 0.0)
    assert got == [f"PUT:{keys.tile_key(F, 0, 5, 5)}:real"]


def test_the_centers_stats_answer_a_viewers_query(router, fleet_dir):
    """`z_get center/stats` works in a secure fleet as in a plain one: the center may
    declare that queryable and reply on it, a viewer may ask (and nobody else answers)."""
    endpoint, _ = router
    with client(fleet_dir, "center", endpoint) as center, \
            client(fleet_dir, "r0", endpoint) as r0, \
            client(fleet_dir, "viewer", endpoint) as viewer:
        center.declare_queryable(keys.center_stats_key(F),
                                 lambda q: q.reply(keys.center_stats_key(F), b'{"real": 1}'))
        r0.declare_queryable(keys.center_stats_key(F),
                             lambda q: q.reply(keys.center_stats_key(F), b'{"forged": 1}'))
        time.sleep(SETTLE_S)
        answers = [r.ok.payload.to_bytes() for r in
                   viewer.get(keys.center_stats_key(F), timeout=5.0) if r.ok is not None]
    assert answers == [b'{"real": 1}']


def test_the_centers_observer_tiles_reach_a_viewer_and_a_robot_cannot_forge_them(
        router, fleet_dir):
    endpoint, _ = router
    with client(fleet_dir, "center", endpoint) as center, \
            client(fleet_dir, "r0", endpoint) as r0, \
            client(fleet_dir, "viewer", endpoint) as viewer:
        seen = Inbox()
        viewer.declare_subscriber(keys.view_tiles_key(F, 0), seen)
        time.sleep(SETTLE_S)
        r0.put(keys.view_tiles_key(F, 0), b"forged")
        center.put(keys.view_tiles_key(F, 0), b"real")
        seen.wait_for(1)
        time.sleep(0.5)
        got = seen.wait_for(99, 0.0)
    assert got == [f"PUT:{keys.view_tiles_key(F, 0)}:real"]
