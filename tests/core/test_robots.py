"""The robot registry: one entry per named robot, read by the CLI, the planner's parameters and scene.json.

A toy robot registered here (the Panda URDF with the tool on another flange frame, and its own seed) must be
usable everywhere a robot name is, with no other file touched; an unknown name must be an error naming
``robot``. The overrides of CLI and planner are one function, ``core.scene.apply_overrides``.
"""

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from incision_planner.apps import plan as cli
from incision_planner.core.chain import ToolChain
from incision_planner.core.robots import (
    KUKA_LWR4_DH_ALPHA,
    KUKA_LWR4_DH_D,
    ROBOTS,
    RobotEntry,
    RobotSpec,
    resolve_urdf,
    robot_entry,
    robot_spec,
)
from incision_planner.core.scene import BUILTIN_SCENE_DIR, apply_overrides, builtin_scene, load_scene

TOY = "panda_hand"
# The Panda's "ready" pose (radians): any seed unlike the KUKA's shows where a plan's seed comes from.
TOY_SEED = (0.0, -math.pi / 4, 0.0, -3 * math.pi / 4, 0.0, math.pi / 2, math.pi / 4)
UNKNOWN = "robot: unknown robot 'x' (known: kuka_lwr4plus, panda, ur5, xarm7)"


def toy_spec() -> RobotSpec:
    return RobotSpec(model="urdf", urdf_path="panda", flange_frame="panda_hand")


@pytest.fixture
def toy(monkeypatch: pytest.MonkeyPatch) -> RobotEntry:
    entry = RobotEntry(TOY, toy_spec, TOY_SEED, "Panda, tool on the hand frame (a test robot)")
    monkeypatch.setitem(ROBOTS, TOY, entry)
    return entry


def scene_dir(tmp_path: Path, edit: dict) -> Path:
    """A copy of the built-in scene directory whose scene.json is updated by ``edit`` (top-level keys)."""
    out = tmp_path / "scene"
    out.mkdir()
    for path in BUILTIN_SCENE_DIR.glob("*.npy"):
        (out / path.name).symlink_to(path)
    spec = json.loads((BUILTIN_SCENE_DIR / "scene.json").read_text())
    spec.update(edit)
    (out / "scene.json").write_text(json.dumps(spec))
    return out


def without_arm_seed() -> dict:
    initial = json.loads((BUILTIN_SCENE_DIR / "scene.json").read_text())["initial_configuration"]
    return {"initial_configuration": {k: v for k, v in initial.items() if k != "seed_q"}}


# ---------------------------------------------------------------------------------------------- the registry
def test_the_registry_holds_the_kuka_and_the_panda() -> None:
    assert sorted(ROBOTS) == ["kuka_lwr4plus", "panda", "ur5", "xarm7"]
    kuka = robot_spec("kuka_lwr4plus")
    assert kuka.model == "kuka_lwr4plus"
    # the published DH table of the LWR4+ (metres, radians)
    assert kuka.dh_d == (0.3105, 0.0, 0.4, 0.0, 0.39, 0.0, 0.078) == KUKA_LWR4_DH_D
    assert kuka.dh_alpha == KUKA_LWR4_DH_ALPHA == tuple(s * math.pi / 2 for s in (1, -1, 1, -1, 1, -1, 0))
    panda = robot_spec("panda")
    assert (panda.model, panda.urdf_path, panda.flange_frame) == ("urdf", "panda", "panda_link8")
    assert RobotSpec.panda() == panda
    for name, entry in ROBOTS.items():
        assert entry.name == name and entry.description
    # the seeds the plans have always used: scene.json's seed_q for both robots
    scene_seed = tuple(json.loads((BUILTIN_SCENE_DIR / "scene.json").read_text())["initial_configuration"]["seed_q"])
    assert ROBOTS["kuka_lwr4plus"].seed_q == ROBOTS["panda"].seed_q == scene_seed
    assert builtin_scene().settings.seed_q[:7] == scene_seed


