"""Patient-frame conventions (RAS / LPS, millimetres) and the image-to-robot-base registration.

Conventions (doc/design.md, "Clinical inputs"): NIfTI affines map voxels to RAS; NRRD and DICOM use LPS; Slicer
markups state their ``coordinateSystem``. Every reader converts to RAS millimetres with :data:`LPS_TO_RAS`
(``diag(-1, -1, 1)``, its own inverse, a proper rotation: the same matrix turns points and axis vectors).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..validation import SceneInputError

__all__ = ["LPS_TO_RAS", "Registration", "read_registration", "to_ras"]

#: RAS = LPS_TO_RAS @ LPS (and back): x and y change sign.
LPS_TO_RAS: NDArray[np.float64] = np.diag([-1.0, -1.0, 1.0])

#: Scale factor to metres of each unit name a file may state.
UNIT_TO_M: dict[str, float] = {"mm": 1e-3, "m": 1.0}

#: A rotation part further than this from orthonormal is no rigid registration (a scale hides a unit mix-up).
_RIGID_TOLERANCE = 1e-6


def to_ras(points: NDArray[np.float64], coordinate_system: str, field: str) -> NDArray[np.float64]:
    """Points or axis vectors (N, 3) given in ``coordinate_system`` ("RAS" or "LPS", any case) -> RAS.

    Raises
    ------
    SceneInputError
        ``"<field>: unknown coordinate system 'XYZ' (expected RAS or LPS)"``.
    """
    system = str(coordinate_system).upper()
    if system == "RAS":
        return np.asarray(points, dtype=float)
    if system == "LPS":
        return np.asarray(points, dtype=float) @ LPS_TO_RAS.T
    raise SceneInputError(field, f"unknown coordinate system {coordinate_system!r} (expected RAS or LPS)")


@dataclass(frozen=True)
class Registration:
    """The rigid map from the patient frame (RAS, mm) to the robot base frame (metres).

    ``p_base = rotation @ p_ras * 1e-3 + translation_m``: ``rotation`` (3, 3) proper orthonormal,
    ``translation_m`` (3,) metres. ``source`` says where it came from and which way the file's transform was
    applied (written to scene.json).
    """

    rotation: NDArray[np.float64]
    translation_m: NDArray[np.float64]
    source: str = "identity"

    @staticmethod
    def from_matrix(matrix: NDArray[np.float64], unit: str, source: str, field: str) -> Registration:
        """From a 4x4 homogeneous matrix RAS -> base whose translation is in ``unit`` ("mm" or "m")."""
        matrix = np.asarray(matrix, dtype=float)
        if matrix.shape != (4, 4) or not np.all(np.isfinite(matrix)):
            raise SceneInputError(field, f"expected a finite 4x4 matrix, got shape {matrix.shape}")
        if not np.allclose(matrix[3], [0, 0, 0, 1]):
            raise SceneInputError(field, f"last row must be 0 0 0 1, got {matrix[3].tolist()}")
        rotation = matrix[:3, :3]
        if unit not in UNIT_TO_M:
            raise SceneInputError(field, f"unknown unit {unit!r} (expected one of {sorted(UNIT_TO_M)})")
        scale = np.linalg.svd(rotation, compute_uv=False)
        if np.max(np.abs(scale - 1.0)) > _RIGID_TOLERANCE or np.linalg.det(rotation) < 0:
            hint = " (a scale of 0.001 or 1000: state the unit instead)" if np.allclose(scale, scale[0]) else ""
            raise SceneInputError(field, f"not a rigid transform: singular values {np.round(scale, 9).tolist()}, "
                                         f"det {np.linalg.det(rotation):.6g}{hint}")
        return Registration(rotation=rotation, translation_m=matrix[:3, 3] * UNIT_TO_M[unit], source=source)

    def apply(self, points_ras_mm: NDArray[np.float64]) -> NDArray[np.float64]:
        """Points (N, 3) RAS mm -> (N, 3) robot base frame, metres."""
        return np.asarray(points_ras_mm, dtype=float) @ self.rotation.T * 1e-3 + self.translation_m

    def apply_vectors(self, vectors: NDArray[np.float64]) -> NDArray[np.float64]:
        """Direction vectors (..., 3) RAS -> base frame (rotation only, unitless)."""
        return np.asarray(vectors, dtype=float) @ self.rotation.T

    def matrix_m(self) -> NDArray[np.float64]:
        """The 4x4 matrix of ``p_base [m] = M @ [p_ras [m], 1]``."""
        matrix = np.eye(4)
        matrix[:3, :3], matrix[:3, 3] = self.rotation, self.translation_m
        return matrix

    def as_json(self) -> dict[str, Any]:
        return {"from": "patient RAS, mm", "to": "robot base frame, m", "p_base = R p_ras * 0.001 + t":
                {"R": self.rotation.tolist(), "t_m": self.translation_m.tolist()}, "source": self.source}


def _read_text_matrix(path: Path) -> NDArray[np.float64]:
    try:
        return np.loadtxt(path, comments="#", dtype=float).reshape(4, 4)
    except ValueError as error:
        raise SceneInputError(f"registration ({path.name})", f"expected 16 numbers of a 4x4 matrix: {error}") from error


def _read_json(path: Path) -> Registration:
    """``{"matrix": 4x4, "coordinate_system": "RAS"|"LPS", "unit": "mm"|"m", "direction": ...}``.

    ``direction`` is ``"image_to_base"`` (the default) or ``"base_to_image"`` (then inverted); an LPS matrix maps
    LPS points, so it is conjugated to RAS on the image side: ``M_ras = M_lps @ LPS_TO_RAS``.
    """
    field = f"registration ({path.name})"
    spec = json.loads(path.read_text())
    if "matrix" not in spec:
        raise SceneInputError(f"{field}.matrix", "missing")
    matrix = np.asarray(spec["matrix"], dtype=float)
    direction = spec.get("direction", "image_to_base")
    if direction == "base_to_image":
        matrix = np.linalg.inv(matrix)
    elif direction != "image_to_base":
        raise SceneInputError(f"{field}.direction", f"expected image_to_base or base_to_image, got {direction!r}")
    system = str(spec.get("coordinate_system", "RAS")).upper()
    flip = np.eye(4)
    flip[:3, :3] = to_ras(np.eye(3), system, f"{field}.coordinate_system")
    return Registration.from_matrix(matrix @ flip, spec.get("unit", "mm"), f"{path.name} ({direction}, {system})",
                                    field)


def _read_tfm(path: Path) -> Registration:
    """An ITK text transform (``#Insight Transform File V1.0``) of an affine or rigid kind.

    ITK stores the *resampling* transform, fixed -> moving, in LPS mm: ``x_moving = A (x_fixed - c) + t + c`` with
    ``Parameters`` = the 9 numbers of A (row-major) then t, and ``FixedParameters`` = the centre c. As 3D Slicer
    writes it, the image is the moving space and the robot base (Slicer's world, coordinates as given) the fixed
    one, both in LPS: so image -> base is the inverse, and both sides are turned to RAS:
    ``M_ras = F M_lps F`` with ``F = LPS_TO_RAS``, then inverted. Translations are millimetres.
    """
    field = f"registration ({path.name})"
    values: dict[str, str] = {}
    for line in path.read_text().splitlines():
        key, _, value = line.partition(":")
        values.setdefault(key.strip(), value.strip())
    kind = values.get("Transform", "")
    supported = ("AffineTransform", "Euler3DTransform", "VersorRigid3DTransform", "MatrixOffsetTransformBase",
                 "Rigid3DTransform")
    if not (kind.startswith(supported) and kind.endswith("_3_3")):
        raise SceneInputError(f"{field}.Transform", f"unsupported kind {kind!r} (supported: 3-D {', '.join(supported)}"
                                                    " with a 12-number matrix+translation Parameters)")
    parameters = np.array(values.get("Parameters", "").split(), dtype=float)
    if len(parameters) != 12:
        raise SceneInputError(f"{field}.Parameters", f"expected 12 numbers (3x3 matrix, translation), got "
                                                     f"{len(parameters)}")
    centre = np.array(values.get("FixedParameters", "0 0 0").split(), dtype=float)
    if len(centre) != 3:
        raise SceneInputError(f"{field}.FixedParameters", f"expected the 3 numbers of the centre, got {len(centre)}")
    matrix_lps = np.eye(4)
    matrix_lps[:3, :3] = parameters[:9].reshape(3, 3)
    matrix_lps[:3, 3] = parameters[9:] + centre - matrix_lps[:3, :3] @ centre
    flip = np.eye(4)
    flip[:3, :3] = LPS_TO_RAS
    base_to_image_ras = flip @ matrix_lps @ flip
    return Registration.from_matrix(np.asarray(np.linalg.inv(base_to_image_ras), dtype=np.float64), "mm",
                                    f"{path.name} (ITK resampling transform base -> image, LPS; inverted, in RAS)",
                                    field)


def read_registration(path: str | Path | None) -> Registration:
    """The registration in ``path`` by suffix: ``.txt`` (a 4x4 RAS mm image -> base matrix, 16 numbers),
    ``.json`` (:func:`_read_json`), ``.tfm`` (:func:`_read_tfm`); None is the identity (mm -> m only)."""
    if path is None:
        return Registration(rotation=np.eye(3), translation_m=np.zeros(3), source="identity (patient RAS = base)")
    path = Path(path)
    if not path.is_file():
        raise SceneInputError(f"registration ({path})", "no such file")
    suffix = path.suffix.lower()
    if suffix == ".txt":
        return Registration.from_matrix(_read_text_matrix(path), "mm", f"{path.name} (image RAS mm -> base)",
                                        f"registration ({path.name})")
    if suffix == ".json":
        return _read_json(path)
    if suffix == ".tfm":
        return _read_tfm(path)
    raise SceneInputError(f"registration ({path.name})", f"no reader for {suffix!r} (readers: .json, .tfm, .txt)")
