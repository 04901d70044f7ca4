"""The one-way dependency rule: protocol <- mapping <- robot_agent/center; sim2d and the
transport never leak into the algorithms; nothing imports deploy."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
OURS = {"protocol", "mapping", "sim2d", "center", "robot_agent", "deploy", "bench"}

# package -> what of ours (besides itself) and which third-party transports it may import
ALLOWED = {
    "protocol": ({"protocol"}, set()),
    "mapping": ({"protocol", "mapping"}, set()),
    "sim2d": ({"protocol", "sim2d"}, {"pymunk"}),
    "center": ({"protocol", "mapping", "center"}, {"zenoh"}),
    "robot_agent": ({"protocol", "mapping", "robot_agent", "sim2d"}, {"zenoh"}),
}
TRANSPORTS = {"zenoh", "pymunk"}


def _imports(path: Path):
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield _package(a.name)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            yield _package(node.module)


def _package(module: str) -> str:
    """`mrmap.center.server` -> `center`; a bare `center...` stays `bare:center` (it is not
    what the distribution installs)."""
    parts = module.split(".")
    if parts[0] == "mrmap" and len(parts) > 1:
        return parts[1]
    return f"bare:{parts[0]}" if parts[0] in OURS - {"bench"} else parts[0]


def _files(pkg):
    return sorted((ROOT / pkg).rglob("*.py"))


@pytest.mark.parametrize("pkg", sorted(ALLOWED))
def test_package_imports_only_what_it_may(pkg):
    ours_ok, transports_ok = ALLOWED[pkg]
    bad = []
    for f in _files(pkg):
        for mod in _imports(f):
            if mod in OURS and mod not in ours_ok:
                bad.append(f"{f.relative_to(ROOT)} imports {mod}")
            if mod in TRANSPORTS and mod not in transports_ok:
                bad.append(f"{f.relative_to(ROOT)} imports {mod}")
    assert not bad, "\n".join(bad)


def test_rule_sees_a_violation(tmp_path):
    f = tmp_path / "x.py"
    f.write_text("import zenoh\nfrom mrmap.center.server import x\nfrom protocol import y\n")
    assert set(_imports(f)) == {"zenoh", "center", "bare:protocol"}


def test_nothing_imports_the_folders_by_their_bare_names():
    """Installed, the folders exist only as `mrmap.<folder>`: a bare `import protocol` would
    work from a checkout and fail for users."""
    files = [f for pkg in sorted(OURS) for f in _files(pkg)] + sorted((ROOT / "tests").glob("*.py"))
    bad = [f"{f.relative_to(ROOT)} imports {mod[5:]}" for f in files for mod in _imports(f)
           if mod.startswith("bare:")]
    assert not bad, "\n".join(bad)
