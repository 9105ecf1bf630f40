"""Base placement: a base pose is a rigid transform of the whole scene into the robot base frame; every
(base, candidate) pair is a rollout. Poses in metres and radians, base frame of the scene."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ..linalg import matrix_to_quat, quat_to_matrix
from ..model import CandidateRecord, Candidates, Outcome, RolloutResult, Scene
from ..search import record_from_rollout
from .common import vec3


@dataclass(frozen=True)
class BasePose:
    """A robot base pose in the planning frame (the frame the scene is given in): origin (3,) m, yaw about z (rad).

    The planning frame is the nominal base (``BasePose()`` leaves the scene as it is); a base on the floor beside
    the table is a translation and a yaw.
    """

    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "origin", vec3(self.origin, "base.origin"))
        if not math.isfinite(self.yaw):
            raise ValueError(f"base.yaw: must be finite, got {self.yaw}")

    def rotation(self) -> np.ndarray:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    def to_json(self) -> dict[str, Any]:
        return {"origin": list(self.origin), "yaw": self.yaw}


def scene_in_base(scene: Scene, base: BasePose) -> Scene:
    """The whole scene (clouds, tumour, body mesh, path, candidates, grid) in the frame of a robot at ``base``.

    Every point ``p`` of the planning frame becomes ``R^T (p - o)`` (R the base's yaw, o its origin), every
    orientation ``R^T R_p``; the robot, its seed and the settings are the same, so the costs are those of the
    robot placed at ``base``. Moving the base and the whole scene by the same rigid motion changes nothing.
    """
    R = base.rotation()
    o = np.asarray(base.origin)

    def points(p: np.ndarray) -> np.ndarray:
        return (np.asarray(p, dtype=float).reshape(-1, 3) - o) @ R

    poses = np.asarray(scene.path_poses, dtype=float).copy()
    poses[:, :3] = points(poses[:, :3])
    if base.yaw != 0.0:  # without a turn the orientations stay bit for bit (no quaternion round trip)
        poses[:, 3:] = [matrix_to_quat(R.T @ quat_to_matrix(q / np.linalg.norm(q))) for q in poses[:, 3:]]
    grid = scene.grid
    if grid is not None:
        grid = replace(grid, origin=vec3(points(np.asarray(grid.origin))[0], "grid.origin"),
                       axis_1=vec3(R.T @ np.asarray(grid.axis_1), "grid.axis_1"),
                       axis_2=vec3(R.T @ np.asarray(grid.axis_2), "grid.axis_2"))
    candidates = Candidates(points=points(scene.candidates.points), indices=scene.candidates.indices)
    return replace(
        scene, forbidden=points(scene.forbidden), tumour_center=points(scene.tumour_center)[0],
        tumour_cloud=points(scene.tumour_cloud), kidney_cloud=points(scene.kidney_cloud), path_poses=poses,
        candidates=candidates, grid=grid, body_vertices=points(scene.body_vertices),
    )


def base_grid(text: str) -> tuple[BasePose, ...]:
    """Base poses from ``X0:X1:NX,Y0:Y1:NY[,Z[,YAW_DEG]]`` (a grid on the floor, m and degrees) or from a list
    ``x,y,z[,yaw_deg];x,y,z...``.

    Raises
    ------
    ValueError
        ``--bases: ...`` naming what could not be read.
    """
    try:
        if ":" in text:
            parts = text.split(",")
            (x0, x1, nx), (y0, y1, ny) = (p.split(":") for p in parts[:2])
            z = float(parts[2]) if len(parts) > 2 else 0.0
            yaw = math.radians(float(parts[3])) if len(parts) > 3 else 0.0
            xs = np.linspace(float(x0), float(x1), int(nx))
            ys = np.linspace(float(y0), float(y1), int(ny))
            return tuple(BasePose(origin=(float(x), float(y), z), yaw=yaw) for x in xs for y in ys)
        poses = []
        for item in filter(None, (t.strip() for t in text.split(";"))):
            values = [float(v) for v in item.split(",")]
            if len(values) not in (3, 4):
                raise ValueError(f"a base is x,y,z[,yaw_deg], got {item!r}")
            poses.append(BasePose(origin=(values[0], values[1], values[2]),
                                  yaw=math.radians(values[3]) if len(values) == 4 else 0.0))
        if not poses:
            raise ValueError("no base pose")
        return tuple(poses)
    except ValueError as error:
        raise ValueError(f"--bases: expected X0:X1:NX,Y0:Y1:NY[,Z[,YAW_DEG]] or x,y,z[,yaw];..., got {text!r} "
                         f"({error})") from error


@dataclass(frozen=True)
class BaseStudy:
    """Every (base, candidate) pair: ``table[b][k]`` is candidate k's record from base b.

    ``best``: the (base index, candidate id) of the least F over every pair, None when nothing is feasible;
    ``unreachable``: the bases from which every candidate is unreachable or fails its IK.
    """

    bases: tuple[BasePose, ...]
    table: tuple[tuple[CandidateRecord, ...], ...]
    best: tuple[int, int] | None
    unreachable: tuple[int, ...]

    def to_json(self) -> dict[str, Any]:
        rows = []
        for b, (base, records) in enumerate(zip(self.bases, self.table, strict=True)):
            optimum = min((r for r in records if r.cost is not None), key=lambda r: r.cost.f,  # type: ignore[union-attr]
                          default=None)
            rows.append({
                "base": base.to_json(), "unreachable": b in self.unreachable,
                "optimal_candidate_id": optimum.candidate_id if optimum else None,
                "F": [r.cost.f if r.cost is not None else None for r in records],
                "reason": [r.outcome.label for r in records],
            })
        best = None
        if self.best is not None:
            b, k = self.best
            best = {"base_index": b, "base": self.bases[b].to_json(), "candidate_id": k,
                    "F": self.table[b][k].cost.f}  # type: ignore[union-attr]
        return {"best": best, "unreachable_bases": list(self.unreachable), "bases": rows}


_NO_REACH = (Outcome.UNREACHABLE, Outcome.IK_FAILED)


def summarize_bases(bases: Sequence[BasePose], table: Sequence[Sequence[CandidateRecord]]) -> BaseStudy:
    """The base study from its records (``table[b][k]``, as scored by ``search.record_from_rollout``)."""
    best: tuple[int, int] | None = None
    best_f = math.inf
    unreachable = []
    for b, records in enumerate(table):
        if all(r.outcome in _NO_REACH for r in records):
            unreachable.append(b)
        for r in records:
            if r.cost is not None and r.cost.f < best_f:
                best, best_f = (b, r.candidate_id), r.cost.f
    return BaseStudy(bases=tuple(bases), table=tuple(tuple(r) for r in table), best=best,
                     unreachable=tuple(unreachable))


def run_bases(
    scene: Scene, bases: Sequence[BasePose], *,
    run: Callable[[list[tuple[Scene, np.ndarray]]], list[RolloutResult]],
) -> BaseStudy:
    """Every candidate from every base (``len(bases) x K`` rollouts through ``run``), summarised."""
    return bases_from_rollouts(scene, bases, run([(s, point) for _, _, s, point in base_jobs(scene, bases)]))


def base_jobs(scene: Scene, bases: Sequence[BasePose]) -> list[tuple[int, int, Scene, np.ndarray]]:
    """Every rollout of a base study: ``(base number, candidate id, scene in that base's frame, incision point
    (3,) in that frame)``, base-major."""
    jobs: list[tuple[int, int, Scene, np.ndarray]] = []
    for b, base in enumerate(bases):
        moved = scene_in_base(scene, base)
        jobs.extend((b, k, moved, moved.candidates.points[k]) for k in range(len(scene.candidates)))
    return jobs


def bases_from_rollouts(scene: Scene, bases: Sequence[BasePose], outcomes: Sequence[RolloutResult]) -> BaseStudy:
    """The base study from the rollouts of :func:`base_jobs` (in its order), scored with the scene's weights."""
    k_count = len(scene.candidates)
    if len(outcomes) != len(bases) * k_count:
        raise ValueError(f"bases: {len(outcomes)} rollouts for {len(bases)} bases x {k_count} candidates")
    table = [[record_from_rollout(k, scene.candidates.indices[k], outcomes[b * k_count + k], scene.weights)
              for k in range(k_count)] for b in range(len(bases))]
    return summarize_bases(bases, table)
