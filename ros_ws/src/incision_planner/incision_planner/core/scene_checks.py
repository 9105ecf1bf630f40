"""The rules that concern a whole scene: the path's spacing for the controller, and :func:`validate_scene`.

The array rules they apply are in :mod:`.validation`; a bad scene raises its :class:`~.validation.SceneInputError`
naming the field. Arrays in the base frame, metres; poses ``x, y, z, qx, qy, qz, qw``.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .model import AdmittanceGains, Scene
from .placement import check_placement
from .validation import (
    SceneInputError,
    check_body_mesh,
    check_points,
    check_poses,
    check_tumour,
    quaternion_norms,
)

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


def check_regions(scene: Scene) -> None:
    """The forbidden points' region indices: none (one unnamed region) or one non-negative index per point, each
    with a name when the scene names its regions.

    Raises
    ------
    SceneInputError
        ``"forbidden.regions: 120 region indices for 4000 points"``, ``"forbidden.regions: index -1 ..."``,
        ``"forbidden.region_names: region 2 has no name (2 names: liver, vessel)"``.
    """
    regions, names = np.asarray(scene.forbidden_regions), scene.region_names
    if not regions.size:
        if len(names) > 1:
            raise SceneInputError("forbidden.regions", f"{len(names)} region names but no region index per point")
        return
    if regions.shape != (len(scene.forbidden),):
        raise SceneInputError("forbidden.regions", f"{regions.size} region indices for {len(scene.forbidden)} "
                                                   "points (one per point, or none)")
    if not np.issubdtype(regions.dtype, np.integer) or int(regions.min()) < 0:
        raise SceneInputError("forbidden.regions", f"index {regions.min()!r}: indices are integers >= 0")
    if names and int(regions.max()) >= len(names):
        raise SceneInputError("forbidden.region_names", f"region {int(regions.max())} has no name ({len(names)} "
                                                        f"names: {', '.join(names)})")


def validate_scene(scene: Scene) -> list[str]:
    """Check a scene before it is planned (the offline plan and the service run this same function).

    Checks, in this order: the forbidden cloud (and its region indices, :func:`check_regions`) and the tumour
    cloud (finite (N, 3) arrays), the path (at least two
    finite poses with non-zero quaternions, spaced for the controller: :func:`check_path_spacing` with the
    scene's ``settings.dt`` and ``settings.gains``), the tumour sphere (finite), the body mesh
    (:func:`check_body_mesh`), then where the parts are (:func:`~.placement.check_placement`: a frame or unit
    mistake). The candidates and their grid are checked when they are built (:func:`check_candidate_points`,
    :func:`check_grid`).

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
    check_regions(scene)
    check_points(scene.tumour_cloud, "tumour")
    check_path_spacing(scene.path_poses, scene.duration, scene.settings.dt, scene.settings.gains)
    check_tumour(scene.tumour_center, scene.tumour_radius)
    check_body_mesh(scene.body_vertices, scene.body_faces)
    return notes + check_placement(scene)
