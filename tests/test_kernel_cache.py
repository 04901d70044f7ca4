"""numba's on-disk cache follows the files a kernel's module imports: after only an imported
file changes (a developer's `git pull`), a cached kernel that inlined code or constants of it
is compiled afresh, not loaded stale. Why: numba stamps a kernel with its own file only."""

import json
import os
import re
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from mrmap.protocol import kernel_cache
from mrmap.protocol.kernel_cache import dependency_files, dependency_salt

ROOT = Path(__file__).resolve().parents[1]
KERNEL_PACKAGES = ("protocol", "mapping", "sim2d", "center", "robot_agent", "deploy")

# plicp's kernel inlines protocol.se2.wrap_angle_s (another file); its result's heading is it
_PLICP = textwrap.dedent("""
    import json
    import numpy as np
    from mrmap.mapping.plicp import plicp
    a = np.linspace(-2.0, 2.0, 60)  # a room's corner, in beam order [m]
    ref = np.concatenate([np.stack([np.full(60, 3.0), a], 1),
                          np.stack([a[::-1], np.full(60, 2.5)], 1)])
    (x, y, t), converged, *_ = plicp(ref, ref, (0.0, 0.0, 0.0), max_iterations=1)
    assert converged
    print(json.dumps(t))
""")


def _package_copy(tmp_path: Path) -> Path:
    """A copy of the package's code (protocol and mapping: what plicp imports) importable as
    `mrmap` from the returned folder."""
    dest = tmp_path / "code" / "mrmap"
    dest.mkdir(parents=True)
    shutil.copy(ROOT / "__init__.py", dest / "__init__.py")
    for pkg in ("protocol", "mapping"):
        shutil.copytree(ROOT / pkg, dest / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    return dest.parent


# a package of two modules and this package's kernel_cache: the kernel in `mapping/kern.py`
# inlines `protocol/shift.py`'s function; the same mechanism as plicp's, compiled in a second
_SHIFT = textwrap.dedent("""
    from mrmap.protocol.kernel_cache import njit

    @njit(cache=True, inline="always")
    def shifted(x):
        return x + OFFSET

    OFFSET = 0.0
""")
_KERN = textwrap.dedent("""
    from mrmap.protocol.kernel_cache import njit
    from mrmap.protocol.shift import shifted

    @njit(cache=True)
    def kernel(x):
        return shifted(x) * 1.0
""")
_CALL = "from mrmap.mapping.kern import kernel; print(kernel(1.0))"


def _tiny_package(tmp_path: Path) -> Path:
    dest = tmp_path / "code" / "mrmap"
    (dest / "protocol").mkdir(parents=True)
    (dest / "mapping").mkdir()
    for init in (dest, dest / "protocol", dest / "mapping"):
        (init / "__init__.py").write_text("")
    shutil.copy(ROOT / "protocol" / "kernel_cache.py", dest / "protocol" / "kernel_cache.py")
    (dest / "protocol" / "shift.py").write_text(_SHIFT)
    (dest / "mapping" / "kern.py").write_text(_KERN)
    return dest.parent


def _run(code: Path, cache: Path, script: str) -> str:
    env = {**os.environ, "PYTHONPATH": str(code), "NUMBA_CACHE_DIR": str(cache)}
    proc = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                          text=True, timeout=600, cwd=code)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return proc.stdout.strip().splitlines()[-1]


def _heading(code: Path, cache: Path) -> float:
    return json.loads(_run(code, cache, _PLICP))


@pytest.mark.integration
def test_a_cached_kernel_follows_the_file_it_inlines(tmp_path):
    code, cache = _tiny_package(tmp_path), tmp_path / "numba"
    assert float(_run(code, cache, _CALL)) == 1.0  # compiled, saved
    assert any(cache.rglob("kern.kernel-*.nbi"))
    assert float(_run(code, cache, _CALL)) == 1.0  # loaded: the index is still valid
    shift = code / "mrmap" / "protocol" / "shift.py"
    shift.write_text(_SHIFT.replace("OFFSET = 0.0", "OFFSET = 0.25"))  # only the inlined file
    assert float(_run(code, cache, _CALL)) == 1.25  # not the stale kernel


@pytest.mark.slow
def test_a_cached_kernel_is_recompiled_when_a_file_it_inlines_changes(tmp_path):
    """The same on one of the package's own kernels (plicp inlines protocol.se2): minutes of
    cold compiling, so behind the slow marker."""
    code, cache = _package_copy(tmp_path), tmp_path / "numba"
    assert abs(_heading(code, cache)) < 1e-6  # compiled, saved: a scan matched to itself
    assert any(cache.rglob("plicp._plicp-*.nbi"))
    # only se2.py changes: its wrap_angle_s now shifts every heading by 0.25 rad
    se2 = code / "mrmap" / "protocol" / "se2.py"
    se2.write_text(se2.read_text() + textwrap.dedent("""

        @njit(cache=True, inline="always")
        def wrap_angle_s(theta):
            return (theta + math.pi) % TWO_PI - math.pi + 0.25
    """))
    assert _heading(code, cache) == pytest.approx(0.25, abs=1e-6)  # not the stale kernel


def test_the_salt_follows_imported_files_only(tmp_path):
    root = tmp_path / "pkg"
    (root / "a").mkdir(parents=True)
    (root / "__init__.py").write_text("")
    (root / "a" / "__init__.py").write_text("")
    (root / "a" / "kern.py").write_text("from .helper import h\nfrom mrmap.a import (\n"
                                        "    deep,\n)\n")
    (root / "a" / "helper.py").write_text("X = 1\n")
    (root / "a" / "deep.py").write_text("def f():\n    from ..b import far\n")
    (root / "b.py").write_text("")  # a module imported from a lazy import, two dots up
    (root / "a" / "unrelated.py").write_text("Y = 1\n")
    kern = root / "a" / "kern.py"
    names = {p.relative_to(root).as_posix() for p in dependency_files(kern, root)}
    assert names == {"a/kern.py", "a/helper.py", "a/__init__.py", "a/deep.py", "b.py"}
    before = dependency_salt(kern, root)
    (root / "a" / "unrelated.py").write_text("Y = 2\n")
    assert dependency_salt(kern, root) == before
    (root / "b.py").write_text("Z = 3\n")
    assert dependency_salt(kern, root) != before


def test_every_kernel_of_the_package_uses_the_stamped_njit():
    """A kernel decorated with numba's own njit/jit would be cached without the salt."""
    plain = re.compile(r"from numba import[^\n]*\b(n?jit)\b|numba\.n?jit\(|^@jit\b", re.M)
    bad = [str(f.relative_to(ROOT)) for pkg in KERNEL_PACKAGES for f in (ROOT / pkg).rglob("*.py")
           if plain.search(f.read_text()) and f.name != "kernel_cache.py"]
    assert not bad, f"use mrmap.protocol.kernel_cache.njit in: {bad}"


def test_a_cached_kernel_gets_the_stamped_cache():
    from mrmap.mapping.plicp import _plicp

    assert isinstance(_plicp._cache, kernel_cache.DependencyStampedCache)
    stamp = _plicp._cache._impl.locator.get_source_stamp()
    assert stamp[1] == dependency_salt(Path(_plicp.py_func.__code__.co_filename))
