"""Which manipulator carries the tool: :class:`RobotSpec`, and ONE registry of named robots.

A named robot (the CLI's ``--robot``, the planner's ``robot`` parameter, scene.json's ``robot.model``) is exactly
one :class:`RobotEntry` of :data:`ROBOTS`: how to build its :class:`RobotSpec`, and the IK seed of its arm joints
that a plan starts from when the scene gives none. Adding a robot by name is adding one entry here.

A robot that has no name is given in scene.json by its URDF (``robot.model: "urdf"``, ``urdf_path``,
``flange_frame``); the kinematics of either kind are built by :class:`~incision_planner.core.chain.ToolChain`.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

# The KUKA LWR4+ published DH parameters (standard convention, T_i = Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i)).
KUKA_LWR4_DH_D = (0.3105, 0.0, 0.4, 0.0, 0.39, 0.0, 0.078)
KUKA_LWR4_DH_A = (0.0,) * 7
KUKA_LWR4_DH_ALPHA = (math.pi / 2, -math.pi / 2, math.pi / 2, -math.pi / 2, math.pi / 2, -math.pi / 2, 0.0)
# The KUKA LWR4+ axis data (KUKA Roboter GmbH, "LBR 4+ / LWR 4+" specification, axis data table): range of
# motion +-170/120/170/120/170/120/170 degrees and maximum speed 110/110/128/128/204/184/184 degrees/s of
# axes A1, A2, E1, A3, A4, A5, A6 (the DH model's joint_1 .. joint_7).
KUKA_LWR4_LIMITS_DEG = (170.0, 120.0, 170.0, 120.0, 170.0, 120.0, 170.0)
KUKA_LWR4_VELOCITY_LIMITS_DEG_S = (110.0, 110.0, 128.0, 128.0, 204.0, 184.0, 184.0)
# IK seed of the KUKA's 7 joints (radians) for the built-in scene's first path pose (scene.json's ``seed_q``).
KUKA_LWR4_SEED_Q = (-0.11, -0.61, 0.07, 1.64, 0.49, 1.0, 1.27)


@dataclass(frozen=True)
class RobotSpec:
    """Which manipulator carries the tool.

    Attributes
    ----------
    model : str
        ``"kuka_lwr4plus"`` (built from the DH parameters below) or ``"urdf"``.
    dh_d, dh_a, dh_alpha : tuple of float, length n
        Standard DH parameters (only for ``kuka_lwr4plus``), metres / radians.
    urdf_path : str
        URDF file (only for ``"urdf"``); a key of :data:`EXAMPLE_ROBOT_URDFS` (``"panda"``, ``"ur5"``, ...) is a
        shortcut for that URDF of example-robot-data.
    flange_frame : str
        URDF frame the tool is mounted on (only for ``"urdf"``).
    wrist_rpy : tuple of float, length 3
        Rotation (roll, pitch, yaw, radians) from the flange frame to the wrist frame ``{w}``, whose x axis is the
        shaft axis. The default Ry(-pi/2) puts ``x_w`` on the flange normal ``z``.
    base_xyz, base_rpy : tuple of float, length 3
        The robot's base pose in the scene frame: translation (m) and roll, pitch, yaw (rad) of the arm's root
        (the URDF root link, the DH frame {0}). Default identity: the scene frame is the robot base frame.
    mount_xyz : tuple of float, length 3
        Tool mounting offset: the wrist origin in the flange frame, metres (default: on the flange).
    """

    model: str = "kuka_lwr4plus"
    dh_d: tuple[float, ...] = KUKA_LWR4_DH_D
    dh_a: tuple[float, ...] = KUKA_LWR4_DH_A
    dh_alpha: tuple[float, ...] = KUKA_LWR4_DH_ALPHA
    urdf_path: str = ""
    flange_frame: str = ""
    wrist_rpy: tuple[float, float, float] = (0.0, -math.pi / 2, 0.0)
    base_xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    base_rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    mount_xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        for name in ("wrist_rpy", "base_xyz", "base_rpy", "mount_xyz"):
            value = getattr(self, name)
            if len(value) != 3 or not all(math.isfinite(float(v)) for v in value):
                raise ValueError(f"robot.{name}: expected 3 finite numbers, got {list(value)}")
        if self.model not in ("kuka_lwr4plus", "urdf"):
            raise ValueError(f"robot.model: unknown model {self.model!r} (expected 'kuka_lwr4plus' or 'urdf')")
        if self.model == "kuka_lwr4plus" and not (len(self.dh_d) == len(self.dh_a) == len(self.dh_alpha) > 0):
            raise ValueError("robot.dh_*: d, a and alpha must have the same non-zero length")
        if self.model == "urdf" and not self.urdf_path:
            raise ValueError("robot.urdf_path: required when robot.model is 'urdf'")

    @staticmethod
    def panda() -> RobotSpec:
        """The registry's ``"panda"``: the 7-dof Franka Panda of example-robot-data, tool on ``panda_link8``."""
        return robot_spec("panda")


