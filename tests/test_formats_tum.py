"""TUM trajectories: round trip, quaternion convention, malformed lines."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mrmap.protocol.errors import FormatError
from mrmap.protocol.tum import quaternion_to_yaw, read_tum, write_tum, yaw_to_quaternion


@settings(max_examples=50, deadline=None)
@given(st.lists(st.tuples(st.floats(0, 2e9), st.floats(-1e4, 1e4), st.floats(-1e4, 1e4),
                          st.floats(-math.pi + 1e-9, math.pi)), max_size=30))
def test_round_trip(tmp_path_factory, rows):
    path = tmp_path_factory.mktemp("tum") / "t.txt"
    arr = np.array(rows, dtype=np.float64).reshape(-1, 4)
    write_tum(path, arr[:, 0], arr[:, 1:], header="robot r1\ntruth")
    stamps, poses = read_tum(path)
    np.testing.assert_array_equal(stamps, arr[:, 0])
    np.testing.assert_array_equal(poses[:, :2], arr[:, 1:3])
    err = np.angle(np.exp(1j * (poses[:, 2] - arr[:, 3])))
    assert np.all(np.abs(err) < 1e-12)


def test_line_format_and_quaternion(tmp_path):
    path = write_tum(tmp_path / "a.txt", [1.5], [[2.0, -3.0, math.pi / 2]])
    fields = path.read_text().split()
    assert len(fields) == 8 and fields[3] == "0.0"
    qx, qy, qz, qw = map(float, fields[4:])
    assert (qx, qy) == (0.0, 0.0)
    assert qz == pytest.approx(math.sqrt(0.5)) and qw == pytest.approx(math.sqrt(0.5))
    assert quaternion_to_yaw(yaw_to_quaternion(0.3)) == pytest.approx(0.3)


def test_reads_foreign_3d_files(tmp_path):
    # unnormalised quaternion, comma separators, comments; yaw of a pure z rotation
    q = yaw_to_quaternion(1.0) * 3.0
    (tmp_path / "b.txt").write_text("# ts x y z qx qy qz qw\n\n"
                                    f"5,1,2,7,{q[0]},{q[1]},{q[2]},{q[3]}\n")
    stamps, poses = read_tum(tmp_path / "b.txt")
    assert stamps.tolist() == [5.0]
    np.testing.assert_allclose(poses, [[1.0, 2.0, 1.0]])


def test_empty_file(tmp_path):
    (tmp_path / "e.txt").write_text("# nothing\n")
    stamps, poses = read_tum(tmp_path / "e.txt")
    assert stamps.shape == (0,) and poses.shape == (0, 3)


@pytest.mark.parametrize("line, match", [
    ("1 2 3 4 5 6 7", "8 fields"),
    ("1 2 3 4 5 6 7 8 9", "8 fields"),
    ("1 2 x 4 0 0 0 1", "non-numeric"),
    ("1 nan 3 0 0 0 0 1", "NaN"),
    ("1 2 3 0 0 0 inf 1", "NaN or inf"),
    ("1 2 3 0 0 0 0 0", "zero norm"),
])
def test_malformed_lines(tmp_path, line, match):
    (tmp_path / "m.txt").write_text("0 0 0 0 0 0 0 1\n" + line + "\n")
    with pytest.raises(FormatError, match=match) as info:
        read_tum(tmp_path / "m.txt")
    assert "m.txt:2" in str(info.value)


def test_write_refuses_bad_shapes(tmp_path):
    with pytest.raises(FormatError):
        write_tum(tmp_path / "x.txt", [1.0, 2.0], [[0.0, 0.0, 0.0]])
    with pytest.raises(FormatError):
        write_tum(tmp_path / "x.txt", [1.0], [[0.0, float("nan"), 0.0]])
    with pytest.raises(FormatError, match="cannot read"):
        read_tum(tmp_path / "missing.txt")


def test_tum_appender_writes_as_it_goes_and_continues_only_forward_in_time(tmp_path):
    from mrmap.protocol.tum import TumAppender

    path = tmp_path / "robot_r0.tum"
    first = TumAppender(path, flush_period_s=0.0)  # every pose handed to the OS at once
    first.add(1.0, (0.5, -0.25, 0.3))
    first.add(2.0, (0.75, -0.25, -3.0))
    stamps, poses = read_tum(path)  # before close: what a kill -9 would leave
    assert stamps.tolist() == [1.0, 2.0]
    assert np.allclose(poses, [(0.5, -0.25, 0.3), (0.75, -0.25, -3.0)])
    first.close()
    later = TumAppender(path, append=True)
    later.add(3.0, (1.0, 0.0, 0.0))
    later.close()
    assert later.appended and read_tum(path)[0].tolist() == [1.0, 2.0, 3.0]
    over = TumAppender(path, append=True)  # time started over (a restarted simulation)
    over.add(0.5, (0.0, 0.0, 0.0))
    over.close()
    assert not over.appended and read_tum(path)[0].tolist() == [0.5]
    fresh = TumAppender(path)
    fresh.add(9.0, (0.0, 0.0, 0.0))
    fresh.close()
    assert read_tum(path)[0].tolist() == [9.0]
