"""ament_python package of the incision planner (built by colcon; see the repository README)."""

from __future__ import annotations

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "incision_planner"

setup(
    name=PACKAGE,
    version="0.2.0",
    packages=find_packages(exclude=["test", "tests"]),
    # The built-in scenes (scene.json + *.npy arrays) are read from the installed package.
    package_data={f"{PACKAGE}.core": ["data/*/*.json", "data/*/*.npy", "data/*/*.nii.gz", "data/*/*.tfm"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml", "schema/plan.schema.json"]),  # plan.json's JSON Schema
        # The nodes' parameters, and the viewers' RViz config and Foxglove layout of a plan bag.
        (f"share/{PACKAGE}/config", sorted(glob("config/*.yaml") + glob("config/*.rviz") + glob("config/*.json"))),
        (f"share/{PACKAGE}/launch", sorted(glob("launch/*.py"))),
    ],
    # Runtime dependencies (rclpy, numpy, pin, ...) are pinned in requirements/ at the repository root (or
    # come from package.xml / rosdep in a full ROS install): setup.py must not make easy_install fetch them.
    install_requires=["setuptools"],
    extras_require={"test": ["pytest", "hypothesis"]},
    zip_safe=False,
    maintainer="incision planner maintainers",
    maintainer_email="maintainers@incision-planner.org",
    description="Preoperative incision planning service (RCM-constrained robot + articulated tool).",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "planner = incision_planner.ros.planner_node:main",
            "simulator = incision_planner.ros.simulator_node:main",
            "scorer = incision_planner.ros.scorer_node:main",
            "replay = incision_planner.ros.replay_node:main",
            "recorder = incision_planner.ros.recording.node:main",
            "rescore = incision_planner.apps.rescore:main",
            "plan_client = incision_planner.apps.plan_client:main",
            "incision_plan = incision_planner.apps.plan:main",
            "scene_publisher = incision_planner.ros.scene_publisher_node:main",
            "incision_scene = incision_planner.apps.scene_build:main",
            # The 0.1 names, kept for one release (CHANGELOG.rst: 0.2.0 removes nothing, 0.3.0 removes them).
            "incision-plan = incision_planner.apps.plan:main",
            "incision-scene = incision_planner.apps.scene_build:main",
        ],
    },
)
