"""A PlanIncision call's intake, without ROS: the request's checks and the checked values a plan runs on.

The message is converted in one place (:func:`..ros.messages.request_from_msg`); every check it makes is here:
the request bounds (:mod:`.bounds`: counted before anything is allocated), the studies' size
(:func:`.study_driver.check_study`) and the recording policy (:func:`.recording.resolve_bag_dir`). A check
that fails raises a ValueError naming the request field. The result is a :class:`PlanRequest`, and with the
plan's id and scene a :class:`PlanCall`.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

from ..core.metrics import CostWeights
from ..core.model import CandidateGrid, Candidates, Scene
from ..core.studies.uncertainty import NO_SIGMA_FIELD, NO_SIGMA_REASON
from .bounds import RequestBounds, RequestError, check_count
from .recording import resolve_bag_dir
from .study_driver import StudySpec, check_study

__all__ = ["IntakeRules", "PlanCall", "PlanRequest", "check_candidates", "checked_request", "grid_candidates"]


@dataclass(frozen=True)
class IntakeRules:
    """What the planner accepts of a request (its parameters of the same meaning).

    bounds : the request bounds.   bag_root : the recording root (the ``bag_dir`` parameter).
    allow_client_bag_dirs : a request may name a directory inside the root.   always_record : record every plan.
    """

    bounds: RequestBounds = field(default_factory=RequestBounds)
    bag_root: str = "plans"
    allow_client_bag_dirs: bool = True
    always_record: bool = False


def check_candidates(field_name: str, count: int, bounds: RequestBounds) -> None:
    """Refuse ``count`` candidates of ``field_name`` beyond ``max_candidates`` (a RequestError naming both)."""
    check_count(field_name, count, "candidates", bounds.max_candidates, "max_candidates")


def grid_candidates(grid: CandidateGrid, bounds: RequestBounds) -> Candidates:
    """The candidates of the request's grid, counted before any point is made (an int32-range grid would
    allocate 32 GiB): a RequestError naming ``request.grid`` beyond ``max_candidates``."""
    check_candidates("request.grid", grid.count, bounds)
    return grid.candidates()


@dataclass(frozen=True, eq=False)
class PlanRequest:
    """One PlanIncision request, checked (:func:`checked_request`).

    candidates : the plan's candidates, positions in the scene's base frame, m: the request's list or grid,
        else the scene's (the region topic's, else the scene file's).
    weights : the request's cost weights when it overrides them, else None (the scene's).
    study : the studies it asks for.
    bag_dir : where its bag goes (absolute, inside the recording root); None when the plan is not recorded.
    scene_inputs : the scene messages the call's scene was built from, as received (the node's values, opaque
        here): the plan's bag records them.
    """

    candidates: Candidates
    weights: CostWeights | None
    study: StudySpec
    bag_dir: Path | None
    scene_inputs: tuple[object, ...] = ()

    def call(self, plan_id: str, scene: Scene, dropped_points: int, notes: tuple[str, ...] | list[str],
             called_at: float) -> PlanCall:
        """The plan ``plan_id`` of this request on ``scene`` (the scene topics' scene): its candidates and weights
        replaced by the request's, its bag ``bag_dir / plan_id``."""
        weights = scene.weights if self.weights is None else self.weights
        return PlanCall(
            plan_id=plan_id, override_weights=self.weights is not None, notes=tuple(notes), called_at=called_at,
            scene=replace(scene, candidates=self.candidates, weights=weights, name=f"plan {plan_id}"),
            dropped_points=dropped_points, bag=None if self.bag_dir is None else self.bag_dir / plan_id,
            study=self.study, scene_inputs=self.scene_inputs,
        )


def checked_request(rules: IntakeRules, candidates: Candidates, weights: CostWeights | None, study: StudySpec,
                    record: bool, bag_dir: str) -> PlanRequest:
    """The request's value once its study fits the bounds for ``candidates`` (the plan's) and its ``bag_dir``
    (the request's field, "" for the root) is allowed; recorded when ``record`` or ``rules.always_record``.

    Raises
    ------
    RequestError
        ``uncertainty: every sigma is 0, ...`` (a study of nothing), ``request.uncertainty_draws`` /
        ``request.bases`` beyond ``max_study_draws`` rollouts, or ``request.bag_dir`` refused
        (:class:`.recording.BagDirError`), checked in that order.
    """
    if study.model is not None and not study.model.perturbs:
        raise RequestError(NO_SIGMA_FIELD, NO_SIGMA_REASON)
    check_study(study, len(candidates), rules.bounds)
    root = resolve_bag_dir(rules.bag_root, bag_dir, rules.allow_client_bag_dirs)  # checked even when not recording
    return PlanRequest(candidates=candidates, weights=weights, study=study,
                       bag_dir=root if record or rules.always_record else None)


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
    scene_inputs : the scene messages as received (:class:`PlanRequest`), for the plan's bag.
    """

    plan_id: str
    scene: Scene
    override_weights: bool
    dropped_points: int
    notes: tuple[str, ...]
    called_at: float
    bag: Path | None
    study: StudySpec = field(default_factory=StudySpec)
    scene_inputs: tuple[object, ...] = ()
