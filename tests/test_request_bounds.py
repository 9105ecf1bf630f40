"""What a call may ask, without ROS: the bag_dir policy, the request bounds, a grid's count and overflow, a bag's
disk bounds. The planner's use of them is in tests/test_requests.py."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import yaml

from incision_planner.bag import BagLimitError, BagLimits, BagWriter, read_bag
from incision_planner.core.model import CandidateGrid
from incision_planner.core.validation import SceneInputError
from incision_planner.planning.bounds import RequestBounds, RequestError, check_sizes
from incision_planner.planning.recording import BagDirError, resolve_bag_dir

CONFIG = Path(__file__).resolve().parents[1] / "ros_ws/src/incision_planner/config/planner.yaml"
INT32_MIN, INT32_MAX = -(2**31), 2**31 - 1


# ------------------------------------------------------------------------------------------ bag_dir policy
@pytest.fixture
def root(tmp_path: Path) -> Path:
    (tmp_path / "root").mkdir()
    (tmp_path / "outside").mkdir()
    (tmp_path / "root" / "inside").mkdir()
    (tmp_path / "root" / "link_out").symlink_to(tmp_path / "outside")
    (tmp_path / "root" / "link_in").symlink_to(tmp_path / "root" / "inside")
    return tmp_path / "root"


def test_an_empty_bag_dir_is_the_root(root: Path) -> None:
    assert resolve_bag_dir(root, "", allow_client_dirs=False) == root.resolve()


@pytest.mark.parametrize("name", ["sub", "sub/dir/", "./sub", "link_in/sub", "inside"])
def test_a_relative_name_resolves_inside_the_root(root: Path, name: str) -> None:
    got = resolve_bag_dir(root, name, allow_client_dirs=True)
    assert got.is_relative_to(root.resolve())
    assert got == (root / name).resolve()


@pytest.mark.parametrize("name", ["inside", "inside/sub", "link_in/sub"])
def test_an_absolute_path_inside_the_root_is_that_directory(root: Path, name: str) -> None:
    got = resolve_bag_dir(root, str(root / name), allow_client_dirs=True)
    assert got.is_relative_to(root.resolve()) and got == (root / name).resolve()


@pytest.mark.parametrize(("name", "why"), [
    ("/tmp/elsewhere", "absolute"), ("ROOT/link_out", "absolute"), ("../outside", "'..'"),
    ("sub/../../outside", "'..'"), ("sub/../inside", "'..'"), ("~", "'~'"), ("~/bags", "'~'"), ("~root/bags", "'~'"),
    ("link_out", "symlink"), ("link_out/deeper", "symlink"), ("a\0b", "NUL"),
])
def test_names_that_leave_the_root_are_refused_naming_the_field(root: Path, name: str, why: str) -> None:
    name = name.replace("ROOT", str(root))  # an absolute path into the root that a symlink leads out of
    before = sorted(p.name for p in root.parent.rglob("*"))
    with pytest.raises(BagDirError, match=r"^request\.bag_dir: ") as error:
        resolve_bag_dir(root, name, allow_client_dirs=True)
    assert why in str(error.value)
    assert sorted(p.name for p in root.parent.rglob("*")) == before  # nothing created


def test_client_directories_can_be_turned_off(root: Path) -> None:
    with pytest.raises(BagDirError, match=r"^request\.bag_dir: .*allow_client_bag_dirs"):
        resolve_bag_dir(root, "inside", allow_client_dirs=False)


# ------------------------------------------------------------------------------------------ request bounds
def test_defect2_int32_grid_span_counted_exactly_without_allocating() -> None:
    """Issue 13 defect 2: the count of an int32-range grid is (2^32)^2 exactly, computed before any point."""
    grid = CandidateGrid(i_range=(INT32_MIN, INT32_MAX), j_range=(INT32_MIN, INT32_MAX))
    assert grid.count == 2**64
    with pytest.raises(RequestError, match=r"^request\.grid: 18446744073709551616 candidates, more than "
                                           r"max_candidates = 10000$"):
        check_sizes(RequestBounds(), clouds={}, paths={}, candidates={"request.grid": grid.count})


def test_the_paper_grid_count() -> None:
    assert CandidateGrid().count == 10 * 6 == len(CandidateGrid().candidates())


def test_defect7_overflowing_grid_names_the_grid() -> None:
    """Issue 13 defect 7: finite settings whose points overflow are refused as the grid's fault."""
    with pytest.raises(SceneInputError, match=r"^grid: its points overflow"):
        CandidateGrid(axis_1=(0.0, 1e308, 0.0), step=1.0)
    with pytest.raises(SceneInputError, match=r"^grid: its points overflow"):
        CandidateGrid(origin=(1.7e308, 0.0, 0.0), axis_1=(1.0, 0.0, 0.0), step=1e307, i_range=(1, 10))


