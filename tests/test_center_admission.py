"""The center's defence in depth (center/admission.py through the intake): oversized, over
the robot's configured rate, or new registrations of a boot the robot has replaced are
refused and counted by reason; resends and other robots are unaffected."""

import queue

import numpy as np

from mrmap.center.admission import AdmissionLimits, RegistrationAdmission, admission_of
from mrmap.center.config import CenterConfig, RobotEntry, center_config_from_dict
from mrmap.center.intake import RegistrationIntake
from mrmap.center.ledger import RegistrationLedger
from mrmap.center.stats import CenterCounters
from mrmap.protocol.codec import encode
from mrmap.protocol.messages import Registration, Scan


class FakeClock:
    """Seconds chosen by the test (the bucket's refill is then exact)."""

    def __init__(self):
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def _reg(robot="r0", boot="b1", seq=0, beams=31):
    scan = Scan(0.0, -1.0, 2.0 / (beams - 1), 0.1, 30.0, np.full(beams, 2.0, dtype=np.float32))
    return Registration(robot, boot, seq, float(seq), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), scan)


def _intake(limits=None, clock=None, known=("r0", "r1")):
    counters = CenterCounters()
    inbox = queue.Queue()
    admission = RegistrationAdmission(limits or AdmissionLimits(), clock or FakeClock())
    intake = RegistrationIntake(frozenset(known), RegistrationLedger(), inbox, counters,
                                100_000, admission=admission)
    return intake, inbox, counters


def _rejected(counters) -> dict:
    return counters.snapshot()[1]


def test_oversized_payload_is_refused_before_decoding():
    intake, inbox, counters = _intake(AdmissionLimits(max_registration_bytes=2000))
    intake.on_register("r0", encode(_reg(beams=31)))
    intake.on_register("r0", encode(_reg(seq=1, beams=1000)))  # ~4 KB of ranges
    intake.on_register("r0", b"\x00" * 5000)  # not even a registration: never decoded
    assert inbox.qsize() == 1
    assert _rejected(counters) == {"oversized": 2}


def test_a_flood_is_cut_to_the_configured_rate_after_its_burst():
    clock = FakeClock()
    intake, inbox, counters = _intake(AdmissionLimits(rate_hz={"r0": 10.0}, burst_s=2.0),
                                      clock)
    seq = 0
    for _ in range(100):  # 100 at one instant: the burst (20) passes, then the rest waits
        intake.on_register("r0", encode(_reg(seq=seq)))
        seq = inbox.qsize()  # a refused seq is sent again, as the agent's resend does
    assert inbox.qsize() == 20
    clock.now = 1.0  # one second refills 10
    for _ in range(1000):  # 100x the rate
        intake.on_register("r0", encode(_reg(seq=inbox.qsize())))
    assert inbox.qsize() == 30
    assert _rejected(counters) == {"over_rate": 80 + 990}
    intake.on_register("r1", encode(_reg(robot="r1")))  # no configured rate: no limit
    assert inbox.qsize() == 31


def test_resends_are_not_charged_to_the_rate():
    intake, inbox, counters = _intake(AdmissionLimits(rate_hz={"r0": 1.0}, burst_s=1.0))
    intake.on_register("r0", encode(_reg(seq=0)))
    for _ in range(5):  # duplicates: refused by the ledger (and re-acked), not by the rate
        intake.on_register("r0", encode(_reg(seq=0)))
    assert _rejected(counters) == {"duplicate": 5}


def test_a_replaced_boot_may_finish_its_resends_but_not_write_new_ones():
    intake, inbox, counters = _intake()
    for seq in range(3):
        intake.on_register("r0", encode(_reg(boot="old", seq=seq)))
    intake.on_register("r0", encode(_reg(boot="old", seq=4)))  # offered (refused: a gap)
    intake.on_register("r0", encode(_reg(boot="new", seq=0)))  # the new boot arrives
    intake.on_register("r0", encode(_reg(boot="old", seq=3)))  # a resend of the old: fine
    intake.on_register("r0", encode(_reg(boot="old", seq=4)))  # offered before: fine
    intake.on_register("r0", encode(_reg(boot="old", seq=5)))  # new, from a replaced boot
    intake.on_register("r0", encode(_reg(boot="new", seq=1)))
    queued = [(q.registration.boot_id, q.registration.seq) for q in list(inbox.queue)]
    assert queued == [("old", 0), ("old", 1), ("old", 2), ("new", 0), ("old", 3),
                      ("old", 4), ("new", 1)]
    assert _rejected(counters) == {"seq_gap": 1, "stale_boot": 1}


def test_center_config_carries_the_limits(tmp_path):
    raw = {"max_registration_bytes": 4096,
           "robots": [{"id": "r0", "max_rate_hz": 40}, {"id": "r1"}]}
    cfg = center_config_from_dict(raw)
    assert cfg.robots[0].max_rate_hz == 40.0 and cfg.robots[1].max_rate_hz is None
    assert center_config_from_dict(_toml_dict(cfg.to_toml())) == cfg
    admission = admission_of(cfg)
    assert admission.oversized(4097) and not admission.oversized(4096)
    unlimited = admission_of(CenterConfig(robots=(RobotEntry("r0", (0, 0, 0)),)))
    assert not unlimited.oversized(10**9)  # unconfigured: the codec's bounds decide


def _toml_dict(text: str) -> dict:
    import tomllib

    return tomllib.loads(text)


def _reg_at(boot, seq, sent_at):
    reg = _reg(boot=boot, seq=seq)
    return Registration(reg.robot_id, reg.boot_id, reg.seq, reg.stamp, reg.pose, reg.odom,
                        reg.scan, sent_at=sent_at)


def test_a_new_boot_is_not_cut_off_by_its_own_older_boots_late_records():
    # the new boot's first registration arrives before the old boot's resends (delayed, or
    # the center restarted since): the old records were captured earlier, so they are the
    # old boot's backlog, not a replacement of the live boot
    intake, inbox, counters = _intake()
    intake.on_register("r0", encode(_reg_at("new", 0, 1000.0)))
    intake.on_register("r0", encode(_reg_at("old", 0, 990.0)))  # a resend of the old boot
    intake.on_register("r0", encode(_reg_at("old", 1, 991.0)))
    for seq in range(1, 4):
        intake.on_register("r0", encode(_reg_at("new", seq, 1000.0 + seq)))
    intake.on_register("r0", encode(_reg_at("old", 2, 1005.0)))  # captured after: refused
    queued = [(q.registration.boot_id, q.registration.seq) for q in list(inbox.queue)]
    assert queued == [("new", 0), ("old", 0), ("old", 1), ("new", 1), ("new", 2), ("new", 3)]
    assert _rejected(counters) == {"stale_boot": 1}


def test_a_boot_captured_later_still_replaces_the_current_one():
    intake, inbox, counters = _intake()
    intake.on_register("r0", encode(_reg_at("old", 0, 990.0)))
    intake.on_register("r0", encode(_reg_at("new", 0, 1000.0)))
    intake.on_register("r0", encode(_reg_at("old", 1, 1001.0)))  # new from a replaced boot
    intake.on_register("r0", encode(_reg_at("new", 1, 1001.0)))
    queued = [(q.registration.boot_id, q.registration.seq) for q in list(inbox.queue)]
    assert queued == [("old", 0), ("new", 0), ("new", 1)]
    assert _rejected(counters) == {"stale_boot": 1}
