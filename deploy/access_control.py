"""A router's Zenoh `access_control` section generated from the fleet (deny by default;
subjects are certificate common names, so every rule below binds one identity).

Flows are the router's: *ingress* is what a client sends to the router, *egress* what the
router sends to it. With ``F = mrmap/<fleet>``:

* robot ``<id>`` (its agent and its driver share the identity): put/delete under
  ``F/robot/<id>/**``; liveliness token ``F/alive/robot/<id>``; subscribe to ``F/map/**`` and
  its own ``F/robot/<id>/**`` (ack, correction, its driver's raw stream); query ``F/map/**``
  and ``F/robot/<id>/last``; watch ``F/alive/center``. It receives only those.
* ``center``: put under ``F/map/**``, ``F/view/**``, ``F/robot/*/ack``,
  ``F/robot/*/correction``, ``F/center/stats``; token ``F/alive/center``; subscribe to
  ``F/robot/*/register``; answer queries on ``F/map/**``, ``F/robot/*/last`` and
  ``F/center/stats``; watch ``F/alive/robot/*``.
* ``viewer``: subscribe, query and watch tokens on ``F/**``; sends nothing.
* ``<id>-router`` (robot ``<id>``'s host router, linked to the fleet router): robot
  ``<id>``'s rules, as it relays only that robot's agent and driver (its key is on that
  host: a host taken over gets no more than its robot's rights).
* ``router`` (the fleet router, linked to a robot host's router): everything; it enforces
  these rules on its own clients.

Measured with Zenoh 1.10.2 (tests/test_secure_fleet.py): under deny-by-default a declared
publisher sends nothing unless the router may tell it about the subscribers on its keys, and
a subscription is matched as its declared expression (the center's ``robot/*/register`` is
not inside ``robot/r0/**``), so robots and the center get *egress* ``declare_subscriber`` on
``F/**`` (they learn which keys are subscribed, nothing more: what they may put is decided
on ingress), and a querier egress ``declare_queryable`` on what it asks. ``**`` never
matches a chunk starting with ``@`` (``@adv`` of advanced pub/sub, ``@/`` of the admin
space): only routers get those.
The egress half stays (docs/decisions/0006, tests/test_access_control_flows.py): under
deny-by-default Zenoh creates the egress interceptor whatever the rules' flows, so
ingress-only rules deliver nothing; under allow-by-default a deny rule matches only keys it
includes, so a robot's wildcard put (``F/**``) would pass every deny that spares its own keys.
The rules are read when the router starts: a robot added later needs a router restart.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

from mrmap.protocol.keys import fleet_prefix

from .certs import CENTER, ROUTER, VIEWER, Fleet, load_fleet, robot_router_identity

PUT = ("put", "delete")
ALL_MESSAGES = ("put", "delete", "declare_subscriber", "query", "declare_queryable", "reply",
                "liveliness_token", "declare_liveliness_subscriber", "liveliness_query")
INGRESS = ("ingress",)
EGRESS = ("egress",)
BOTH = ("ingress", "egress")


def with_access_control(conf_json: str, certs_dir: str | Path) -> str:
    """A secure router's config text plus the access control of the fleet in `certs_dir`."""
    conf = json.loads(conf_json)  # the session config is JSON (protocol.endpoints, zenoh)
    conf["access_control"] = access_control(load_fleet(certs_dir))
    return json.dumps(conf, indent=2)


def access_control(fleet: Fleet) -> dict:
    """The `access_control` section for every router of `fleet`."""
    grants: dict[str, list[dict]] = {}
    for robot in fleet.robots:
        grants[robot] = robot_rules(fleet.fleet, robot)
        grants[robot_router_identity(robot)] = robot_rules(fleet.fleet, robot)
    grants[CENTER] = center_rules(fleet.fleet)
    grants[VIEWER] = viewer_rules(fleet.fleet)
    grants[ROUTER] = [_rule(ALL_MESSAGES, BOTH, ["**", "@/**", "**/@adv/**"])]
    rules, subjects, policies = [], [], []
    for identity, identity_rules in grants.items():
        ids = []
        for k, rule in enumerate(identity_rules):
            rule_id = f"{identity}-{k}"
            rules.append({"id": rule_id, "permission": "allow", **rule})
            ids.append(rule_id)
        subjects.append({"id": identity, "cert_common_names": [identity]})
        policies.append({"id": identity, "rules": ids, "subjects": [identity]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


def robot_rules(fleet: str, robot: str) -> list[dict]:
    f = fleet_prefix(fleet)
    own = f"{f}/robot/{robot}/**"
    return [
        _rule(PUT, INGRESS, [own]),
        _rule(("declare_subscriber",), INGRESS, [own, f"{f}/map/**"]),
        _rule(("declare_subscriber",), EGRESS, [f"{f}/**"]),
        _rule(PUT, EGRESS, [own, f"{f}/map/**"]),
        _rule(("query",), INGRESS, [f"{f}/map/**", f"{f}/robot/{robot}/last"]),
        _rule(("declare_queryable", "reply"), EGRESS,
              [f"{f}/map/**", f"{f}/robot/{robot}/last"]),
        _rule(("liveliness_token",), INGRESS, [f"{f}/alive/robot/{robot}"]),
        _rule(("declare_liveliness_subscriber", "liveliness_query"), INGRESS,
              [f"{f}/alive/center"]),
        _rule(("liveliness_token",), EGRESS, [f"{f}/alive/center"]),
    ]


def center_rules(fleet: str) -> list[dict]:
    f = fleet_prefix(fleet)
    # view/**: the finest tiles again for viewers (center/observer_tiles.py)
    writes = [f"{f}/map/**", f"{f}/view/**", f"{f}/robot/*/ack", f"{f}/robot/*/correction",
              f"{f}/center/stats"]
    # center/stats: its JSON answer to `z_get` (center/stats_query.py), as in a plain fleet
    answers = [f"{f}/map/**", f"{f}/robot/*/last", f"{f}/center/stats"]
    return [
        _rule(PUT, INGRESS, writes),
        _rule(("declare_subscriber",), EGRESS, [f"{f}/**"]),
        _rule(("declare_subscriber",), INGRESS, [f"{f}/robot/*/register"]),
        _rule(PUT, EGRESS, [f"{f}/robot/*/register"]),
        _rule(("declare_queryable", "reply"), INGRESS, answers),
        _rule(("query",), EGRESS, answers),
        _rule(("liveliness_token",), INGRESS, [f"{f}/alive/center"]),
        _rule(("declare_liveliness_subscriber", "liveliness_query"), INGRESS,
              [f"{f}/alive/robot/*"]),
        _rule(("liveliness_token",), EGRESS, [f"{f}/alive/robot/*"]),
    ]


def viewer_rules(fleet: str) -> list[dict]:
    everything = [f"{fleet_prefix(fleet)}/**"]
    return [
        _rule(("declare_subscriber", "query", "declare_liveliness_subscriber",
               "liveliness_query"), INGRESS, everything),
        _rule(("put", "delete", "reply", "liveliness_token", "declare_queryable"), EGRESS,
              everything),
    ]


def _rule(messages: Sequence[str], flows: Sequence[str], key_exprs: Sequence[str]) -> dict:
    return {"messages": list(messages), "flows": list(flows), "key_exprs": list(key_exprs)}
