"""A PlanIncision call's intake, without ROS: the checked call (:class:`PlanCall`) that a plan runs on."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from ..core.scene import Scene
from .study_driver import StudySpec

__all__ = ["PlanCall"]


@dataclass(frozen=True)
class PlanCall:
    """One PlanIncision call, validated: what its plan runs on and where it is recorded.

    plan_id : the plan's name.
    scene : the plan's scene in the base frame ``scene.frame_id``, metres: clouds, path, candidates, the
        simulation settings and the weights it is scored with.
    override_weights : the request's weights replace the scorer's.
    dropped_points : NaN/Inf points dropped from the scene clouds.
    notes : non-fatal findings for the answer.
    called_at : ``time.monotonic()`` when the call arrived, s (the answer's planning time counts from it).
    bag : the plan's bag directory; None when the plan is not recorded.
    study : the studies the call asks for (none by default), run after the ranking.
    """

    plan_id: str
    scene: Scene
    override_weights: bool
    dropped_points: int
    notes: tuple[str, ...]
    called_at: float
    bag: Path | None
    study: StudySpec = field(default_factory=StudySpec)
