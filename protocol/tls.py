"""A secure Zenoh 1.x config from a fleet directory (`mrmap certs`) and one identity (text and
dicts only: no zenoh import).

What "secure" means here, each a rule with its reason:

* links are TLS only (``transport/link/protocols = ["tls"]``; ``tcp/`` endpoints become
  ``tls/``): nothing in clear, and every peer proves an identity;
* mutual TLS (``enable_mtls``): the router knows each client's certificate common name, the
  subject its access control rules match;
* the router's name is verified on connect (``verify_name_on_connect``): a stolen robot key
  cannot stand up a fake router;
* multicast and gossip scouting off: peers that met directly would bypass the routers' rules;
* every process but a router is a client: clients talk only through their router.

Keys used: ``transport/link/tls/{root_ca_certificate, listen_private_key,
listen_certificate, connect_private_key, connect_certificate, enable_mtls,
verify_name_on_connect}``, ``transport/link/protocols``, ``scouting/{multicast,gossip}/
enabled``, ``mode``, ``connect/endpoints``, ``listen/endpoints``.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

from .errors import EndpointConfigError, KeyExprError
from .keys import check_id

ROUTER_IDENTITY = "router"
CENTER_IDENTITY = "center"
VIEWER_IDENTITY = "viewer"


def identity_files(certs_dir: str | Path, identity: str) -> tuple[Path, Path, Path]:
    """(ca.pem, <identity>.pem, <identity>.key) of a fleet directory, each checked to exist."""
    try:
        check_id(identity, "identity")
    except KeyExprError as e:
        raise EndpointConfigError(str(e)) from None
    base = Path(certs_dir)
    files = (base / "ca.pem", base / f"{identity}.pem", base / f"{identity}.key")
    for f in files:
        if not f.is_file():
            raise EndpointConfigError(f"--secure {base}: {f.name} missing (create identities "
                                      f"with `mrmap certs --out {base} ...`)")
    return files


def secure_config(conf: dict, certs_dir: str | Path, identity: str,
                  router: bool = False) -> dict:
    """`conf` (a Zenoh config as a dict, changed in place and returned) made secure for
    `identity`: see the module docstring. A router also serves TLS with its certificate."""
    ca, cert, key = identity_files(certs_dir, identity)
    conf["mode"] = "router" if router else "client"
    for section in ("connect", "listen"):
        endpoints = conf.get(section, {}).get("endpoints", [])
        if isinstance(endpoints, dict):  # per-mode lists (a --zenoh-config file)
            conf[section]["endpoints"] = {m: tls_endpoints(eps, section)
                                          for m, eps in endpoints.items()}
        elif endpoints:
            conf[section]["endpoints"] = tls_endpoints(endpoints, section)
    if not router:
        conf.pop("listen", None)  # a client listens on nothing
    transport = config_section(conf, "transport")
    link = config_section(transport, "link")
    link["protocols"] = ["tls"]
    tls = config_section(link, "tls")
    tls.update({"root_ca_certificate": str(ca), "enable_mtls": True,
                "connect_private_key": str(key), "connect_certificate": str(cert),
                "verify_name_on_connect": True})
    if router:
        tls.update({"listen_private_key": str(key), "listen_certificate": str(cert)})
    scouting = config_section(conf, "scouting")
    config_section(scouting, "multicast")["enabled"] = False
    config_section(scouting, "gossip")["enabled"] = False
    return conf


def secure_config_json(conf_json: str, certs_dir: str | Path, identity: str,
                       router: bool = False) -> str:
    """`secure_config` on json text (what `protocol.endpoints.zenoh_config_json` returns);
    e.g. a viewer: ``secure_config_json(zenoh_config_json("client", [ep]), DIR, "viewer")``."""
    try:
        conf = json.loads(conf_json)
    except ValueError as e:
        raise EndpointConfigError(f"--secure: the session config is not JSON ({e})") from None
    return json.dumps(secure_config(conf, certs_dir, identity, router), indent=2)


def tls_endpoints(endpoints: Sequence[str], what: str = "endpoints") -> list[str]:
    """tcp/ endpoints as tls/ (same address); tls/ kept; anything else refused (a secure
    fleet has no clear-text or unauthenticated link)."""
    out = []
    for ep in endpoints:
        proto, _, address = ep.partition("/")
        if proto == "tcp":
            out.append(f"tls/{address}")
        elif proto == "tls":
            out.append(ep)
        else:
            raise EndpointConfigError(f"{what}: {ep!r} is not tls/ or tcp/; a secure fleet "
                                      "uses TLS links only")
    return out


def config_section(conf: dict, key: str) -> dict:
    """conf[key] as a dict, created (or replacing a non-dict) when absent."""
    sub = conf.get(key)
    if not isinstance(sub, dict):
        sub = {}
        conf[key] = sub
    return sub
