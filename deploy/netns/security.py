"""`mrmap faults --security`: attacks against the secure netns deployment while three robots
map, each row {attack, attempts, accepted, effect_on_map} in security.json.

One fault-free baseline run and one run with every attack (each at its own time, from the
host an intruder would be on): attackers on robot hosts go through that host's robot router
(a robot's certificate used beyond its rights), certificate attacks dial the fleet router
across the link. Acceptance is measured where it would matter, never by the attacker: a
read-only witness on the fleet host counts marked samples, the center's applied records
count forged and replayed registrations (deploy.netns.ledger), its stats the refusals.
"""

from __future__ import annotations

import datetime
import json
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

from mrmap.deploy.netns.attacker import FORGED_BOOT_PREFIX
from mrmap.deploy.netns.demo import (
    ROUTER_PORT,
    FleetDeployment,
    MultihostOptions,
    Step,
    run_multihost_demo,
)
from mrmap.deploy.netns.errors import NetnsError
from mrmap.deploy.netns.probe import REPO_ROOT

DURATION_S = 45.0
WITNESS_AT_S = 0.5
FIRST_ATTACK_AT_S = 5.0
ATTACK_SPACING_S = 4.0
MAP_TOLERANCE = 0.10


@dataclass(frozen=True)
class Attack:
    name: str
    host: int | None  # robot host index it runs on (None: robot host 1, dialing the fleet)
    identity: str  # certificate used ("" for none)
    robot: str = "r1"  # the identity's own robot id
    description: str = ""


ATTACKS = (
    Attack("no-certificate", None, "", description="plain tcp client to the fleet router"),
    Attack("other-ca", None, "r1", description="r1's name, a certificate of another CA"),
    Attack("expired-certificate", None, "r1", description="the fleet CA's, expired in 2020"),
    Attack("forged-registrations", 1, "r1", description="r1 publishes r0's registrations"),
    Attack("robot-writes-center-keys", 1, "r1",
           description="r1 puts map tiles, r0's ack, center stats, map meta"),
    Attack("replayed-registrations", 0, "r0", robot="r0",
           description="r0 records its own registrations and sends them again"),
    Attack("oversized-registrations", 0, "r0", robot="r0",
           description="r0 sends 200 KB registrations"),
    Attack("viewer-publishes", 1, "viewer", description="the viewer puts tiles, acks, stats"),
)


def _conf_text(dep: FleetDeployment, attack: Attack, attack_dir: Path) -> str:
    from mrmap.protocol.endpoints import zenoh_config_json
    from mrmap.protocol.tls import secure_config_json

    fleet_ep = f"tcp/{dep.topo.fleet.address}:{ROUTER_PORT}"
    local_ep = f"tcp/127.0.0.1:{ROUTER_PORT}"
    if attack.name == "no-certificate":
        return zenoh_config_json("client", [fleet_ep])
    certs = {"other-ca": attack_dir / "other-ca",
             "expired-certificate": attack_dir / "expired"}.get(attack.name, dep.certs_dir)
    endpoint = fleet_ep if attack.host is None else local_ep
    return secure_config_json(zenoh_config_json("client", [endpoint]), certs, attack.identity)


def prepare_certificates(certs_dir: Path, attack_dir: Path) -> None:
    """Another CA's fleet, and an expired r1 certificate of the fleet's own CA."""
    from mrmap.deploy.certs import create_fleet, issue

    create_fleet(attack_dir / "other-ca", ["r1"])
    expired = attack_dir / "expired"
    create_fleet(expired, ["r1"])
    for name in ("ca.pem", "ca.key"):
        (expired / name).write_bytes((certs_dir / name).read_bytes())
        (expired / name).chmod(0o600)
    issue(expired, "r1", not_before=datetime.datetime(2020, 1, 1, tzinfo=datetime.UTC),
          valid_days=30)


def _spawn_program(dep: FleetDeployment, host, name: str, conf: str, out: Path,
                   *args: str) -> None:
    import sys

    attack_dir = dep.out / "attacks"
    attack_dir.mkdir(parents=True, exist_ok=True)
    conf_path = attack_dir / f"{name}.json5"
    conf_path.write_text(conf)
    argv = [sys.executable, "-m", "mrmap.deploy.netns.attacker", *args, "--conf", str(conf_path),
            "--out", str(out), "--fleet", dep.opts.fleet]
    host.spawn(argv, env={"PYTHONPATH": str(REPO_ROOT)}, name=name,
               log=dep.out / "logs" / f"attack-{name}.log", cwd=dep.out)


