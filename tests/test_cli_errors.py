"""A user error is one line `mrmap <command>: <what is wrong, what to do>` and a non-zero
exit, never a traceback; `-v` adds the traceback. Each case is a bad input people type."""

import logging
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from mrmap.deploy.cli import main
from mrmap.deploy.distributed import free_port

DATA = Path(__file__).parent / "data"
MRMAP = [sys.executable, "-m", "mrmap.deploy.cli"]


def _one_line(capsys, command: str) -> str:
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith(f"mrmap {command}: "), err
    assert "Traceback" not in err
    return lines[0]


def _bad_files(tmp_path):
    (tmp_path / "bad.pgm").write_bytes(b"P5 junk")
    (tmp_path / "bad.yaml").write_text("image: bad.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n"
                                       "negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n")
    (tmp_path / "bad.tum").write_text("garbage tum\n")
    return tmp_path


@pytest.mark.parametrize("argv, says", [
    (["--map", "{d}/missing.yaml", "--truth", "{d}/missing.yaml"], "missing.yaml"),
    (["--map", "{d}/bad.yaml", "--truth", "{d}/bad.yaml"], "bad.pgm"),
    (["--traj", "{d}/bad.tum", "--truth-traj", "{d}/bad.tum"], "bad.tum"),
    (["--map", "{d}/bad.yaml"], "--map and --truth go together"),
])
def test_eval_bad_files_one_line(tmp_path, capsys, argv, says):
    d = _bad_files(tmp_path)
    rc = main(["eval"] + [a.format(d=d) for a in argv])
    assert rc != 0
    assert says in _one_line(capsys, "eval")


def test_verbose_adds_the_traceback(tmp_path, capsys):
    rc = main(["-v", "eval", "--map", str(tmp_path / "x.yaml"), "--truth", str(tmp_path)])
    assert rc != 0
    err = capsys.readouterr().err
    assert "Traceback" in err and err.strip().splitlines()[-1].startswith("mrmap eval: ")


@pytest.mark.parametrize("argv", [
    ["center", "--connect", "udp//"],
    ["router", "--listen", "tcp/127.0.0.1:abc"],
    ["agent", "--robot", "r0", "--connect", "tcp/127.0.0.1"],
    ["sim-robot", "--robot", "r0", "--connect", "tcp/127.0.0.1:70000"],
    ["demo", "--robots", "0"],
])
def test_bad_arguments_refused_at_parse_time(capsys, argv):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code != 0
    _one_line(capsys, argv[0])


@pytest.mark.integration  # a real Zenoh session
def test_center_on_a_port_in_use(tmp_path, capsys):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        rc = main(["center", "--listen", f"tcp/127.0.0.1:{port}", "--out", str(tmp_path)])
    assert rc != 0
    line = _one_line(capsys, "center")
    assert "already in use" in line and "--listen" in line and ".rs:" not in line


def test_gazebo_sdf_world_explained(tmp_path, capsys):
    sdf = tmp_path / "office.world"
    sdf.write_text('<?xml version="1.0"?>\n<sdf version="1.6"><world name="w"/></sdf>\n')
    rc = main(["sim", "--world", str(sdf), "--duration", "1", "--out", str(tmp_path / "o")])
    assert rc != 0
    line = _one_line(capsys, "sim")
    assert "SDF" in line and "map_server" in line


def test_replay_checks_relations_before_the_replay(tmp_path, capsys):
    junk = tmp_path / "junk.txt"
    junk.write_text("this is not a relations file\n")
    log = Path("/work/shared/datasets/intel/intel.recon.clf.gz")
    if not log.is_file():
        pytest.skip("no intel log here")
    rc = main(["replay", str(log), "--relations", str(junk),
               "--out", str(tmp_path / "o")])
    assert rc != 0
    assert "junk.txt" in _one_line(capsys, "replay")
    assert not (tmp_path / "o" / "report.json").exists()


@pytest.mark.integration  # a real router process and Zenoh client
def test_client_without_router_waits_then_connects(tmp_path, caplog):
    """A client whose router is absent says so once and retries, then runs when it comes."""
    from mrmap.deploy.commands.sim_robot import run_sim_robot
    from mrmap.protocol.endpoints import zenoh_config_json

    port = free_port()
    conf = zenoh_config_json("client", connect=[f"tcp/127.0.0.1:{port}"])
    stop = threading.Event()
    result = {}
    caplog.set_level(logging.WARNING, logger="mrmap.session")
    worker = threading.Thread(target=lambda: result.setdefault("n", run_sim_robot(
        conf, "r0", "default", "box", 1, 0, 0.5, True, stop)), daemon=True)
    worker.start()
    router = None
    try:
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and "no router answers" not in caplog.text:
            time.sleep(0.1)
        assert f"tcp/127.0.0.1:{port}" in caplog.text
        router = subprocess.Popen(MRMAP + ["router", "--listen", f"tcp/127.0.0.1:{port}",
                                           "--relink-after", "0"],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                  env={**os.environ, "PYTHONPATH": str(Path.cwd())})
        worker.join(60)
        assert result.get("n", 0) > 0
        assert caplog.text.count("no router answers") == 1
    finally:
        stop.set()
        worker.join(10)
        if router is not None:
            router.terminate()
            router.wait(20)
