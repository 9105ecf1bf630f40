"""The scene rules (core/validation.py): each rule on hand-derived cases, and the same error text for the same bad
scene from the offline plan (``cli.main``, stderr) and from the service (a real planner over DDS).

Thresholds are derived here from the formulas in the docstrings, not read from the code under test.
"""

from __future__ import annotations

import json
import math
import re
import shutil
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pytest
from graph_helpers import Client, graph_env, private_domain
from incision_msgs_py.srv import PlanIncision

from incision_planner import cli
from incision_planner.apps.local_graph import LocalGraph
from incision_planner.core.model import AdmittanceGains, CandidateGrid, Candidates, SimulationSettings
from incision_planner.core.scene import BUILTIN_SCENE_DIR, builtin_scene, enclosing_sphere, load_scene
from incision_planner.core.scene_checks import check_path_spacing, validate_scene
from incision_planner.core.trajectory import minimum_jerk
from incision_planner.core.validation import (
    MIN_TUMOUR_RADIUS,
    SceneInputError,
    check_points,
    check_poses,
    check_same_frame,
    check_tumour,
)
from incision_planner.ros import topics
from incision_planner.ros.convert import array_to_cloud, array_to_pose_array, pose_array_to_array

SCENE = builtin_scene()


def _line(n: int, step_m: float, step_rad: float = 0.0) -> np.ndarray:
    """n poses along x, step_m apart, rotating about z by step_rad per pose; shape (n, 7)."""
    ang = step_rad * np.arange(n)
    zeros = np.zeros(n)
    return np.column_stack([step_m * np.arange(n), zeros, zeros, zeros, zeros, np.sin(ang / 2), np.cos(ang / 2)])


def _error(check: Callable[[], object]) -> SceneInputError:
    with pytest.raises(SceneInputError) as err:
        check()
    return err.value


# ---------------------------------------------------------------------------------------------- path spacing
def test_the_peak_factor_is_the_peak_of_the_minimum_jerk_law() -> None:
    # ds/dtau = 30 tau^2 (1 - tau)^2, largest at tau = 1/2: 30 / 16 = 1.875
    duration = 7.0
    peak = max(minimum_jerk(t, duration)[1] for t in np.linspace(0.0, duration, 7001)) * duration
    assert peak == pytest.approx(30 / 16, rel=1e-12)


@pytest.mark.parametrize("k1", [250.0, 1000.0, 4000.0])
def test_spacing_limit_from_the_gain_and_the_pose_rate(k1: float) -> None:
    # 201 poses over 4 s, minimum jerk: peak index rate 1.875 * 200 / 4 = 93.75 poses/s. The target may move one
    # resolution step (1 cm, 0.2 rad) per closed-loop time constant 1 / sqrt(k1), so a gap may be at most
    # min(0.01, sqrt(k1) * 0.01 / 93.75) m and min(0.2, sqrt(k1) * 0.2 / 93.75) rad.
    n, duration, dt = 201, 4.0, 0.002
    rate = 1.875 * (n - 1) / duration
    lin = min(0.01, math.sqrt(k1) * 0.01 / rate)
    ang = min(0.2, math.sqrt(k1) * 0.2 / rate)
    gains = AdmittanceGains(k1=k1)
    check_path_spacing(_line(n, 0.99 * lin), duration, dt, gains)
    error = _error(lambda: check_path_spacing(_line(n, 1.01 * lin), duration, dt, gains))
    assert error.field == "path.poses[1]" and f"(max {lin:.4g} m for {n} poses over 4 s)" in error.reason
    check_path_spacing(_line(n, 0.0, 0.99 * ang), duration, dt, gains)
    error = _error(lambda: check_path_spacing(_line(n, 0.0, 1.01 * ang), duration, dt, gains))
    assert error.field == "path.poses[1]" and f"(max {ang:.4g} rad for {n} poses" in error.reason


def test_the_trackability_message_gives_the_speeds_and_the_step() -> None:
    # k1 = 250: sqrt(k1) * 1 cm = 0.158 m/s; 2 mm gaps at 93.75 poses/s move at 0.1875 m/s, 0.375 mm per 2 ms step
    error = _error(lambda: check_path_spacing(_line(201, 0.002), 4.0, 0.002, AdmittanceGains(k1=250.0)))
    assert "moves at 0.188 m/s (peak), faster than the PD law tracks (sqrt(k1) * 0.01 = 0.158 m/s; " \
           "0.000375 m per 0.002 s step)" in error.reason
    assert str(error).endswith("too far apart for the step size, resample the path")


