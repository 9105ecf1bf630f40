"""The placement check: a frame or unit mistake (a mirrored mesh, a registration read the wrong way, millimetres
read as metres) turned into an error or a warning that names the likely cause, before a scene is written or planned.

:func:`placement_findings` measures where the scene's parts are relative to each other and to the arm;
:func:`check_placement` raises the first error (a :class:`~.validation.SceneInputError`) and returns the
warnings; :func:`common_failure` is the one line for a plan whose every candidate failed alike. The
rules and their tolerances: doc/design.md (The placement check). Base frame, metres.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from functools import lru_cache
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .chain import ChainSpec
from .model import Scene
from .validation import SceneInputError

__all__ = [
    "BODY_SURFACE_TOLERANCE_M",
    "MAX_SCENE_EXTENT_M",
    "MIN_SCENE_EXTENT_M",
    "Placement",
    "check_placement",
    "common_failure",
    "placement_findings",
    "with_mesh_hint",
]

#: A patient scene in the base frame spans less than this (metres); a larger one is mm read as m (1000x) ...
MAX_SCENE_EXTENT_M = 5.0
#: ... and more than this: a smaller one is m read as mm.
MIN_SCENE_EXTENT_M = 0.005
#: Port sites lie on the skin: a candidate farther than this from the body surface is not on it. Markups placed
#: on a CT's skin are within a voxel or two (1-2 mm) of the segmented surface, the surface within half a voxel of
#: the boundary; 5 mm leaves room for both and for a few mm of skin movement, and is below the centimetres to
#: decimetres a mirrored or misplaced mesh is off by (12 mm at least for the mirrored wall of the tests).
BODY_SURFACE_TOLERANCE_M = 0.005

_MIRRORED_HINT = "check the registration's fixed frame or the mesh frame (a mesh in LPS read as RAS?)"


@dataclass(frozen=True)
class Placement:
    """What the check found: ``errors`` (the scene cannot be right: (field, reason) pairs naming the part, e.g.
    ("candidates", "scene looks mirrored: candidates are 580 mm from ...")), ``warnings`` (a part is suspect) and
    the ``measures`` (m) they come from, for scene.json's record."""

    errors: tuple[tuple[str, str], ...] = ()
    warnings: tuple[str, ...] = ()
    measures: dict[str, Any] = field(default_factory=dict)


@lru_cache(maxsize=16)
def _reach(spec: ChainSpec) -> tuple[tuple[float, float, float], float, float]:
    """(shoulder (3,), the arm's reach of the shaft end from it, the articulated links' length), m: from the
    robot's model (its DH table or URDF, :meth:`~.chain.ToolChain.base_reach`)."""
    centre, radius = spec.build().base_reach()
    x, y, z = (float(v) for v in centre)
    return (x, y, z), float(radius), float(sum(spec.tool.link_lengths))


def _mm(metres: float) -> str:
    return f"{metres * 1e3:.0f} mm"


def _body_distances(scene: Scene) -> NDArray[np.float64]:
    """Distance (m) of each candidate to the body surface (its triangles), by python-fcl."""
    import fcl  # only scenes with a body need it

    from .collision import bvh_model

    body = fcl.CollisionObject(bvh_model(scene.body_vertices, scene.body_faces), fcl.Transform())
    distances = []
    for point in np.asarray(scene.candidates.points, dtype=float):
        probe = fcl.CollisionObject(fcl.Sphere(1e-12), fcl.Transform(point))
        distances.append(max(0.0, fcl.distance(body, probe, fcl.DistanceRequest(), fcl.DistanceResult())))
    return np.asarray(distances)


def _region_distances(scene: Scene, path: NDArray[np.float64]) -> dict[str, float]:
    """Least distance (m) of each forbidden region (by name, :meth:`~.model.Scene.region_of`) to the path."""
    from scipy.spatial import cKDTree

    tree = cKDTree(path)
    nearest, _ = tree.query(np.asarray(scene.forbidden, dtype=float))
    if len(scene.forbidden_regions):
        regions = np.asarray(scene.forbidden_regions)
        return {scene.region_of(int(np.flatnonzero(regions == r)[0])) or "the forbidden region":
                float(nearest[regions == r].min()) for r in np.unique(regions)}
    return {scene.region_of(0) or "the forbidden region": float(nearest.min())}


