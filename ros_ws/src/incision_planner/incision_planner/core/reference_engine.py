"""One simulation run for one candidate incision (paper section V): initial pose, integration, per-step sets.

The rollout starts from an RCM-consistent configuration (shaft through the candidate, tip on the first path
pose, zero velocities), integrates the admittance model (eqs 8, 13-15) over the path duration ``t_o`` in
``N`` steps with semi-implicit Euler, and records at every step ``phi = 0 .. N-1`` (the state at
``t = phi dt``) the sets K_c, K_tau, K_a (eq 22), K_delta (eq 23) and K_kappa (eq 25).

A candidate is excluded, with its reason, when the initial IK fails, when it is out of reach, when a tool link
comes closer than ``d_c`` to a forbidden point at any step, or when the tracking diverges (tip error or RCM
error beyond their bounds, or a non-finite state).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np
import pinocchio as pin

from .admittance import AdmittanceModel, constraint_coordinates, null_space_reference, rcm_error
from .chain import ToolChain
from .linalg import quat_to_matrix
from .metrics import StepSets, StepTrace, isotropy
from .model import Outcome, RolloutResult, Scene, SimulationSettings
from .proximity import PreparedCloud, ToolLinks, generalized_repulsive_force, pressure_distances
from .trajectory import DesiredTrajectory


def solve_initial_configuration(
    chain: ToolChain, p_c: np.ndarray, tip_pose: np.ndarray, seed: np.ndarray, tolerance: float = 1e-10,
    max_iterations: int = 200,
) -> tuple[np.ndarray, float, str]:
    """IK for the start of a rollout: tip on ``tip_pose`` and the shaft line through ``p_c``.

    Solves the 8 equations ``[p_e - p_d; log3(R_e R_d^T); x_c] = 0`` for the n + m joints by damped
    least squares (minimum-norm steps, so the solution stays near the seed), then checks that the incision lies
    between the wrist and the shaft end.

    Parameters
    ----------
    chain : ToolChain.   p_c : (3,) incision point.   tip_pose : (7,) x, y, z, qx, qy, qz, qw.
    seed : (n + m,) radians.

    Returns
    -------
    q : (n + m,) the solution (or the last iterate).  residual : final residual norm.
    failure : "" on success, otherwise why the IK failed.
    """
    p_d = tip_pose[:3]
    R_d = quat_to_matrix(tip_pose[3:] / np.linalg.norm(tip_pose[3:]))
    q = np.array(seed, dtype=float)
    n = chain.n
    damping = 1e-6
    residual_norm = math.inf
    for _ in range(max_iterations):
        state = chain.kinematics(q)
        R_err = state.R_e @ R_d.T
        x_c, A_c = constraint_coordinates(state, p_c)
        residual = np.concatenate([state.p_e - p_d, pin.log3(R_err), x_c])
        residual_norm = float(np.linalg.norm(residual))
        if not math.isfinite(residual_norm):
            return q, residual_norm, "IK diverged (non-finite residual)"
        if residual_norm < tolerance:
            break
        J = np.zeros((8, chain.dof))
        J[:3] = state.J_e[:3]
        J[3:6] = pin.Jlog3(R_err) @ R_err.T @ state.J_e[3:]
        J[6:, :n] = A_c @ state.J_s
        step = -J.T @ np.linalg.solve(J @ J.T + damping * np.eye(8), residual)
        # Limit the step so the Newton iteration stays in the seed's basin.
        norm = float(np.linalg.norm(step))
        if norm > 0.5:
            step *= 0.5 / norm
        q = q + step
    else:
        return q, residual_norm, f"IK did not converge in {max_iterations} iterations (residual {residual_norm:.3g})"
    state = chain.kinematics(q)
    along = float(state.x_w @ (p_c - state.p_w))
    if not 0.0 < along < chain.tool_spec.shaft_length:
        return q, residual_norm, (
            f"IK solution has the incision {along:.4f} m along the shaft, not between the wrist and the shaft end"
        )
    return q, residual_norm, ""


def reachability_problem(chain: ToolChain, p_c: np.ndarray, first_tip: np.ndarray) -> str:
    """Why ``p_c`` cannot be an incision for this path start, or "" if it may be (cheap geometric bounds)."""
    tool_reach = chain.tool_spec.shaft_length + sum(chain.tool_spec.link_lengths)
    gap = float(np.linalg.norm(first_tip - p_c))
    if gap >= tool_reach:
        return f"the path start is {gap:.3f} m from the incision, beyond the tool's reach of {tool_reach:.3f} m"
    centre, radius = chain.base_reach()
    distance = float(np.linalg.norm(p_c - centre))
    if distance > radius:
        return f"the incision is {distance:.3f} m from the shoulder, beyond the arm's reach of {radius:.3f} m"
    return ""


def simulate_candidate(
    chain: ToolChain, scene: Scene, p_c: np.ndarray, settings: SimulationSettings,
    trajectory: DesiredTrajectory | None = None, progress: Callable[[int], None] | None = None,
) -> RolloutResult:
    """Run the reference rollout for incision ``p_c`` (3,) and return its outcome and per-step sets."""
    started = time.perf_counter()
    p_c = np.asarray(p_c, dtype=float)
    trajectory = trajectory or DesiredTrajectory(scene.path_poses, scene.duration)
    m, steps = chain.m, int(settings.steps)
    dof = chain.dof

    def excluded_before_start(outcome: Outcome, text: str) -> RolloutResult:
        return RolloutResult(
            point=p_c, outcome=outcome, reason_text=text, steps_done=0, sets=StepSets.empty(),
            max_rcm_error_m=math.nan, max_tip_error_m=math.nan, max_orientation_error_rad=math.nan,
            min_forbidden_distance_m=math.nan, q0=None, times=np.zeros(0), joint_positions=np.zeros((0, dof)),
            elapsed_s=time.perf_counter() - started,
        )

    unreachable = reachability_problem(chain, p_c, trajectory.poses[0, :3])
    if unreachable:
        return excluded_before_start(Outcome.UNREACHABLE, unreachable)
    q, _, failure = solve_initial_configuration(
        chain, p_c, trajectory.poses[0], np.asarray(settings.seed_q, dtype=float), settings.ik_tolerance,
        settings.ik_max_iterations,
    )
    if failure:
        return excluded_before_start(Outcome.IK_FAILED, failure)
    q0 = q.copy()
    qdot = np.zeros(dof)
    model = AdmittanceModel(chain, p_c, null_space_reference(model_A(chain, q, p_c)), settings.gains)

    forbidden = PreparedCloud(scene.forbidden)  # checked and laid out once, queried every step
    forces = np.zeros((steps, 4 + m))
    k_delta = np.zeros(steps)
    k_kappa = np.zeros(steps)
    link_points = np.zeros((steps, m + 2, 3))
    transient_steps = math.ceil(settings.transient_s / settings.dt)
    max_rcm = max_tip = max_orient = 0.0
    min_dist = math.inf
    rec_t: list[float] = []
    rec_q: list[np.ndarray] = []
    outcome, text, done, region = Outcome.FEASIBLE, "", steps, ""
    for phi in range(steps):
        t = phi * settings.dt
        desired = trajectory.sample(t)
        quantities = model.step(q, qdot, desired)
        state = quantities.state
        if phi % settings.record_every == 0:
            rec_t.append(t)
            rec_q.append(q.copy())

        rcm = rcm_error(state, p_c)
        tip = float(np.linalg.norm(quantities.tip_error))
        max_rcm = max(max_rcm, rcm)
        max_orient = max(max_orient, float(np.linalg.norm(quantities.e_q)))
        if phi >= transient_steps:
            max_tip = max(max_tip, tip)
        if not (np.all(np.isfinite(quantities.qddot)) and math.isfinite(rcm) and math.isfinite(tip)):
            outcome, text, done = Outcome.TRACKING_DIVERGED, f"non-finite state at step {phi}", phi
            break
        if tip > settings.tip_error_bound or rcm > settings.rcm_error_bound:
            outcome, done = Outcome.TRACKING_DIVERGED, phi
            text = f"step {phi}: tip error {tip:.3g} m, RCM error {rcm:.3g} m exceed the bounds"
            break

        links = ToolLinks(segments=state.segments, x_w=state.x_w, link_jacobians=state.link_jacobians)
        repulsion = generalized_repulsive_force(links, forbidden, p_c, settings.repulsion)
        min_dist = min(min_dist, repulsion.min_distance)
        if repulsion.penetrated:
            outcome, done = Outcome.VIOLATES_FORBIDDEN_REGION, phi
            region = scene.region_of(repulsion.min_distance_point)
            text = violation_text(phi, settings.dt, repulsion.min_distance_link, repulsion.min_distance,
                                  settings.repulsion.d_c, region)
            break
        forces[phi] = repulsion.generalized_force
        link_points[phi, 0] = state.segments[0, 0]  # the wrist, then each link's end point
        link_points[phi, 1:] = state.segments[:, 1]
        k_delta[phi] = float(np.sum(pressure_distances(links, scene.tumour_center, scene.tumour_radius)))
        k_kappa[phi] = isotropy(state.J_e)
        if not math.isfinite(k_kappa[phi]):
            outcome, text, done = Outcome.TRACKING_DIVERGED, f"step {phi}: J_e is singular (kappa = inf)", phi
            break

        # Semi-implicit Euler: velocity first, then position with the new velocity.
        qdot = qdot + quantities.qddot * settings.dt
        q = q + qdot * settings.dt
        if progress is not None:
            progress(phi)

    trace = StepTrace(times=np.arange(done, dtype=np.float64) * settings.dt, link_points=link_points[:done], p_c=p_c)
    sets = StepSets.of_rollout(forces[:done], k_delta[:done], k_kappa[:done], trace)
    return RolloutResult(
        point=p_c, outcome=outcome, reason_text=text, steps_done=done, sets=sets, max_rcm_error_m=max_rcm,
        max_tip_error_m=max_tip, max_orientation_error_rad=max_orient, min_forbidden_distance_m=min_dist, q0=q0,
        times=np.asarray(rec_t), joint_positions=np.asarray(rec_q).reshape(-1, dof),
        elapsed_s=time.perf_counter() - started, forbidden_region=region,
    )


def violation_text(phi: int, dt: float, link: int, distance: float, d_c: float, region: str) -> str:
    """Both engines' reason for a forbidden-region violation at step ``phi`` (``dt`` s): link ``link`` (0: the
    shaft) at ``distance`` m (< ``d_c`` m) from the region ``region`` ("": an unnamed cloud)."""
    name = "shaft" if link == 0 else f"tool link {link}"
    where = f"{region!r}" if region else "the forbidden region"
    return (f"step {phi} (t = {phi * dt:.3f} s): link {link} ({name}) is {distance * 1e3:.3f} mm from {where} "
            f"(d_c = {d_c * 1e3:.3f} mm)")


def model_A(chain: ToolChain, q: np.ndarray, p_c: np.ndarray) -> np.ndarray:
    """The joint-space constraint Jacobian ``A = A_c J_s`` (2, n) at ``q`` (eq 7)."""
    state = chain.kinematics(q)
    return constraint_coordinates(state, p_c)[1] @ state.J_s