def test_validate_scene_takes_the_gain_and_the_step_from_the_scene_settings() -> None:
    # the built-in path: 361 poses over 10 s, 67.5 poses/s at the peak; its largest gap is 0.19 mm. A scene whose
    # k1 puts the bound below that gap: sqrt(k1) * 0.01 / 67.5 < 1.9e-4 m <=> k1 < 1.64.
    gaps = np.linalg.norm(np.diff(SCENE.path_poses[:, :3], axis=0), axis=1)
    k1 = (0.9 * gaps.max() * 67.5 / 0.01) ** 2
    assert validate_scene(SCENE) == []
    soft = replace(SCENE, settings=replace(SCENE.settings, gains=replace(SCENE.settings.gains, k1=k1)))
    error = _error(lambda: validate_scene(soft))
    assert error.field.startswith("path.poses[") and "PD law" in error.reason
    # the step size in the message is the scene's dt
    coarse = replace(soft, settings=replace(soft.settings, dt=0.005))
    assert "per 0.005 s step" in _error(lambda: validate_scene(coarse)).reason


def test_spacing_rejects_a_step_longer_than_the_path() -> None:
    error = _error(lambda: check_path_spacing(_line(3, 0.001), 0.5, 1.0, AdmittanceGains()))
    assert str(error) == "path.dt: 1.0 is not in (0, duration_s = 0.5]"


# ---------------------------------------------------------------------------------------------- arrays
def test_points_must_be_finite_n_by_3() -> None:
    assert check_points(np.zeros((0, 3)), "forbidden").shape == (0, 3)
    assert str(_error(lambda: check_points(np.zeros((4, 2)), "forbidden"))) == \
        "forbidden: shape (4, 2), expected (N, 3)"
    points = np.zeros((5, 3))
    points[3, 1] = -np.inf
    assert str(_error(lambda: check_points(points, "forbidden"))) == "forbidden[3].y: non-finite value (-inf)"


@pytest.mark.parametrize(("row", "column", "value"), [(0, 0, np.nan), (4, 2, np.inf), (2, 4, np.nan),
                                                       (3, 6, -np.inf)])
def test_a_non_finite_pose_reads_the_same_from_an_array_and_from_a_message(row: int, column: int,
                                                                          value: float) -> None:
    poses = _line(6, 0.001)
    poses[row, column] = value
    core = _error(lambda: check_poses(poses))
    message = _error(lambda: pose_array_to_array(array_to_pose_array(poses, "base")))
    component = ("position.x", "position.y", "position.z", "orientation.x", "orientation.y", "orientation.z",
                 "orientation.w")[column]
    assert core.field == f"path.poses[{row}].{component}" and core.reason == f"non-finite value ({value})"
    assert str(core) == str(message)


def test_zero_quaternion_and_too_few_poses_read_the_same_from_an_array_and_from_a_message() -> None:
    poses = _line(6, 0.001)
    poses[5, 3:] = 0.0
    core = _error(lambda: check_poses(poses))
    assert str(core) == "path.poses[5].orientation: zero quaternion (norm 0), not a rotation"
    assert str(core) == str(_error(lambda: pose_array_to_array(array_to_pose_array(poses, "base"))))
    one = _line(1, 0.0)
    assert str(_error(lambda: check_poses(one))) == "path.poses: only 1 pose, a path needs at least 2"
    assert str(_error(lambda: check_poses(one))) == str(_error(
        lambda: pose_array_to_array(array_to_pose_array(one, "base"))))
    assert str(_error(lambda: check_poses(np.zeros((0, 7))))) == "path.poses: empty, a path needs at least 2 poses"


def test_a_candidate_region_must_be_in_the_scene_frame() -> None:
    check_same_frame("candidates", "", "base_link")  # unset: accepted
    check_same_frame("candidates", "base_link", "base_link")
    assert str(_error(lambda: check_same_frame("candidates", "camera", "base_link"))) == \
        "candidates.header.frame_id: 'camera' differs from the scene frame 'base_link'"