def _unit_errors(parts: Mapping[str, NDArray[np.float64]], measures: dict[str, Any]) -> list[tuple[str, str]]:
    """The size checks over the scene's ``parts`` (name -> (N, 3) points): the farthest point's part is named."""
    points = np.vstack(list(parts.values()))
    extent = float(np.linalg.norm(np.ptp(points, axis=0)))
    far = {name: float(np.max(np.linalg.norm(p, axis=1))) for name, p in parts.items() if len(p)}
    if not far:
        return []
    part = max(far, key=lambda name: far[name])
    farthest = far[part]
    measures["extent_m"], measures["farthest_from_base_m"] = extent, farthest
    if farthest > MAX_SCENE_EXTENT_M:
        return [(part, f"suspected unit mismatch: a point of the {part} is {farthest:.4g} m from the robot base, "
                       f"more than {MAX_SCENE_EXTENT_M} m (about 1000x too large: a translation in millimetres read "
                       "as metres? check the registration's unit)")]
    if extent > MAX_SCENE_EXTENT_M:
        return [("scene", f"suspected unit mismatch: the scene spans {extent:.4g} m in the base frame, more than "
                          f"{MAX_SCENE_EXTENT_M} m (about 1000x too large: millimetres read as metres? check the "
                          "registration's unit and the markups' coordinateUnits)")]
    if extent < MIN_SCENE_EXTENT_M:
        return [("scene", f"suspected unit mismatch: the scene spans {extent:.4g} m, less than "
                          f"{MIN_SCENE_EXTENT_M} m (metres read as millimetres?)")]
    return []


def placement_findings(scene: Scene) -> Placement:
    """Measure where the scene's parts are and judge it (see the module docstring and doc/design.md).

    Errors: the scene 1000x too large or too small; the path beyond the arm's reach from its shoulder (shaft-end
    reach from the robot model + the articulated links); the tumour sphere farther from the path than the whole
    tool (shaft + links: no link can ever press it); every candidate farther than
    :data:`BODY_SURFACE_TOLERANCE_M` from the body surface (when a body is given); every forbidden region farther
    from the path than the tool plus ``d_c`` (none can ever constrain the plan). Warnings: some candidates off the
    body surface, some regions out of the tool's reach.
    """
    path = np.asarray(scene.path_poses, dtype=float)[:, :3]
    candidates = np.asarray(scene.candidates.points, dtype=float)
    measures: dict[str, Any] = {}
    parts = {"path": path, "candidates": candidates, "forbidden": np.asarray(scene.forbidden, float).reshape(-1, 3),
             "tumour": np.asarray(scene.tumour_cloud, dtype=float).reshape(-1, 3)}
    errors = _unit_errors(parts, measures)
    if errors or not len(path):
        return Placement(tuple(errors), (), measures)
    warnings: list[str] = []
    shoulder, arm_reach, links = _reach(scene.settings.chain)
    tool_reach = scene.settings.chain.tool.shaft_length + links

    farthest = float(np.max(np.linalg.norm(path - np.asarray(shoulder), axis=1)))
    measures["path_from_shoulder_m"], measures["arm_reach_m"] = farthest, arm_reach + links
    if farthest > arm_reach + links:
        errors.append(("path", f"scene looks misplaced: the path is {_mm(farthest)} from the arm's shoulder, "
                               f"beyond its reach of {_mm(arm_reach + links)} (from the robot model); check the "
                               "registration's translation and unit, and the robot base"))

    if scene.tumour_radius > 0:
        gap = float(np.min(np.linalg.norm(path - np.asarray(scene.tumour_center), axis=1))) - scene.tumour_radius
        measures["tumour_from_path_m"], measures["tool_reach_m"] = gap, tool_reach
        if gap > tool_reach:
            errors.append(("tumour", f"scene looks misplaced: the tumour is {_mm(gap)} from the path, beyond the "
                                     f"tool's reach of {_mm(tool_reach)} (shaft + links: no link can press it); check "
                                     "the frames of the tumour and of the path (the markups' coordinateSystem, the "
                                     "registration)"))

    if len(scene.body_faces) and len(candidates):
        off = _body_distances(scene)
        measures["candidates_from_body_m"] = [float(off.min()), float(off.max())]
        far = off > BODY_SURFACE_TOLERANCE_M
        if far.all():
            errors.append(("candidates", f"scene looks mirrored: candidates are {_mm(float(off.min()))} from the "
                                         f"body surface (tolerance {_mm(BODY_SURFACE_TOLERANCE_M)}); {_MIRRORED_HINT}"))
        elif far.any():
            warnings.append(f"placement: {int(far.sum())} of {len(off)} candidates are more than "
                            f"{_mm(BODY_SURFACE_TOLERANCE_M)} from the body surface (up to {_mm(float(off.max()))}): "
                            "ports off the skin?")

    if len(scene.forbidden):
        reach = tool_reach + scene.settings.repulsion.d_c
        distances = _region_distances(scene, path)
        measures["regions_from_path_m"] = distances
        far_regions = {name: d for name, d in distances.items() if d > reach}
        text = ", ".join(f"{name!r} {_mm(d)}" for name, d in far_regions.items())
        if len(far_regions) == len(distances):
            errors.append(("forbidden", f"scene looks mirrored: the forbidden regions are out of the tool's reach of "
                                        f"the path ({text}; reach {_mm(reach)}: none can ever constrain the plan); "
                                        f"{_MIRRORED_HINT}"))
        elif far_regions:
            warnings.append(f"placement: forbidden region(s) out of the tool's reach of the path ({text}; reach "
                            f"{_mm(reach)}): they can never constrain the plan; check their frame")
    return Placement(tuple(errors), tuple(warnings), measures)


