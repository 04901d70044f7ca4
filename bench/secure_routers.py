"""The router variants `bench.latency --secure --modes ...` puts between the same center and
agents, to say which part of `--secure` costs what (every one `mrmap router`, its Zenoh
config all that differs):

* ``tcp``: `mrmap router` over plain tcp, every process its client (the baseline);
* ``tcp_acl``: plain tcp with the fleet's access control on; tcp links carry no certificate,
  so every rule of every identity but the fleet router's goes to one subject, the loopback
  interface: the same interceptor and rule tree on every message, without TLS (its cost,
  not its meaning: any client gets the union of the rights);
* ``tls``: TLS and mutual TLS with the fleet's certificates, no access control;
* ``secure``: `mrmap router --secure` (TLS, mutual TLS and the generated rules);
* ``tcp_twin``: plain tcp again, a second fleet like the baseline (an A/A pair: how far two
  equal fleets' figures differ in the same run, the resolution of the others' ratios).
"""

from __future__ import annotations

import json
from pathlib import Path

TCP_ACL, TLS_ONLY, TCP_TWIN = "tcp_acl", "tls", "tcp_twin"
VARIANTS = ("tcp", TCP_ACL, TLS_ONLY, "secure", TCP_TWIN)
TLS_CLIENTS = frozenset({"tls", "secure"})  # the center and agents run with --secure
LOOPBACK_SUBJECT = "loopback"


def clients_secure(variant: str) -> bool:
    """Whether the center and the agents of `variant` are TLS clients with certificates."""
    return variant in TLS_CLIENTS


def tcp_access_control(certs: Path) -> dict:
    """The fleet's access control with one subject (the loopback interface) holding every
    identity's rules: what a tcp router evaluates per message with the rules on."""
    from mrmap.deploy.access_control import access_control
    from mrmap.deploy.certs import ROUTER, load_fleet

    acl = access_control(load_fleet(certs))
    # every identity's rules but the fleet router's (everything on `**`: with it in the one
    # subject nothing would be denied)
    rule_ids = [rule_id for policy in acl["policies"] if policy["id"] != ROUTER
                for rule_id in policy["rules"]]
    acl = {**acl, "rules": [rule for rule in acl["rules"] if rule["id"] in set(rule_ids)]}
    return {**acl, "subjects": [{"id": LOOPBACK_SUBJECT, "interfaces": ["lo"]}],
            "policies": [{"id": LOOPBACK_SUBJECT, "rules": rule_ids,
                          "subjects": [LOOPBACK_SUBJECT]}]}


def router_argv(variant: str, certs: Path, port: int, work: Path) -> list[str] | None:
    """The router command line of `variant` on 127.0.0.1:port (its config written into
    `work`), or None for the `mrmap router` ones (deploy/secure_demo.py starts those)."""
    from mrmap.deploy.distributed import cli_argv
    from mrmap.protocol.endpoints import zenoh_config_json
    from mrmap.protocol.tls import secure_config_json

    if variant not in VARIANTS:
        raise ValueError(f"router variant {variant!r}: not one of {', '.join(VARIANTS)}")
    if variant in ("tcp", TCP_TWIN, "secure"):  # tcp_twin: the very command line of tcp
        return None
    conf = zenoh_config_json("router", listen=[f"tcp/127.0.0.1:{port}"])
    if variant == TLS_ONLY:
        conf = secure_config_json(conf, certs, "router", router=True)
    elif variant == TCP_ACL:
        conf_dict = json.loads(conf)
        conf_dict["access_control"] = tcp_access_control(certs)
        conf = json.dumps(conf_dict, indent=2)
    work.mkdir(parents=True, exist_ok=True)
    path = work / f"router_{variant}.json5"
    path.write_text(conf)
    # the same program as the other two (`mrmap router`: its admin space, its watchdog),
    # only its Zenoh config differs
    return cli_argv("router", "--zenoh-config", str(path))
