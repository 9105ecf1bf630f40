"""What the studies share: rotation vectors, checked 3-vectors, JSON numbers."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike


def rotation_matrix(rotation_vector: Sequence[float]) -> np.ndarray:
    """(3, 3) rotation of a rotation vector (axis * angle, rad), by Rodrigues; exactly the identity for 0."""
    v = np.asarray(rotation_vector, dtype=float).reshape(3)
    theta = float(np.linalg.norm(v))
    if theta == 0.0:
        return np.eye(3)
    k = v / theta
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(theta) * K + (1.0 - math.cos(theta)) * (K @ K)


def vec3(value: ArrayLike, what: str) -> tuple[float, float, float]:
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{what}: expected 3 finite numbers, got {list(arr)}")
    return float(arr[0]), float(arr[1]), float(arr[2])


def json_number(value: float) -> float | None:
    """JSON has no NaN: a value that is not finite is written as null (as core.plan_document does)."""
    return float(value) if math.isfinite(value) else None