def check_placement(scene: Scene) -> list[str]:
    """The warnings of :func:`placement_findings`; its first error raised as a SceneInputError naming the part,
    e.g. ``"candidates: scene looks mirrored: candidates are 580 mm from the body surface (tolerance 5 mm); ..."``."""
    found = placement_findings(scene)
    if found.errors:
        raise SceneInputError(*found.errors[0])
    return list(found.warnings)


def with_mesh_hint(error: SceneInputError, scene: Scene,
                   flipped: Callable[[NDArray[np.float64]], NDArray[np.float64]]) -> SceneInputError:
    """``error`` (of :func:`check_placement`), told which file is mirrored when it can be: if the body mesh read in
    the other patient frame (``flipped``: base-frame vertices (V, 3) -> the same file's vertices had its x and y
    been read with the other sign, LPS <-> RAS, then registered) holds every candidate, the mesh's frame is the
    cause. Any other error comes back as it is."""
    if error.field != "candidates" or not error.reason.startswith("scene looks mirrored") or not len(scene.body_faces):
        return error
    off = _body_distances(replace(scene, body_vertices=flipped(np.asarray(scene.body_vertices, dtype=float))))
    if off.max() > BODY_SURFACE_TOLERANCE_M:
        return error
    return SceneInputError(error.field, f"{error.reason}; read with its x and y flipped (LPS <-> RAS) the body mesh "
                                        f"holds every candidate (within {_mm(float(off.max()))}): the mesh is in the "
                                        "other patient frame than it was read in")


#: The likeliest cause of every candidate failing for one reason (an Outcome label).
_CAUSES = {
    "violates_forbidden_region": "the anatomy is likely misplaced relative to the robot and the candidates (a "
                                 "mirrored scene: check the registration's fixed frame and the mesh frames)",
    "arm_body_collision": "the body mesh is likely in another frame than the candidates (a mirrored mesh: check the "
                          "mesh frame and the registration's fixed frame)",
    "unreachable": "the scene is likely out of the arm's workspace (check the registration's translation and unit, "
                   "and the robot base)",
    "ik_failed": "the path start is likely far from the candidates or behind them (check the path's frame)",
    "tracking_diverged": "the path is likely too fast or too coarse for the controller (check its duration and "
                         "spacing)",
    "joint_limit": "the candidates likely ask the arm to reach around itself (check the robot base and the scene's "
                   "side)",
    "joint_velocity_limit": "the path is likely too fast for the arm (check its duration)",
    "self_collision": "the candidates likely ask the arm to fold onto itself (check the robot base)",
}


def common_failure(rows: Sequence[Mapping[str, Any]]) -> str:
    """One line when every candidate of a plan (plan.json rows) failed for the same reason, with its likeliest
    cause (and the region most often touched, when the rows name regions); "" otherwise."""
    reasons = {row.get("reason") for row in rows}
    if not rows or len(reasons) != 1 or any(row.get("feasible") for row in rows):
        return ""
    reason = str(reasons.pop())
    regions = Counter(row.get("forbidden_region") for row in rows if row.get("forbidden_region"))
    where = f" (mostly {regions.most_common(1)[0][0]!r})" if regions else ""
    cause = _CAUSES.get(reason, "check the scene's frames and units")
    return f"every candidate ({len(rows)}) failed for one reason, {reason}{where}: {cause}"