def test_candidates_and_grids_are_checked_when_built() -> None:
    assert str(_error(lambda: Candidates.from_points(np.array([[0.0, np.nan, 0.0]])))) == \
        "candidates: non-finite coordinates"
    assert str(_error(lambda: Candidates.from_points(np.zeros((0, 3))))) == \
        "candidates: expected shape (K >= 1, 3), got (0, 3)"
    assert str(_error(lambda: CandidateGrid(step=0.0))) == "grid.step: must be positive, got 0.0"
    assert str(_error(lambda: CandidateGrid(i_range=(3, 1)))) == "grid.i_range: empty range [3, 1]"
    assert str(_error(lambda: CandidateGrid(axis_2=(0.0, 2.0, 0.0)))) == \
        "grid.axis_1/axis_2: the axes must be non-zero and not parallel"
    assert isinstance(_error(lambda: CandidateGrid(origin=(math.inf, 0.0, 0.0))), ValueError)


# ---------------------------------------------------------------------------------------------- the tumour
def test_the_enclosing_sphere_needs_four_points() -> None:
    # four points of the unit sphere about c: the least-squares sphere through them is exact
    c = np.array([0.1, -0.2, 0.3])
    points = c + np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]])
    centre, radius = enclosing_sphere(points)
    np.testing.assert_allclose(centre, c, atol=1e-12)
    assert radius == pytest.approx(1.0, abs=1e-12)
    error = _error(lambda: enclosing_sphere(points[:3]))
    assert str(error) == "tumour: need at least 4 points (T, 3) to fit a sphere, got (3, 3)"


def _disc(centre: np.ndarray, radius: float, normal: np.ndarray) -> np.ndarray:
    """A flat disc of points: its centre, and rings up to the rim at ``radius``, 12 angles each (every point has
    its mirror image through the centre)."""
    u = np.cross(normal, [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(normal / np.linalg.norm(normal), u)
    angles = np.arange(12) * (2 * np.pi / 12)
    rings = [centre + r * (np.cos(a) * u + np.sin(a) * v) for r in (0.25 * radius, radius) for a in angles]
    return np.array([centre, *rings])


def test_defect6_degenerate_tumour_clouds_get_their_enclosing_sphere() -> None:
    """Issue 13 defect 6: coincident, collinear and coplanar clouds have no least-squares sphere (its
    minimum-norm solution put the centre ~0.5 m away); each gets the sphere about its bounding box's centre
    that encloses it (at least MIN_TUMOUR_RADIUS), with a note."""
    c = np.array([-0.41, -0.11, 0.71])  # the built-in tumour's centre, away from the origin
    notes: list[str] = []
    centre, radius = enclosing_sphere(np.tile(c, (4, 1)), notes)  # 4 identical points
    np.testing.assert_allclose(centre, c, atol=1e-15)
    assert radius == MIN_TUMOUR_RADIUS
    assert "4 points are coincident" in notes[0] and "raised to the minimum 0.001 m" in notes[1]

    notes = []
    centre, radius = enclosing_sphere(_disc(c, 0.005, np.array([0.3, -0.2, 1.0])), notes)  # a 1 cm disc
    np.testing.assert_allclose(centre, c, atol=1e-12)
    assert radius == pytest.approx(0.005, abs=1e-12)
    assert len(notes) == 1 and "are coplanar" in notes[0]

    notes = []
    a, b = c, c + np.array([0.012, -0.016, 0.0])  # a 2 cm segment
    centre, radius = enclosing_sphere(a + np.linspace(0.0, 1.0, 9)[:, None] * (b - a), notes)
    np.testing.assert_allclose(centre, (a + b) / 2, atol=1e-12)
    assert radius == pytest.approx(0.01, abs=1e-12)
    assert len(notes) == 1 and "are collinear" in notes[0]

    # a disc 1 um thick: the fit is full rank but its centre is far off the disc; every point stays enclosed in a
    # sphere no larger than the disc's
    disc = _disc(c, 0.005, np.array([0.0, 0.0, 1.0]))
    disc[1::2, 2] += 1e-6
    notes = []
    centre, radius = enclosing_sphere(disc, notes)
    assert np.all(np.linalg.norm(disc - centre, axis=1) <= radius + 1e-15)
    assert radius <= 0.005 + 1e-6 and "nearly flat" in notes[0]

    notes = []
    enclosing_sphere(c + np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]]), notes)
    assert notes == []  # a sphere's points: the fit, no note


def test_the_tumour_sphere_must_be_finite() -> None:
    check_tumour(np.zeros(3), 0.0)
    assert str(_error(lambda: check_tumour([0.0, np.nan, 0.0], 0.01))) == \
        "tumour: its enclosing sphere is not finite (centre [0.0, nan, 0.0], radius 0.01): coordinates out of range"
    assert "radius inf" in str(_error(lambda: check_tumour(np.zeros(3), math.inf)))


