"""`colcon test --packages-select incision_planner`: the repository's fast ROS-free tests, from the package.

The suite lives in the repository's tests/ (pytest, with the package on its path via pyproject.toml); colcon
runs pytest in this package's source directory, so this module runs those tests in one pytest process of
their own with the interpreter and environment colcon gives it, and fails with their report when one fails.
The node and graph tests (tests/test_graph.py, test_robustness.py, test_bag.py) start processes and take
minutes: they stay in ``make test``. Outside a repository checkout (a bare source tree) there is nothing to run.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPOSITORY = Path(__file__).resolve().parents[4]
TESTS = REPOSITORY / "tests"
# Pure and fast (seconds each): maths against finite differences and hand-derived cases, the session and job
# book without ROS, the layering rule, package.xml against the imports.
PURE = ("test_chain.py", "test_trajectory.py", "test_metrics.py", "test_refine.py", "test_readers.py",
        "test_session.py", "test_dispatch.py", "test_urdf.py", "test_layers.py", "test_package_xml.py")


@pytest.mark.skipif(not (REPOSITORY / "pyproject.toml").is_file(), reason="not inside the repository checkout")
def test_repository_pure_suite() -> None:
    modules = [TESTS / name for name in PURE]
    missing = [str(m) for m in modules if not m.is_file()]
    assert not missing, f"listed pure test modules are gone: {missing}"
    result = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "--rootdir", str(REPOSITORY),
         *map(str, modules)],
        cwd=REPOSITORY, env=dict(os.environ), capture_output=True, text=True, check=False,
    )
    assert result.returncode == 0, f"pytest {' '.join(PURE)}:\n{result.stdout[-8000:]}\n{result.stderr[-2000:]}"
