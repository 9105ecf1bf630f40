"""The fast rollout engine (core/fast.py) against the reference implementation, which is the oracle.

Every expected value here comes from the reference (Pinocchio kinematics, the finite-difference admittance
model, ``simulate_candidate``, ``generalized_repulsive_force``); the fast engine is only compared to it.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from incision_planner.core import fast, fast_probes
from incision_planner.core import kernels as fk
from incision_planner.core.admittance import (
    AdmittanceModel,
    constraint_coordinates,
    null_space_reference,
)
from incision_planner.core.chain import ChainSpec, RobotSpec, ToolChain
from incision_planner.core.metrics import cost_terms
from incision_planner.core.model import Outcome, RepulsionParams, RolloutResult, Scene
from incision_planner.core.proximity import ToolLinks, closest_points_on_segment, generalized_repulsive_force
from incision_planner.core.reference_engine import model_A, simulate_candidate
from incision_planner.core.robots import ROBOTS, robot_spec
from incision_planner.core.scene import builtin_scene
from incision_planner.core.trajectory import DesiredTrajectory

F_RTOL = 1e-6  # the equivalence bound on F, F_f, F_delta, F_kappa


@pytest.fixture(scope="module")
def scene():
    return builtin_scene()


@pytest.fixture(scope="module")
def kuka() -> ToolChain:
    return ToolChain(RobotSpec())


@pytest.fixture(scope="module")
def panda() -> ToolChain:
    return ToolChain(RobotSpec.panda())


def _chain(request, name: str) -> ToolChain:
    return request.getfixturevalue(name)


def _limits(chain: ToolChain) -> tuple[np.ndarray, np.ndarray]:
    """Joint limits, the unbounded tool joints clipped to [-pi, pi]."""
    return np.clip(chain.lower_limits, -np.pi, np.pi), np.clip(chain.upper_limits, -np.pi, np.pi)


# ------------------------------------------------------------------------------------------- kinematics
@pytest.mark.parametrize("robot", ["kuka", "panda"])
def test_compiled_kinematics_equal_pinocchio(request, robot) -> None:
    chain = _chain(request, robot)
    arrays = fast.chain_arrays(chain)
    rng = np.random.default_rng(3)
    for _ in range(25):
        q = rng.uniform(*_limits(chain))
        state = chain.kinematics(q)
        got = fast_probes.kinematics_arrays(arrays, q)
        np.testing.assert_allclose(got["p_w"], state.p_w, atol=1e-14)
        np.testing.assert_allclose(got["R_w"], state.R_w, atol=1e-14)
        np.testing.assert_allclose(got["p_s"], state.p_s, atol=1e-14)
        np.testing.assert_allclose(got["link_ends"], state.link_ends, atol=1e-14)
        np.testing.assert_allclose(got["R_e"], state.R_e, atol=1e-14)
        np.testing.assert_allclose(got["J_e"], state.J_e, atol=1e-14)
        # the link Jacobians J_k of eq 21 are the tool columns of the geometric Jacobian at p_k
        n, z, o = chain.n, got["z"], got["o"]
        for k in range(1, chain.m + 1):
            p_k = got["link_ends"][k]
            J_k = np.zeros((6, chain.m))
            for j in range(k):
                J_k[:3, j] = np.cross(z[n + j], p_k - o[n + j])
                J_k[3:, j] = z[n + j]
            np.testing.assert_allclose(J_k, state.link_jacobians[k - 1], atol=1e-14)


@pytest.mark.parametrize("robot", ["kuka", "panda"])
def test_analytic_rates_equal_central_differences(request, robot, scene) -> None:
    """A, A_dot, Z, Z_dot, J_l, J_l_dot and qddot of the compiled model against the reference model."""
    chain = _chain(request, robot)
    arrays = fast.chain_arrays(chain)
    rng = np.random.default_rng(5)
    trajectory = DesiredTrajectory(scene.path_poses, scene.duration)
    table = fast.desired_table(trajectory, scene.settings.dt, scene.settings.steps)
    g = scene.settings.gains
    gains = np.array([g.a, g.k1, g.k2, g.d1, g.d2])
    n = chain.n
    for _ in range(6):
        lo, hi = _limits(chain)
        q = rng.uniform(0.5 * lo, 0.5 * hi)
        state = chain.kinematics(q)
        p_c = state.p_w + 0.12 * state.x_w + rng.normal(0.0, 0.002, 3)  # near the shaft: x_c != 0
        Z0 = null_space_reference(model_A(chain, q, p_c))
        model = AdmittanceModel(chain, p_c, Z0, g)
        qdot = rng.normal(0.0, 0.5, chain.dof)
        phi = int(rng.integers(0, scene.settings.steps))
        ref = model.step(q, qdot, trajectory.sample(phi * scene.settings.dt))
        A_dot, Z_dot, J_l_dot = model._rates(q, qdot)
        got = fast_probes.step_arrays(arrays, q, qdot, table[phi], p_c, Z0, gains)
        got_J_l_dot = np.hstack([got["J_e_dot"][:, :n] @ got["Z"].T + got["J_e"][:, :n] @ got["Z_dot"].T,
                                 got["J_e_dot"][:, n:]])
        _, A_c = constraint_coordinates(state, p_c)
        np.testing.assert_allclose(got["A"], A_c @ state.J_s, atol=1e-13)
        np.testing.assert_allclose(got["Z"], ref.Z, atol=1e-12)
        np.testing.assert_allclose(got["J_l"], ref.J_l, atol=1e-12)
        # the reference's central differences (step 1e-6 rad) are good to ~1e-9 relative
        for mine, theirs in ((got["A_dot"], A_dot), (got["Z_dot"], Z_dot), (got_J_l_dot, J_l_dot)):
            np.testing.assert_allclose(mine, theirs, atol=1e-7 * np.abs(theirs).max())
        np.testing.assert_allclose(got["qddot"], ref.qddot, atol=1e-7 * np.abs(ref.qddot).max())
        assert got["tip"] == pytest.approx(np.linalg.norm(ref.tip_error), rel=1e-12, abs=1e-15)
        assert got["orient"] == pytest.approx(np.linalg.norm(ref.e_q), rel=1e-9, abs=1e-14)


def test_desired_table_equals_trajectory_sampling(scene) -> None:
    trajectory = DesiredTrajectory(scene.path_poses, scene.duration)
    dt, steps = scene.settings.dt, scene.settings.steps
    table = fast.desired_table(trajectory, dt, steps)
    for phi in [*range(0, steps, 97), steps - 1]:
        d = trajectory.sample(phi * dt)
        row = np.concatenate([d.p, d.v, d.a, d.R.ravel(), d.omega, d.omega_dot])
        np.testing.assert_allclose(table[phi], row, rtol=0, atol=1e-12 * max(1.0, np.abs(row).max()))


# ----------------------------------------------------------------------------------------- equivalence
def assert_equivalent(fast_result: RolloutResult, ref: RolloutResult, weights) -> None:
    """Same outcome, step count, reason and trajectory; F terms within F_RTOL; sets and summaries tight."""
    assert fast_result.outcome is ref.outcome, (fast_result.reason_text, ref.reason_text)
    assert fast_result.steps_done == ref.steps_done
    assert fast_result.reason_text == ref.reason_text
    if ref.q0 is None:
        assert fast_result.q0 is None
        return
    np.testing.assert_array_equal(fast_result.q0, ref.q0)
    np.testing.assert_array_equal(fast_result.times, ref.times)
    np.testing.assert_allclose(fast_result.joint_positions, ref.joint_positions, rtol=0, atol=1e-8)
    a, b = fast_result.sets, ref.sets
    # k_c and k_a are projections of the force that can cancel to rounding level: compare them against the
    # size of the whole generalized force of the run
    scale = max(b.k_c.max(initial=0.0), b.k_tau.max(initial=0.0), b.k_a.max(initial=0.0))
    for name in ("k_c", "k_tau", "k_a"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=1e-6, atol=1e-8 * scale + 1e-12,
                                   err_msg=name)
    np.testing.assert_allclose(a.k_delta, b.k_delta, rtol=1e-8, atol=1e-14)
    np.testing.assert_allclose(a.k_kappa, b.k_kappa, rtol=1e-9)
    assert fast_result.max_rcm_error_m == pytest.approx(ref.max_rcm_error_m, rel=1e-5, abs=1e-12)
    assert fast_result.max_tip_error_m == pytest.approx(ref.max_tip_error_m, rel=1e-5, abs=1e-12)
    assert fast_result.max_orientation_error_rad == pytest.approx(ref.max_orientation_error_rad, rel=1e-6,
                                                                  abs=1e-12)
    assert fast_result.min_forbidden_distance_m == pytest.approx(ref.min_forbidden_distance_m, rel=1e-9)
    if ref.feasible:
        mine, theirs = cost_terms(a, weights), cost_terms(b, weights)
        for term in ("f", "f_f", "f_delta", "f_kappa"):
            assert getattr(mine, term) == pytest.approx(getattr(theirs, term), rel=F_RTOL, abs=1e-300), term


@pytest.fixture(scope="module")
def builtin_full_runs(scene, kuka):
    """Full 5000-step reference runs of three candidates: the corner (feasible, never within the cull range:
    the exact-nearest fallback), a feasible one with strong repulsion, and one that violates the region."""
    geometry = scene
    ids = (0, 23, 41)
    return {k: simulate_candidate(kuka, geometry, scene.candidates.points[k], scene.settings) for k in ids}


@pytest.mark.slow  # the three 5000-step reference runs: ~30 s on a 2-core machine
@pytest.mark.parametrize("candidate", [0, 23, 41])
def test_builtin_scene_full_runs_match_reference(scene, builtin_full_runs, candidate) -> None:
    ref = builtin_full_runs[candidate]
    result = fast.fast_rollout(scene, scene.candidates.points[candidate], scene.settings)
    assert_equivalent(result, ref, scene.weights)
    expected = {0: Outcome.FEASIBLE, 23: Outcome.FEASIBLE, 41: Outcome.VIOLATES_FORBIDDEN_REGION}[candidate]
    assert ref.outcome is expected  # the cases are what they are meant to cover
    if candidate == 23:
        assert ref.sets.k_tau.max() > 1.0


def test_builtin_scene_all_candidates_short_runs(scene, kuka) -> None:
    """All 60 candidates, first 100 steps: initial IK, transient, kappa and sets identical to the reference."""
    settings = replace(scene.settings, steps=100, record_every=7)
    geometry = scene
    for point in scene.candidates.points:
        ref = simulate_candidate(kuka, geometry, point, settings)
        assert_equivalent(fast.fast_rollout(geometry, point, settings), ref, scene.weights)


def test_every_registry_robot_runs_the_rollout_compiled_for_its_shape() -> None:
    """With the default tool every arm of the registry is one of the shapes set-up compiles specialised."""
    for name in ROBOTS:
        arrays = fast.chain_arrays(ChainSpec(robot=robot_spec(name)).build())
        assert (arrays.n, arrays.m) in fk.SPECIALISED_SHAPES, name


def test_the_generic_rollout_matches_the_reference(scene, kuka, monkeypatch) -> None:
    """A chain of another shape (a custom tool) runs the generic kernel (n, m run-time values): the same
    equivalence with the reference as the specialised one."""
    monkeypatch.setattr(fk, "rollout_for", fk.generic_rollout)
    settings = replace(scene.settings, steps=300, record_every=7)
    stepped = 0
    for point in scene.candidates.points[::6]:
        ref = simulate_candidate(kuka, scene, point, settings)
        result = fast.fast_rollout(scene, point, settings)
        assert_equivalent(result, ref, scene.weights)
        stepped += result.steps_done > 0
    assert stepped >= 5  # the kernel ran, not only the exclusions before it


def test_threaded_batch_equals_one_by_one(scene) -> None:
    settings = replace(scene.settings, steps=60)
    geometry = scene
    points = scene.candidates.points[::7]
    threaded = fast.fast_rollout_batch(geometry, points, settings, threads=2)
    for point, result in zip(points, threaded, strict=True):
        single = fast.fast_rollout(geometry, point, settings)
        np.testing.assert_array_equal(result.point, point)
        np.testing.assert_array_equal(result.joint_positions, single.joint_positions)
        np.testing.assert_array_equal(result.sets.k_kappa, single.sets.k_kappa)


def test_exclusions_before_the_start_and_tracking_divergence(scene, kuka) -> None:
    geometry = scene
    far = np.array([2.0, 2.0, 2.0])
    cases = [
        (far, scene.settings, Outcome.UNREACHABLE),
        (scene.candidates.points[3], replace(scene.settings, ik_max_iterations=2), Outcome.IK_FAILED),
        # a tip bound below the tracking error (a few um): "diverged" as soon as the path starts
        (scene.candidates.points[3], replace(scene.settings, steps=300, tip_error_bound=1e-8),
         Outcome.TRACKING_DIVERGED),
    ]
    for point, settings, outcome in cases:
        ref = simulate_candidate(kuka, geometry, point, settings)
        assert ref.outcome is outcome
        assert_equivalent(fast.fast_rollout(geometry, point, settings), ref, scene.weights)


def _random_scene(seed: int, scene, kuka, *, min_gap: float) -> tuple[Scene, object, np.ndarray]:
    """A scene with a random forbidden cloud placed around the links' path of a random candidate.

    The path is run 5 times faster than in the built-in scene (2 s) so that the tool sweeps a good part of it
    in 350 steps. Cloud points are put at up to 9 mm from the links at random steps of the anchor candidate's
    run, keeping only those at least ``min_gap`` from every link at every step (the cloud does not act on the
    motion, so the anchor meets them as placed) and nothing within 2.2 mm in the first 100 steps; plus a
    uniform far background. The two other candidates are within 0.3 mm of the anchor.
    """
    rng = np.random.default_rng(seed)
    settings = replace(scene.settings, steps=350, record_every=1)
    geometry = replace(scene, forbidden=np.zeros((0, 3)), duration=2.0)
    grid = scene.candidates.points
    lo, hi = grid.min(axis=0), grid.max(axis=0)
    anchor = rng.uniform(lo, hi)
    candidates = anchor + np.array([[0.0, 0.0, 0.0], [0.0, *rng.uniform(-3e-4, 3e-4, 2)],
                                    [0.0, *rng.uniform(-3e-4, 3e-4, 2)]])
    free = simulate_candidate(kuka, geometry, candidates[0], settings)
    assert free.feasible
    segments = np.array([kuka.kinematics(q).segments for q in free.joint_positions])  # (steps, 3, 2, 3)
    picks = rng.integers(0, len(segments), 1500)
    links = rng.choice(3, size=1500, p=[0.8, 0.1, 0.1])
    a, b = segments[picks, links, 0], segments[picks, links, 1]
    axis = (b - a) / np.linalg.norm(b - a, axis=1, keepdims=True)
    direction = rng.normal(size=(1500, 3))
    direction -= axis * np.sum(axis * direction, axis=1, keepdims=True)
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    points = a + rng.uniform(0, 1, (1500, 1)) * (b - a) + direction * rng.uniform(min_gap, 0.009, (1500, 1))
    nearest = np.full(len(points), np.inf)
    for step, step_segments in enumerate(segments):
        for start, stop in step_segments:
            nearest = np.minimum(nearest, closest_points_on_segment(start, stop, points)[1])
        if step == 100:  # nothing within 2.2 mm in the first 100 steps: exclusions come later in the run
            keep = nearest >= 0.0022
            points, nearest = points[keep], nearest[keep]
    points = points[nearest >= min_gap]
    background = rng.uniform(-0.6, 0.6, (2000, 3)) + np.array([0.0, 0.0, 0.6])
    cloud = np.vstack([points, background])
    return replace(geometry, forbidden=cloud), replace(settings, record_every=9), candidates


@pytest.mark.parametrize(("seed", "min_gap"), [(11, 0.0022), (12, 0.0017), (13, 0.003)])
def test_random_scenes_match_reference(scene, kuka, seed, min_gap) -> None:
    geometry, settings, candidates = _random_scene(seed, scene, kuka, min_gap=min_gap)
    outcomes, max_torque = [], 0.0
    for point in candidates:
        ref = simulate_candidate(kuka, geometry, point, settings)
        assert_equivalent(fast.fast_rollout(geometry, point, settings), ref, scene.weights)
        outcomes.append(ref.outcome)
        max_torque = max(max_torque, ref.sets.k_tau.max(initial=0.0))
    assert max_torque > 0.0  # the repulsion is exercised
    if min_gap < 0.002:  # points closer than d_c to the anchor's links: it must be excluded
        assert outcomes[0] is Outcome.VIOLATES_FORBIDDEN_REGION
    else:
        assert outcomes[0] is Outcome.FEASIBLE


# -------------------------------------------------------------------------------------------- isotropy
def _cayley(skew: np.ndarray) -> np.ndarray:
    """The orthogonal ``(I - S)^{-1} (I + S)`` of a skew-symmetric ``S``."""
    eye = np.eye(len(skew))
    return np.linalg.solve(eye - skew, eye + skew)


def test_isotropy_from_eigenvalues_equals_svd() -> None:
    """kappa = sqrt(lambda_max / lambda_min) of J J^T (J = U S V^T gives J J^T = U S^2 U^T) equals
    sigma_max / sigma_min of numpy's SVD: independent random matrices (full decompositions), and a smooth
    sequence J(t) = U(t) diag(s(t)) V(t)^T whose singular values are known and cross (the smallest two at
    t = 1/2, the largest two at t = 8/15), where most steps refine the previous step's eigenvectors."""
    rng = np.random.default_rng(7)
    for cols in (7, 9):  # the Panda's and the KUKA's tool chains
        jacobians = rng.normal(size=(100, 6, cols)) * rng.uniform(0.01, 10.0, (100, 6, 1))
        kappa, _ = fast_probes.isotropy_sequence(jacobians)
        sv = np.linalg.svd(jacobians, compute_uv=False)
        # forming J J^T costs ~eps kappa^2 relative (kappa up to ~1e3 here); 1e-9 is the bench's k_kappa bound
        np.testing.assert_allclose(kappa, sv[:, 0] / sv[:, -1], rtol=1e-9)

    t = np.linspace(0.0, 1.0, 2000)
    s = np.stack([3.0 - t, 2.2 + 0.5 * t, 2.0 + 0 * t, 1.5 + 0 * t, 0.3 + 0.2 * t, 0.5 - 0.2 * t], axis=1)
    skew_u, skew_v = rng.normal(size=(6, 6)), rng.normal(size=(9, 9))
    skew_u, skew_v = 0.3 * (skew_u - skew_u.T), 0.3 * (skew_v - skew_v.T)
    jacobians = np.array([_cayley(ti * skew_u) @ np.diag(si) @ _cayley(ti * skew_v)[:, :6].T
                          for ti, si in zip(t, s, strict=True)])
    kappa, refined = fast_probes.isotropy_sequence(jacobians)
    np.testing.assert_allclose(kappa, s.max(axis=1) / s.min(axis=1), rtol=1e-10)
    assert not refined[0]  # nothing to refine from at the first matrix
    # the refinement is what runs; the decomposition also runs near the two crossings and wherever J J^T has
    # drifted by the gap to the inner eigenvalues since the last one (here J J^T moves by about its own size)
    assert refined.mean() > 0.8

    # a new smallest eigenvalue while the old extreme eigenvector stays an exact eigenvector (residual 0): the
    # refinement alone would keep lambda = 1; the certificate (the drift of J J^T against the gap) rejects it
    jjt = np.diag([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    moved = jjt.copy()
    moved[3, 3] = 0.5
    jacobians = np.stack([np.sqrt(np.pad(k, ((0, 0), (0, 3)))) for k in (jjt, moved)])  # J = [sqrt(K) 0]
    kappa, refined = fast_probes.isotropy_sequence(jacobians)
    np.testing.assert_allclose(kappa, [math.sqrt(6.0), math.sqrt(12.0)], rtol=1e-14)
    assert not refined[1]

    # rank-deficient (two equal rows) after a regular matrix: inf, as metrics.isotropy
    singular = jacobians[-1].copy()
    singular[5] = singular[4]
    kappa, _ = fast_probes.isotropy_sequence(np.stack([jacobians[-1], singular]))
    assert kappa[1] == np.inf


# --------------------------------------------------------------------------------------------- culling
@pytest.mark.parametrize("size", [1_000, 10_000, 100_000])
def test_culled_repulsion_equals_brute_force(kuka, size) -> None:
    """The rollout's incremental culled repulsion == the reference brute force, pose after pose."""
    rng = np.random.default_rng(size)
    arrays = fast.chain_arrays(kuka)
    params = RepulsionParams()
    q0 = np.array([-0.11, -0.61, 0.07, 1.64, 0.49, 1.0, 1.27, -0.08, 1.0])
    # a random walk of the joints: the links move 0.05-0.5 mm per pose, so the sets are refreshed now and then
    steps = 80
    configurations = q0 + np.cumsum(rng.normal(0.0, 4e-4, (steps, q0.size)), axis=0)
    all_segments = np.array([kuka.kinematics(q).segments for q in configurations])  # (steps, 3, 2, 3)
    count = min(size // 2, 4000)
    picks, links = rng.integers(0, steps, count), rng.choice(3, size=count, p=[0.8, 0.1, 0.1])
    a, b = all_segments[picks, links, 0], all_segments[picks, links, 1]
    axis = (b - a) / np.linalg.norm(b - a, axis=1, keepdims=True)
    direction = rng.normal(size=(count, 3))
    direction -= axis * np.sum(axis * direction, axis=1, keepdims=True)
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    near = a + rng.uniform(0, 1, (count, 1)) * (b - a) + direction * rng.uniform(0.002, 0.012, (count, 1))
    nearest = np.full(count, np.inf)
    for step_segments in all_segments:
        for start, stop in step_segments:
            nearest = np.minimum(nearest, closest_points_on_segment(start, stop, near)[1])
    near = near[nearest > 0.00205]
    # one point inside d_c of the shaft at the last poses: the penetration flag is compared too
    a, b = all_segments[-1, 0]
    side = np.cross(b - a, [0.0, 0.0, 1.0])
    near = np.vstack([near, 0.5 * (a + b) + 0.0019 * side / np.linalg.norm(side)])
    background = rng.uniform(-0.7, 0.7, (size - len(near), 3)) + np.array([0.0, 0.0, 0.6])
    cloud_points = np.vstack([np.array(near), background])
    cloud = fast.FastCloud.build(cloud_points)
    p_c = kuka.kinematics(q0).p_w + 0.1 * kuka.kinematics(q0).x_w
    margin = fast.DEFAULT_MARGIN
    forces, info, refreshes = fast_probes.repulsion_sequence(cloud, arrays, configurations, p_c, params.d_c,
                                                      params.d_0, params.k_rep, margin)
    assert refreshes > 3  # the refresh logic is exercised
    active = 0
    for i, q in enumerate(configurations):
        state = kuka.kinematics(q)
        links = ToolLinks(segments=state.segments, x_w=state.x_w, link_jacobians=state.link_jacobians)
        ref = generalized_repulsive_force(links, cloud_points, p_c, params)
        assert bool(info[i, 3]) == ref.penetrated
        if info[i, 2]:  # resolved: the minimum is exact
            assert info[i, 0] == pytest.approx(ref.min_distance, rel=1e-12)
            assert int(info[i, 1]) == ref.min_distance_link
        else:  # unresolved: the true minimum is beyond the cull range
            assert ref.min_distance > params.reach + margin
        if not ref.penetrated:
            scale = np.abs(ref.generalized_force).max()
            active += scale > 0
            np.testing.assert_allclose(forces[i], ref.generalized_force, rtol=1e-9, atol=1e-12 * scale + 1e-300)
    assert active > steps // 4  # most poses have forces
    assert info[-1, 3] == 1.0
