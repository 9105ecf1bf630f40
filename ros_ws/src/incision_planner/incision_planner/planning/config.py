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
from ..core.scene import BUILTIN_SCENE_DIR, apply_overrides
from .bounds import PLAN_SCENES, RequestBounds
from .intake import IntakeRules
from .parameters import param
from .session import SessionConfig

__all__ = ["PlannerSettings"]


@dataclass(frozen=True)
class PlannerSettings:
    """The planner's parameters (config/planner.yaml): each field's description, unit, range and whether a set
    at run time is applied are its :func:`.parameters.param` (README, Parameters). Zero/empty means "the scene
    file's value". ``max_plans`` is at most the plan-scene history (:data:`.bounds.PLAN_SCENES`), so every
    worker has every running plan's scene.
    """

    scene_file: str = param("", "scene.json whose settings (robot, tool, gains, dt, steps, seed, weights, grid) "
                                "are the defaults (\"\" = the built-in scene)")
    frame_id: str = param("", "frame every scene topic must be in (\"\" = any, as long as they agree)")
    robot: str = param("", "the arm: a name of the robot registry (core/robots.py), \"\" = the scene file's")
    steps: int = param(0, "integration steps N of every rollout (0 = the scene file's)", low=0)
    dt: float = param(0.0, "integration step (0 = the scene file's)", "s", low=0.0)
    path_duration_s: float = param(0.0, "duration t_o of the planned path (0 = the scene file's)", "s", low=0.0)
    tumour_radius: float = param(0.0, "tumour radius rho (0 = the radius that encloses the tumour cloud)", "m",
                                 low=0.0)
    always_record: bool = param(False, "record every plan, even when the request does not ask", runtime=True)
    write_report: bool = param(True, "with each recorded plan, write its report next to its bag")
    bag_dir: str = param("plans", "the recording root: every bag goes inside it")
    allow_client_bag_dirs: bool = param(True, "a request's bag_dir may name a directory inside the recording root",
                                        runtime=True)
    max_bag_bytes: int = param(1 << 30, "a bag's size limit (0 = none)", "bytes", low=0)
    min_free_bytes: int = param(1 << 30, "free space the recording root's file system keeps (0 = none)", "bytes",
                                low=0)
    worker_timeout_s: float = param(3.0, "heartbeat silence after which a worker is gone, its jobs re-assigned",
                                    "s", low=0.01)
    job_timeout_s: float = param(0.0, "a job out longer than this is re-assigned (0 = never)", "s", low=0.0)
    no_worker_timeout_s: float = param(10.0, "fail a plan when no worker has been seen for this long", "s",
                                       low=0.01, runtime=True)
    scorer_timeout_s: float = param(10.0, "fail a plan when the scorer has made no progress ranking it this long "
                                          "after its last result", "s", low=0.01, runtime=True)
    plan_timeout_s: float = param(1800.0, "fail a plan that takes longer than this in all", "s", low=0.01,
                                  runtime=True)
    max_outstanding: int = param(3, "jobs a worker holds at once", low=1)
    max_attempts: int = param(5, "runs of one candidate before the plan fails naming it (0 = never give up)",
                              low=0)
    max_plans: int = param(8, "plans run at once; further calls wait in line (<= the workers' cache_plans)",
                           low=1, high=PLAN_SCENES)
    max_candidates: int = param(RequestBounds.max_candidates, "candidates per call (a request's list or grid, or "
                                "the region topic's points)", low=1, runtime=True)
    max_path_poses: int = param(RequestBounds.max_path_poses, "poses of the planned path topic", low=1,
                                runtime=True)
    max_cloud_points: int = param(RequestBounds.max_cloud_points, "points of each scene cloud", low=1,
                                  runtime=True)
    max_study_draws: int = param(RequestBounds.max_study_draws, "study rollouts per call (draws x candidates, "
                                 "bases x candidates)", low=1, runtime=True)
    call_queue_depth: int = param(1000, "calls the service's DDS reader holds before the planner takes them",
                                  low=1)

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

    def scene_directory(self) -> str:
        """The scene directory the settings come from: ``scene_file``, else the built-in scene's."""
        return self.scene_file or str(BUILTIN_SCENE_DIR)

    def base_scene(self, scene: Scene) -> Scene:
        """What the scene topics leave to the scene file ``scene``: its settings, weights, default candidates,
        path duration and body (the arm stays out of it), with these overrides; no geometry, no frame."""
        s = apply_overrides(scene, steps=self.steps or None, dt=self.dt or None, robot=self.robot or None,
                            duration=self.path_duration_s or None)
        return Scene(name="scene topics", frame_id="", forbidden=np.zeros((0, 3)), tumour_center=np.zeros(3),
                     tumour_radius=0.0, path_poses=np.zeros((0, 7)), duration=s.duration, candidates=s.candidates,
                     settings=s.settings, weights=s.weights, body_vertices=scene.body_vertices,
                     body_faces=scene.body_faces)
