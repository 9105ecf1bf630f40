"""Every scene rule, for the offline plan and the service alike.

A bad scene raises :class:`SceneInputError`, whose ``str()`` names the field path and the reason, e.g.::

    path.poses[5].orientation: zero quaternion (norm 0), not a rotation
    path.poses[100]: 0.05 m from path.poses[99] (max 0.004685 m ...): ...; too far apart for the step size
    tumour: need at least 4 points (T, 3) to fit a sphere, got (3, 3)

so that the CLI can print it and a node can put it verbatim in the service response and the log: the same text
for the same bad scene, whether it came from a scene directory or from the scene topics. :func:`validate_scene`
runs the rules that concern a whole :class:`~.scene.Scene`; the candidate and grid rules run when a
:class:`~.scene.Candidates` / :class:`~.scene.CandidateGrid` is built, so none exists that breaks them. What is
particular to a message (PointCloud2 layout, Python types of message fields) is checked in ``ros/convert``.

Arrays are in the scene's base frame, metres; poses are ``x, y, z, qx, qy, qz, qw``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

if TYPE_CHECKING:
    from .admittance import AdmittanceGains
    from .scene import CandidateGrid, Scene

__all__ = [
    "DEFAULT_MAX_STEP_M",
    "DEFAULT_MAX_STEP_RAD",
    "MIN_JERK_PEAK_FACTOR",
    "MIN_PATH_POSES",
    "MIN_TUMOUR_POINTS",
    "MIN_TUMOUR_RADIUS",
    "POSE_COMPONENTS",
    "SceneInputError",
    "check_body_mesh",
    "check_candidate_points",
    "check_finite",
    "check_frames",
    "check_grid",
    "check_path_spacing",
    "check_points",
    "check_pose_count",
    "check_poses",
    "check_quaternions",
    "check_same_frame",
    "check_tumour",
    "check_tumour_points",
    "quaternion_norms",
    "validate_scene",
]


class SceneInputError(ValueError):
    """Invalid scene input.

    ``str()`` is ``"<field>: <reason>"``, e.g.
    ``"forbidden.fields: no 'z' field (have: x, y, intensity)"``.

    Attributes
    ----------
    field : str
        Path of the offending field, e.g. ``"forbidden.point_step"`` or ``"path.poses[3].orientation"``.
    reason : str
        What is wrong with it.
    """

    def __init__(self, field: str, reason: str) -> None:
        super().__init__(f"{field}: {reason}")
        self.field = field
        self.reason = reason


# --------------------------------------------------------------------------------------------------
# point and pose arrays
# --------------------------------------------------------------------------------------------------

#: Names of the seven components of a pose row, as the fields of ``geometry_msgs/Pose``.
POSE_COMPONENTS: tuple[str, ...] = (
    *(f"position.{c}" for c in "xyz"),
    *(f"orientation.{c}" for c in "xyzw"),
)
#: Fewest poses of a path (a spline needs two).
MIN_PATH_POSES = 2
#: A quaternion of smaller norm is no rotation.
_ZERO_QUATERNION_NORM = 1e-9


def check_finite(values: NDArray[np.float64], field: str, components: Sequence[str]) -> None:
    """Reject the first non-finite value of a (N, C) array, naming its row and component.

    Parameters
    ----------
    values : array, shape (N, C)
        E.g. points (C = 3) or poses (C = 7).
    field : str
        Path of the array, e.g. ``"path.poses"`` or ``"request.candidates"``.
    components : sequence of str, length C
        Names of the columns, e.g. ``"xyz"`` or :data:`POSE_COMPONENTS`.

    Raises
    ------
    SceneInputError
        ``"<field>[i].<component>: non-finite value (nan)"``.
    """
    bad = ~np.isfinite(values)
    if bad.any():
        i, j = np.argwhere(bad)[0]
        raise SceneInputError(f"{field}[{i}].{components[j]}", f"non-finite value ({values[i, j]})")


def check_points(points: ArrayLike, field: str) -> NDArray[np.float64]:
    """A finite (N, 3) point array (N may be 0).

    Parameters
    ----------
    points : array_like, shape (N, 3)
        Points in the scene's frame, metres.
    field : str
        Path of the array, e.g. ``"forbidden"``.

    Returns
    -------
    array, shape (N, 3), float64

    Raises
    ------
    SceneInputError
        ``"<field>: shape (...), expected (N, 3)"`` or ``"<field>[i].y: non-finite value (nan)"``.
    """
    arr = np.asarray(points, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise SceneInputError(field, f"shape {arr.shape}, expected (N, 3)")
    check_finite(arr, field, "xyz")
    return arr


def check_pose_count(count: int, field: str, min_poses: int = MIN_PATH_POSES) -> None:
    """Reject fewer than ``min_poses`` poses.

    Raises
    ------
    SceneInputError
        ``"<field>: empty, a path needs at least 2 poses"`` or ``"<field>: only 1 pose, a path needs at least 2"``.
    """
    if count == 0:
        raise SceneInputError(field, f"empty, a path needs at least {min_poses} poses")
    if count < min_poses:
        raise SceneInputError(field, f"only {count} pose{'s' if count != 1 else ''}, a path needs at least {min_poses}")


def quaternion_norms(q: NDArray[np.float64]) -> NDArray[np.float64]:
    """Row norms of (P, 4) quaternions without overflow for huge components (|q_i| > 1e154); shape (P,)."""
    with np.errstate(over="ignore", under="ignore"):
        norms = np.linalg.norm(q, axis=1)
    bad = ~np.isfinite(norms) | (norms < 1e-150)  # overflow or underflow of the squares: rescale
    if bad.any():
        scale = np.abs(q[bad]).max(axis=1)
        safe = np.where(scale > 0.0, scale, 1.0)
        norms[bad] = scale * np.linalg.norm(q[bad] / safe[:, None], axis=1)
    return norms


def check_quaternions(q: NDArray[np.float64], field: str) -> NDArray[np.float64]:
    """Reject zero quaternions (norm < 1e-9); return the norms.

    Parameters
    ----------
    q : array, shape (P, 4)
        ``qx, qy, qz, qw`` of each pose, finite, not necessarily unit.
    field : str
        Path of the pose array, e.g. ``"path.poses"``.

    Returns
    -------
    array, shape (P,)
        The norms, all >= 1e-9.

    Raises
    ------
    SceneInputError
        ``"<field>[i].orientation: zero quaternion (norm 0), not a rotation"`` for the first such pose i.
    """
    norms = quaternion_norms(q)
    zero = norms < _ZERO_QUATERNION_NORM
    if zero.any():
        i = int(np.flatnonzero(zero)[0])
        raise SceneInputError(f"{field}[{i}].orientation", f"zero quaternion (norm {norms[i]:.3g}), not a rotation")
    return norms


def check_poses(poses: ArrayLike, field: str = "path", *, min_poses: int = MIN_PATH_POSES) -> NDArray[np.float64]:
    """A path of at least ``min_poses`` finite poses with non-zero quaternions.

    Parameters
    ----------
    poses : array_like, shape (P, 7)
        ``x, y, z, qx, qy, qz, qw`` in the scene's frame (quaternions need not be unit).
    field : str
        Path of the path, e.g. ``"path"``; the poses are ``<field>.poses``.
    min_poses : int
        Fewest poses accepted.

    Returns
    -------
    array, shape (P, 7), float64

    Raises
    ------
    SceneInputError
        Wrong shape, too few poses, a non-finite value (``path.poses[i].position.x``), a zero quaternion
        (``path.poses[i].orientation``).
    """
    f = f"{field}.poses"
    arr = np.asarray(poses, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 7:
        raise SceneInputError(f, f"shape {arr.shape}, expected (P, 7)")
    check_pose_count(arr.shape[0], f, min_poses)
    check_finite(arr, f, POSE_COMPONENTS)
    check_quaternions(arr[:, 3:], f)
    return arr


# --------------------------------------------------------------------------------------------------
# path spacing
# --------------------------------------------------------------------------------------------------

#: Per-pose resolution bound: consecutive poses at most 1 cm apart (the candidate grid step and the
#: tumour radius rho of the paper are 1 cm) ...
DEFAULT_MAX_STEP_M = 0.01
#: ... and at most 0.2 rad (11.5 deg) apart in orientation.
DEFAULT_MAX_STEP_RAD = 0.2
#: Peak of ds/dtau of the minimum-jerk time law s = 10 tau^3 - 15 tau^4 + 6 tau^5 (30/16, at tau = 1/2).
MIN_JERK_PEAK_FACTOR = 1.875


def _rotation_angles(q: NDArray[np.float64]) -> NDArray[np.float64]:
    """Angles (rad) between consecutive unit quaternions, shape (P-1,); sign-agnostic, accurate at 0."""
    d_minus = np.linalg.norm(q[1:] - q[:-1], axis=1)
    d_plus = np.linalg.norm(q[1:] + q[:-1], axis=1)
    chord = np.minimum(np.minimum(d_minus, d_plus), np.sqrt(2.0))  # |q1 - q2| = 2 sin(theta / 4)
    return 4.0 * np.arcsin(chord / 2.0)


def check_path_spacing(
    poses: ArrayLike,
    duration_s: float,
    dt: float,
    gains: AdmittanceGains,
    max_step_m: float = DEFAULT_MAX_STEP_M,
    max_step_rad: float = DEFAULT_MAX_STEP_RAD,
    *,
    peak_factor: float = MIN_JERK_PEAK_FACTOR,
    field_name: str = "path",
) -> None:
    """Reject paths whose consecutive poses are too far apart for the step size.

    The planner turns the P poses into a desired trajectory (C2 splines through the poses, poses
    reached at a rate of (P - 1) / duration_s per second, scaled by the time law) and tracks it with
    the PD law of eq. 15 (stiffness k1, damping d1 = 2 sqrt(k1): critically damped) integrated at
    ``dt``. Two bounds, each per gap i -> i+1:

    1. **Resolution**: ``|p[i+1] - p[i]| <= max_step_m`` (1 cm) and the rotation angle
       ``<= max_step_rad`` (0.2 rad). Between samples the spline is an interpolation the surgeon
       never drew; 1 cm is the candidate grid step and the tumour radius rho, the scale at which
       the costs F_f and F_delta change, so the path must be resolved finer than that.
    2. **Trackability**: the desired speed implied by the spacing,
       ``v_i = peak_factor * gap_i * (P - 1) / duration_s`` (its peak under the minimum-jerk time
       law, peak_factor = 1.875; use 1 for a uniform time law), must stay below
       ``omega_n * max_step`` with ``omega_n = sqrt(k1)`` (31.6 rad/s for the paper's k1 = 1000): within one
       closed-loop time constant ``1 / omega_n`` (32 ms) the target moves at most one resolution step. At
       dt = 2 ms that is also at most ``omega_n * dt * max_step`` = 0.63 mm (0.013 rad) per
       integration step, below the 2 mm spacing of the forbidden cloud, so the per-step proximity
       checks cannot step over the cloud. The bound is 0.32 m/s and 6.3 rad/s with the defaults.

    So a gap may be at most ``min(max_step, sqrt(k1) * max_step / (peak_factor * (P - 1) / duration_s))``.
    The built-in nephrectomy path (361 poses, 10 s) has gaps of 0.19 mm and 0.017 rad, peak speeds
    13 mm/s and 1.2 rad/s: far inside both bounds.

    Parameters
    ----------
    poses : array_like, shape (P, 7)
        ``x, y, z, qx, qy, qz, qw``, base frame (quaternions need not be unit or sign-continuous).
    duration_s : float
        Duration of the path, s (> 0).
    dt : float
        Integration step, s (0 < dt <= duration_s).
    gains : AdmittanceGains
        The controller's gains (the scene's ``settings.gains``); ``sqrt(gains.k1)`` is the closed-loop natural
        frequency, rad/s.
    max_step_m, max_step_rad : float
        Resolution bound per pose gap, m and rad.
    peak_factor : float
        Peak of ds/dtau of the time law (1.875 for minimum jerk).
    field_name : str
        Prefix of error field paths.

    Raises
    ------
    SceneInputError
        ``"path.poses[i]: ..."`` for the first pose i that is too far from pose i - 1; ``"path.duration_s"`` /
        ``"path.dt"`` for a non-positive duration or step; the errors of :func:`check_poses`.
    """
    f = field_name
    arr = check_poses(poses, f)
    if not (math.isfinite(duration_s) and duration_s > 0):
        raise SceneInputError(f"{f}.duration_s", f"{duration_s} is not a positive duration")
    if not (math.isfinite(dt) and 0 < dt <= duration_s):
        raise SceneInputError(f"{f}.dt", f"{dt} is not in (0, duration_s = {duration_s}]")
    n_poses = arr.shape[0]
    norms = quaternion_norms(arr[:, 3:])
    rate = peak_factor * (n_poses - 1) / duration_s  # peak index rate, poses per second
    omega_n = math.sqrt(gains.k1)
    with np.errstate(over="ignore"):  # absurd positions give inf gaps, rejected below
        gaps = np.linalg.norm(np.diff(arr[:, :3], axis=0), axis=1)
    angles = _rotation_angles(arr[:, 3:] / norms[:, None])

    lin_bound = min(max_step_m, omega_n * max_step_m / rate)
    ang_bound = min(max_step_rad, omega_n * max_step_rad / rate)
    bad_lin = np.flatnonzero(gaps > lin_bound)
    bad_ang = np.flatnonzero(angles > ang_bound)
    first = min(bad_lin[0] if bad_lin.size else n_poses, bad_ang[0] if bad_ang.size else n_poses)
    if first >= n_poses:
        return
    i = int(first) + 1
    if bad_lin.size and bad_lin[0] == first:
        gap, bound, unit, limit_step, limit_speed = gaps[first], lin_bound, "m", max_step_m, "m/s"
    else:
        gap, bound, unit, limit_step, limit_speed = angles[first], ang_bound, "rad", max_step_rad, "rad/s"
    speed = gap * rate
    if gap > limit_step:
        why = f"more than the {limit_step:g} {unit} resolution bound"
    else:
        why = (
            f"moves at {speed:.3g} {limit_speed} (peak), faster than the PD law tracks "
            f"(sqrt(k1) * {limit_step:g} = {omega_n * limit_step:.3g} {limit_speed}; "
            f"{speed * dt:.3g} {unit} per {dt:g} s step)"
        )
    raise SceneInputError(
        f"{f}.poses[{i}]",
        f"{gap:.4g} {unit} from {f}.poses[{i - 1}] (max {bound:.4g} {unit} for {n_poses} poses "
        f"over {duration_s:g} s): {why}; too far apart for the step size, resample the path",
    )


# --------------------------------------------------------------------------------------------------
# frames
# --------------------------------------------------------------------------------------------------


def check_frames(frames: Mapping[str, str], expected: str | None = None) -> str:
    """Check that the scene's parts share one frame.

    Parameters
    ----------
    frames : mapping of str to str
        Part (field) name -> its frame id, e.g. ``{"forbidden": "base", "path": "base"}``.
        Empty frame ids ("unset") are ignored.
    expected : str, optional
        The frame they must be in (e.g. the robot base frame parameter).

    Returns
    -------
    str
        The common frame: the first non-empty one, else ``expected``, else "".

    Raises
    ------
    SceneInputError
        E.g. ``"tumour.header.frame_id: 'camera' differs from forbidden.header.frame_id 'base'"``.
    """
    ref_name: str | None = None
    ref_frame = expected or ""
    for name, frame in frames.items():
        if not isinstance(frame, str):
            raise SceneInputError(f"{name}.header.frame_id", f"not a string ({type(frame).__name__})")
        if not frame:
            continue
        if expected:
            if frame != expected:
                raise SceneInputError(
                    f"{name}.header.frame_id", f"{frame!r} differs from the expected frame {expected!r}"
                )
        elif ref_name is None:
            ref_name, ref_frame = name, frame
        elif frame != ref_frame:
            raise SceneInputError(
                f"{name}.header.frame_id", f"{frame!r} differs from {ref_name}.header.frame_id {ref_frame!r}"
            )
    return ref_frame


def check_same_frame(name: str, frame: str, scene_frame: str) -> None:
    """One more part of a scene (e.g. the candidate region) must be in the scene's frame ("" = unset, accepted).

    Raises
    ------
    SceneInputError
        ``"candidates.header.frame_id: 'camera' differs from the scene frame 'base_link'"``.
    """
    if frame and frame != scene_frame:
        raise SceneInputError(f"{name}.header.frame_id", f"{frame!r} differs from the scene frame {scene_frame!r}")


# --------------------------------------------------------------------------------------------------
# candidates and grids
# --------------------------------------------------------------------------------------------------


def check_candidate_points(points: NDArray[np.float64], indices: NDArray[np.int64]) -> None:
    """Candidate incision points: at least one, finite, one grid index [i, j] (or [-1, -1]) each.

    Parameters
    ----------
    points : array, shape (K, 3)
        Base frame, metres.
    indices : array, shape (K, 2)
        Grid index of each point, -1 when it is not on a grid.

    Raises
    ------
    SceneInputError
        ``"candidates: expected shape (K >= 1, 3), got (...)"``, ``"candidates: non-finite coordinates"``,
        ``"candidates.indices: expected one [i, j] per point"``.
    """
    if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
        raise SceneInputError("candidates", f"expected shape (K >= 1, 3), got {points.shape}")
    if not np.all(np.isfinite(points)):
        raise SceneInputError("candidates", "non-finite coordinates")
    if indices.shape != (len(points), 2):
        raise SceneInputError("candidates.indices", "expected one [i, j] per point")


def check_grid(grid: CandidateGrid) -> None:
    """A candidate grid (eq 28) spans a plane: positive step, non-empty index ranges, finite non-parallel axes,
    finite points.

    Raises
    ------
    SceneInputError
        ``"grid.step: must be positive, got 0.0"``, ``"grid.i_range: empty range [3, 1]"``,
        ``"grid.origin: non-finite value"``, ``"grid.axis_1/axis_2: the axes must be non-zero and not parallel"``,
        ``"grid: its points overflow: ..."`` (finite settings whose points are not, e.g. an axis of 1e308).
    """
    if not (math.isfinite(grid.step) and grid.step > 0):
        raise SceneInputError("grid.step", f"must be positive, got {grid.step}")
    for name in ("i_range", "j_range"):
        lo, hi = getattr(grid, name)
        if lo > hi:
            raise SceneInputError(f"grid.{name}", f"empty range [{lo}, {hi}]")
    for name in ("origin", "axis_1", "axis_2"):
        if not np.all(np.isfinite(getattr(grid, name))):
            raise SceneInputError(f"grid.{name}", "non-finite value")
    a1, a2 = np.asarray(grid.axis_1, dtype=float), np.asarray(grid.axis_2, dtype=float)
    # |p(i, j)| <= |origin| + step |i| |axis_1| + step |j| |axis_2| per coordinate: a finite bound means every
    # point (and every partial sum of its computation) is finite
    i_max, j_max = (float(max(abs(lo), abs(hi))) for lo, hi in (grid.i_range, grid.j_range))
    with np.errstate(over="ignore", invalid="ignore"):  # huge finite axes: inf is the answer, not a warning
        normal = np.linalg.norm(np.cross(a1, a2))
        bound = np.abs(grid.origin) + grid.step * i_max * np.abs(a1) + grid.step * j_max * np.abs(a2)
    if normal < 1e-9:
        raise SceneInputError("grid.axis_1/axis_2", "the axes must be non-zero and not parallel")
    if not np.all(np.isfinite(bound)):
        raise SceneInputError("grid", "its points overflow: origin + step * (i * axis_1 + j * axis_2) exceeds "
                                      "the float range for the index ranges given")


# --------------------------------------------------------------------------------------------------
# the tumour
# --------------------------------------------------------------------------------------------------

#: Fewest points a sphere is fitted to (4 unknowns: the centre and |c|^2 - r^2).
MIN_TUMOUR_POINTS = 4
#: m; the smallest tumour sphere fitted to a cloud (coincident points would give rho = 0, which disables F_delta).
MIN_TUMOUR_RADIUS = 1e-3


def check_tumour_points(points: NDArray[np.float64]) -> None:
    """The tumour cloud a sphere is fitted to: shape (T, 3), T >= 4.

    Raises
    ------
    SceneInputError
        ``"tumour: need at least 4 points (T, 3) to fit a sphere, got (3, 3)"``.
    """
    if points.ndim != 2 or points.shape[1] != 3 or len(points) < MIN_TUMOUR_POINTS:
        raise SceneInputError(
            "tumour", f"need at least {MIN_TUMOUR_POINTS} points (T, 3) to fit a sphere, got {points.shape}"
        )


def check_tumour(centre: ArrayLike, radius: float) -> None:
    """The tumour sphere: a finite centre (3,) and a finite radius rho, metres (rho <= 0 disables F_delta).

    Raises
    ------
    SceneInputError
        ``"tumour: its enclosing sphere is not finite (centre [...], radius ...): coordinates out of range"``.
    """
    c = np.asarray(centre, dtype=np.float64)
    if c.shape != (3,):
        raise SceneInputError("tumour", f"centre of shape {c.shape}, expected (3,)")
    if not (np.all(np.isfinite(c)) and math.isfinite(radius)):
        raise SceneInputError(
            "tumour", f"its enclosing sphere is not finite (centre {c.tolist()}, radius {radius}): "
            "coordinates out of range"
        )


# --------------------------------------------------------------------------------------------------
# the whole scene
# --------------------------------------------------------------------------------------------------


# Largest extent (m) a body mesh in the robot base frame can plausibly have: a mesh in millimetres is 1000x.
MAX_BODY_EXTENT_M = 5.0


def check_body_mesh(vertices: ArrayLike, faces: ArrayLike, field: str = "body_mesh") -> None:
    """A triangle mesh of the patient's body: vertices (V, 3) finite, base frame, metres; faces (F, 3) indices.

    An empty mesh (V = 0 and F = 0) is no body. Raises :class:`SceneInputError` naming ``field``: a shape that
    is not (N, 3), a non-finite vertex, a face index outside the vertices, vertices without faces, or an extent
    beyond :data:`MAX_BODY_EXTENT_M` (a mesh in millimetres: convert it to metres).
    """
    v = check_points(vertices, f"{field}.vertices")
    f = np.asarray(faces)
    if f.ndim != 2 or f.shape[1] != 3 or (len(f) and not np.issubdtype(f.dtype, np.integer)):
        raise SceneInputError(f"{field}.faces", f"shape {f.shape} of {f.dtype}, expected (F, 3) integers")
    if len(v) and not len(f):
        raise SceneInputError(f"{field}.faces", f"{len(v)} vertices but no triangles")
    if len(f) and (f.min() < 0 or f.max() >= len(v)):
        raise SceneInputError(f"{field}.faces", f"vertex index {int(f.max())} outside the {len(v)} vertices")
    if len(v):
        extent = float(np.max(v.max(axis=0) - v.min(axis=0)))
        if extent > MAX_BODY_EXTENT_M:
            raise SceneInputError(field, f"{extent:.4g} m across (max {MAX_BODY_EXTENT_M} m): in millimetres? "
                                         "the body mesh must be in metres, robot base frame")


def validate_scene(scene: Scene) -> list[str]:
    """Check a scene before it is planned (the offline plan and the service run this same function).

    Checks, in this order: the forbidden cloud and the tumour cloud (finite (N, 3) arrays), the path (at least two
    finite poses with non-zero quaternions, spaced for the controller: :func:`check_path_spacing` with the
    scene's ``settings.dt`` and ``settings.gains``), the tumour sphere (finite), the body mesh
    (:func:`check_body_mesh`). The candidates and their grid are
    checked when they are built (:func:`check_candidate_points`, :func:`check_grid`).

    Parameters
    ----------
    scene : Scene
        Everything a plan needs, base frame ``scene.frame_id``, metres.

    Returns
    -------
    list of str
        Non-fatal findings, e.g. ``"forbidden: empty cloud, no forbidden region (F_f = 0)"``.

    Raises
    ------
    SceneInputError
        The first problem found, naming the field.
    """
    notes: list[str] = []
    if not len(check_points(scene.forbidden, "forbidden")):
        notes.append("forbidden: empty cloud, no forbidden region (F_f = 0)")
    check_points(scene.tumour_cloud, "tumour")
    check_path_spacing(scene.path_poses, scene.duration, scene.settings.dt, scene.settings.gains)
    check_tumour(scene.tumour_center, scene.tumour_radius)
    check_body_mesh(scene.body_vertices, scene.body_faces)
    return notes
