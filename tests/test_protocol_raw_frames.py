"""RawFrames' optional per-frame poses and truth: a round trip, older senders' bytes
unchanged and still read, a column of the wrong length or a bad pose refused."""

import msgpack
import numpy as np
import pytest
from msgpack_patch import patched_bytes

from mrmap.protocol.codec import decode, encode
from mrmap.protocol.errors import DecodeError
from mrmap.protocol.messages import RawFrames, Scan

STAMPS = (10.0, 10.025, 10.05)
ODOM = ((0.0, 0.0, 0.0), (0.01, 0.0, 0.001), (0.02, 0.0, 0.002))
POSES = ((1.0, 2.0, 0.5), (1.01, 2.0, 0.501), (1.02, 2.0, 0.502))
TRUTH = ((1.005, 2.0, 0.5), (1.015, 2.0, 0.501), (1.025, 2.0, 0.502))


def _frames(**optional) -> RawFrames:
    scans = tuple(Scan(t, -1.0, 0.01, 0.1, 30.0, np.linspace(1.0, 4.0, 201, dtype=np.float32))
                  for t in STAMPS)
    return RawFrames("r0", STAMPS, ODOM, scans, **optional)


def test_poses_and_truth_come_back_frame_by_frame():
    back = decode(encode(_frames(poses=POSES, truth=TRUTH)), RawFrames)
    assert back.poses == POSES and back.truth == TRUTH and back.stamps == STAMPS
    only_poses = decode(encode(_frames(poses=POSES)), RawFrames)  # a log: no truth
    assert only_poses.poses == POSES and only_poses.truth == ()


def test_without_them_the_bytes_are_an_older_senders_and_an_older_batch_reads():
    plain = encode(_frames())
    assert not {"poses", "truth"} & set(msgpack.unpackb(plain))
    with_poses = encode(_frames(poses=POSES, truth=TRUTH))
    # the same message less the two fields: exactly what an older sender put
    assert patched_bytes(patched_bytes(with_poses, ["poses"], KeyError),
                         ["truth"], KeyError) == plain
    back = decode(plain, RawFrames)
    assert back.poses == () and back.truth == ()


@pytest.mark.parametrize("field", ["poses", "truth"])
def test_a_column_of_another_length_or_a_bad_pose_is_refused(field):
    good = encode(_frames(poses=POSES, truth=TRUTH))
    for bad in ([list(p) for p in POSES[:2]], "not a list",
                [[1.0, 2.0, 0.5], [1.0, float("nan"), 0.5], [1.0, 2.0, 0.5]],
                [[1.0, 2.0], [1.0, 2.0], [1.0, 2.0]]):
        with pytest.raises(DecodeError, match=field):
            decode(patched_bytes(good, [field], bad), RawFrames)
    assert decode(patched_bytes(good, [field], []), RawFrames).stamps == STAMPS  # none
