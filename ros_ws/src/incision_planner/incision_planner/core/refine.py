"""A finer search than the paper's 1 cm grid: a dense grid of the same region, or coarse-to-fine refinement.

Both stay inside the surgeon's region: the rectangle of the candidate grid in its own plane (origin + u axis_1
+ v axis_2 with u, v between the grid's first and last rows). Refinement evaluates, round after round, the 8
neighbours at half the previous spacing around the ``top_k`` best feasible candidates found so far (a
derivative-free pattern search on the wall), and reports how much F improved over the grid's optimum and how
many rollouts it cost.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from .engines import RolloutFunction, reference_rollout
from .model import CandidateGrid, Candidates, PlanRanking, Scene
from .search import plan_scene, rank


@dataclass(frozen=True)
class RefinementSummary:
    """grid_best_f : F of the grid's optimum.  best_f : F after refinement.  improvement : relative decrease.
    rollouts : extra rollouts the refinement ran.  rounds : rounds done.  best_point : (3,) base frame."""

    grid_best_f: float | None
    best_f: float | None
    improvement: float
    rollouts: int
    rounds: int
    best_point: tuple[float, float, float] | None

    def to_json(self) -> dict[str, Any]:
        return {"grid_best_F": self.grid_best_f, "best_F": self.best_f, "improvement": self.improvement,
                "rollouts": self.rollouts, "rounds": self.rounds,
                "best_point": list(self.best_point) if self.best_point else None}


def dense_grid(grid: CandidateGrid, step: float) -> CandidateGrid:
    """The same region as ``grid`` sampled every ``step`` (e.g. 2 mm instead of the paper's 1 cm)."""
    if not (math.isfinite(step) and step > 0):
        raise ValueError(f"dense grid step: must be positive, got {step}")
    scale = grid.step / step
    # A small tolerance keeps the region's own edges (i_min * scale may be 4.999999 for 5).
    i_range = (math.ceil(grid.i_range[0] * scale - 1e-9), math.floor(grid.i_range[1] * scale + 1e-9))
    j_range = (math.ceil(grid.j_range[0] * scale - 1e-9), math.floor(grid.j_range[1] * scale + 1e-9))
    return replace(grid, step=step, i_range=i_range, j_range=j_range)


def _plane(grid: CandidateGrid) -> tuple[np.ndarray, np.ndarray, tuple[float, float], tuple[float, float]]:
    """(origin (3,), axes (3, 2), u bounds, v bounds) of the grid's region."""
    axes = np.column_stack([grid.axis_1, grid.axis_2]).astype(float)
    u = (grid.step * grid.i_range[0], grid.step * grid.i_range[1])
    v = (grid.step * grid.j_range[0], grid.step * grid.j_range[1])
    return np.asarray(grid.origin, dtype=float), axes, u, v


def refine(
    scene: Scene, plan: PlanRanking, grid: CandidateGrid, *, rollout: RolloutFunction = reference_rollout,
    rounds: int = 3, top_k: int = 3, processes: int = 1,
) -> tuple[PlanRanking, RefinementSummary]:
    """Coarse-to-fine search around ``plan``'s best feasible candidates (``plan`` is the plan of ``grid``).

    Returns the plan with the refinement's candidates appended (grid index [-1, -1]) and its summary.
    """
    if rounds < 0 or top_k < 1:
        raise ValueError(f"refine: need rounds >= 0 and top_k >= 1, got {rounds}, {top_k}")
    origin, axes, (u0, u1), (v0, v1) = _plane(grid)
    records = list(plan.candidates)
    grid_best = plan.optimal
    grid_best_f = grid_best.cost.f if grid_best is not None and grid_best.cost is not None else None
    seen = {tuple(np.round(r.point, 9)) for r in records}
    spacing = grid.step / 2
    extra = 0
    done = 0
    for _ in range(rounds):
        feasible = sorted((r for r in records if r.cost is not None), key=lambda r: r.cost.f)  # type: ignore[union-attr]
        if not feasible:
            break
        new: list[np.ndarray] = []
        for record in feasible[:top_k]:
            uv = np.linalg.lstsq(axes, record.point - origin, rcond=None)[0]
            for du in (-1, 0, 1):
                for dv in (-1, 0, 1):
                    u, v = uv[0] + du * spacing, uv[1] + dv * spacing
                    if (du, dv) == (0, 0) or not (u0 - 1e-12 <= u <= u1 + 1e-12 and v0 - 1e-12 <= v <= v1 + 1e-12):
                        continue
                    point = origin + axes @ np.array([u, v])
                    key = tuple(np.round(point, 9))
                    if key not in seen:
                        seen.add(key)
                        new.append(point)
        done += 1
        spacing /= 2
        if not new:
            continue
        batch = plan_scene(scene.with_candidates(Candidates.from_points(np.array(new))), rollout=rollout,
                           processes=processes)
        offset = len(records)
        records += [replace(r, candidate_id=offset + r.candidate_id) for r in batch.candidates]
        extra += len(new)
    best_id = rank(records)
    best = records[best_id] if best_id is not None else None
    best_f = best.cost.f if best is not None and best.cost is not None else None
    improvement = 0.0
    if grid_best_f and best_f is not None:
        improvement = (grid_best_f - best_f) / grid_best_f
    summary = RefinementSummary(
        grid_best_f=grid_best_f, best_f=best_f, improvement=improvement, rollouts=extra, rounds=done,
        best_point=tuple(float(x) for x in best.point) if best is not None else None,  # type: ignore[arg-type]
    )
    return replace(plan, candidates=tuple(records), optimal_id=best_id), summary
