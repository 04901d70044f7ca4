"""Why the generated rules keep their egress half and deny by default (Zenoh 1.10.2, a real
secure router on loopback): an ingress-only rule set would spare the router its egress check
on every tile copy, but under deny-by-default Zenoh creates the egress interceptor anyway and
it then denies every delivery; under allow-by-default a deny rule matches only the keys it
includes, so a robot's wildcard put (``F/**``, ``F/robot/*/register``) passes every deny that
spares its own keys and reaches the center's registrations and every robot's map. The fleet's
own rules refuse those wildcard puts, and keep a robot's wildcard put inside its own keys
(``F/robot/r0/**``) from the center: the center's egress rule includes only
``robot/*/register`` (checked here beside the legitimate puts)."""

import json
import threading
import time
from contextlib import ExitStack, contextmanager

import pytest
import zenoh

from mrmap.deploy.access_control import access_control
from mrmap.deploy.certs import create_fleet, load_fleet
from mrmap.deploy.distributed import free_port
from mrmap.protocol import keys
from mrmap.protocol.tls import secure_config

F = "default"
P = keys.fleet_prefix(F)
SETTLE_S = 0.5  # [s] declarations propagate through the router before a put
ARRIVE_S = 10.0  # [s] at most this for the expected deliveries (a loaded machine)
DRAIN_S = 0.5  # [s] then this for any unexpected one


@pytest.fixture(scope="module")
def fleet_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("fleet")
    create_fleet(d, ["r0", "r1"])
    return d


def ingress_only(acl: dict) -> dict:
    """The rule set with every egress grant dropped (the cut proposed in session 9)."""
    rules = [dict(r, flows=["ingress"]) for r in acl["rules"] if "ingress" in r["flows"]]
    kept = {r["id"] for r in rules}
    policies = [dict(p, rules=[i for i in p["rules"] if i in kept]) for p in acl["policies"]]
    policies = [p for p in policies if p["rules"]]
    used = {s for p in policies for s in p["subjects"]}
    return dict(acl, rules=rules, policies=policies,
                subjects=[s for s in acl["subjects"] if s["id"] in used])


def allow_by_default_with_denies(acl: dict) -> dict:
    """Ingress-only, allow by default, and r1 denied puts on every key family that is not
    its own (as tight as deny rules can be without denying r1's own keys)."""
    out = ingress_only(acl)
    out["default_permission"] = "allow"
    out["rules"].append({"id": "r1-not-own", "permission": "deny",
                         "messages": ["put", "delete"], "flows": ["ingress"],
                         "key_exprs": [f"{P}/robot/r0/**", f"{P}/map/**", f"{P}/center/**",
                                       f"{P}/alive/**"]})
    for policy in out["policies"]:
        if policy["subjects"] == ["r1"]:
            policy["rules"].append("r1-not-own")
    return out


@contextmanager
def secure_router(fleet_dir, acl: dict):
    port = free_port()
    conf = secure_config({"listen": {"endpoints": [f"tcp/127.0.0.1:{port}"]}}, fleet_dir,
                         "router", router=True)
    conf["access_control"] = acl
    with zenoh.open(zenoh.Config.from_json5(json.dumps(conf))):
        yield f"tcp/127.0.0.1:{port}"


def deliveries(fleet_dir, acl: dict, expected: int) -> list[str]:
    """What the center's registration subscriber and r0's map subscriber receive when r0
    registers (declared publisher), the center puts a tile, and r1 forges: r0's registration,
    a tile, and wildcard puts (one of r0's, within its own keys). Each entry
    `<receiver> <key> <payload>`; waits for `expected` entries (bounded), then a drain."""
    got: list[str] = []
    lock = threading.Lock()

    def inbox(receiver):
        def on_sample(sample):
            with lock:
                got.append(f"{receiver} {sample.key_expr} {sample.payload.to_bytes().decode()}")
        return on_sample

    with secure_router(fleet_dir, acl) as endpoint, ExitStack() as stack:
        def client(identity):
            conf = secure_config({"connect": {"endpoints": [endpoint]}}, fleet_dir, identity)
            return stack.enter_context(zenoh.open(zenoh.Config.from_json5(json.dumps(conf))))

        center, r0, r1 = client("center"), client("r0"), client("r1")
        center.declare_subscriber(keys.robots_wildcard_key(F, keys.KeyKind.REGISTER),
                                  inbox("center"))
        r0.declare_subscriber(keys.map_query_key(F), inbox("r0"))
        time.sleep(SETTLE_S)
        registrations = r0.declare_publisher(keys.register_key(F, "r0"))
        time.sleep(SETTLE_S)
        registrations.put(b"own")
        center.put(keys.tile_key(F, 0, 1, 2), b"real")
        r1.put(keys.register_key(F, "r0"), b"forged")
        r1.put(keys.tile_key(F, 0, 1, 2), b"forged")
        r1.put(f"{P}/**", b"wild")
        r1.put(f"{P}/robot/*/register", b"wild")
        r0.put(f"{P}/robot/r0/**", b"wild")  # inside r0's own keys: ingress allows it
        deadline = time.monotonic() + ARRIVE_S
        while time.monotonic() < deadline:
            with lock:
                if len(got) >= expected:
                    break
            time.sleep(0.05)
        time.sleep(DRAIN_S)
        with lock:
            return sorted(got)


LEGITIMATE = sorted([f"center {P}/robot/r0/register own", f"r0 {P}/map/tile/0/1/2 real"])


def test_the_fleet_rules_deliver_the_legitimate_puts_and_refuse_wildcard_forgeries(fleet_dir):
    assert deliveries(fleet_dir, access_control(load_fleet(fleet_dir)), 2) == LEGITIMATE


def test_ingress_only_rules_deliver_nothing_under_deny_by_default(fleet_dir):
    assert deliveries(fleet_dir, ingress_only(access_control(load_fleet(fleet_dir))), 0) == []


def test_deny_rules_under_allow_by_default_let_wildcard_puts_through(fleet_dir):
    got = deliveries(fleet_dir,
                     allow_by_default_with_denies(access_control(load_fleet(fleet_dir))), 6)
    assert set(LEGITIMATE) <= set(got)
    assert not any(g.endswith("forged") for g in got)  # the concrete forgeries are denied
    assert f"center {P}/robot/*/register wild" in got  # ... the wildcard ones are not
    assert f"center {P}/** wild" in got and f"r0 {P}/** wild" in got
    # the fleet's egress rule is what keeps r0's own-key wildcard from the center
    assert f"center {P}/robot/r0/** wild" in got
