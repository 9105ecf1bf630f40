"""Readers of the array files a scene directory names (clouds, path poses), keyed by file suffix.

``scene.json`` names each array by file (``forbidden.cloud``, ``path.poses``, ...); the file's suffix picks the
reader here. Adding an input format is one entry of :data:`READERS` (or a :func:`register_reader` call): every
place that loads a scene (the CLI, the planner's ``scene_file``, the scene tools) then reads it.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

__all__ = ["READERS", "read_array", "register_reader"]

ArrayReader = Callable[[Path], NDArray[np.float64]]


def _read_npy(path: Path) -> NDArray[np.float64]:
    return np.asarray(np.load(path, allow_pickle=False), dtype=np.float64)


def _read_csv(path: Path) -> NDArray[np.float64]:
    """Comma-separated numbers, one row per point or pose; lines starting with ``#`` are comments."""
    return np.atleast_2d(np.loadtxt(path, delimiter=",", comments="#", dtype=np.float64))


READERS: dict[str, ArrayReader] = {".npy": _read_npy, ".csv": _read_csv}


def register_reader(suffix: str, reader: ArrayReader) -> None:
    """Read files ending in ``suffix`` (e.g. ``".ply"``) with ``reader(path) -> (rows, columns) array``."""
    if not suffix.startswith("."):
        raise ValueError(f"suffix: must start with '.', got {suffix!r}")
    READERS[suffix.lower()] = reader


def read_array(path: Path, what: str, columns: int) -> NDArray[np.float64]:
    """The ``(rows, columns)`` array in ``path``; a ValueError names ``what`` (the scene.json field), the file
    and the reason: a missing file, an unknown suffix, a file the reader rejects, or the wrong shape."""
    reader = READERS.get(path.suffix.lower())
    if reader is None:
        raise ValueError(f"{what}: {path.name}: no reader for {path.suffix or 'files without a suffix'!r} "
                         f"(readers: {', '.join(sorted(READERS))})")
    if not path.is_file():
        raise ValueError(f"{what}: {path}: no such file")
    try:
        array = reader(path)
    except (OSError, ValueError) as error:
        raise ValueError(f"{what}: {path.name}: cannot be read: {error}") from error
    if array.ndim != 2 or array.shape[1] != columns:
        raise ValueError(f"{what}: expected an (N, {columns}) array in {path.name}, got {array.shape}")
    return array
