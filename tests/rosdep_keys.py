"""THE table of the planner package's runtime dependencies: import name -> rosdep key, and how each key
resolves on Ubuntu 24.04 (the ROS image). Read by tests/test_package_xml.py (package.xml against the package's
imports) and tests/test_docker.py (the ROS image installs what package.xml names).

A new third-party import is one row of :data:`IMPORTS` and one ``<exec_depend>`` in package.xml; a key that
ros/rosdistro lacks is defined in rosdep/incision_planner.yaml (its resolution is read from there).
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import yaml

ROOT = Path(__file__).resolve().parent.parent
PROJECT_ROSDEP = ROOT / "rosdep" / "incision_planner.yaml"

# Top-level import name -> rosdep key. ROS packages are their own keys (package name = key).
IMPORTS: dict[str, str] = {
    # ROS 2 Jazzy packages (ros/rosdistro jazzy/distribution.yaml).
    "rclpy": "rclpy",
    "action_msgs": "action_msgs",
    "builtin_interfaces": "builtin_interfaces",
    "rcl_interfaces": "rcl_interfaces",
    "geometry_msgs": "geometry_msgs",
    "sensor_msgs": "sensor_msgs",
    "std_msgs": "std_msgs",
    "visualization_msgs": "visualization_msgs",
    "diagnostic_msgs": "diagnostic_msgs",
    "rosidl_parser": "rosidl_parser",
    "ament_index_python": "ament_index_python",
    "launch": "launch",
    "launch_ros": "launch_ros",
    "pinocchio": "pinocchio",  # released into Jazzy (ros-jazzy-pinocchio), the version requirements/ pins
    "incision_msgs_py": "incision_msgs_py",  # this workspace
    # System Python packages (rosdistro rosdep/python.yaml).
    "numpy": "python3-numpy",
    "yaml": "python3-yaml",
    "matplotlib": "python3-matplotlib",
    "tqdm": "python3-tqdm",  # the apps' progress bars (apps/progress.py)
    "numba": "python3-numba",
    "fcl": "python-fcl-pip",  # collision checking (pip python-fcl; depends on libfcl-dev)
    "trimesh": "python3-trimesh-pip",  # clinical meshes and PLY clouds
    "skimage": "python3-skimage",  # clinical label maps -> surfaces (marching cubes)
    "scipy": "python3-scipy",  # clinical point sampling (k-d tree)
    # No key in rosdistro: defined in rosdep/incision_planner.yaml.
    "mcap": "python3-mcap-pip",
    "nibabel": "python3-nibabel",
    "nrrd": "python3-pynrrd-pip",
}

# Runtime dependencies that are not imports: key -> what needs it.
RESOURCES: dict[str, str] = {
    "python3-example-robot-data-pip": "the Panda URDF, found on sys.path by core/robots.py",
    # bag/schema.py carries TFMessage's definition for the bags' /tf when the package is absent (no wheel)
    "tf2_msgs": "the tf2_msgs/msg/TFMessage type of a plan bag's /tf and /tf_static (ros2 bag play, RViz)",
}

# Runtime requirements of requirements/runtime.txt (pip distribution names, PEP 503-normalised) -> the
# rosdep key that provides them in a full ROS install.
DISTRIBUTIONS: dict[str, str] = {
    "pin": "pinocchio",
    "numpy": "python3-numpy",
    "pyyaml": "python3-yaml",
    "matplotlib": "python3-matplotlib",
    "tqdm": "python3-tqdm",
    "numba": "python3-numba",
    "llvmlite": "python3-numba",  # numba's compiler backend: comes with it
    "scipy": "python3-scipy",
    "scikit-image": "python3-skimage",
    "python-fcl": "python-fcl-pip",
    "trimesh": "python3-trimesh-pip",
    "mcap": "python3-mcap-pip",
    "example-robot-data": "python3-example-robot-data-pip",
    "nibabel": "python3-nibabel",
    "pynrrd": "python3-pynrrd-pip",
}

# Modules of the package that are not runtime code (build script).
BUILD_ONLY_MODULES = {"setuptools"}

# How rosdistro's non-ROS keys above resolve on Ubuntu (rosdep/python.yaml, ros/rosdistro at 8468e88c,
# 2026-08-22): ("apt", package) or ("pip", package).
ROSDISTRO_UBUNTU: dict[str, tuple[str, str]] = {
    "python3-numpy": ("apt", "python3-numpy"),
    "python3-yaml": ("apt", "python3-yaml"),
    "python3-matplotlib": ("apt", "python3-matplotlib"),
    "python3-tqdm": ("apt", "python3-tqdm"),
    "python3-numba": ("apt", "python3-numba"),
    "python3-skimage": ("apt", "python3-skimage"),
    "python3-scipy": ("apt", "python3-scipy"),
    "python3-pytest": ("apt", "python3-pytest"),
    "python-fcl-pip": ("pip", "python-fcl"),
    "python3-trimesh-pip": ("pip", "trimesh"),
}


class Resolution(NamedTuple):
    installer: str  # "apt" or "pip"
    package: str


def project_keys() -> dict[str, Resolution]:
    """The keys rosdep/incision_planner.yaml defines, resolved for Ubuntu."""
    data = yaml.safe_load(PROJECT_ROSDEP.read_text())
    keys: dict[str, Resolution] = {}
    for key, platforms in data.items():
        ubuntu = platforms["ubuntu"]
        if isinstance(ubuntu, list):
            (package,) = ubuntu
            keys[key] = Resolution("apt", package)
        else:
            (package,) = ubuntu["pip"]["packages"]
            keys[key] = Resolution("pip", package)
    return keys


def is_ros_package(key: str) -> bool:
    """ROS package keys are lower_snake_case package names; system keys carry a python3-/python- prefix."""
    return not key.startswith(("python3-", "python-", "lib"))


def resolve_ubuntu(key: str) -> Resolution:
    """What ``rosdep install`` installs for a key on Ubuntu 24.04 with ROS 2 Jazzy."""
    if is_ros_package(key):
        return Resolution("apt", "ros-jazzy-" + key.replace("_", "-"))
    if key in ROSDISTRO_UBUNTU:
        return Resolution(*ROSDISTRO_UBUNTU[key])
    own = project_keys()
    if key in own:
        return own[key]
    raise KeyError(f"rosdep key {key!r}: neither in rosdistro's table here nor in {PROJECT_ROSDEP.name}")
