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
KUKA_LWR4_LIMITS_DEG = (170.0, 120.0, 170.0, 120.0, 170.0, 120.0, 170.0)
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
        URDF file (only for ``"urdf"``); ``"panda"`` is a shortcut for example-robot-data's Franka Panda.
    flange_frame : str
        URDF frame the tool is mounted on (only for ``"urdf"``).
    wrist_rpy : tuple of float, length 3
        Rotation (roll, pitch, yaw, radians) from the flange frame to the wrist frame ``{w}``, whose x axis is the
        shaft axis. The default Ry(-pi/2) puts ``x_w`` on the flange normal ``z``.
    """

    model: str = "kuka_lwr4plus"
    dh_d: tuple[float, ...] = KUKA_LWR4_DH_D
    dh_a: tuple[float, ...] = KUKA_LWR4_DH_A
    dh_alpha: tuple[float, ...] = KUKA_LWR4_DH_ALPHA
    urdf_path: str = ""
    flange_frame: str = ""
    wrist_rpy: tuple[float, float, float] = (0.0, -math.pi / 2, 0.0)

    def __post_init__(self) -> None:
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


def resolve_urdf(urdf_path: str) -> Path:
    """Map the shortcut ``"panda"`` to example-robot-data's Panda URDF; other values are file paths.

    The shortcut is how recorded settings (plan.json, the bag's plan scene) name the Panda's URDF, so that they
    stay valid on any host.
    """
    if urdf_path == "panda":
        return example_robot_data_dir() / "panda_description" / "urdf" / "panda.urdf"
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


ROBOTS: dict[str, RobotEntry] = {
    entry.name: entry
    for entry in (
        RobotEntry("kuka_lwr4plus", RobotSpec, KUKA_LWR4_SEED_Q,
                   "KUKA LWR4+ from its published DH parameters (the paper's robot)"),
        # The Panda's plans have always started from the KUKA's seed; it is kept so that their results are too.
        RobotEntry("panda", _panda, KUKA_LWR4_SEED_Q,
                   "Franka Panda, example-robot-data URDF, tool on the flange panda_link8"),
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