def test_a_scene_file_without_a_tumour_centre_fits_the_sphere_to_its_cloud(tmp_path: Path) -> None:
    # 200 points of a sphere of radius 1.2 cm about c (the golden-angle spiral covers it evenly)
    c, r, n = np.array([-0.4, -0.1, 0.7]), 0.012, 200
    z = 1 - 2 * (np.arange(n) + 0.5) / n
    phi = np.arange(n) * math.pi * (3 - math.sqrt(5))
    cloud = c + r * np.column_stack([np.sqrt(1 - z**2) * np.cos(phi), np.sqrt(1 - z**2) * np.sin(phi), z])
    scene = load_scene(_scene_dir(tmp_path, tumour_cloud=cloud))
    np.testing.assert_allclose(scene.tumour_center, c, atol=1e-12)
    assert scene.tumour_radius == pytest.approx(r, abs=1e-12)


def test_validate_scene_notes_an_empty_forbidden_region() -> None:
    empty = replace(SCENE, forbidden=np.zeros((0, 3)))
    assert validate_scene(empty) == ["forbidden: empty cloud, no forbidden region (F_f = 0)"]


def test_the_built_in_scene_has_the_settings_the_derivations_assume() -> None:
    settings = SimulationSettings()
    assert (SCENE.settings.dt, SCENE.settings.gains.k1, SCENE.duration) == (settings.dt, 1000.0, 10.0)


# ---------------------------------------------------------------------------------------------- offline = service
def _scene_dir(tmp: Path, *, path: np.ndarray | None = None, tumour_cloud: np.ndarray | None = None) -> Path:
    """The built-in scene directory with its path and/or tumour cloud replaced. A replaced tumour cloud comes
    without a centre, so the sphere is fitted to it, as the planner does with the tumour topic."""
    out = tmp / "scene"
    shutil.copytree(BUILTIN_SCENE_DIR, out)
    spec = json.loads((out / "scene.json").read_text())
    if path is not None:
        np.save(out / spec["path"]["poses"], path)
    if tumour_cloud is not None:
        np.save(out / spec["tumour"]["cloud"], tumour_cloud)
        spec["tumour"] = {"cloud": spec["tumour"]["cloud"]}
        spec["params"].pop("rho")  # no radius either: the enclosing one, as the planner's tumour_radius = 0
    (out / "scene.json").write_text(json.dumps(spec))
    return out


def _jump(gap_m: float) -> np.ndarray:
    """The built-in path with poses 100.. moved so that pose 100 is gap_m from pose 99 (in its old direction)."""
    poses = SCENE.path_poses.copy()
    step = poses[100, :3] - poses[99, :3]
    poses[100:, :3] += (gap_m / np.linalg.norm(step) - 1.0) * step
    return poses


def _with(poses: np.ndarray, row: int, column: int, value: float) -> np.ndarray:
    out = poses.copy()
    out[row, column] = value
    return out


def _zero_quaternion() -> np.ndarray:
    poses = SCENE.path_poses.copy()
    poses[5, 3:] = 0.0
    return poses


#: name: (path, tumour cloud, start of the expected error); None = the built-in scene's
BAD_SCENES: dict[str, tuple[Callable[[], np.ndarray | None], Callable[[], np.ndarray | None], str]] = {
    # 6 mm > sqrt(1000) * 0.01 / (1.875 * 360 / 10) = 4.685 mm: trackability, not resolution
    "poses_too_far_apart_for_the_controller": (lambda: _jump(0.006), lambda: None,
                                               "path.poses[100]: 0.006 m from path.poses[99] (max 0.004685 m"),
    "poses_beyond_the_resolution": (lambda: _jump(0.05), lambda: None,
                                    "path.poses[100]: 0.05 m from path.poses[99] (max 0.004685 m"),
    "tumour_of_three_points": (lambda: None, lambda: SCENE.tumour_cloud[:3],
                               "tumour: need at least 4 points (T, 3) to fit a sphere, got (3, 3)"),
    "tumour_out_of_range": (lambda: None, lambda: SCENE.tumour_cloud[:10] * 1e300,
                            "tumour: its enclosing sphere is not finite"),
    "non_finite_position": (lambda: _with(SCENE.path_poses, 7, 1, np.nan), lambda: None,
                            "path.poses[7].position.y: non-finite value (nan)"),
    "non_finite_orientation": (lambda: _with(SCENE.path_poses, 300, 6, -np.inf), lambda: None,
                               "path.poses[300].orientation.w: non-finite value (-inf)"),
    "zero_quaternion": (_zero_quaternion, lambda: None,
                        "path.poses[5].orientation: zero quaternion (norm 0), not a rotation"),
    "one_pose": (lambda: SCENE.path_poses[:1], lambda: None, "path.poses: only 1 pose, a path needs at least 2"),
}
# Mismatched frames do not apply offline: a scene directory has one frame_id.


