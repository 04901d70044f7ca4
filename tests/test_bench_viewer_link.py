"""bench.viewer_link can show a shortfall: a subscriber whose Zenoh receive is stopped makes
a reliable, blocking put wait, one whose Python alone never takes its samples does not."""

import pytest

from bench.viewer_link import main, run_mode


def test_an_unknown_mode_is_refused_in_one_line(capsys):
    assert main(["--modes", "none,asleep"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("bench.viewer_link: --modes")


@pytest.mark.slow  # two subscriber processes and the block's wait (~5 s)
@pytest.mark.integration
def test_a_stopped_subscriber_blocks_the_registration_put_and_a_channel_does_not():
    drained = run_mode("channel", 2.0)
    stopped = run_mode("stopped", 3.0)
    assert drained["registration_put"]["max_ms"] < 200.0, drained
    assert stopped["registration_put"]["max_ms"] > 500.0, stopped
