"""The generated access control, rule by rule: deny by default, each identity allowed exactly
what the issue lists (checked with Zenoh's own key-expression inclusion)."""

import pytest
import zenoh

from mrmap.deploy.access_control import access_control
from mrmap.deploy.certs import Fleet

F = "mrmap/default"
ACL = access_control(Fleet("default", ("r0", "r1"), ("localhost",)))


def permits(identity: str, message: str, flow: str, key: str) -> bool:
    """Whether some allow rule of a policy whose subject is `identity`'s common name covers
    the message on that flow for that key (Zenoh: the rule's key expression includes it)."""
    subjects = {s["id"] for s in ACL["subjects"] if identity in s["cert_common_names"]}
    rule_ids = {r for p in ACL["policies"] if set(p["subjects"]) & subjects for r in p["rules"]}
    target = zenoh.KeyExpr(key)
    for rule in ACL["rules"]:
        if rule["id"] in rule_ids and rule["permission"] == "allow" \
                and message in rule["messages"] and flow in rule["flows"] \
                and any(zenoh.KeyExpr(k).includes(target) for k in rule["key_exprs"]):
            return True
    return False


def test_deny_by_default_and_one_subject_per_identity():
    assert ACL["enabled"] is True and ACL["default_permission"] == "deny"
    assert all(r["permission"] == "allow" for r in ACL["rules"])
    names = sorted(n for s in ACL["subjects"] for n in s["cert_common_names"])
    assert names == ["center", "r0", "r0-router", "r1", "r1-router", "router", "viewer"]
    assert len({r["id"] for r in ACL["rules"]}) == len(ACL["rules"])
    assert not permits("intruder", "put", "ingress", f"{F}/robot/r0/register")


@pytest.mark.parametrize("key", ["register", "pose", "truth", "raw/scan", "raw/odom"])
def test_a_robot_puts_only_under_its_own_id(key):
    assert permits("r0", "put", "ingress", f"{F}/robot/r0/{key}")
    assert not permits("r1", "put", "ingress", f"{F}/robot/r0/{key}")
    assert permits("r1", "put", "ingress", f"{F}/robot/r1/{key}")


@pytest.mark.parametrize("key", ["map/tile/0/1/2", "map/meta", "center/stats",
                                 "robot/r0/ack", "robot/r1/ack", "robot/r0/correction"])
def test_a_robot_writes_no_center_output(key):
    # its own ack is under robot/r0/**, so the rule is about who may *put* it
    allowed = permits("r0", "put", "ingress", f"{F}/{key}")
    assert allowed is key.startswith("robot/r0/")
    assert permits("center", "put", "ingress", f"{F}/{key}")


def test_liveliness_tokens_only_for_oneself():
    assert permits("r0", "liveliness_token", "ingress", f"{F}/alive/robot/r0")
    assert not permits("r0", "liveliness_token", "ingress", f"{F}/alive/robot/r1")
    assert not permits("r0", "liveliness_token", "ingress", f"{F}/alive/center")
    assert permits("center", "liveliness_token", "ingress", f"{F}/alive/center")
    assert not permits("center", "liveliness_token", "ingress", f"{F}/alive/robot/r0")
    assert permits("r0", "liveliness_token", "egress", f"{F}/alive/center")  # sees the center
    assert permits("center", "liveliness_token", "egress", f"{F}/alive/robot/r1")


def test_a_robot_reads_the_map_and_its_own_replies():
    for msg in ("declare_subscriber", "query"):
        assert permits("r0", msg, "ingress", f"{F}/map/**")
    assert permits("r0", "put", "egress", f"{F}/map/tile/3/-1/7")
    assert permits("r0", "declare_subscriber", "ingress", f"{F}/robot/r0/ack")
    assert permits("r0", "query", "ingress", f"{F}/robot/r0/last")
    assert not permits("r0", "query", "ingress", f"{F}/robot/r1/last")
    assert not permits("r0", "put", "egress", f"{F}/robot/r1/ack")  # never another's ack
    assert not permits("r0", "put", "egress", f"{F}/robot/r1/register")
    assert not permits("r0", "declare_queryable", "ingress", f"{F}/map/**")


