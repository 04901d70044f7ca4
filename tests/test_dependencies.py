"""What pyproject.toml declares: numba bounded above and llvmlite declared (the register
kernels use numba's private API and llvmlite directly), every bound met by what runs here."""

import tomllib
from importlib.metadata import version
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _requirements():
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    out = {}
    for dep in deps:
        name = dep.split(">")[0].split("<")[0].split("=")[0].split("[")[0].strip()
        out[name.lower()] = dep
    return out


@pytest.mark.parametrize("name", ["numba", "llvmlite"])
def test_bounded_above_and_met(name):
    from packaging.requirements import Requirement

    spec = _requirements().get(name)
    assert spec is not None, f"{name} not declared"
    req = Requirement(spec)
    assert any(s.operator == "<" for s in req.specifier), f"{name} has no upper bound"
    assert req.specifier.contains(version(name)), (spec, version(name))


def test_version_flag(capsys):
    from mrmap.deploy.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    out = capsys.readouterr().out.strip()
    assert out == f"mrmap {version('mrmap')}"
