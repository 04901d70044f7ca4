"""The attack suite's programs (deploy/netns/attacker.py) without namespaces: what the replay
attack takes for a registration to send again, and the oversized attack's payload."""

from mrmap.center.admission import SECURE_MAX_REGISTRATION_BYTES
from mrmap.deploy.netns.attacker import _registration, oversized_payload, replayable
from mrmap.protocol.codec import encode


def test_the_replay_sends_again_only_its_robots_registrations():
    own = encode(_registration("r0", "b1", 3))
    assert replayable(own, "r0")
    assert not replayable(encode(_registration("r1", "b1", 3)), "r0")  # not r0's
    # the oversized attack runs on the same key while the replay records it: in the first
    # netns run its 20 payloads were recorded and sent again (40 oversized counted)
    assert not replayable(oversized_payload(), "r0")
    assert not replayable(b"\x00" * 1000, "r0")
    assert not replayable(b"", "r0")


def test_the_oversized_payload_is_beyond_the_secure_limit_and_marked():
    payload = oversized_payload()
    assert len(payload) > SECURE_MAX_REGISTRATION_BYTES
    assert payload.startswith(b"mrmap-attack:oversized-registrations")
