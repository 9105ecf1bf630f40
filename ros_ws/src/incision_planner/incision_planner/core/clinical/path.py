"""Tool-tip paths (N, 7) in the base frame: generated as in the paper, or from markups orientations.

The built-in scene's path (core/data/nephrectomy, scene.json ``path.what``) is :func:`circle_path` with the
kidney's tangent plane, radius 1.1 cm and a 45 degree tilt (a test checks it reproduces path_poses.npy).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..linalg import matrix_to_quat

__all__ = ["circle_path", "poses_from_frames"]


def poses_from_frames(points: NDArray[np.float64], rotations: NDArray[np.float64]) -> NDArray[np.float64]:
    """Poses (N, 7) ``x, y, z, qx, qy, qz, qw`` from points (N, 3) and rotations (N, 3, 3) (columns = axes),
    quaternions made sign-continuous (q and -q are one rotation; the spline must not flip between them)."""
    quats = np.array([matrix_to_quat(R) for R in rotations])
    for i in range(1, len(quats)):
        if quats[i] @ quats[i - 1] < 0:
            quats[i] = -quats[i]
    return np.hstack([np.asarray(points, dtype=float), quats])


def circle_path(centre: NDArray[np.float64], normal: NDArray[np.float64], radius: float, tilt_rad: float,
                count: int = 361, start_hint: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
    """A closed circle of tool-tip poses around the tumour, in the organ's tangent plane (the paper, section VI).

    Parameters
    ----------
    centre : (3,) base frame, metres
        The circle's centre (the tumour centre); the plane passes through it.
    normal : (3,)
        The organ's outward normal (the plane's normal), any length.
    radius : float
        metres.
    tilt_rad : float
        Angle of the last link axis x_e to the plane; x_e points into the organ and towards the circle's axis:
        ``x_e = -(sin(tilt) n + cos(tilt) r)``, r the outward radial unit vector.
    count : int
        Poses, uniform in angle, first = last (361: one per degree).
    start_hint : (3,), optional
        The first pose lies in the direction of this vector projected on the plane (default -y of the base).

    Returns
    -------
    (count, 7) poses; y_e is the direction of travel (counter-clockwise about n), z_e = x_e x y_e.
    """
    n = np.asarray(normal, dtype=float)
    n = n / np.linalg.norm(n)
    hint = np.array([0.0, -1.0, 0.0]) if start_hint is None else np.asarray(start_hint, dtype=float)
    e1 = hint - (hint @ n) * n
    if np.linalg.norm(e1) < 1e-9:
        raise ValueError("start_hint: parallel to the plane normal, gives no start direction")
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    theta = np.linspace(0.0, 2 * np.pi, count)
    radial = np.cos(theta)[:, None] * e1 + np.sin(theta)[:, None] * e2
    tangent = -np.sin(theta)[:, None] * e1 + np.cos(theta)[:, None] * e2
    x_axis = -(np.sin(tilt_rad) * n + np.cos(tilt_rad) * radial)
    z_axis = np.cross(x_axis, tangent)
    rotations = np.stack([x_axis, tangent, z_axis], axis=2)
    return poses_from_frames(np.asarray(centre, dtype=float) + radius * radial, rotations)
