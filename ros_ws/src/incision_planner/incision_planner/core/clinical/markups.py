"""3D Slicer markups (``.mrk.json``): point lists (port sites) and curves (paths), converted to RAS mm.

The markups schema: ``markups[k].type`` (``Fiducial``, ``Curve``, ``ClosedCurve``, ...), ``coordinateSystem``
(``LPS`` since Slicer 4.11, or ``RAS``), ``coordinateUnits`` (``mm``), ``controlPoints[i].position`` (3) and
``controlPoints[i].orientation`` (9 numbers, a row-major 3x3 whose *columns* are the point's axes: ``[o[0], o[3],
o[6]]`` is the x axis), in the file's coordinate system.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ..validation import SceneInputError
from .frames import UNIT_TO_M, check_rotation, to_ras

__all__ = ["Markups", "read_markups"]


@dataclass(frozen=True)
class Markups:
    """One markups node, patient frame (RAS), millimetres.

    kind : the markups ``type``.  points : (N, 3).  orientations : (N, 3, 3) columns = the point's axes in RAS, or
    None if the file has none.  frame : the file's coordinate system and unit, as converted (for scene.json).
    """

    kind: str
    points: NDArray[np.float64]
    orientations: NDArray[np.float64] | None
    frame: str


def read_markups(path: str | Path, kinds: tuple[str, ...] = ()) -> Markups:
    """The first markups node of ``path`` (of one of ``kinds`` if given), converted to RAS mm.

    Raises
    ------
    SceneInputError
        ``"<file>.markups[0].coordinateSystem: unknown coordinate system 'XYZ' ..."``, a missing field, no control
        points, a unit other than mm/m, an ``orientation`` that is not a rotation (det 1, orthonormal to 1e-6).
    """
    path = Path(path)
    if not path.is_file():
        raise SceneInputError(f"{path}", "no such file")
    try:
        spec = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise SceneInputError(f"{path.name}", f"not JSON: {error}") from error
    nodes = spec.get("markups") if isinstance(spec, dict) else None
    if not isinstance(nodes, list) or not nodes:
        raise SceneInputError(f"{path.name}.markups", "missing or empty")
    index = next((i for i, n in enumerate(nodes) if not kinds or (isinstance(n, dict) and n.get("type") in kinds)),
                 None)
    if index is None:
        have = [n.get("type") for n in nodes if isinstance(n, dict)]
        raise SceneInputError(f"{path.name}.markups", f"no node of type {' or '.join(kinds)} (have: {have})")
    node = nodes[index]
    if not isinstance(node, dict):
        raise SceneInputError(f"{path.name}.markups[{index}]", "expected an object")
    field = f"{path.name}.markups[{index}]"
    if "coordinateSystem" not in node:
        raise SceneInputError(f"{field}.coordinateSystem", "missing: the file must state LPS or RAS")
    system = node["coordinateSystem"]
    unit = node.get("coordinateUnits", "mm")
    if unit not in UNIT_TO_M:
        raise SceneInputError(f"{field}.coordinateUnits", f"unknown unit {unit!r} (expected mm or m)")
    controls = node.get("controlPoints") or []
    if not controls:
        raise SceneInputError(f"{field}.controlPoints", "no control points")
    try:
        positions = np.array([c["position"] for c in controls], dtype=float).reshape(-1, 3)
    except (KeyError, ValueError) as error:
        raise SceneInputError(f"{field}.controlPoints", f"every point needs a 3-number position: {error}") from error
    points = to_ras(positions, system, f"{field}.coordinateSystem") * (UNIT_TO_M[unit] / UNIT_TO_M["mm"])
    orientations = None
    if all("orientation" in c for c in controls):
        try:
            matrices = np.array([c["orientation"] for c in controls], dtype=float).reshape(-1, 3, 3)
        except ValueError as error:
            raise SceneInputError(f"{field}.controlPoints[].orientation", f"9 numbers per point: {error}") from error
        for i, matrix in enumerate(matrices):  # a reflection or a scale is a damaged file, not a pose
            check_rotation(matrix, f"{field}.controlPoints[{i}].orientation")
        # Columns are axes: each turns to RAS like a vector (F @ O); F is a proper rotation, O stays proper.
        orientations = np.einsum("ij,njk->nik", to_ras(np.eye(3), system, f"{field}.coordinateSystem"), matrices)
    return Markups(kind=str(node.get("type", "")), points=points, orientations=orientations,
                   frame=f"{path.name}: markups {node.get('type')} in {system}, {unit}, converted to RAS mm")
