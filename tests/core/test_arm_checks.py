"""The checks a real arm needs: joint position / velocity limits, arm-body and self collision, any URDF arm.

Expected values come from geometry: hand-computed margins of a constructed trajectory, limits narrowed in a
test URDF around the configuration the IK finds, a box placed on the arm's elbow (found by forward kinematics)
or far from the arm, the KUKA folded onto its own base.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import trimesh

from incision_planner.core.chain import ToolChain
from incision_planner.core.collision import DH_LINK_RADIUS_M, ArmCollision
from incision_planner.core.engines import check_arm, reference_rollout
from incision_planner.core.limits import limit_report
from incision_planner.core.model import Candidates, Outcome, Scene
from incision_planner.core.robots import (
    KUKA_LWR4_LIMITS_DEG,
    KUKA_LWR4_VELOCITY_LIMITS_DEG_S,
    ROBOTS,
    RobotSpec,
    resolve_urdf,
)
from incision_planner.core.scene import BUILTIN_SCENE_DIR, apply_overrides, builtin_scene, load_scene
from incision_planner.core.search import plan_scene
from incision_planner.core.validation import SceneInputError, check_body_mesh

STEPS = 200  # a short rollout (0.4 s of the path) keeps these tests fast; the checks run on its 20 samples
CANDIDATE = 19  # grid index (4, 2): feasible in the built-in plan


@pytest.fixture(scope="module")
def short_scene() -> Scene:
    return apply_overrides(builtin_scene(), steps=STEPS)


@pytest.fixture(scope="module")
def kuka_result(short_scene: Scene):
    return reference_rollout(short_scene, short_scene.candidates.points[CANDIDATE], short_scene.settings)


# ------------------------------------------------------------------------------------------------ limits
def test_the_margins_of_a_constructed_trajectory_are_the_hand_values() -> None:
    times = np.array([0.0, 0.1, 0.2])
    q = np.array([[0.0, 0.5], [0.1, 0.5], [0.3, 0.55]])
    lower, upper = np.array([-1.0, -1.0]), np.array([1.0, 0.6])
    # joint 1 comes closest to its upper limit: 0.6 - 0.55 = 0.05 rad
    # speeds: joint 0 1.0 then 2.0 rad/s, joint 1 0 then 0.5 rad/s; spare 1.5 - 2.0 = -0.5 rad/s
    report = limit_report(times, q, lower, upper, np.array([1.5, 1.0]))
    assert report.position_margin_rad == pytest.approx(0.05, abs=1e-15)
    assert report.position_violation is None
    assert report.velocity_margin_rad_s == pytest.approx(-0.5, abs=1e-12)
    assert report.velocity_violation == (2, 0)  # reached at the third sample, joint 0
    beyond = limit_report(times, q, lower, np.array([1.0, 0.52]), np.array([np.inf, np.inf]))
    assert beyond.position_margin_rad == pytest.approx(-0.03, abs=1e-15)
    assert beyond.position_violation == (2, 1)
    assert beyond.velocity_margin_rad_s == math.inf and beyond.velocity_violation is None


def test_the_kuka_has_its_datasheet_limits() -> None:
    chain = ToolChain(RobotSpec())
    np.testing.assert_allclose(chain.upper_limits[:7], np.radians(KUKA_LWR4_LIMITS_DEG))
    np.testing.assert_allclose(chain.arm_velocity_limits, np.radians(KUKA_LWR4_VELOCITY_LIMITS_DEG_S))
    assert KUKA_LWR4_VELOCITY_LIMITS_DEG_S == (110.0, 110.0, 128.0, 128.0, 204.0, 184.0, 184.0)


def test_the_built_in_candidate_keeps_inside_the_kuka_limits(short_scene, kuka_result) -> None:
    assert kuka_result.outcome is Outcome.FEASIBLE
    assert 0.0 < kuka_result.joint_limit_margin_rad < math.radians(170.0)
    assert 0.0 < kuka_result.joint_velocity_margin_rad_s <= math.radians(204.0)
    # nor do its links meet (the optional self-collision check)
    checked = check_arm(short_scene, replace(short_scene.settings, self_collision=True), kuka_result)
    assert checked.outcome is Outcome.FEASIBLE


def _on_urdf(short_scene: Scene, urdf: str) -> Scene:
    """The short built-in scene on a URDF arm (the xArm7, whose seed reaches the built-in scene)."""
    robot = RobotSpec(model="urdf", urdf_path=urdf, flange_frame="link7")
    settings = replace(short_scene.settings, chain=replace(short_scene.settings.chain, robot=robot),
                       seed_q=(*ROBOTS["xarm7"].seed_q, *short_scene.settings.seed_q[-2:]))
    return replace(short_scene, settings=settings)


def _xarm_urdf(tmp_path: Path, joint: str, lower: float, upper: float, velocity: float) -> str:
    text = resolve_urdf("xarm7").read_text()
    pattern = re.compile(rf'(<joint name="{joint}" type="revolute">.*?)<limit [^>]*/>', re.S)
    text, count = pattern.subn(
        lambda m: f'{m.group(1)}<limit effort="50.0" lower="{lower!r}" upper="{upper!r}" velocity="{velocity!r}"/>',
        text, count=1)
    assert count == 1
    path = tmp_path / f"xarm7_{joint}.urdf"
    path.write_text(text)
    return str(path)


@pytest.fixture(scope="module")
def xarm_result(short_scene: Scene):
    scene = apply_overrides(short_scene, robot="xarm7")
    return reference_rollout(scene, scene.candidates.points[CANDIDATE], scene.settings)


def test_a_joint_narrowed_below_the_start_is_excluded_with_joint_limit(tmp_path, short_scene, xarm_result) -> None:
    assert xarm_result.outcome is Outcome.FEASIBLE
    q4 = float(xarm_result.q0[3])
    # joint4's upper limit 0.01 rad below where the IK puts it (the IK does not see limits): excluded at step 0
    scene = _on_urdf(short_scene, _xarm_urdf(tmp_path, "joint4", q4 - 1.0, q4 - 0.01, 3.14))
    result = reference_rollout(scene, scene.candidates.points[CANDIDATE], scene.settings)
    np.testing.assert_allclose(result.q0, xarm_result.q0, atol=1e-12)
    assert result.outcome is Outcome.JOINT_LIMIT
    assert result.reason_text.startswith("step 0 (t = 0.000 s): joint4 at ")
    assert result.joint_limit_margin_rad <= -0.01 + 1e-12
    # the check can be turned off: the margin is still reported
    off = check_arm(scene, replace(scene.settings, check_joint_limits=False),
                    replace(result, outcome=Outcome.FEASIBLE, reason_text=""))
    assert off.outcome is Outcome.FEASIBLE and off.joint_limit_margin_rad == result.joint_limit_margin_rad


def test_a_joint_slower_than_the_path_is_excluded_with_joint_velocity_limit(tmp_path, short_scene,
                                                                           xarm_result) -> None:
    q = xarm_result.joint_positions[:, :7]
    speeds = np.abs(np.diff(q, axis=0)) / np.diff(xarm_result.times)[:, None]
    joint = int(np.argmax(speeds.max(axis=0)))  # the joint that moves most must be given a lower speed
    limit = 0.5 * float(speeds[:, joint].max())
    scene = _on_urdf(short_scene, _xarm_urdf(tmp_path, f"joint{joint + 1}", -6.28, 6.28, limit))
    result = reference_rollout(scene, scene.candidates.points[CANDIDATE], scene.settings)
    assert result.outcome is Outcome.JOINT_VELOCITY_LIMIT
    assert f"joint{joint + 1} moves at" in result.reason_text
    assert result.joint_velocity_margin_rad_s == pytest.approx(limit - speeds[:, joint].max(), rel=1e-9)


# --------------------------------------------------------------------------------------------- collision
def _box(centre: np.ndarray, size: float) -> trimesh.Trimesh:
    return trimesh.creation.box(extents=(size, size, size), transform=trimesh.transformations.translation_matrix(
        centre))


def _with_body(scene: Scene, mesh: trimesh.Trimesh) -> Scene:
    return replace(scene, body_vertices=np.asarray(mesh.vertices, float), body_faces=np.asarray(mesh.faces))


def _elbow(settings, q: np.ndarray) -> np.ndarray:
    """The KUKA's elbow: the origin of joint 4 (forward kinematics), base frame."""
    chain = settings.chain.build()
    pin.forwardKinematics(chain.model, chain.data, q)
    return chain.data.oMi[4].translation.copy()