@pytest.mark.parametrize(("mapping", "field", "count", "unit", "parameter", "limit"), [
    ("clouds", "/scene/forbidden", 1_000_001, "points", "max_cloud_points", 1_000_000),
    ("paths", "/scene/path", 100_001, "poses", "max_path_poses", 100_000),
    ("candidates", "request.candidates", 10_001, "candidates", "max_candidates", 10_000),
])
def test_each_bound_refuses_one_more_than_it_allows(mapping: str, field: str, count: int, unit: str,
                                                    parameter: str, limit: int) -> None:
    sizes: dict[str, dict[str, int]] = {"clouds": {}, "paths": {}, "candidates": {}}
    sizes[mapping] = {field: limit}
    check_sizes(RequestBounds(), **sizes)  # at the bound: allowed
    sizes[mapping] = {field: count}
    with pytest.raises(RequestError, match=rf"^{field}: {count} {unit}, more than {parameter} = {limit}$"):
        check_sizes(RequestBounds(), **sizes)


def test_bounds_must_be_positive() -> None:
    with pytest.raises(ValueError, match="max_candidates: must be >= 1"):
        RequestBounds(max_candidates=0)


def test_planner_yaml_states_the_bounds_with_the_code_defaults() -> None:
    params = yaml.safe_load(CONFIG.read_text())["/**/planner"]["ros__parameters"]
    defaults = RequestBounds()
    for name in ("max_candidates", "max_path_poses", "max_cloud_points"):
        assert params[name] == getattr(defaults, name)
    for name in ("allow_client_bag_dirs", "max_bag_bytes", "min_free_bytes", "call_queue_depth"):
        assert name in params


# ------------------------------------------------------------------------------------------ disk bounds
def _cdr(size: int) -> bytes:
    return b"\x00\x01\x00\x00" + os.urandom(size - 4)  # random: compression cannot hide the size


def test_a_bag_stops_at_its_size_limit_and_stays_readable(tmp_path: Path) -> None:
    limit = 200_000
    bag = BagWriter(tmp_path / "bag", chunk_size=50_000, flush_interval_s=None, flush_latched=False,
                    limits=BagLimits(max_bytes=limit))
    bag.add_topic("/blob", "std_msgs/msg/String")
    written = 0
    with pytest.raises(BagLimitError, match=r"size limit of 200000 bytes \(max_bag_bytes\)"):
        for _ in range(1000):
            bag.write("/blob", _cdr(10_000), 1 + written)
            written += 1
    with pytest.raises(BagLimitError):  # and stays stopped
        bag.write("/blob", _cdr(10_000), 10**9)
    bag.close()
    size = bag.file_path.stat().st_size
    assert size <= limit + 10_000  # the summary written at close on top
    assert written >= (limit - 20_000) // 10_000  # it did not stop early either (less a chunk's overhead)
    assert len(list(read_bag(tmp_path / "bag"))) == written  # every message before the limit, readable


def test_a_bag_is_not_created_below_the_free_space_floor(tmp_path: Path) -> None:
    with pytest.raises(BagLimitError, match=r"below the floor of .* bytes \(min_free_bytes\)"):
        BagWriter(tmp_path / "a" / "bag", limits=BagLimits(min_free_bytes=2**62))
    assert not (tmp_path / "a").exists()


def test_max_study_draws_refuses_one_more_study_rollout_than_it_allows_naming_the_field() -> None:
    from incision_planner.core.studies.bases import BasePose
    from incision_planner.core.studies.uncertainty import PerturbationModel
    from incision_planner.planning.study_driver import StudySpec, check_study

    bounds = RequestBounds(max_study_draws=100)
    check_study(StudySpec(model=PerturbationModel(draws=20), limit=5), 60, bounds)  # 20 x 5 = 100: allowed
    check_study(StudySpec(model=PerturbationModel(draws=25), limit=5), 4, bounds)  # 4 candidates only: 25 x 4
    with pytest.raises(RequestError, match=r"^request\.uncertainty_draws: 101 study rollouts, more than "
                                           r"max_study_draws = 100$"):
        check_study(StudySpec(model=PerturbationModel(draws=101), limit=1), 60, bounds)
    with pytest.raises(RequestError, match=r"^request\.uncertainty_draws: 120 study rollouts"):
        check_study(StudySpec(model=PerturbationModel(draws=2), limit=0), 60, bounds)  # 0: every candidate
    with pytest.raises(RequestError, match=r"^request\.bases: 120 study rollouts, more than max_study_draws"):
        check_study(StudySpec(bases=(BasePose(), BasePose())), 60, bounds)
    with pytest.raises(ValueError, match="max_study_draws: must be >= 1"):
        RequestBounds(max_study_draws=0)
    params = yaml.safe_load(CONFIG.read_text())["/**/planner"]["ros__parameters"]
    assert params["max_study_draws"] == RequestBounds().max_study_draws
