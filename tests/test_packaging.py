"""The distribution installs one import package, `mrmap`, whose subpackages are the
repository's folders."""

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration  # builds a wheel and runs processes

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = ("protocol", "mapping", "center", "robot_agent", "sim2d", "deploy")


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    argv = [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q",
            "-w", str(out), str(ROOT)]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=300)
    if done.returncode != 0:
        pytest.fail(f"pip wheel failed: {done.stderr[-2000:]}")
    (path,) = out.glob("mrmap-*.whl")
    return path


def test_the_wheel_claims_only_the_mrmap_name(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    top = {n.split("/")[0] for n in names if not n.split("/")[0].endswith((".dist-info", ".data"))}
    assert top == {"mrmap"}
    for folder in FOLDERS:
        assert f"mrmap/{folder}/__init__.py" in names
    assert "mrmap/sim2d/worlds/office_maze.world" in names
    assert not any(n.startswith(("mrmap/tests/", "mrmap/bench/")) for n in names)


def test_every_subpackage_of_the_folders_is_in_the_wheel(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    for folder in FOLDERS:
        for init in (ROOT / folder).rglob("__init__.py"):
            assert f"mrmap/{init.relative_to(ROOT).as_posix()}" in names


def test_the_installed_package_imports_from_another_directory(tmp_path):
    done = subprocess.run([sys.executable, "-c",
                           "import mrmap, mrmap.deploy.cli, mrmap.center.server; "
                           "print(mrmap.__version__)"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip()


BENCHMARKS = sorted(p.stem for p in (ROOT / "bench").glob("*.py")
                    if p.stem != "__init__" and "__main__" in p.read_text())


@pytest.mark.parametrize("name", BENCHMARKS)
def test_a_benchmark_runs_as_a_module_and_as_a_file(name, tmp_path):
    as_module = subprocess.run([sys.executable, "-m", f"bench.{name}", "--help"], cwd=ROOT,
                               capture_output=True, text=True, timeout=120)
    as_file = subprocess.run([sys.executable, str(ROOT / "bench" / f"{name}.py"), "--help"],
                             cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert as_module.returncode == 0, as_module.stderr[-1500:]
    assert as_file.returncode == 0, as_file.stderr[-1500:]
    assert as_file.stdout == as_module.stdout
