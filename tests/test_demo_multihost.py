"""`mrmap demo --multihost`: the netns deployment as a demo. Its refusals are one line each
(default suite); a real run in namespaces writes the demo's outputs (netns marker)."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from mrmap.deploy.cli import main
from mrmap.deploy.netns.multihost import LedgerProgress, missing_for_multihost

MRMAP = [sys.executable, "-m", "mrmap.deploy.cli"]


def _one_line(capsys) -> str:
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("mrmap demo: "), err
    assert "Traceback" not in err
    return lines[0]


@pytest.mark.parametrize("extra, says", [
    (["--serial"], "does not take --serial"),
    (["--fast"], "does not take --fast"),
    (["--no-odom"], "does not take --no-odom"),
    (["--secure", "fleet"], "does not take --secure DIR"),
    (["--view"], "does not take --view/--record"),
])
def test_options_the_multihost_demo_does_not_take_are_one_line(capsys, tmp_path, extra, says):
    code = main(["demo", "--multihost", *extra, "--out", str(tmp_path / "out")])
    assert code != 0 and says in _one_line(capsys)
    assert not (tmp_path / "out").exists()


def test_insecure_without_multihost_is_refused(capsys, tmp_path):
    assert main(["demo", "--insecure", "--out", str(tmp_path)]) != 0
    assert "--insecure goes with --multihost" in _one_line(capsys)


def test_without_ip_on_path_it_says_what_is_missing(capsys, tmp_path, monkeypatch):
    monkeypatch.setenv("PATH", str(tmp_path))  # an empty folder: no `ip`
    code = main(["demo", "--multihost", "--out", str(tmp_path / "out")])
    line = _one_line(capsys)
    assert code != 0 and "--multihost needs" in line and "`ip`" in line and "sudo" in line


def test_what_is_missing_names_root_and_ip_netns():
    assert missing_for_multihost(euid=1000, which=lambda _t: "/usr/sbin/ip") == [
        "root (network namespaces need CAP_SYS_ADMIN)"]
    assert missing_for_multihost(euid=1000, which=lambda _t: None) == [
        "root (network namespaces need CAP_SYS_ADMIN)", "`ip` on PATH (iproute2)"]
    assert missing_for_multihost(euid=0, which=lambda _t: "/bin/false") == [
        "`ip netns` (iproute2 with network namespaces)"]


def test_progress_counts_applied_and_in_flight_from_the_ledgers(tmp_path):
    center, agent = tmp_path / "center", tmp_path / "robot0"
    center.mkdir()
    agent.mkdir()
    rec = '{{"robot": "{r}", "boot": "b", "seq": {s}, "t": 1.0}}\n'
    (agent / "registrations_created_r0.jsonl").write_text(
        "".join(rec.format(r="r0", s=s) for s in range(3)))
    applied = center / "registrations_applied.jsonl"
    applied.write_text(rec.format(r="r0", s=0) + '{"robot": "r0", "bo')  # a torn last line
    progress = LedgerProgress(tmp_path, 2, lambda _t: None)
    assert progress.line(1, 3.0).endswith("robots alive 1/2  registered 1 (r0:1)  in flight 2")
    with open(applied, "a") as f:
        f.write('ot": "b", "seq": 1, "t": 1.0}\n')
    assert "registered 2 (r0:2)  in flight 1" in progress.line(1, 4.0)


@pytest.mark.netns
@pytest.mark.skipif(bool(missing_for_multihost()), reason=f"needs {missing_for_multihost()}")
def test_multihost_demo_writes_the_demos_outputs(tmp_path):
    out = tmp_path / "mh"
    done = subprocess.run([*MRMAP, "demo", "--multihost", "--robots", "1", "--duration", "12",
                           "--out", str(out)], capture_output=True, text=True, timeout=900,
                          cwd=Path(__file__).resolve().parents[1])
    if done.returncode != 0:
        logs = out / "logs"
        tails = {name: (logs / name).read_text(errors="replace")[-2000:]
                 for name in ("robot0-agent.log", "center.log") if (logs / name).exists()}
        pytest.fail(done.stderr[-3000:] + "".join(f"\n--- {n} ---\n{t}" for n, t in tails.items()))
    assert "robots alive 1/1  registered" in done.stderr, done.stderr[-3000:]
    for name in ("map.pgm", "map.yaml", "map.png", "robot_r0.tum", "robot_r0.truth.tum",
                 "report.json", "certs/ca.pem"):
        assert (out / name).exists(), name
    report = json.loads((out / "report.json").read_text())
    assert report["mode"] == "multihost"
    once = report["exactly_once"]
    assert once["created"] > 0 and once["applied"] == once["created"]
    assert once["lost"] == once["duplicated"] == 0
    assert report["robots"]["r0"]["registered"] > 0
    assert report["avg_grid_distance_m"] < 0.1  # one robot, 12 s: ~0.03 m; broken is far above
    assert {"logs/center.log", "logs/fleet-router.log", "logs/robot0-router.log",
            "logs/robot0-agent.log", "logs/robot0-driver.log"} <= set(report["logs"])
    assert all(code == 0 for code in report["exits"].values()), report["exits"]