def test_publishers_may_learn_of_subscribers():
    # measured: without egress declare_subscriber a declared publisher sends nothing
    assert permits("r0", "declare_subscriber", "egress", f"{F}/robot/*/register")
    assert permits("center", "declare_subscriber", "egress", f"{F}/map/tile/**")


def test_the_center_reads_registrations_and_answers_queries():
    assert permits("center", "declare_subscriber", "ingress", f"{F}/robot/*/register")
    assert permits("center", "put", "egress", f"{F}/robot/r1/register")
    assert not permits("center", "put", "egress", f"{F}/robot/r1/raw/scan")
    assert not permits("center", "put", "ingress", f"{F}/robot/r0/register")
    for key in (f"{F}/map/**", f"{F}/robot/*/last", f"{F}/center/stats"):
        assert permits("center", "declare_queryable", "ingress", key)
        assert permits("center", "reply", "ingress", key)
    # its stats as JSON to any reader that asks (a viewer), as in a plain fleet
    assert permits("center", "query", "egress", f"{F}/center/stats")
    assert permits("viewer", "query", "ingress", f"{F}/center/stats")
    assert permits("viewer", "reply", "egress", f"{F}/center/stats")


def test_a_viewer_only_reads():
    assert permits("viewer", "declare_subscriber", "ingress", f"{F}/**")
    assert permits("viewer", "put", "egress", f"{F}/robot/r0/pose")
    for msg in ("put", "delete", "reply", "liveliness_token", "declare_queryable"):
        assert not permits("viewer", msg, "ingress", f"{F}/map/tile/0/0/0"), msg


def test_only_routers_reach_at_chunks():
    for key in ("@/abc/router/**", f"{F}/robot/r0/register/@adv/pub/x"):
        assert permits("router", "query", "ingress", key)
        assert not permits("r0", "put", "ingress", key)
        assert not permits("center", "query", "egress", key)


def test_a_robot_hears_only_its_own_correction_and_the_center_sends_every_one():
    from mrmap.protocol import keys

    own, other = keys.correction_key("default", "r0"), keys.correction_key("default", "r1")
    assert permits("center", "put", "ingress", own) and permits("center", "put", "ingress", other)
    assert permits("r0", "declare_subscriber", "ingress", own)
    assert permits("r0", "put", "egress", own)  # the router delivers the center's put to r0
    assert not permits("r0", "declare_subscriber", "ingress", other)
    assert not permits("r0", "put", "egress", other)
    assert not permits("r1", "put", "ingress", own)  # nobody else forges r0's correction

@pytest.mark.parametrize("message,flow,key", [
    ("put", "ingress", "robot/r0/register"), ("put", "ingress", "robot/r1/register"),
    ("put", "ingress", "map/tile/0/1/2"), ("liveliness_token", "ingress", "alive/robot/r0"),
    ("liveliness_token", "ingress", "alive/center"), ("declare_subscriber", "ingress", "map/**"),
    ("declare_subscriber", "ingress", "robot/*/register"), ("put", "egress", "robot/r0/ack"),
    ("put", "egress", "robot/r1/ack"), ("query", "ingress", "robot/r1/last")])
def test_a_robot_hosts_router_has_exactly_its_robots_rights(message, flow, key):
    # its key is on the robot's host: taking the host over must give no more than the robot
    assert permits("r0-router", message, flow, f"{F}/{key}") is \
        permits("r0", message, flow, f"{F}/{key}")
    assert not permits("r0-router", "put", "ingress", f"{F}/robot/r1/register")
    assert permits("router", "put", "ingress", f"{F}/robot/r1/register")
