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

__all__ = ["LPS_TO_RAS", "REGISTRATION_FIXED", "Registration", "check_rotation", "read_registration", "to_ras"]

#: RAS = LPS_TO_RAS @ LPS (and back): x and y change sign.
LPS_TO_RAS: NDArray[np.float64] = np.diag([-1.0, -1.0, 1.0])

#: Scale factor to metres of each unit name a file may state.
UNIT_TO_M: dict[str, float] = {"mm": 1e-3, "m": 1.0}

#: A rotation part further than this from orthonormal is no rigid registration (a scale hides a unit mix-up).
_RIGID_TOLERANCE = 1e-6

#: What the fixed space of an ITK .tfm is (the transform maps fixed -> moving; the image is the moving space):
#: ``lps-world`` a patient-style LPS world whose RAS coordinates are the robot base's (3D Slicer's world, the
#: default), ``robot`` the robot base frame's coordinates as they are, mm (ITK/elastix with the robot points fixed).
REGISTRATION_FIXED: dict[str, str] = {
    "lps-world": "an LPS world whose RAS coordinates are the robot base's, mm (3D Slicer's world)",
    "robot": "the robot base frame as is, mm (ITK/elastix with the robot points as the fixed set)",
}

#: The keys a JSON registration may have.
_JSON_KEYS = ("matrix", "coordinate_system", "unit", "direction")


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


def check_rotation(matrix: NDArray[np.float64], field: str) -> NDArray[np.float64]:
    """``matrix`` (3, 3) if it is a rotation: orthonormal and det +1, both to 1e-6.

    Raises
    ------
    SceneInputError
        ``"<field>: not a rotation: a reflection (det -1)"`` or ``"... singular values [...] (a scaling)"``.
    """
    matrix = np.asarray(matrix, dtype=float)
    if matrix.shape != (3, 3) or not np.all(np.isfinite(matrix)):
        raise SceneInputError(field, f"expected 9 finite numbers of a 3x3 rotation, got shape {matrix.shape}")
    scale = np.linalg.svd(matrix, compute_uv=False)
    det = float(np.linalg.det(matrix))
    if np.max(np.abs(scale - 1.0)) > _RIGID_TOLERANCE:
        raise SceneInputError(field, f"not a rotation: singular values {np.round(scale, 9).tolist()} (a scaling or "
                                     "shear; a rotation's are all 1 to 1e-6)")
    if abs(det - 1.0) > _RIGID_TOLERANCE:
        raise SceneInputError(field, f"not a rotation: det {det:.6g} (a reflection: a rotation's det is +1)")
    return matrix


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
    fixed: str = ""

    @staticmethod
    def from_matrix(matrix: NDArray[np.float64], unit: str, source: str, field: str,
                    fixed: str = "") -> Registration:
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
        return Registration(rotation=rotation, translation_m=matrix[:3, 3] * UNIT_TO_M[unit], source=source,
                            fixed=fixed)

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
        fixed = {"fixed_space": f"{self.fixed}: {REGISTRATION_FIXED[self.fixed]}"} if self.fixed else {}
        return {"from": "patient RAS, mm", "to": "robot base frame, m", "p_base = R p_ras * 0.001 + t":
                {"R": self.rotation.tolist(), "t_m": self.translation_m.tolist()}, "source": self.source, **fixed}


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
    try:
        spec = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise SceneInputError(field, f"not JSON: {error}") from error
    if not isinstance(spec, dict):
        raise SceneInputError(field, f"expected an object with {', '.join(_JSON_KEYS)}, got {type(spec).__name__}")
    unknown = sorted(set(spec) - set(_JSON_KEYS))
    if unknown:
        raise SceneInputError(field, f"unknown key(s) {', '.join(unknown)} (known: {', '.join(_JSON_KEYS)})")
    if "matrix" not in spec:
        raise SceneInputError(f"{field}.matrix", "missing")
    try:
        matrix = np.asarray(spec["matrix"], dtype=float)
    except (TypeError, ValueError) as error:
        raise SceneInputError(f"{field}.matrix", f"expected a 4x4 array of numbers: {error}") from error
    if matrix.shape != (4, 4) or not np.all(np.isfinite(matrix)):
        raise SceneInputError(f"{field}.matrix", f"expected a finite 4x4 matrix, got shape {matrix.shape}")
    direction = spec.get("direction", "image_to_base")
    if direction == "base_to_image":
        if abs(np.linalg.det(matrix[:3, :3])) < 1e-12:
            raise SceneInputError(f"{field}.matrix", "singular: a base_to_image matrix must be invertible")
        matrix = np.linalg.inv(matrix)
    elif direction != "image_to_base":
        raise SceneInputError(f"{field}.direction", f"expected image_to_base or base_to_image, got {direction!r}")
    system = str(spec.get("coordinate_system", "RAS")).upper()
    flip = np.eye(4)
    flip[:3, :3] = to_ras(np.eye(3), system, f"{field}.coordinate_system")
    return Registration.from_matrix(matrix @ flip, spec.get("unit", "mm"), f"{path.name} ({direction}, {system})",
                                    field)