def test_a_body_through_the_elbow_excludes_the_candidate_and_moved_away_does_not(short_scene, kuka_result) -> None:
    point = short_scene.candidates.points[CANDIDATE]
    elbow = _elbow(short_scene.settings, kuka_result.q0)
    hit = reference_rollout(_with_body(short_scene, _box(elbow, 0.05)), point, short_scene.settings)
    assert hit.outcome is Outcome.ARM_BODY_COLLISION
    assert hit.reason_text.startswith("step 0 (t = 0.000 s): arm link link_") and "body mesh" in hit.reason_text
    # 0.5 m beyond the elbow, away from the base: no link within reach of the box (links are 0.13 m across)
    away = elbow + 0.5 * elbow / np.linalg.norm(elbow)
    clear = reference_rollout(_with_body(short_scene, _box(away, 0.05)), point, short_scene.settings)
    assert clear.outcome is Outcome.FEASIBLE
    assert clear.joint_limit_margin_rad == kuka_result.joint_limit_margin_rad


def test_only_the_tool_passes_the_incision(short_scene, kuka_result) -> None:
    """A 2 cm box around the incision holds the shaft, which is not an arm link: the candidate stays."""
    point = short_scene.candidates.points[CANDIDATE]
    state = short_scene.settings.chain.build().kinematics(kuka_result.q0)
    # the flange (= the wrist, no mounting offset) is farther from the box than the wrist capsule's radius
    assert np.linalg.norm(point - state.p_w) > DH_LINK_RADIUS_M + 0.02
    result = reference_rollout(_with_body(short_scene, _box(point, 0.02)), point, short_scene.settings)
    assert result.outcome is Outcome.FEASIBLE