@dataclass
class Planner:
    graph: LocalGraph
    client: Client

    def log_count(self, pattern: str) -> int:
        text = (self.graph.log_dir / "planner.log").read_text(errors="replace")
        return len(re.findall(pattern, text, re.MULTILINE))

    def publish(self, topic: str, msg: object, timeout_s: float = 60.0) -> None:
        """Publish (latched) and wait until the planner's log says it received it."""
        pattern = rf"received {re.escape(topics.qualified(topic))}$"  # the planner logs the name on the graph
        before = self.log_count(pattern)
        self.client.publish(topic, msg)
        deadline = time.monotonic() + timeout_s
        while self.log_count(pattern) <= before:
            if time.monotonic() > deadline:
                raise TimeoutError(f"the planner did not receive {topic} within {timeout_s} s")
            self.client.executor.spin_once(timeout_sec=0.05)


@pytest.fixture(scope="module")
def planner(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Planner]:
    """A planner (and a scorer; no worker: a bad scene is refused before any job)."""
    domain = private_domain()
    graph = LocalGraph(workers=0, log_dir=tmp_path_factory.mktemp("validation_logs"), env=graph_env(domain))
    graph.start()
    client = None
    try:
        client = Client(domain, f"validation_client_{domain}")
        client.wait_for_service()
        yield Planner(graph, client)
    finally:
        if client is not None:
            client.close()
        graph.stop()


@pytest.mark.graph
@pytest.mark.parametrize("case", sorted(BAD_SCENES))
def test_the_offline_plan_and_the_service_give_the_same_error(planner: Planner, case: str, tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    make_path, make_tumour, expected = BAD_SCENES[case]
    path, tumour = make_path(), make_tumour()

    code = cli.main(["--scene", str(_scene_dir(tmp_path, path=path, tumour_cloud=tumour)), "--quiet",
                     "--processes", "1"])
    stderr = capsys.readouterr().err
    assert code == 2, stderr
    assert stderr.startswith("incision_plan: ") and stderr.count("\n") == 1, stderr
    offline = stderr.removeprefix("incision_plan: ").rstrip("\n")
    assert offline.startswith(expected), offline

    frame = SCENE.frame_id
    planner.publish(topics.SCENE_FORBIDDEN, array_to_cloud(SCENE.forbidden, frame, dtype=np.float64))
    planner.publish(topics.SCENE_TUMOUR, array_to_cloud(SCENE.tumour_cloud if tumour is None else tumour, frame,
                                                        dtype=np.float64))
    planner.publish(topics.SCENE_PATH, array_to_pose_array(SCENE.path_poses if path is None else path, frame))
    answer = planner.client.call(PlanIncision.Request(), timeout_s=120)
    planner.graph.check_alive()
    assert not answer.success and answer.plan_id == ""
    assert answer.message == offline


@pytest.mark.graph
def test_the_built_in_scene_passes_both(planner: Planner, tmp_path: Path) -> None:
    """The rules do not refuse the built-in scene: offline (validate_scene on the loaded directory), and the
    service gets past them (it then fails for want of a simulator worker, not for the scene)."""
    assert validate_scene(load_scene(_scene_dir(tmp_path))) == []
    frame = SCENE.frame_id
    planner.publish(topics.SCENE_FORBIDDEN, array_to_cloud(SCENE.forbidden, frame, dtype=np.float64))
    planner.publish(topics.SCENE_TUMOUR, array_to_cloud(SCENE.tumour_cloud, frame, dtype=np.float64))
    planner.publish(topics.SCENE_PATH, array_to_pose_array(SCENE.path_poses, frame))
    answer = planner.client.call(PlanIncision.Request(), timeout_s=120)
    assert not answer.success and answer.plan_id, answer.message
    assert answer.message.startswith("no simulator worker available"), answer.message
