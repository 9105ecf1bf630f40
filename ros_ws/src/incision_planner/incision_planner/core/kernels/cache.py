"""Where numba keeps the compiled kernels: one cache per content of this folder, wherever the folder lives.

Why: numba's own locators key a cache on the path of each function's file and check only that file's content.
The same kernels installed (``ros_ws/install``, the nodes) and in the source tree (pytest) were therefore
compiled twice, and an edit of a callee in another module of this folder left its callers' caches stale.
:class:`KernelCacheLocator` keys every kernel of this folder on a digest of all its ``.py`` files (name and
bytes): identical copies share one cache, and any edit here recompiles them all once.

The cache lives in ``$INCISION_PLANNER_KERNEL_CACHE``, else ``$NUMBA_CACHE_DIR``, else
``$XDG_CACHE_HOME/incision_planner/numba`` (``~/.cache/...``), in ``kernels_<digest>/``. Numba's index still
tells CPUs apart (its key holds the target's CPU name and features): a cache made on another CPU is not used,
and the first call there compiles again.
"""

from __future__ import annotations

import functools
import hashlib
import os
from pathlib import Path
from typing import Any

from numba.core import caching

KERNELS_DIR = Path(__file__).resolve().parent


def folder_digest(directory: Path = KERNELS_DIR) -> str:
    """The first 16 hex digits of the SHA-256 of every ``*.py`` of ``directory`` (sorted names, then bytes):
    the same for two copies of the folder, another after any edit of any of its files."""
    digest = hashlib.sha256()
    for path in sorted(directory.glob("*.py")):
        digest.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()[:16]


@functools.lru_cache(maxsize=1)
def own_digest() -> str:
    """:func:`folder_digest` of this folder, read once per process (every kernel's cache key)."""
    return folder_digest(KERNELS_DIR)


def cache_root() -> Path:
    """The directory that holds the ``kernels_<digest>`` caches (see the module's text)."""
    for variable in ("INCISION_PLANNER_KERNEL_CACHE", "NUMBA_CACHE_DIR"):
        if os.environ.get(variable):
            return Path(os.environ[variable])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "incision_planner" / "numba"


def cache_dir() -> Path:
    """This folder's cache: ``cache_root() / kernels_<own_digest()>``."""
    return cache_root() / f"kernels_{own_digest()}"


def is_compiled() -> bool:
    """True if this folder's cache holds compiled kernels (a first call loads them instead of compiling;
    on another CPU numba still compiles)."""
    directory = cache_dir()
    return directory.is_dir() and any(directory.glob("rollout.rollout-*.nbc"))


class KernelCacheLocator(caching._CacheLocator):
    """A numba cache locator for the functions defined in this folder (others: ``from_function`` gives None
    and numba's own locators take them)."""

    def __init__(self, py_func: Any, py_file: str) -> None:
        self._lineno = py_func.__code__.co_firstlineno
        self._cache_path = str(cache_dir())

    def get_cache_path(self) -> str:
        return self._cache_path

    def get_source_stamp(self) -> str:
        return own_digest()

    def get_disambiguator(self) -> str:
        return str(self._lineno)

    @classmethod
    def from_function(cls, py_func: Any, py_file: str) -> KernelCacheLocator | None:
        if Path(py_file).resolve().parent != KERNELS_DIR:
            return None
        locator = cls(py_func, py_file)
        try:
            locator.ensure_cache_path()
        except OSError:  # not writable: numba's own locators (next to the file, or the user-wide cache)
            return None
        return locator


def install() -> None:
    """Put :class:`KernelCacheLocator` first in numba's locator list (before any kernel of this folder is
    decorated: :mod:`.options` calls it). Idempotent."""
    locators = caching.CacheImpl._locator_classes
    if KernelCacheLocator not in locators:
        locators.insert(0, KernelCacheLocator)