def test_the_kuka_folded_onto_its_base_touches_itself() -> None:
    arm = ArmCollision(ToolChain(RobotSpec()))
    # upper arm horizontal (q2 = 90 deg) and the forearm folded back (q4 = 175 deg): the wrist ends 0.4 -
    # 0.39 cos(5 deg) = 0.011 m from the base column's axis, inside its 0.065 m radius
    arm.pose(np.radians([0.0, 90.0, 0.0, 175.0, 0.0, 0.0, 0.0, 0.0, 0.0]))
    assert arm.self_contact() is not None
    arm.pose(np.zeros(9))  # stretched upright: no two non-adjacent links meet
    assert arm.self_contact() is None


def test_a_scene_json_body_mesh_is_read_in_metres(tmp_path: Path, short_scene, kuka_result) -> None:
    out = tmp_path / "scene"
    out.mkdir()
    for path in BUILTIN_SCENE_DIR.glob("*.npy"):
        (out / path.name).symlink_to(path)
    spec = json.loads((BUILTIN_SCENE_DIR / "scene.json").read_text())
    spec["body_mesh"] = "body.stl"
    (out / "scene.json").write_text(json.dumps(spec))
    box = _box(_elbow(short_scene.settings, kuka_result.q0), 0.05)
    box.export(out / "body.stl")
    scene = load_scene(out)
    assert scene.body_vertices.shape == (8, 3) and scene.body_faces.shape == (12, 3)
    scene = apply_overrides(scene, steps=STEPS)
    result = reference_rollout(scene, scene.candidates.points[CANDIDATE], scene.settings)
    assert result.outcome is Outcome.ARM_BODY_COLLISION
    box.apply_scale(1000.0)  # the same box in millimetres
    box.export(out / "body.stl")
    with pytest.raises(SceneInputError, match=r"^body_mesh: .* m across .* in millimetres\?"):
        load_scene(out)
    (out / "body.stl").unlink()
    with pytest.raises(SceneInputError, match=r"^body_mesh: no such file"):
        load_scene(out)


def test_a_bad_body_mesh_names_the_field() -> None:
    with pytest.raises(SceneInputError, match=r"^body_mesh\.faces: vertex index 3 outside the 3 vertices"):
        check_body_mesh(np.eye(3), np.array([[0, 1, 3]]))
    with pytest.raises(SceneInputError, match=r"^body_mesh\.vertices: shape \(3, 2\)"):
        check_body_mesh(np.zeros((3, 2)), np.array([[0, 1, 2]]))
    check_body_mesh(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64))  # no body


