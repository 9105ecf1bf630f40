"""`colcon test --packages-select incision_planner`: the repository's fast tests, from the package.

The suite lives in the repository's tests/ (pytest, with the package on its path via pyproject.toml); colcon
runs pytest in this package's source directory, so this module runs that suite in one pytest process of its
own with the interpreter and environment colcon gives it, and fails with its report when a test fails. It
runs every test without a marker, as `make test-fast` does: the ones marked `graph` (they start nodes, the
local graph or subprocesses), `slow` or `setup_from_scratch` stay in ``make test`` (the markers: the
repository's pyproject.toml; tests/test_markers.py checks that a test starting processes is marked).
Outside a repository checkout (a bare source tree) there is nothing to run.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPOSITORY = Path(__file__).resolve().parents[4]
TESTS = REPOSITORY / "tests"
FAST = "not graph and not slow and not setup_from_scratch"  # the Makefile's FAST_TESTS


@pytest.mark.skipif(not (REPOSITORY / "pyproject.toml").is_file(), reason="not inside the repository checkout")
def test_repository_fast_suite() -> None:
    assert TESTS.is_dir(), f"{TESTS} is gone"
    result = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "--rootdir", str(REPOSITORY),
         str(TESTS), "-m", FAST],
        cwd=REPOSITORY, env=dict(os.environ), capture_output=True, text=True, check=False,
    )
    assert result.returncode == 0, f"pytest tests -m {FAST!r}:\n{result.stdout[-8000:]}\n{result.stderr[-2000:]}"
