"""The register subscriber's work, on Zenoh's thread: decode, validate, admit, enqueue.

Nothing here touches the map. Every refusal is counted under a reason and logged
(rate-limited); no input can raise out of `on_register`.
"""

from __future__ import annotations

import math
import queue
import time
from dataclasses import dataclass

from mrmap.protocol.codec import decode
from mrmap.protocol.errors import DecodeError, shown
from mrmap.protocol.messages import Registration

from .admission import RegistrationAdmission
from .ledger import RegistrationLedger, Verdict
from .plausibility import PlausibilityCheck
from .stats import CenterCounters, RateLimitedLog


@dataclass(frozen=True)
class QueuedRegistration:
    registration: Registration
    received_at: float  # wall clock [s]
    # (reason, text) when the plausibility check refused it: the writer counts it and moves
    # its stream past it in FIFO order (its seq is consumed, its ack stays in order)
    refusal: tuple[str, str] | None = None


class RegistrationIntake:
    def __init__(self, known_robots: frozenset[str], ledger: RegistrationLedger,
                 inbox: queue.Queue, counters: CenterCounters, capacity: int,
                 refusal_log: RateLimitedLog | None = None,
                 plausibility: PlausibilityCheck | None = None,
                 admission: RegistrationAdmission | None = None):
        self._admission = admission or RegistrationAdmission()
        self._known = known_robots
        self._plausibility = plausibility or PlausibilityCheck()
        self._ledger = ledger
        self._inbox = inbox
        self._counters = counters
        self._capacity = capacity
        self._log = refusal_log or RateLimitedLog()

    def on_register(self, key_robot_id: str | None, payload: bytes) -> None:
        """Handle one sample of robot/<key_robot_id>/register (None: the key did not parse)."""
        try:
            self._admit(key_robot_id, payload)
        except Exception as e:  # noqa: BLE001 - a callback must never raise into Zenoh
            self._refuse("internal", f"{type(e).__name__}: {shown(str(e))}")

    def _admit(self, key_robot_id: str | None, payload: bytes) -> None:
        if key_robot_id is None:
            return self._refuse("bad_key", "key is not robot/<id>/register")
        if self._admission.oversized(len(payload)):
            return self._refuse("oversized", f"robot/{key_robot_id[:40]}/register: "
                                f"{len(payload)} bytes")
        key_shown = key_robot_id[:40]  # keys are bounded by Zenoh, not by us
        try:
            reg = decode(payload, expected_type=Registration)
        except DecodeError as e:
            return self._refuse("decode", f"robot/{key_shown}/register: {e}")
        if reg.robot_id != key_robot_id:
            return self._refuse("robot_mismatch", f"robot/{key_shown}/register carries "
                                f"robot_id {reg.robot_id!r}")
        if reg.robot_id not in self._known:
            return self._refuse("unknown_robot", f"robot {reg.robot_id!r} is not in the roster")
        problem = _sanity(reg)
        if problem:
            return self._refuse("invalid", f"robot {reg.robot_id!r} seq {reg.seq}: {problem}")
        if reg.seq >= self._ledger.next_seq(reg.robot_id, reg.boot_id):  # not a resend
            refusal = self._admission.refusal(reg.robot_id, reg.boot_id, reg.seq, reg.sent_at)
            if refusal:
                return self._refuse(refusal, f"robot {reg.robot_id!r} boot {reg.boot_id} "
                                    f"seq {reg.seq}")
        if self._inbox.qsize() >= self._capacity:
            return self._refuse("queue_full", f"robot {reg.robot_id!r} seq {reg.seq}: "
                                f"{self._capacity} registrations already queued")
        verdict = self._ledger.admit(reg.robot_id, reg.boot_id, reg.seq, reg.floor_seq)
        if verdict is not Verdict.ACCEPT:
            return self._refuse(verdict.value, f"robot {reg.robot_id!r} boot {reg.boot_id} "
                                f"seq {reg.seq} (expected "
                                f"{self._ledger.next_seq(reg.robot_id, reg.boot_id)})")
        now = time.time()
        self._inbox.put(QueuedRegistration(reg, now, self._plausibility.check(reg, now)))

    def _refuse(self, reason: str, text: str) -> None:
        self._counters.count_rejected(reason)
        self._log.warn(reason, text)


def _sanity(reg: Registration) -> str | None:
    """Checks the codec cannot know about (it validates types, sizes and finiteness)."""
    if not reg.boot_id:
        return "empty boot_id"
    if not isinstance(reg.seq, int) or reg.seq < 0:
        return f"seq {reg.seq!r} is not a non-negative integer"
    if not all(math.isfinite(v) for v in (*reg.pose, *reg.odom, reg.stamp)):
        return "non-finite pose, odometry or stamp"
    if len(reg.scan.ranges) == 0:
        return "scan has no beams"
    return None
