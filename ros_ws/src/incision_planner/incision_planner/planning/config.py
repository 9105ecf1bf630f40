"""The planner's parameters as a value, without ROS: their checks, and what each part of the planner takes of
them (the plan session's settings, the request intake's rules, the scene the scene topics fill in).

The node declares them as ROS parameters (:func:`..ros.params.declare_parameters`) and adds the bag writer's
disk bounds (:class:`..ros.planner_node.PlannerConfig`).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from ..core.model import Scene
from ..core.robots import robot_entry
from ..core.scene import apply_overrides
from .bounds import PLAN_SCENES, RequestBounds
from .intake import IntakeRules
from .session import SessionConfig

__all__ = ["PlannerSettings"]


@dataclass(frozen=True)
class PlannerSettings:
    """The planner's parameters (config/planner.yaml). Zero/empty means "the scene file's value".

    scene_file : scene.json whose settings (robot, tool, gains, dt, steps, seed, weights, grid) are the defaults.
    frame_id : frame every scene topic must be in ("" = any, as long as they agree).
    robot : "" or a name of the robot registry (core/robots.py).   steps, dt, path_duration_s : simulation overrides.
    tumour_radius : rho in metres (0 = the radius that encloses the tumour cloud).
    always_record : record every plan even when the request does not ask.
    bag_dir : the recording root: every bag goes inside it (a request's ``bag_dir`` names a directory in it,
        see :func:`.recording.resolve_bag_dir`).   allow_client_bag_dirs : whether a request may.
    max_bag_bytes, min_free_bytes : a bag's size limit and the free space its file system keeps (0 = none);
        recording stops when one is reached, and the answer says so.
    write_report : next to each recorded plan's bag, write its report (heat maps, 3-D trace, report.md).
    worker_timeout_s : heartbeat silence after which a worker is gone and its jobs re-assigned.
    job_timeout_s : a job out longer than this is re-assigned (0 = never).
    no_worker_timeout_s : fail a plan when no worker has been seen for this long.
    scorer_timeout_s : fail a plan when the scorer has not ranked it this long after the last result.
    plan_timeout_s : fail a plan that takes longer than this in all.
    max_outstanding : jobs a worker holds at once.
    max_attempts : runs of one candidate (re-runs after malformed or failed results, lost workers) before the
        plan fails naming it (0 = never give up).
    max_plans : plans run at once; further calls wait in line (each with the scene of its call). At most the
        workers' cache_plans and the plan-scene history (:data:`.bounds.PLAN_SCENES`), so every worker has every running
        plan's scene.
    max_candidates, max_path_poses, max_cloud_points, max_study_draws : the request bounds
        (:class:`.bounds.RequestBounds`).
    call_queue_depth : calls the service's DDS reader holds before the planner takes them (a burst beyond
        it would be dropped unanswered; rclpy's default is 10).
    """

    scene_file: str = ""
    frame_id: str = ""
    robot: str = ""
    steps: int = 0
    dt: float = 0.0
    path_duration_s: float = 0.0
    tumour_radius: float = 0.0
    always_record: bool = False
    write_report: bool = True
    bag_dir: str = "plans"
    allow_client_bag_dirs: bool = True
    max_bag_bytes: int = 1 << 30
    min_free_bytes: int = 1 << 30
    worker_timeout_s: float = 3.0
    job_timeout_s: float = 0.0
    no_worker_timeout_s: float = 10.0
    scorer_timeout_s: float = 10.0
    plan_timeout_s: float = 1800.0
    max_outstanding: int = 3
    max_attempts: int = 5
    max_plans: int = 8
    max_candidates: int = RequestBounds.max_candidates
    max_path_poses: int = RequestBounds.max_path_poses
    max_cloud_points: int = RequestBounds.max_cloud_points
    max_study_draws: int = RequestBounds.max_study_draws
    call_queue_depth: int = 1000

    def __post_init__(self) -> None:
        if self.robot:
            robot_entry(self.robot)  # raises naming the registry's robots
        for name in ("steps", "dt", "path_duration_s", "tumour_radius"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name}: must be >= 0, got {getattr(self, name)}")
        if not 1 <= self.max_plans <= PLAN_SCENES:
            raise ValueError(f"max_plans: must be in [1, {PLAN_SCENES}], got {self.max_plans}")
        if self.call_queue_depth < 1:
            raise ValueError(f"call_queue_depth: must be >= 1, got {self.call_queue_depth}")
        self.session()  # validates the life-cycle settings
        self.bounds()

    def session(self) -> SessionConfig:
        """The plan life cycle's settings: the parameters of the same names."""
        return SessionConfig(**{f.name: getattr(self, f.name) for f in fields(SessionConfig)})

    def bounds(self) -> RequestBounds:
        """The request bounds: the parameters of the same names."""
        return RequestBounds(**{f.name: getattr(self, f.name) for f in fields(RequestBounds)})

    def intake(self) -> IntakeRules:
        """What a request may ask: the bounds and the recording policy."""
        return IntakeRules(self.bounds(), self.bag_dir, self.allow_client_bag_dirs, self.always_record)

    def base_scene(self, scene: Scene) -> Scene:
        """What the scene topics leave to the scene file ``scene``: its settings, weights, default candidates,
        path duration and body (the arm stays out of it), with these overrides; no geometry, no frame."""
        s = apply_overrides(scene, steps=self.steps or None, dt=self.dt or None, robot=self.robot or None,
                            duration=self.path_duration_s or None)
        return Scene(name="scene topics", frame_id="", forbidden=np.zeros((0, 3)), tumour_center=np.zeros(3),
                     tumour_radius=0.0, path_poses=np.zeros((0, 7)), duration=s.duration, candidates=s.candidates,
                     settings=s.settings, weights=s.weights, body_vertices=scene.body_vertices,
                     body_faces=scene.body_faces)
