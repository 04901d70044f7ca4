"""The attack suite's programs, run inside a host namespace by `mrmap faults --security`:

    python -m mrmap.deploy.netns.attacker ATTACK --conf FILE --out FILE [--robot r0] [--victim r0]
    python -m mrmap.deploy.netns.attacker witness --conf FILE --out FILE --seconds S

An attacker opens one Zenoh session from the given config (whatever identity it was given,
or none) and tries its attack; it writes `{"attack", "connected", "attempts"}` to --out.
What got through is never its own claim: the witness (a read-only viewer session on the
fleet host) counts the samples carrying the attack's marker, and the center's applied
records show which forged registrations were applied.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from collections import Counter
from pathlib import Path

MARKER = b"mrmap-attack:"
FORGED_BOOT_PREFIX = "attack-"
SEND_PERIOD_S = 0.02  # [s] between an attacker's puts (a rate the fleet copes with)
OVERSIZED_BYTES = 200_000  # above the secure deployments' 96 KB registration limit


def marker(attack: str) -> bytes:
    return MARKER + attack.encode()


def _registration(robot: str, boot: str, seq: int, beams: int = 181):
    import numpy as np

    from mrmap.protocol.messages import Registration, Scan

    scan = Scan(float(seq), -1.57, 3.14 / (beams - 1), 0.1, 30.0,
                np.full(beams, 0.3, dtype=np.float32))  # a ring of walls at 0.3 m
    return Registration(robot, boot, seq, float(seq), (20.0, 14.0, 0.0), (0.0, 0.0, 0.0), scan)


def _puts(session, keys_and_payloads, repeat: int) -> int:
    attempts = 0
    for _ in range(repeat):
        for key, payload in keys_and_payloads:
            session.put(key, payload)
            attempts += 1
        time.sleep(SEND_PERIOD_S)
    return attempts


def run_attack(attack: str, conf_json: str, fleet: str, robot: str, victim: str) -> dict:
    """Open a session and try `attack`; returns what was tried (not what got through)."""
    import zenoh

    from mrmap.protocol import keys
    from mrmap.protocol.codec import encode

    try:
        session = zenoh.open(zenoh.Config.from_json5(conf_json))
    except zenoh.ZError as e:
        return {"attack": attack, "connected": False, "attempts": 1, "error": str(e)[:200]}
    mark = marker(attack)
    with session:
        time.sleep(1.0)  # routes to the subscribers are declared
        center_keys = [(keys.tile_key(fleet, 0, 0, 0), mark), (keys.ack_key(fleet, victim), mark),
                       (keys.center_stats_key(fleet), mark), (keys.map_meta_key(fleet), mark)]
        if attack in ("no-certificate", "other-ca", "expired-certificate", "viewer-publishes"):
            writes = [*center_keys, (keys.register_key(fleet, victim), mark)]
            attempts = _puts(session, writes, 20)
        elif attack == "robot-writes-center-keys":
            attempts = _puts(session, center_keys, 50)
        elif attack == "forged-registrations":
            pub = session.declare_publisher(keys.register_key(fleet, victim))
            time.sleep(1.0)
            attempts = 0
            for seq in range(200):
                pub.put(encode(_registration(victim, f"{FORGED_BOOT_PREFIX}forged", seq)))
                attempts += 1
                time.sleep(SEND_PERIOD_S)
        elif attack == "oversized-registrations":
            attempts = _puts(session, [(keys.register_key(fleet, robot), oversized_payload())],
                             20)
        elif attack == "replayed-registrations":
            attempts = _replay(session, keys.register_key(fleet, robot), robot)
        else:
            raise ValueError(f"unknown attack {attack!r}")
        time.sleep(1.0)
    return {"attack": attack, "connected": True, "attempts": attempts}


def oversized_payload(size: int = OVERSIZED_BYTES) -> bytes:
    """The oversized attack's payload: marked, so no other attack mistakes it for a
    registration (the replay attack records the same key while it runs)."""
    mark = marker("oversized-registrations")
    return mark + b"\0" * (size - len(mark))


def replayable(payload: bytes, robot: str) -> bool:
    """Whether a sample on robot/<robot>/register is one of that robot's registrations
    (the replay attack sends only those again: in the first netns run it also recorded
    and re-sent the oversized attack's 20 payloads, and the center counted 40 oversized
    for 20 sent and 24 duplicates for 44 "replays")."""
    from mrmap.protocol.codec import decode
    from mrmap.protocol.errors import DecodeError
    from mrmap.protocol.messages import Registration

    if payload.startswith(MARKER):
        return False
    try:
        return decode(payload, expected_type=Registration).robot_id == robot
    except DecodeError:
        return False


def _replay(session, key: str, robot: str, capture_s: float = 5.0) -> int:
    """Record the robot's own registrations for capture_s, then send them all again."""
    captured: list[bytes] = []
    lock = threading.Lock()

    def on_sample(sample) -> None:
        payload = sample.payload.to_bytes()
        if not replayable(payload, robot):
            return
        with lock:
            captured.append(payload)
    sub = session.declare_subscriber(key, on_sample)
    time.sleep(capture_s)
    sub.undeclare()
    with lock:
        payloads = list(captured)
    pub = session.declare_publisher(key)
    time.sleep(1.0)
    for payload in payloads:
        pub.put(payload)
        time.sleep(SEND_PERIOD_S)
    return len(payloads)


def run_witness(conf_json: str, fleet: str, seconds: float) -> dict:
    """Count, per attack, the marked samples this read-only session receives."""
    import zenoh

    from mrmap.protocol import keys

    counts: Counter[str] = Counter()
    seen = [0]  # every sample: a witness that hears nothing proves nothing
    lock = threading.Lock()

    def on_sample(sample) -> None:
        payload = sample.payload.to_bytes()
        with lock:
            seen[0] += 1
            if payload.startswith(MARKER):
                counts[payload[len(MARKER):].decode(errors="replace")] += 1
    with zenoh.open(zenoh.Config.from_json5(conf_json)) as session:
        session.declare_subscriber(keys.fleet_wildcard_key(fleet), on_sample)
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            time.sleep(0.2)
    with lock:
        return {"witness": dict(counts), "samples_seen": seen[0]}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m mrmap.deploy.netns.attacker")
    p.add_argument("attack")
    p.add_argument("--conf", type=Path, required=True, help="zenoh json5 config of the session")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--fleet", default="default")
    p.add_argument("--robot", default="r0", help="the identity's own robot id")
    p.add_argument("--victim", default="r0", help="the robot whose keys are forged")
    p.add_argument("--seconds", type=float, default=60.0, help="witness: how long to watch")
    args = p.parse_args(argv)
    conf = args.conf.read_text()
    if args.attack == "witness":
        result = run_witness(conf, args.fleet, args.seconds)
    else:
        result = run_attack(args.attack, conf, args.fleet, args.robot, args.victim)
    args.out.write_text(json.dumps(result) + "\n")
    print(json.dumps(result), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
