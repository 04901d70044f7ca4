"""bench.warm_start's child environments: .pyc cached in the bench's own prefix, or as given."""

from bench.warm_start import PYC_PREFIX, bytecode_env


def test_cached_bytecode_writes_and_reads_its_own_prefix():
    env = bytecode_env("cached", {"PYTHONDONTWRITEBYTECODE": "1", "PYTHONPATH": "/x"})
    assert "PYTHONDONTWRITEBYTECODE" not in env
    assert env["PYTHONPYCACHEPREFIX"] == str(PYC_PREFIX)
    assert env["PYTHONPATH"] == "/x"  # the other checkout's import path stays


def test_env_bytecode_leaves_the_environment_alone():
    given = {"PYTHONDONTWRITEBYTECODE": "1"}
    assert bytecode_env("env", given) is given
    assert bytecode_env("env", None) is None

