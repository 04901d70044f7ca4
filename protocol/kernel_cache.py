"""`njit` for every kernel of this package: numba's, with an on-disk cache that also follows
the sources a kernel's module imports.

numba stamps a cached kernel with its own file's content only. A kernel that calls a kernel
of another file (inlined into its machine code) or reads a constant of one (frozen at compile
time) kept running the old code after only that other file changed: a `git pull` touching
`protocol/se2.py` left `mapping/plicp.py`'s cached kernel stale. Here every cached kernel's
index is stamped with numba's own stamp *and* a salt: the digest of every module of this
package that the kernel's module imports, directly or through others (a superset of what it
can inline; an unrelated edit costs a recompile, never a stale kernel).
"""

from __future__ import annotations

import hashlib
import inspect
import os
import re
from functools import cache
from pathlib import Path

import numba
from numba.core.caching import CompileResultCacheImpl, FunctionCache

PACKAGE = "mrmap"
PACKAGE_ROOT = Path(__file__).resolve().parents[1]  # the folder installed as `mrmap`

# `from .x import a, (b, c)` / `from mrmap.x import a` / `import mrmap.x`, at any indentation
# (a lazy import inside a function counts too)
_FROM = re.compile(r"^[ \t]*from[ \t]+(\.+[\w.]*|mrmap(?:\.[\w.]+)?)[ \t]+import[ \t]+"
                   r"(\([^)]*\)|[^\n#]*)", re.M)
_IMPORT = re.compile(r"^[ \t]*import[ \t]+(mrmap[\w. ,]*)", re.M)


def njit(*args, **options):
    """numba.njit(*args, **options); with cache=True the kernel's cache is stamped with the
    dependency salt (dependency_salt) besides numba's own stamp of its file."""
    cache = options.pop("cache", False)

    def decorate(func):
        dispatcher = numba.njit(**options)(func)
        if cache:  # what numba's enable_caching() does, with the stamped cache
            dispatcher._cache = DependencyStampedCache(dispatcher.py_func)
        return dispatcher

    if len(args) == 1 and callable(args[0]) and not options.get("signature"):
        return decorate(args[0])
    if args:
        raise TypeError("kernel_cache.njit: give options as keywords (no signatures)")
    return decorate


def dependency_salt(source: Path, root: Path = PACKAGE_ROOT) -> str:
    """Hex digest of the contents of every module under `root` (the package) that the module
    at `source` imports, transitively; itself left out (numba stamps it)."""
    source = Path(source).resolve()
    h = hashlib.sha256()
    for path in sorted(dependency_files(source, root)):
        if path != source:
            h.update(f"{path.relative_to(root)}\0{_digest(*_stat_key(path))}\n".encode())
    return h.hexdigest()


def dependency_files(source: Path, root: Path = PACKAGE_ROOT) -> set[Path]:
    """The module files under `root` that `source` imports, directly or through each other
    (source included)."""
    root = Path(root).resolve()
    seen: set[Path] = set()
    todo = [Path(source).resolve()]
    while todo:
        path = todo.pop()
        if path in seen or not path.is_file():
            continue
        seen.add(path)
        todo.extend(_imported_files(*_stat_key(path), str(root)))
    return seen


def _stat_key(path: Path) -> tuple[str, int, int]:
    st = os.stat(path)
    return str(path), st.st_mtime_ns, st.st_size


@cache
def _digest(path: str, _mtime_ns: int, _size: int) -> str:
    """A file's sha256 (memoized on its stat: an edit during the process is seen)."""
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


@cache
def _imported_files(path: str, _mtime_ns: int, _size: int, root: str) -> tuple[Path, ...]:
    """The files under root of the modules (and imported submodules) that one file names in
    its import statements."""
    base = Path(root)
    file = Path(path)
    package = list(file.relative_to(base).parent.parts)
    text = file.read_text(encoding="utf-8", errors="replace")
    targets: list[list[str]] = []
    for module, names in _FROM.findall(text):
        if module.startswith("."):
            level = len(module) - len(module.lstrip("."))
            parent = package[:len(package) - (level - 1)] if level > 1 else package
            parts = parent + [p for p in module.lstrip(".").split(".") if p]
        else:
            parts = module.split(".")[1:]
        targets.append(parts)
        for name in re.findall(r"\w+", names):  # aliases too: a superset, missing files skipped
            targets.append(parts + [name])
    for group in _IMPORT.findall(text):
        for module in group.split(","):
            words = module.split()
            if words and words[0].startswith(PACKAGE + "."):
                targets.append(words[0].split(".")[1:])
    found = []
    for parts in targets:
        candidates = [base.joinpath(*parts, "__init__.py")]
        if parts:
            candidates.append(base.joinpath(*parts).with_suffix(".py"))
        found.extend(c for c in candidates if c.is_file())
    return tuple(found)


class _SaltedLocator:
    """numba's cache locator for one kernel, its source stamp extended by the salt."""

    def __init__(self, inner, salt: str):
        self._inner, self._salt = inner, salt

    def get_source_stamp(self):
        return self._inner.get_source_stamp(), self._salt

    def __getattr__(self, name):
        return getattr(self._inner, name)


class _DependencyStampedImpl(CompileResultCacheImpl):
    def __init__(self, py_func):
        super().__init__(py_func)
        source = Path(inspect.getfile(py_func)).resolve()
        root = PACKAGE_ROOT if source.is_relative_to(PACKAGE_ROOT) else source.parent
        self._locator = _SaltedLocator(self._locator, dependency_salt(source, root))


class DependencyStampedCache(FunctionCache):
    """numba's FunctionCache whose index is valid only while the kernel's file and every
    module of the package it imports are as they were when it was saved."""

    _impl_class = _DependencyStampedImpl
