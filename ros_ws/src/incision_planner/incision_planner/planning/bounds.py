"""What one PlanIncision call may ask of the planner: bounded counts, checked before anything is allocated.

Every bound is a planner parameter (config/planner.yaml); a request beyond one is refused with a
:class:`RequestError` naming the request field (or scene topic) and the parameter, e.g.::

    request.grid: 18446744073709551616 candidates, more than max_candidates = 10000

A grid's count comes from its index ranges in Python integers (:attr:`~..core.model.CandidateGrid.count`: no
overflow, nothing allocated), so a GridSpec spanning the int32 range is refused at once instead of allocating
32 GiB.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

__all__ = ["PLAN_SCENES", "RequestBounds", "RequestError", "check_count", "check_sizes"]

#: Plan scenes the graph keeps (the plan-scene topic's history, ros/topics.py): the most plans in flight at once.
PLAN_SCENES = 16


class RequestError(ValueError):
    """A request the planner refuses; ``str()`` is ``"<field>: <reason>"``."""

    def __init__(self, field: str, reason: str) -> None:
        super().__init__(f"{field}: {reason}")
        self.field = field
        self.reason = reason


@dataclass(frozen=True)
class RequestBounds:
    """The most one call may ask (the planner parameters of the same names; every bound >= 1).

    max_candidates : candidates per call (a request's list or grid, or the region topic's points).
    max_path_poses : poses of the planned path topic.
    max_cloud_points : points of each scene cloud (forbidden region, tumour).
    max_study_draws : study rollouts per call: uncertainty draws x studied candidates, and bases x candidates
        (each bounded on its own; :func:`..planning.study_driver.check_study`).
    """

    max_candidates: int = 10_000
    max_path_poses: int = 100_000
    max_cloud_points: int = 1_000_000
    max_study_draws: int = 10_000

    def __post_init__(self) -> None:
        for name in ("max_candidates", "max_path_poses", "max_cloud_points", "max_study_draws"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}: must be >= 1, got {getattr(self, name)}")


def check_count(field: str, count: int, unit: str, limit: int, parameter: str) -> None:
    """Refuse ``count`` items (``unit``, e.g. "points") of ``field`` beyond ``limit``, the parameter ``parameter``.

    Raises
    ------
    RequestError
        ``"<field>: <count> <unit>, more than <parameter> = <limit>"``.
    """
    if count > limit:
        raise RequestError(field, f"{count} {unit}, more than {parameter} = {limit}")


def check_sizes(bounds: RequestBounds, *, clouds: Mapping[str, int], paths: Mapping[str, int],
                candidates: Mapping[str, int]) -> None:
    """Refuse a call whose inputs exceed the bounds; each mapping is ``{field or topic: count}``.

    clouds : points per scene cloud (max_cloud_points).   paths : poses per path (max_path_poses).
    candidates : candidates per source, the request's list, its grid or the region topic (max_candidates).

    Raises
    ------
    RequestError
        Naming the first field over its bound, e.g. ``"/scene/forbidden: 5000001 points, more than
        max_cloud_points = 1000000"``.
    """
    for field, count in clouds.items():
        check_count(field, count, "points", bounds.max_cloud_points, "max_cloud_points")
    for field, count in paths.items():
        check_count(field, count, "poses", bounds.max_path_poses, "max_path_poses")
    for field, count in candidates.items():
        check_count(field, count, "candidates", bounds.max_candidates, "max_candidates")