def _read_tfm(path: Path, fixed: str) -> Registration:
    """An ITK text transform (``#Insight Transform File V1.0``) of an affine or rigid kind.

    ITK stores the *resampling* transform, fixed -> moving, in mm: ``x_moving = A (x_fixed - c) + t + c`` with
    ``Parameters`` = the 9 numbers of A (row-major) then t, and ``FixedParameters`` = the centre c; the image is
    the moving space, in LPS (``x_moving = F p_ras``, ``F = LPS_TO_RAS``). ``fixed`` (:data:`REGISTRATION_FIXED`)
    says what the fixed space is: ``lps-world`` (3D Slicer) ``x_fixed = F p_base``, so base -> image RAS is
    ``F M F``; ``robot`` ``x_fixed = p_base`` (mm), so it is ``F M``. Image -> base is the inverse.
    """
    field = f"registration ({path.name})"
    if fixed not in REGISTRATION_FIXED:
        expected = " or ".join(REGISTRATION_FIXED)
        raise SceneInputError(f"{field}: fixed space", f"unknown {fixed!r} (expected {expected})")
    values: dict[str, str] = {}
    try:
        text = path.read_text()
    except UnicodeDecodeError as error:
        raise SceneInputError(field, f"not an ITK text transform: {error}") from error
    for line in text.splitlines():
        key, _, value = line.partition(":")
        values.setdefault(key.strip(), value.strip())
    kind = values.get("Transform", "")
    supported = ("AffineTransform", "Euler3DTransform", "VersorRigid3DTransform", "MatrixOffsetTransformBase",
                 "Rigid3DTransform")
    if not (kind.startswith(supported) and kind.endswith("_3_3")):
        raise SceneInputError(f"{field}.Transform", f"unsupported kind {kind!r} (supported: 3-D {', '.join(supported)}"
                                                    " with a 12-number matrix+translation Parameters)")
    try:
        parameters = np.array(values.get("Parameters", "").split(), dtype=float)
        centre = np.array(values.get("FixedParameters", "0 0 0").split(), dtype=float)
    except ValueError as error:
        raise SceneInputError(f"{field}.Parameters", f"not numbers: {error}") from error
    if len(parameters) != 12:
        raise SceneInputError(f"{field}.Parameters", f"expected 12 numbers (3x3 matrix, translation), got "
                                                     f"{len(parameters)}")
    if len(centre) != 3:
        raise SceneInputError(f"{field}.FixedParameters", f"expected the 3 numbers of the centre, got {len(centre)}")
    matrix = np.eye(4)
    matrix[:3, :3] = parameters[:9].reshape(3, 3)
    matrix[:3, 3] = parameters[9:] + centre - matrix[:3, :3] @ centre
    if abs(np.linalg.det(matrix[:3, :3])) < 1e-12:
        raise SceneInputError(f"{field}.Parameters", "singular matrix: no inverse (the image -> base direction)")
    flip = np.eye(4)
    flip[:3, :3] = LPS_TO_RAS
    base_to_image_ras = flip @ matrix @ flip if fixed == "lps-world" else flip @ matrix
    how = "LPS world (F M F)" if fixed == "lps-world" else "robot base as is (F M)"
    return Registration.from_matrix(np.asarray(np.linalg.inv(base_to_image_ras), dtype=np.float64), "mm",
                                    f"{path.name} (ITK resampling transform fixed -> image LPS, fixed = {fixed}: "
                                    f"{how}; inverted, in RAS)", field, fixed=fixed)


def read_registration(path: str | Path | None, fixed: str | None = None) -> Registration:
    """The registration in ``path`` by suffix: ``.txt`` (a 4x4 RAS mm image -> base matrix, 16 numbers),
    ``.json`` (:func:`_read_json`), ``.tfm`` (:func:`_read_tfm`); None is the identity (mm -> m only).

    ``fixed``: a .tfm's fixed space (:data:`REGISTRATION_FIXED`; None: ``lps-world``); refused for the others,
    whose matrix states its own frames.
    """
    if fixed is not None and (path is None or Path(path).suffix.lower() != ".tfm"):
        raise SceneInputError("registration fixed space", f"{fixed!r} applies to an ITK .tfm only (a .txt is image "
                                                          "RAS -> base, a .json states its coordinate_system)")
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
        return _read_tfm(path, fixed or "lps-world")
    raise SceneInputError(f"registration ({path.name})", f"no reader for {suffix!r} (readers: .json, .tfm, .txt)")
