"""Point the ROS wheels' rosidl Python cmake exports at this machine's Python and numpy headers.

The PyPI wheels of the ROS message packages ship
``<prefix>/share/<pkg>/cmake/*__rosidl_generator_pyExport.cmake`` files that hard-code the wheel build
machine's include directories (``/opt/python/cp311-cp311/include/python3.11`` and
``.../site-packages/numpy/_core/include``). CMake rejects a target that "includes non-existent path", so every
rosidl build of a package depending on those messages fails until the paths are rewritten to the local
``sysconfig.get_paths()['include']`` and ``numpy.get_include()``.

Idempotent: a file that already names the local directories is left untouched. Run it with the venv's Python::

    .venv/bin/python scripts/fix_wheel_cmake_paths.py [PREFIX]

PREFIX defaults to ``sys.prefix`` (the venv).
"""

from __future__ import annotations

import argparse
import re
import sys
import sysconfig
from pathlib import Path

# The build machine's paths as they appear in the wheels: the manylinux image's CPython and its numpy.
_PYTHON_INCLUDE_RE = re.compile(r"/opt/python/cp\d+-cp\d+/include/python\d+\.\d+")
_NUMPY_INCLUDE_RE = re.compile(
    r"/opt/python/cp\d+-cp\d+/lib/python\d+\.\d+/site-packages/numpy/_?core/include"
)
_GLOB = "*/cmake/*__rosidl_generator_pyExport.cmake"


def local_include_dirs() -> tuple[str, str]:
    """Return this interpreter's (Python include directory, numpy include directory)."""
    import numpy  # imported here so ``--help`` works without numpy

    return sysconfig.get_paths()["include"], numpy.get_include()


def fix_text(text: str, python_include: str, numpy_include: str) -> str:
    """Return ``text`` with the build machine's include paths replaced by the given local ones."""
    text = _NUMPY_INCLUDE_RE.sub(lambda _m: numpy_include, text)
    return _PYTHON_INCLUDE_RE.sub(lambda _m: python_include, text)


def fix_prefix(prefix: Path, python_include: str, numpy_include: str) -> tuple[int, int]:
    """Rewrite every rosidl Python export file under ``prefix/share``.

    Returns:
        (files found, files changed).
    """
    found = changed = 0
    for path in sorted((prefix / "share").glob(_GLOB)):
        found += 1
        old = path.read_text()
        new = fix_text(old, python_include, numpy_include)
        if new != old:
            path.write_text(new)
            changed += 1
    return found, changed


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point; returns the process exit code."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "prefix", nargs="?", type=Path, default=Path(sys.prefix), help="the venv (default: sys.prefix)"
    )
    args = parser.parse_args(argv)

    python_include, numpy_include = local_include_dirs()
    # Rewriting to directories that do not exist would only move the cmake error; refuse instead.
    for header in (Path(python_include, "Python.h"), Path(numpy_include, "numpy", "arrayobject.h")):
        if not header.is_file():
            print(f"fix_wheel_cmake_paths: {header} not found", file=sys.stderr)
            return 1
    found, changed = fix_prefix(args.prefix, python_include, numpy_include)
    if found == 0:
        print(f"fix_wheel_cmake_paths: no {_GLOB} under {args.prefix}/share (ROS wheels not installed?)",
              file=sys.stderr)
        return 1
    print(f"fix_wheel_cmake_paths: {changed} of {found} export files rewritten "
          f"(python: {python_include}, numpy: {numpy_include})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