# ------------------------------------------------------------------------------------------- any URDF arm
@pytest.mark.parametrize("robot", ["ur5", "xarm7"])
def test_an_example_robot_data_arm_plans_the_built_in_scene(short_scene, robot) -> None:
    scene = apply_overrides(short_scene, robot=robot)
    result = reference_rollout(scene, scene.candidates.points[CANDIDATE], scene.settings)
    assert result.q0 is not None  # the IK start was found
    assert result.outcome is Outcome.FEASIBLE, result.reason_text
    assert result.max_rcm_error_m <= 1e-5
    assert result.joint_limit_margin_rad > 0.0 and result.joint_velocity_margin_rad_s > 0.0
    # a plan of every 6th candidate (100 steps): an optimum, and every feasible candidate holds the RCM
    few = apply_overrides(scene, steps=100).with_candidates(Candidates.from_points(scene.candidates.points[::6]))
    plan = plan_scene(few, rollout=reference_rollout)
    assert plan.optimal is not None
    for record in plan.candidates:
        if record.feasible:
            assert record.max_rcm_error_m <= 1e-5


def test_the_base_pose_moves_the_whole_chain() -> None:
    """A base at T in the scene: every frame of the chain is T times the frame of the base-frame chain."""
    rpy, xyz = (0.1, -0.2, 0.3), (0.2, -0.1, 0.05)
    T = pin.SE3(pin.rpy.rpyToMatrix(np.array(rpy)), np.array(xyz))
    for spec in (RobotSpec(), RobotSpec(model="urdf", urdf_path="ur5", flange_frame="tool0")):
        plain, moved = ToolChain(spec), ToolChain(replace(spec, base_xyz=xyz, base_rpy=rpy))
        q = np.linspace(-0.5, 0.7, plain.dof)
        a, b = plain.kinematics(q), moved.kinematics(q)
        np.testing.assert_allclose(b.p_e, T.act(a.p_e), atol=1e-12)
        np.testing.assert_allclose(b.R_e, T.rotation @ a.R_e, atol=1e-12)
        np.testing.assert_allclose(b.J_e[3:], T.rotation @ a.J_e[3:], atol=1e-12)


def test_the_tool_mounting_offsets_the_wrist_on_the_flange() -> None:
    plain, mounted = ToolChain(RobotSpec()), ToolChain(RobotSpec(mount_xyz=(0.0, 0.0, 0.05)))
    q = np.linspace(-0.5, 0.7, plain.dof)
    a, b = plain.kinematics(q), mounted.kinematics(q)
    # the flange normal z is the shaft axis x_w (wrist_rpy = Ry(-pi/2)): the wrist moves 5 cm along it
    np.testing.assert_allclose(b.p_w, a.p_w + 0.05 * a.x_w, atol=1e-12)
    np.testing.assert_allclose(b.p_e, a.p_e + 0.05 * a.x_w, atol=1e-12)


def test_scene_json_spells_the_base_pose_mounting_and_checks(tmp_path: Path) -> None:
    from incision_planner.core.scene import settings_from_json, settings_to_json

    robot = {"model": "ur5", "base_xyz": [0.1, 0.0, -0.2], "base_rpy": [0.0, 0.0, 1.5], "mount_xyz": [0, 0, 0.02]}
    spec = {"robot": robot, "arm_checks": {"velocity_limits": False, "self_collision": True}}
    settings, weights = settings_from_json(spec)
    assert settings.chain.robot == replace(ROBOTS["ur5"].build(), base_xyz=(0.1, 0.0, -0.2), base_rpy=(0.0, 0.0, 1.5),
                                           mount_xyz=(0.0, 0.0, 0.02))
    assert (settings.check_joint_limits, settings.check_velocity_limits, settings.self_collision) == (True, False, True)
    assert settings_from_json(settings_to_json(settings, weights)) == (settings, weights)
    with pytest.raises(ValueError, match=r"^robot\.base_xyz: expected 3 finite numbers"):
        settings_from_json({"robot": {"model": "ur5", "base_xyz": [0.0, 1.0]}})
