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
_WORD = re.compile(r"\w+")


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
    source_s, root_s = os.path.realpath(source), os.path.realpath(root)
    h = hashlib.sha256()
    for path in sorted(_closure(source_s, root_s)):
        if path != source_s:
            h.update(f"{path[len(root_s) + 1:]}\0{_digest(*_stat_key(path))}\n".encode())
    return h.hexdigest()


def dependency_files(source: Path, root: Path = PACKAGE_ROOT) -> set[Path]:
    """The module files under `root` that `source` imports, directly or through each other
    (source included)."""
    return {Path(p) for p in _closure(os.path.realpath(source), os.path.realpath(root))}


def _closure(source: str, root: str) -> set[str]:
    seen: set[str] = set()
    todo = [source]
    while todo:  # bounded: each file of the package is visited at most once
        path = todo.pop()
        if path in seen or not _is_file(path):
            continue
        seen.add(path)
        todo.extend(_imported_files(*_stat_key(path), root))
    return seen


def _stat_key(path: str) -> tuple[str, int, int]:
    st = os.stat(path)
    return path, st.st_mtime_ns, st.st_size


@cache
def _is_file(path: str) -> bool:
    return os.path.isfile(path)


@cache
def _digest(path: str, _mtime_ns: int, _size: int) -> str:
    """A file's sha256 (memoized on its stat: an edit during the process is seen)."""
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


@cache
def _imported_files(path: str, _mtime_ns: int, _size: int, root: str) -> tuple[str, ...]:
    """The files under root of the modules (and imported submodules) that one file names in
    its import statements."""
    package = os.path.relpath(os.path.dirname(path), root).split(os.sep)
    package = [] if package == ["."] else package
    with open(path, encoding="utf-8", errors="replace") as f:
        text = f.read()
    targets: list[list[str]] = []
    for module, names in _FROM.findall(text):
        if module.startswith("."):
            level = len(module) - len(module.lstrip("."))
            parent = package[:len(package) - (level - 1)] if level > 1 else package
            parts = parent + [p for p in module.lstrip(".").split(".") if p]
        else:
            parts = module.split(".")[1:]
        targets.append(parts)
        for name in _WORD.findall(names):  # aliases too: a superset, missing files skipped
            targets.append(parts + [name])
    for group in _IMPORT.findall(text):
        for module in group.split(","):
            words = module.split()
            if words and words[0].startswith(PACKAGE + "."):
                targets.append(words[0].split(".")[1:])
    found = []
    for parts in targets:
        stem = os.path.join(root, *parts)
        for candidate in (os.path.join(stem, "__init__.py"), stem + ".py" if parts else None):
            if candidate is not None and _is_file(candidate):
                found.append(candidate)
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
        source = os.path.realpath(inspect.getfile(py_func))
        root = str(PACKAGE_ROOT)
        if not source.startswith(root + os.sep):
            root = os.path.dirname(source)  # a kernel outside the package: its folder
        self._locator = _SaltedLocator(self._locator, dependency_salt(source, root))


class DependencyStampedCache(FunctionCache):
    """numba's FunctionCache whose index is valid only while the kernel's file and every
    module of the package it imports are as they were when it was saved."""

    _impl_class = _DependencyStampedImpl
