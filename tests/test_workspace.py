"""The workspace itself: interfaces built by rosidl, executables installed where `ros2 run` looks, set-up.

Run through the repository's environment (``make test``, or ``scripts/with_ros_env.sh pytest tests``): the
interfaces come from ``ros_ws/install``, ROS itself from the venv.

The slow ``setup_from_scratch`` test copies the sources to an empty directory and runs ``make setup`` there
with a new venv; it runs only when ``INCISION_TEST_SETUP_FROM_SCRATCH=1`` (``.ci/run`` sets it).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import time
from pathlib import Path
from types import ModuleType

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
SETUP_PY = REPO_ROOT / "ros_ws/src/incision_planner/setup.py"
INSTALL = REPO_ROOT / "ros_ws/install"
EXECUTABLE_DIR = INSTALL / "incision_planner/lib/incision_planner"

# What `make setup` needs; the from-scratch copy holds only these (tracked ones, when the repo has commits).
SETUP_SOURCES = ("Makefile", "pyproject.toml", "requirements", "scripts", "ros_ws/src")

ENV_HINT = "use the workspace environment: `make test`, or `make setup` + `scripts/with_ros_env.sh pytest`"


def _import_interfaces() -> tuple[ModuleType, ModuleType]:
    """Import the generated interface modules, or fail with how to get them."""
    try:
        import incision_msgs_py.msg as msg
        import incision_msgs_py.srv as srv
    except ImportError as exc:  # pragma: no cover - only without the built workspace
        pytest.fail(f"incision_msgs_py is not importable ({exc}): {ENV_HINT}")
    return msg, srv


def console_scripts() -> dict[str, str]:
    """The console scripts declared in setup.py, ``{name: "module:function"}``."""
    text = SETUP_PY.read_text()
    scripts = dict(re.findall(r'"([\w-]+)\s*=\s*(incision_planner[\w.]*:\w+)"', text))
    assert scripts, f"no console_scripts found in {SETUP_PY}"
    return scripts


# --- (a) interfaces -----------------------------------------------------------------------------------------


def test_interfaces_import() -> None:
    msg, srv = _import_interfaces()
    # Every interface file of the package was generated (the CMakeLists globs msg/ and srv/).
    src = REPO_ROOT / "ros_ws/src/incision_msgs_py"
    for module, kind in ((msg, "msg"), (srv, "srv")):
        names = sorted(p.stem for p in (src / kind).glob(f"*.{kind}"))
        assert names, f"no {kind} files in {src / kind}"
        missing = [n for n in names if not hasattr(module, n)]
        assert not missing, f"not generated (rebuild with `make setup`): {missing}"
    assert hasattr(srv, "PlanIncision")
    assert msg.CandidateScore.REASON_VIOLATES_FORBIDDEN_REGION == 1


def test_plan_incision_round_trips_through_cdr() -> None:
    from geometry_msgs.msg import Point
    from rclpy.serialization import deserialize_message, serialize_message

    msg, srv = _import_interfaces()
    request = srv.PlanIncision.Request()
    request.candidates = [Point(x=0.1, y=-0.2, z=0.3), Point(x=1.5, y=2.5, z=-3.5)]
    request.use_grid = True
    request.grid.origin = Point(x=0.4, y=0.05, z=0.6)
    request.grid.axis_1.y = 1.0
    request.grid.axis_2.z = 1.0
    request.grid.step = 0.01
    request.grid.i_min, request.grid.i_max, request.grid.j_min, request.grid.j_max = 1, 10, 1, 6
    request.override_weights = True
    request.weights = msg.CostWeights(w_x=10.0, w_tau=2.0, w_a=0.15, w_delta=0.001)
    request.record = True
    request.bag_dir = "out/bags/é-unicode"

    score = msg.CandidateScore(
        candidate_id=7, index=[3, 4], point=Point(x=0.4, y=0.08, z=0.64), feasible=False,
        reason=msg.CandidateScore.REASON_TRACKING_DIVERGED, reason_text="tip error 0.02 m > 0.01 m",
        f=1.25, f_f=0.5, f_delta=0.25, f_kappa=0.5, kappa_max=12.0, kappa_mean=4.0,
        max_rcm_error_m=1e-4, max_tip_error_m=2e-3,
    )
    response = srv.PlanIncision.Response()
    response.success = True
    response.message = "ok"
    response.plan_id = "plan-0001"
    response.optimal.header.frame_id = "base_link"
    response.optimal.header.stamp.sec = 12
    response.optimal.header.stamp.nanosec = 345
    response.optimal.point = Point(x=0.4, y=0.08, z=0.64)
    response.optimal_index = [3, 4]
    response.optimal_candidate_id = 7
    response.f, response.f_f, response.f_delta, response.f_kappa = 1.25, 0.5, 0.25, 0.5
    response.candidates = [score, msg.CandidateScore(candidate_id=8, feasible=True)]
    response.dropped_points = 3
    response.bag_path = "out/bags/plan-0001"
    response.planning_time_s = 4.5

    for original in (request, response):
        data = serialize_message(original)
        assert isinstance(data, bytes) and data
        copy = deserialize_message(data, type(original))
        assert copy == original
    # Spot checks, so a broken __eq__ cannot hide a lost field.
    copy = deserialize_message(serialize_message(response), srv.PlanIncision.Response)
    assert copy.candidates[0].reason_text == "tip error 0.02 m > 0.01 m"
    assert list(copy.candidates[0].index) == [3, 4]
    assert copy.optimal.header.stamp.nanosec == 345
    copy_request = deserialize_message(serialize_message(request), srv.PlanIncision.Request)
    assert copy_request.bag_dir == "out/bags/é-unicode"
    assert [(p.x, p.y, p.z) for p in copy_request.candidates] == [(0.1, -0.2, 0.3), (1.5, 2.5, -3.5)]
    assert copy_request.weights.w_delta == 0.001


# --- (b) executables and the ament index --------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(console_scripts()))
def test_console_script_installed(name: str) -> None:
    exe = EXECUTABLE_DIR / name
    assert exe.is_file(), f"{exe} missing: {ENV_HINT}"
    assert os.access(exe, os.X_OK), f"{exe} is not executable"
    shebang = exe.read_text().splitlines()[0]
    assert shebang.startswith("#!"), shebang
    interpreter = Path(shebang[2:].split()[0])
    assert interpreter.exists(), f"{exe} runs {interpreter}, which does not exist"


def test_ament_index_finds_packages() -> None:
    from ament_index_python.packages import get_package_share_directory

    planner_share = Path(get_package_share_directory("incision_planner"))
    assert (planner_share / "package.xml").is_file()
    assert (Path(get_package_share_directory("incision_msgs_py")) / "srv/PlanIncision.srv").is_file()
    # ROS's own packages come from the venv, which must be on AMENT_PREFIX_PATH too.
    assert (Path(get_package_share_directory("std_msgs")) / "msg/Header.msg").is_file()


# --- (c) set-up from nothing --------------------------------------------------------------------------------


def _setup_sources() -> list[Path]:
    """Relative paths of the files `make setup` needs: the tracked ones if the repo has commits."""
    has_commits = subprocess.run(
        ["git", "rev-parse", "--verify", "--quiet", "HEAD"], cwd=REPO_ROOT, capture_output=True, check=False
    ).returncode == 0
    if has_commits:
        listed = subprocess.run(
            ["git", "ls-files", "-z", "--", *SETUP_SOURCES], cwd=REPO_ROOT, capture_output=True, check=True
        ).stdout.decode().split("\0")
        files = [Path(p) for p in listed if p]
    else:
        files = []
        for source in SETUP_SOURCES:
            path = REPO_ROOT / source
            candidates = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file())
            files += [p.relative_to(REPO_ROOT) for p in candidates
                      if "__pycache__" not in p.parts and not any(q.endswith(".egg-info") for q in p.parts)]
    # A file deleted in the work tree but still tracked is not part of what a clone would build.
    return [f for f in files if (REPO_ROOT / f).is_file()]


def _clean_env() -> dict[str, str]:
    """This process's environment without anything pointing into this checkout (its venv or workspace).

    Otherwise the copy could build or import against this checkout's packages and pass for the wrong reason.
    """
    drop = {"VIRTUAL_ENV", "PYTHONPATH", "PYTHONHOME", "AMENT_PREFIX_PATH", "CMAKE_PREFIX_PATH",
            "COLCON_PREFIX_PATH", "INCISION_ROOT", "INCISION_VENV", "INCISION_ENV_SKIP_INSTALL",
            "_ROS_WHEELS_BOOTSTRAP_COMPLETE", "MAKEFLAGS", "MFLAGS", "MAKELEVEL"}
    root = str(REPO_ROOT)
    env: dict[str, str] = {}
    for key, value in os.environ.items():
        if key in drop or key.startswith(("COLCON_", "PYTEST_")):
            continue
        if root in value:
            value = os.pathsep.join(p for p in value.split(os.pathsep) if root not in p)
            if not value:
                continue
        env[key] = value
    env["PIP_NO_INPUT"] = "1"
    return env


def _run(cmd: list[str], cwd: Path, env: dict[str, str], timeout: float) -> subprocess.CompletedProcess[str]:
    """Run ``cmd``; on failure, fail the test with the tail of its output."""
    proc = subprocess.run(cmd, cwd=cwd, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                          stderr=subprocess.STDOUT, text=True, timeout=timeout, check=False)
    if proc.returncode != 0:
        pytest.fail(f"{' '.join(cmd)} exited {proc.returncode} in {cwd}:\n{proc.stdout[-8000:]}")
    return proc


@pytest.mark.graph
@pytest.mark.setup_from_scratch
@pytest.mark.skipif(os.environ.get("INCISION_TEST_SETUP_FROM_SCRATCH") != "1",
                    reason="slow (a new venv): set INCISION_TEST_SETUP_FROM_SCRATCH=1 (.ci/run does)")
def test_make_setup_from_scratch(tmp_path: Path) -> None:
    work = tmp_path / "ws"
    for rel in _setup_sources():
        (work / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(REPO_ROOT / rel, work / rel)
    env = _clean_env()

    start = time.monotonic()
    _run(["make", "setup"], work, env, timeout=45 * 60)
    cold_s = time.monotonic() - start
    stamps = [*sorted(work.glob(".venv/.stamp-*")), work / "ros_ws/install/.stamp-build"]
    assert all(s.is_file() for s in stamps), stamps
    mtimes = [s.stat().st_mtime_ns for s in stamps]

    probe = ("import incision_msgs_py, os; from incision_msgs_py.msg import CandidateScore; "
             "from incision_msgs_py.srv import PlanIncision; print(incision_msgs_py.__file__)")
    out = _run([str(work / "scripts/with_ros_env.sh"), "python", "-c", probe], work, env, timeout=120)
    module_file = out.stdout.strip().splitlines()[-1]
    assert module_file.startswith(str(work / "ros_ws/install")), module_file
    for name in console_scripts():
        assert (work / "ros_ws/install/incision_planner/lib/incision_planner" / name).is_file(), name

    # A second set-up is a no-op: neither the venv nor the workspace is touched again (the stamps'
    # modification times, not the wall clock, are the evidence).
    start = time.monotonic()
    _run(["make", "setup"], work, env, timeout=10 * 60)
    warm_s = time.monotonic() - start
    assert [s.stat().st_mtime_ns for s in stamps] == mtimes
    print(f"make setup from scratch: cold {cold_s:.1f} s, warm {warm_s:.1f} s")

    # The copy's venv is over a gigabyte: do not leave it among pytest's kept temporary directories.
    shutil.rmtree(work, ignore_errors=True)