def test_an_unknown_robot_is_an_error_naming_robot(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(ValueError) as error:
        robot_spec("x")
    assert str(error.value) == UNKNOWN
    with pytest.raises(ValueError) as error:
        robot_entry("x")
    assert str(error.value) == UNKNOWN
    with pytest.raises(ValueError) as error:
        load_scene(scene_dir(tmp_path, {"robot": {"model": "x"}}))
    assert str(error.value) == UNKNOWN
    with pytest.raises(ValueError) as error:
        apply_overrides(builtin_scene(), robot="x")
    assert str(error.value) == UNKNOWN
    # the offline plan: the scene's unknown robot as any scene error; the option's as argparse does
    assert cli.main(["--scene", str(tmp_path / "scene"), "--quiet"]) == 2
    assert capsys.readouterr().err.strip() == f"incision_plan: {UNKNOWN}"
    with pytest.raises(SystemExit) as exit_:
        cli.build_parser().parse_args(["--robot", "x"])
    assert exit_.value.code == 2
    assert "--robot: invalid choice: 'x'" in capsys.readouterr().err


def test_the_planner_validates_its_robot_parameter_against_the_registry(toy: RobotEntry) -> None:
    from incision_planner.ros.planner_node import PlannerConfig

    assert PlannerConfig(robot=TOY).robot == TOY
    assert PlannerConfig(robot="").robot == ""
    with pytest.raises(ValueError) as error:
        PlannerConfig(robot="x")
    assert str(error.value) == "robot: unknown robot 'x' (known: kuka_lwr4plus, panda, panda_hand, ur5, xarm7)"


# ---------------------------------------------------------------------------------------------- a toy robot
def test_a_registered_robot_is_a_scene_json_model(toy: RobotEntry, tmp_path: Path) -> None:
    scene = load_scene(scene_dir(tmp_path, {"robot": {"model": TOY}, **without_arm_seed()}))
    assert scene.settings.chain.robot == toy_spec()
    scene_qa = json.loads((BUILTIN_SCENE_DIR / "scene.json").read_text())["initial_configuration"]["seed_qa"]
    assert scene.settings.seed_q == (*TOY_SEED, *scene_qa)  # the entry's arm seed, the scene's tool seed


def test_a_registered_robot_is_a_cli_robot(toy: RobotEntry, tmp_path: Path) -> None:
    args = cli.build_parser().parse_args(["--robot", TOY])
    scene = cli.scene_from_args(args)
    assert scene.settings.chain.robot == toy_spec()
    assert scene.settings.seed_q == (*TOY_SEED, *builtin_scene().settings.seed_q[7:])
    out = tmp_path / "plan.json"
    code = cli.main(["--robot", TOY, "--steps", "20", "--grid=-0.29,-0.0944,0.75:0.01:1-1:1-1", "--processes", "1",
                     "--engine", "reference", "--quiet", "--json", str(out)])
    assert code == 0
    settings = json.loads(out.read_text())["settings"]
    assert settings["robot"]["flange_frame"] == "panda_hand"
    assert settings["seed_q"][:7] == pytest.approx(TOY_SEED, abs=0)


def _urdf_joint_to(child: str) -> tuple[np.ndarray, np.ndarray]:
    """(rpy, xyz) of the URDF joint whose child link is ``child``, read from the Panda's file."""
    for joint in ET.parse(resolve_urdf("panda")).getroot().iter("joint"):
        if joint.find("child").get("link") == child:
            origin = joint.find("origin")
            return (np.array([float(v) for v in origin.get("rpy").split()]),
                    np.array([float(v) for v in origin.get("xyz").split()]))
    raise AssertionError(f"no joint to {child}")


def test_the_toy_flange_reaches_the_kinematics(toy: RobotEntry) -> None:
    """The wrist of the toy is the Panda's moved by the fixed link8 -> hand joint of the URDF."""
    rpy, xyz = _urdf_joint_to("panda_hand")
    assert rpy[0] == rpy[1] == 0.0  # a rotation about z only: R = Rz(yaw)
    c, s = math.cos(rpy[2]), math.sin(rpy[2])
    R_hand = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    pitch = -math.pi / 2  # the default wrist_rpy: {w} is the flange frame rotated by Ry(-pi/2)
    R_wrist = np.array([[math.cos(pitch), 0.0, math.sin(pitch)], [0.0, 1.0, 0.0],
                        [-math.sin(pitch), 0.0, math.cos(pitch)]])
    panda, hand = ToolChain(robot_spec("panda")), ToolChain(robot_spec(TOY))
    assert hand.arm_joint_names == panda.arm_joint_names
    rng = np.random.default_rng(3)
    for _ in range(5):
        q = rng.uniform(-1.0, 1.0, panda.dof)
        a, b = panda.kinematics(q), hand.kinematics(q)
        R_flange = a.R_w @ R_wrist.T
        np.testing.assert_allclose(b.p_w, a.p_w + R_flange @ xyz, atol=1e-12)
        np.testing.assert_allclose(b.R_w, R_flange @ R_hand @ R_wrist, atol=1e-12)


# ---------------------------------------------------------------------------------------------- overrides
def test_apply_overrides_changes_only_what_it_is_given() -> None:
    scene = builtin_scene()
    same = apply_overrides(scene)  # a Scene holds arrays: compare what the overrides may change
    assert (same.settings, same.weights, same.duration) == (scene.settings, scene.weights, scene.duration)
    changed = apply_overrides(scene, steps=123, dt=0.001, duration=7.5, weights={"w_x": 5.0})
    assert (changed.settings.steps, changed.settings.dt, changed.duration) == (123, 0.001, 7.5)
    assert changed.weights.w_x == 5.0
    assert (changed.weights.w_tau, changed.weights.w_a, changed.weights.w_delta) == (
        scene.weights.w_tau, scene.weights.w_a, scene.weights.w_delta)
    assert changed.settings.chain == scene.settings.chain and changed.settings.seed_q == scene.settings.seed_q
    with pytest.raises(ValueError, match="weights: unknown weight 'w_y'"):
        apply_overrides(scene, weights={"w_y": 1.0})
    with pytest.raises(ValueError, match=r"simulation\.steps"):
        apply_overrides(scene, steps=0)


def test_cli_and_planner_agree_on_the_kuka(tmp_path: Path) -> None:
    """``--robot kuka_lwr4plus`` on a Panda scene gives the KUKA (the CLI used to keep the scene's robot)."""
    panda_scene = scene_dir(tmp_path, {"robot": {"model": "panda"}})
    assert load_scene(panda_scene).settings.chain.robot == robot_spec("panda")
    args = cli.build_parser().parse_args(["--scene", str(panda_scene), "--robot", "kuka_lwr4plus"])
    assert cli.scene_from_args(args).settings.chain.robot == RobotSpec()
    assert apply_overrides(load_scene(panda_scene), robot="kuka_lwr4plus").settings.chain.robot == RobotSpec()


def test_the_panda_override_keeps_the_built_in_numbers() -> None:
    """The built-in scene with ``--robot panda``: the Panda, and the seed of scene.json as before."""
    scene = cli.scene_from_args(cli.build_parser().parse_args(["--robot", "panda"]))
    assert scene.settings.chain.robot == robot_spec("panda")
    assert scene.settings.seed_q == builtin_scene().settings.seed_q
    assert scene.settings.chain.tool == builtin_scene().settings.chain.tool


def test_a_urdf_robot_by_path_keeps_working(tmp_path: Path) -> None:
    urdf = str(resolve_urdf("panda"))
    scene = load_scene(scene_dir(tmp_path, {"robot": {"model": "urdf", "urdf_path": urdf,
                                                      "flange_frame": "panda_link8"}}))
    assert scene.settings.chain.robot == RobotSpec(model="urdf", urdf_path=urdf, flange_frame="panda_link8")
    assert ToolChain(scene.settings.chain.robot).n == 7