def example_robot_data_dir() -> Path:
    """The robots/ folder of the example-robot-data wheel (it ships URDFs, no Python module)."""
    for entry in sys.path:
        candidate = Path(entry) / "cmeel.prefix" / "share" / "example-robot-data" / "robots"
        if candidate.is_dir():
            return candidate
    raise FileNotFoundError("example-robot-data is not installed (no cmeel.prefix/share/example-robot-data)")


# Shortcut -> URDF of example-robot-data 6.0.0 (relative to its robots/ folder): the serial arms it ships.
EXAMPLE_ROBOT_URDFS: dict[str, str] = {
    "panda": "panda_description/urdf/panda.urdf",
    "ur3": "ur_description/urdf/ur3_robot.urdf",
    "ur5": "ur_description/urdf/ur5_robot.urdf",
    "ur10": "ur_description/urdf/ur10_robot.urdf",
    "kinova_j2s6s200": "kinova_description/robots/kinova.urdf",
    "xarm7": "xarm_description/urdf/xarm7.urdf",
}


def resolve_urdf(urdf_path: str) -> Path:
    """Map a shortcut of :data:`EXAMPLE_ROBOT_URDFS` to that example-robot-data URDF; other values are file paths.

    The shortcuts are how recorded settings (plan.json, the bag's plan scene) name those URDFs, so that they
    stay valid on any host.
    """
    if urdf_path in EXAMPLE_ROBOT_URDFS:
        return example_robot_data_dir() / EXAMPLE_ROBOT_URDFS[urdf_path]
    path = Path(urdf_path)
    if not path.is_file():
        raise FileNotFoundError(f"robot.urdf_path: no such file {urdf_path!r}")
    return path


@dataclass(frozen=True)
class RobotEntry:
    """One named robot of the registry.

    Attributes
    ----------
    name : str
        The name the CLI (``--robot``), the planner (``robot``) and scene.json (``robot.model``) use.
    build : callable () -> RobotSpec
        Its robot specification.
    seed_q : tuple of float, length n
        Default IK start seed of the arm joints, radians (the tool joints' seed is the scene's).
    description : str
        One line for help texts.
    """

    name: str
    build: Callable[[], RobotSpec]
    seed_q: tuple[float, ...]
    description: str


def _panda() -> RobotSpec:
    return RobotSpec(model="urdf", urdf_path="panda", flange_frame="panda_link8")


def _example_arm(urdf: str, flange: str) -> Callable[[], RobotSpec]:
    """An example-robot-data arm whose flange frame's z axis is the flange normal (the default wrist_rpy)."""
    return lambda: RobotSpec(model="urdf", urdf_path=urdf, flange_frame=flange)


# IK seeds (radians) with which each arm reaches the built-in scene's path start through most of its candidates,
# the solutions inside the joint limits (found by a search over random seeds within the limits).
UR5_SEED_Q = (-4.08, -1.06, -1.14, 0.03, -0.45, 2.33)
XARM7_SEED_Q = (1.83, 0.96, 2.96, 1.51, -1.27, 1.63, -3.97)


ROBOTS: dict[str, RobotEntry] = {
    entry.name: entry
    for entry in (
        RobotEntry("kuka_lwr4plus", RobotSpec, KUKA_LWR4_SEED_Q,
                   "KUKA LWR4+ from its published DH parameters (the paper's robot)"),
        # The Panda's plans have always started from the KUKA's seed; it is kept so that their results are too.
        RobotEntry("panda", _panda, KUKA_LWR4_SEED_Q,
                   "Franka Panda, example-robot-data URDF, tool on the flange panda_link8"),
        RobotEntry("ur5", _example_arm("ur5", "tool0"), UR5_SEED_Q,
                   "Universal Robots UR5, example-robot-data URDF, tool on the flange tool0"),
        RobotEntry("xarm7", _example_arm("xarm7", "link7"), XARM7_SEED_Q,
                   "UFACTORY xArm7, example-robot-data URDF, tool on the flange link7"),
    )
}


def robot_entry(name: str) -> RobotEntry:
    """The registry entry called ``name``.

    Raises
    ------
    ValueError
        ``robot: unknown robot 'x' (known: ...)`` if no robot has that name.
    """
    entry = ROBOTS.get(name)
    if entry is None:
        raise ValueError(f"robot: unknown robot {name!r} (known: {', '.join(sorted(ROBOTS))})")
    return entry


def robot_spec(name: str) -> RobotSpec:
    """The :class:`RobotSpec` of the robot called ``name`` (see :func:`robot_entry` for the error)."""
    return robot_entry(name).build()