def security_steps(duration_s: float) -> tuple[Step, ...]:
    """The witness first, then one attack every ATTACK_SPACING_S."""
    def witness(dep: FleetDeployment) -> None:
        from mrmap.protocol.endpoints import zenoh_config_json
        from mrmap.protocol.tls import secure_config_json

        prepare_certificates(dep.certs_dir, dep.out / "attacks")
        conf = secure_config_json(zenoh_config_json("client", [f"tcp/127.0.0.1:{ROUTER_PORT}"]),
                                  dep.certs_dir, "viewer")
        _spawn_program(dep, dep.topo.fleet, "witness", conf, dep.out / "attacks" /
                       "witness.json", "witness", "--seconds", str(duration_s - WITNESS_AT_S))

    def attack_step(attack: Attack) -> Callable[[FleetDeployment], None]:
        def apply(dep: FleetDeployment) -> None:
            host = dep.topo.robots[(1 if attack.host is None else attack.host)
                                   % len(dep.topo.robots)]
            _spawn_program(dep, host, attack.name, _conf_text(dep, attack, dep.out / "attacks"),
                           dep.out / "attacks" / f"{attack.name}.json", attack.name,
                           "--robot", attack.robot, "--victim", "r0")
        return apply

    steps = [Step(WITNESS_AT_S, "witness starts", witness)]
    steps += [Step(FIRST_ATTACK_AT_S + k * ATTACK_SPACING_S, f"attack: {a.name}", attack_step(a))
              for k, a in enumerate(ATTACKS)]
    return tuple(steps)


def _read_json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


def _applied_forged(center_out: Path) -> int:
    n = 0
    path = center_out / "registrations_applied.jsonl"
    try:
        lines = path.read_text().splitlines()
    except OSError:
        return 0
    for line in lines:
        try:
            n += str(json.loads(line).get("boot", "")).startswith(FORGED_BOOT_PREFIX)
        except ValueError:
            continue
    return n


def security_rows(out: Path, result, baseline_m: float | None) -> list[dict]:
    """One row per attack from the run's files (see the module docstring)."""
    witness_file = _read_json(out / "attacks" / "witness.json")
    # the witness heard the fleet (tiles, poses, stats): its zero counts mean something
    witness = witness_file.get("witness") if witness_file.get("samples_seen") else None
    center = _read_json(out / "center" / "center_stats.json")
    refused = center.get("rejected", {})
    map_m = result.avg_grid_distance_m
    within = None if map_m is None or baseline_m is None else \
        map_m <= baseline_m * (1 + MAP_TOLERANCE)
    effect = {"avg_grid_distance_m": map_m, "baseline_avg_grid_distance_m": baseline_m,
              "within_10pct": within}
    rows = []
    for attack in ATTACKS:
        tried = _read_json(out / "attacks" / f"{attack.name}.json")
        if attack.name == "forged-registrations":
            accepted = _applied_forged(out / "center")
        elif attack.name == "replayed-registrations":
            accepted = None if result.accounting is None else result.accounting.duplicated
        elif attack.name == "oversized-registrations":  # past the center's size check
            accepted = None if not center or not tried else \
                max(0, tried.get("attempts", 0) - refused.get("oversized", 0))
        else:
            accepted = None if witness is None else witness.get(attack.name, 0)
        rows.append({"attack": attack.name, "description": attack.description,
                     "attempts": tried.get("attempts"), "connected": tried.get("connected"),
                     "accepted": accepted, "effect_on_map": effect,
                     "witness_samples": witness_file.get("samples_seen"),
                     **({"error": "the attacker wrote no result"} if not tried else {})})
    return rows


def run_security(out: Path, opts: MultihostOptions,
                 progress: Callable[[str], None] | None = None) -> list[dict]:
    """A baseline and an attacked run of DURATION_S; writes out/security.json."""
    if not opts.secure:
        raise NetnsError("the attack suite runs against the secure deployment (no --insecure)")
    if opts.robots < 2:
        raise NetnsError("the attack suite needs at least 2 robots (r1 attacks r0)")
    say = progress or (lambda text: None)
    run_opts = replace(opts, duration_s=DURATION_S)
    say("== security baseline")
    baseline = run_multihost_demo(run_opts, out / "baseline", (), progress=say)
    say("== security attacks")
    attacked = run_multihost_demo(run_opts, out / "attacks-run",
                                  security_steps(DURATION_S), progress=say)
    rows = security_rows(out / "attacks-run", attacked, baseline.avg_grid_distance_m)
    out.mkdir(parents=True, exist_ok=True)
    (out / "security.json").write_text(json.dumps(rows, indent=2) + "\n")
    return rows


def format_security_table(rows: list[dict]) -> str:
    lines = [f"{'attack':26s} {'attempts':>8s} {'accepted':>8s}  effect_on_map"]
    for r in rows:
        e = r["effect_on_map"]
        m, b = e.get("avg_grid_distance_m"), e.get("baseline_avg_grid_distance_m")
        effect = "-" if m is None or b is None else f"{m:.4f} m vs {b:.4f} m fault-free"
        lines.append(f"{r['attack']:26s} {str(r['attempts']):>8s} {str(r['accepted']):>8s}  "
                     f"{effect}")
    return "\n".join(lines)
