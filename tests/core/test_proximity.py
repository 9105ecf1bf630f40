"""Closest points, repulsive forces (eqs 18-19), generalised force (eqs 20-21), pressure distance (eq 27).

Expected values come from the formulas, worked by hand in each test, or from a literal term-by-term
implementation of eqs 20-21 (loops, explicit G matrices) written here independently of the vectorised code.
"""

from __future__ import annotations

import math
import timeit

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from incision_planner.core.model import RepulsionParams
from incision_planner.core.proximity import (
    PreparedCloud,
    ToolLinks,
    closest_points_on_segment,
    generalized_repulsive_force,
    pressure_distances,
    repulsive_force,
)

PARAMS = RepulsionParams()  # d_c = 2 mm, d_0 = 4.25 mm, k = 1 (paper section VI)
D_C, D_0 = PARAMS.d_c, PARAMS.d_0
REACH = D_C + D_0


def skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def force_magnitude(d: float, k: float = 1.0, d_c: float = D_C, d_0: float = D_0) -> float:
    """|f| of eq 18 written out: k / (d_0^2 (1 - psi)) ln(1 / (1 - psi)) (d_0 + d_c - d)."""
    if d >= d_c + d_0:
        return 0.0
    psi = ((d_0 + d_c - d) / d_0) ** 2
    return k / (d_0**2 * (1.0 - psi)) * math.log(1.0 / (1.0 - psi)) * (d_0 + d_c - d)


# ------------------------------------------------------------------------------------------ closest points
@pytest.mark.parametrize(
    ("point", "closest", "distance"),
    [
        ((0.3, 2.0, 0.0), (0.3, 0.0, 0.0), 2.0),  # projects inside the segment
        ((-1.0, 1.0, 0.0), (0.0, 0.0, 0.0), math.sqrt(2.0)),  # beyond a
        ((3.0, 0.0, 4.0), (1.0, 0.0, 0.0), math.sqrt(2.0**2 + 4.0**2)),  # beyond b
        ((0.5, 0.0, 0.0), (0.5, 0.0, 0.0), 0.0),  # on the segment
        ((1.0, 0.0, 0.0), (1.0, 0.0, 0.0), 0.0),  # at the end b
    ],
)
def test_closest_point_hand_cases(point, closest, distance) -> None:
    c, d = closest_points_on_segment([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], np.array([point]))
    np.testing.assert_allclose(c, [closest], atol=1e-15)
    np.testing.assert_allclose(d, [distance], atol=1e-15)


def test_closest_point_many_at_once_and_oblique_segment() -> None:
    # direction (1, 1, 0)/sqrt(2), length 2 sqrt(2)
    a, b = np.array([1.0, 1.0, 1.0]), np.array([3.0, 3.0, 1.0])
    points = np.array([[2.0, 2.0, 5.0], [3.0, 1.0, 1.0], [0.0, 0.0, 1.0], [5.0, 4.0, 1.0]])
    c, d = closest_points_on_segment(a, b, points)
    # (2,2,5): foot (2,2,1), distance 4. (3,1,1): foot at the midpoint (2,2,1), distance sqrt(2).
    # (0,0,1): beyond a, distance sqrt(2). (5,4,1): beyond b, distance |(2,1,0)| = sqrt(5).
    np.testing.assert_allclose(c, [[2, 2, 1], [2, 2, 1], [1, 1, 1], [3, 3, 1]], atol=1e-15)
    np.testing.assert_allclose(d, [4.0, math.sqrt(2), math.sqrt(2), math.sqrt(5)], rtol=1e-15)


def test_closest_point_degenerate_segment() -> None:
    c, d = closest_points_on_segment([1.0, 2.0, 3.0], [1.0, 2.0, 3.0], np.array([[1.0, 2.0, 5.0], [1.0, 2.0, 3.0]]))
    np.testing.assert_array_equal(c, [[1.0, 2.0, 3.0], [1.0, 2.0, 3.0]])
    np.testing.assert_allclose(d, [2.0, 0.0])
    assert np.all(np.isfinite(c))


def test_closest_point_empty_points() -> None:
    c, d = closest_points_on_segment([0.0, 0, 0], [1.0, 0, 0], np.zeros((0, 3)))
    assert c.shape == (0, 3) and d.shape == (0,)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"a": [0.0, 0.0], "b": [1.0, 0, 0], "points": np.zeros((1, 3))}, "a"),
        ({"a": [0.0, 0, 0], "b": [1.0, np.nan, 0], "points": np.zeros((1, 3))}, "b"),
        ({"a": [0.0, 0, 0], "b": [1.0, 0, 0], "points": np.zeros(3)}, "points"),
        ({"a": [0.0, 0, 0], "b": [1.0, 0, 0], "points": [[np.inf, 0, 0]]}, "points"),
    ],
)
def test_closest_point_rejects_bad_input(kwargs, name) -> None:
    with pytest.raises(ValueError, match=rf"^{name} "):
        closest_points_on_segment(**kwargs)


coord = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)
vec3 = st.tuples(coord, coord, coord).map(np.array)


@settings(max_examples=200, deadline=None)
@given(a=vec3, b=vec3, p=vec3)
def test_closest_point_against_dense_sampling(a: np.ndarray, b: np.ndarray, p: np.ndarray) -> None:
    n = 10_001
    samples = a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)
    brute = float(np.min(np.linalg.norm(samples - p, axis=1)))
    c, d = closest_points_on_segment(a, b, p[None, :])
    half_step = 0.5 * float(np.linalg.norm(b - a)) / (n - 1)
    assert brute >= d[0] - 1e-12  # no sample beats the closest point
    assert brute <= d[0] + half_step + 1e-12  # and one sample is within half a sampling step of it
    # The returned point lies on the segment and is at the returned distance.
    assert math.isclose(float(np.linalg.norm(c[0] - p)), float(d[0]), rel_tol=1e-12, abs_tol=1e-15)
    ab = b - a
    if ab @ ab > 0:
        t = float((c[0] - a) @ ab / (ab @ ab))
        assert -1e-12 <= t <= 1 + 1e-12
        np.testing.assert_allclose(c[0], a + t * ab, atol=1e-12)


# ------------------------------------------------------------------------------------------- repulsive force
def one_force(d: float, params: RepulsionParams = PARAMS, direction=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Force on a closest point at distance d from a cloud point at the origin, along ``direction``."""
    u = np.asarray(direction, dtype=float)
    u = u / np.linalg.norm(u)
    return repulsive_force((d * u)[None, :], np.zeros((1, 3)), params)[0]


def test_force_zero_at_and_beyond_activation() -> None:
    assert np.array_equal(one_force(REACH), np.zeros(3))
    assert np.array_equal(one_force(REACH + 1e-9), np.zeros(3))
    assert np.array_equal(one_force(0.1), np.zeros(3))
    # and continuous there: tiny just inside
    assert 0.0 < np.linalg.norm(one_force(REACH - 1e-9)) < 1e-6


def test_force_hand_value_at_half_activation() -> None:
    # d = d_c + d_0 / 2: d_0 + d_c - d = d_0 / 2, psi = (1/2)^2 = 1/4, 1 - psi = 3/4,
    # ln(1/(1 - psi)) = ln(4/3), |e| = d_0 / 2,
    # so |f| = k / (d_0^2 * 3/4) * ln(4/3) * d_0 / 2 = (2/3) k ln(4/3) / d_0.
    expected = (2.0 / 3.0) * 1.0 * math.log(4.0 / 3.0) / 0.00425  # = 45.1266... N
    f = one_force(D_C + D_0 / 2.0, direction=(1.0, 2.0, 2.0))
    assert math.isclose(float(np.linalg.norm(f)), expected, rel_tol=1e-12)
    assert math.isclose(expected, 45.12664, rel_tol=1e-6)
    # with a gain k = 2.5 and other d_c, d_0: same psi, force scales with k / d_0
    params = RepulsionParams(d_c=0.001, d_0=0.002, k_rep=2.5)
    f2 = one_force(0.001 + 0.001, params)
    assert math.isclose(float(np.linalg.norm(f2)), (2.0 / 3.0) * 2.5 * math.log(4.0 / 3.0) / 0.002, rel_tol=1e-12)


def test_force_direction_is_away_from_cloud_point() -> None:
    p_r = np.array([[0.1, 0.2, 0.3], [0.1, 0.2, 0.3]])
    p_star = p_r + np.array([[0.003, 0.0, 0.0], [0.0, -0.002, 0.0025]])
    f = repulsive_force(p_star, p_r, PARAMS)
    for i in range(2):
        r = p_star[i] - p_r[i]
        cos = f[i] @ r / (np.linalg.norm(f[i]) * np.linalg.norm(r))
        assert math.isclose(cos, 1.0, rel_tol=1e-12)
        assert math.isclose(float(np.linalg.norm(f[i])), force_magnitude(float(np.linalg.norm(r))), rel_tol=1e-12)


def test_force_magnitude_strictly_increases_towards_d_c() -> None:
    distances = np.linspace(REACH, D_C, 2001)[:-1]  # decreasing, stopping just short of d_c
    magnitudes = np.array([np.linalg.norm(one_force(d)) for d in distances])
    assert magnitudes[0] == 0.0
    assert np.all(np.diff(magnitudes) > 0.0)
    assert np.linalg.norm(one_force(D_C + 1e-12)) > 1e6  # unbounded as d -> d_c


@pytest.mark.parametrize("d", [D_C, D_C - 1e-6, 0.0005])
def test_force_raises_on_penetration(d: float) -> None:
    p_star = np.array([[0.0, 0.0, d], [0.0, 0.0, 0.004]])
    with pytest.raises(ValueError, match=r"1 point\(s\) at or within d_c .*min distance"):
        repulsive_force(p_star, np.zeros((2, 3)), PARAMS)


def test_force_rejects_mismatched_shapes() -> None:
    with pytest.raises(ValueError, match="same shape"):
        repulsive_force(np.zeros((2, 3)), np.zeros((3, 3)), PARAMS)


@pytest.mark.parametrize("name", ["d_c", "d_0", "k_rep"])
@pytest.mark.parametrize("value", [0.0, -1.0, math.nan, math.inf])
def test_params_validation_names_field(name: str, value: float) -> None:
    with pytest.raises(ValueError, match=rf"RepulsionParams\.{name}"):
        RepulsionParams(**{name: value})


# ---------------------------------------------------------------------------------------- generalised force
def straight_tool(jacobians: np.ndarray | None = None) -> ToolLinks:
    """Shaft along x from p_w = (-0.25, 0, 0) to p_s = 0, link 1 to p_1 = (0.01, 0, 0), link 2 up to
    p_e = (0.01, 0, 0.01); x_w = (1, 0, 0)."""
    segments = np.array(
        [
            [[-0.25, 0.0, 0.0], [0.0, 0.0, 0.0]],
            [[0.0, 0.0, 0.0], [0.01, 0.0, 0.0]],
            [[0.01, 0.0, 0.0], [0.01, 0.0, 0.01]],
        ]
    )
    if jacobians is None:
        jacobians = np.zeros((2, 6, 2))
    return ToolLinks(segments=segments, x_w=np.array([1.0, 0.0, 0.0]), link_jacobians=jacobians)


P_C = np.array([-0.05, 0.0, 0.0])


def test_generalized_force_near_shaft_only() -> None:
    # A cloud point beyond the wrist end p_w: closest point p* = p_w = (-0.25, 0, 0),
    # p* - p_r = (0.002, -0.003, 0), d = sqrt(13) mm, inside the activation band (2, 6.25) mm.
    links = straight_tool(np.arange(24.0).reshape(2, 6, 2) * np.array([1.0, 0.0]))  # J_1 col 0, J_2 anything
    p_r = np.array([-0.252, 0.003, 0.0])
    d = math.sqrt(0.002**2 + 0.003**2)
    mag = force_magnitude(d)
    fx, fy, fz = mag * 0.002 / d, mag * -0.003 / d, 0.0
    # torque about p_c: (p* - p_c) x f with p* - p_c = (-0.2, 0, 0)
    rx, ry, rz = -0.2, 0.0, 0.0
    torque = (ry * fz - rz * fy, rz * fx - rx * fz, rx * fy - ry * fx)  # = (0, 0, -0.2 fy)
    result = generalized_repulsive_force(links, np.array([p_r]), P_C, PARAMS)
    expected = np.array([fx, *torque, 0.0, 0.0])  # row 1 = x_w . f = fx; the shaft gives no tool torques
    np.testing.assert_allclose(result.generalized_force, expected, rtol=1e-12, atol=1e-12)
    assert result.generalized_force.shape == (6,)
    assert math.isclose(result.min_distance, d, rel_tol=1e-12)
    assert result.min_distance_link == 0
    assert not result.penetrated


def test_generalized_force_near_link_2_with_hand_jacobian() -> None:
    # Link 2 runs from p_1 = (0.01, 0, 0) to p_2 = p_e = (0.01, 0, 0.01). Cloud point p_r = (0.014, 0, 0.007):
    # closest p* = (0.01, 0, 0.007), p* - p_r = (-0.004, 0, 0), d = 4 mm. Link 1 is sqrt(0.004^2 + 0.007^2)
    # = 8.06 mm away and the shaft 15.7 mm: both inactive. With F = |f|: f = (-F, 0, 0).
    j2 = np.arange(1.0, 13.0).reshape(6, 2)  # J_2 = [[1, 2], [3, 4], ..., [11, 12]]
    j1 = np.zeros((6, 2))
    j1[:, 0] = 100.0  # J_1 must not matter: link 1 feels no force
    links = straight_tool(np.stack([j1, j2]))
    F = force_magnitude(0.004)
    # row 1: x_w . f = -F
    # rows 2-4: (p* - p_c) x f = (0.06, 0, 0.007) x (-F, 0, 0)
    #         = (0*0 - 0.007*0, 0.007*(-F) - 0.06*0, 0.06*0 - 0*(-F))
    torque_c = [0.0, -0.007 * F, 0.0]
    # tool rows: J_2^T [f; (p* - p_2) x f], p* - p_2 = (0, 0, -0.003):
    # (0, 0, -0.003) x (-F, 0, 0) = (0*0 - (-0.003)*0, (-0.003)(-F) - 0*0, 0*0 - 0*(-F)) = (0, 0.003 F, 0)
    # wrench = (-F, 0, 0, 0, 0.003 F, 0); J_2^T wrench = (1*(-F) + 9*0.003F, 2*(-F) + 10*0.003F)
    tool = [-F + 9 * 0.003 * F, -2 * F + 10 * 0.003 * F]
    result = generalized_repulsive_force(links, np.array([[0.014, 0.0, 0.007]]), P_C, PARAMS)
    np.testing.assert_allclose(result.generalized_force, [-F, *torque_c, *tool], rtol=1e-12, atol=1e-9)
    assert result.min_distance_link == 2
    assert math.isclose(result.min_distance, 0.004, rel_tol=1e-12)


def test_generalized_force_empty_and_far_clouds() -> None:
    links = straight_tool()
    empty = generalized_repulsive_force(links, np.zeros((0, 3)), P_C, PARAMS)
    assert np.array_equal(empty.generalized_force, np.zeros(6))
    assert empty.min_distance == math.inf and empty.min_distance_link == -1 and not empty.penetrated

    # Far points: (0.01, 0, 0.05) is 4 cm above the tip p_e = (0.01, 0, 0.01) (link 2), (-0.1, 0.2, 0) is
    # 20 cm from the shaft.
    far = generalized_repulsive_force(links, np.array([[0.01, 0.0, 0.05], [-0.1, 0.2, 0.0]]), P_C, PARAMS)
    assert np.array_equal(far.generalized_force, np.zeros(6))
    assert math.isclose(far.min_distance, 0.04, rel_tol=1e-12)
    assert far.min_distance_link == 2 and not far.penetrated

    # Exactly at the activation distance: zero force too.
    at_reach = generalized_repulsive_force(links, np.array([[-0.1, REACH, 0.0]]), P_C, PARAMS)
    assert np.array_equal(at_reach.generalized_force, np.zeros(6))


@pytest.mark.parametrize("d", [0.0015, D_C, 0.0])
def test_generalized_force_penetration(d: float) -> None:
    links = straight_tool()
    cloud = np.array([[-0.1, 0.0, d], [-0.1, 0.0, 0.004], [0.3, 0.0, 0.0]])
    result = generalized_repulsive_force(links, cloud, P_C, PARAMS)
    assert result.penetrated
    assert result.generalized_force.shape == (6,) and np.all(np.isnan(result.generalized_force))
    assert math.isclose(result.min_distance, d, abs_tol=1e-15)
    assert result.min_distance_link == 0


def test_generalized_force_is_sum_over_points() -> None:
    rng = np.random.default_rng(3)
    jac = np.zeros((2, 6, 2))
    jac[0, :, 0] = rng.normal(size=6)
    jac[1] = rng.normal(size=(6, 2))
    links = straight_tool(jac)
    p1 = np.array([-0.1, 0.003, 0.002])  # near the shaft
    p2 = np.array([0.012, -0.001, 0.006])  # near links 1 and 2
    both = generalized_repulsive_force(links, np.array([p1, p2]), P_C, PARAMS)
    one = generalized_repulsive_force(links, p1[None], P_C, PARAMS)
    two = generalized_repulsive_force(links, p2[None], P_C, PARAMS)
    assert np.any(one.generalized_force != 0.0) and np.all(two.generalized_force[4:] != 0.0)
    np.testing.assert_allclose(both.generalized_force, one.generalized_force + two.generalized_force, rtol=1e-12)
    assert both.min_distance == min(one.min_distance, two.min_distance)


def reference_generalized_force(links: ToolLinks, cloud: np.ndarray, p_c: np.ndarray, params: RepulsionParams):
    """Eqs 18-21 term by term: for every point i and link k, G_{k,i} (4 + m, 3) times f_{i,k}."""
    m = links.m
    total = np.zeros(4 + m)
    dmin = math.inf
    for k in range(m + 1):
        a, b = links.segments[k]
        for p_r in cloud:
            c, d = closest_points_on_segment(a, b, p_r[None])
            p_star, dist = c[0], float(d[0])
            dmin = min(dmin, dist)
            if dist <= params.d_c:
                continue
            f = repulsive_force(p_star[None], p_r[None], params)[0]
            G = np.zeros((4 + m, 3))
            G[0] = links.x_w
            G[1:4] = skew(p_star - p_c)
            if k >= 1:
                J_k = links.link_jacobians[k - 1]  # (6, m), zero columns beyond k
                G[4:] = J_k.T @ np.vstack([np.eye(3), skew(p_star - links.segments[k, 1])])
            total += G @ f
    return total, dmin


def random_tool(rng: np.random.Generator, m: int) -> ToolLinks:
    """A random chain of m + 1 segments (shaft 0.25 m, links 1 cm) with random padded Jacobians."""
    x_w = rng.normal(size=3)
    x_w /= np.linalg.norm(x_w)
    p = [rng.uniform(-0.1, 0.1, 3)]
    p.append(p[0] + 0.25 * x_w)
    for _ in range(m):
        step = rng.normal(size=3)
        p.append(p[-1] + 0.01 * step / np.linalg.norm(step))
    segments = np.array([[p[k], p[k + 1]] for k in range(m + 1)])
    jac = rng.normal(size=(m, 6, m))
    for k in range(1, m + 1):
        jac[k - 1, :, k:] = 0.0
    return ToolLinks(segments, x_w, jac)


def cloud_near(links: ToolLinks, rng: np.random.Generator, count: int, spread: float) -> np.ndarray:
    """Points scattered around random points of the links, at up to ~spread from them."""
    k = rng.integers(0, links.m + 1, count)
    t = rng.uniform(-0.1, 1.1, count)
    base = links.segments[k, 0] + t[:, None] * (links.segments[k, 1] - links.segments[k, 0])
    return base + rng.normal(size=(count, 3)) * spread


@pytest.mark.parametrize("m", [0, 1, 2, 3])
@pytest.mark.parametrize("seed", range(6))
def test_generalized_force_matches_term_by_term_reference(m: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    for _ in range(20):
        links = random_tool(rng, m)
        cloud = cloud_near(links, rng, 40, 0.006)
        p_c = links.segments[0, 0] + 0.6 * (links.segments[0, 1] - links.segments[0, 0])
        result = generalized_repulsive_force(links, cloud, p_c, PARAMS)
        expected, dmin = reference_generalized_force(links, cloud, p_c, PARAMS)
        assert math.isclose(result.min_distance, dmin, rel_tol=1e-9, abs_tol=1e-15)
        assert result.penetrated == (dmin <= D_C)
        if result.penetrated:
            assert np.all(np.isnan(result.generalized_force))
        else:
            scale = max(1.0, float(np.abs(expected).max()))
            np.testing.assert_allclose(result.generalized_force, expected, rtol=1e-9, atol=1e-9 * scale)
        prepared = generalized_repulsive_force(links, PreparedCloud(cloud), p_c, PARAMS)
        np.testing.assert_array_equal(prepared.generalized_force, result.generalized_force)
        assert prepared.min_distance == result.min_distance


def test_generalized_force_min_distance_is_exact_for_large_far_clouds() -> None:
    # Cull by expansion must not lose the exact minimum: compare with the brute-force distance over all pairs.
    rng = np.random.default_rng(11)
    links = random_tool(rng, 2)
    cloud = rng.uniform(-0.3, 0.3, (5000, 3)) + links.segments[0, 1]
    result = generalized_repulsive_force(links, cloud, links.segments[0, 0], RepulsionParams(d_c=1e-5, d_0=1e-5))
    per_link = [closest_points_on_segment(a, b, cloud)[1] for a, b in links.segments]
    brute = min(float(d.min()) for d in per_link)
    assert result.min_distance == pytest.approx(brute, rel=1e-12)
    assert result.min_distance_link == int(np.argmin([d.min() for d in per_link]))


def tool_kinematics(q: np.ndarray, p_s: np.ndarray, R_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The scene's tool: joint 1 at p_s about z_s, link 1 (1 cm) along Rz(q1) x_s, joint 2 about Rz(q1) y_s,
    link 2 (1 cm) along Rz(q1) Ry(q2) x_s. Returns p_1, p_e."""

    def rz(t):
        return np.array([[math.cos(t), -math.sin(t), 0], [math.sin(t), math.cos(t), 0], [0, 0, 1]])

    def ry(t):
        return np.array([[math.cos(t), 0, math.sin(t)], [0, 1, 0], [-math.sin(t), 0, math.cos(t)]])

    r1 = R_s @ rz(q[0])
    p_1 = p_s + 0.01 * r1[:, 0]
    p_e = p_1 + 0.01 * (r1 @ ry(q[1]))[:, 0]
    return p_1, p_e


def test_tool_rows_are_the_virtual_work_torques() -> None:
    # The tool rows J_k^T [f; (p* - p_k) x f] must be the joint torques of a force f at the material point
    # p*: tau = (d p* / d q_a)^T f. Build a real 2-joint tool, its analytic J_k (v of p_k, omega of link k),
    # a cloud point near link 2, and compare with a finite-difference Jacobian of the material point p*.
    rng = np.random.default_rng(5)
    R_s, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    R_s *= np.sign(np.linalg.det(R_s))
    x_w = R_s[:, 0]
    p_s = np.array([0.1, -0.05, 0.2])
    q = np.array([0.4, -0.7])
    p_1, p_e = tool_kinematics(q, p_s, R_s)
    z_axis = R_s[:, 2]
    c1, s1 = math.cos(q[0]), math.sin(q[0])
    y_axis = R_s @ np.array([-s1, c1, 0.0])  # Rz(q1) y_s
    J_1 = np.zeros((6, 2))
    J_1[:3, 0] = np.cross(z_axis, p_1 - p_s)
    J_1[3:, 0] = z_axis
    J_2 = np.zeros((6, 2))
    J_2[:3, 0] = np.cross(z_axis, p_e - p_s)
    J_2[:3, 1] = np.cross(y_axis, p_e - p_1)
    J_2[3:, 0], J_2[3:, 1] = z_axis, y_axis
    links = ToolLinks(np.array([[p_s - 0.25 * x_w, p_s], [p_s, p_1], [p_1, p_e]]), x_w, np.stack([J_1, J_2]))
    lam = 0.7  # material point of link 2
    p_star = p_1 + lam * (p_e - p_1)
    normal = np.cross(p_e - p_1, rng.normal(size=3))
    normal /= np.linalg.norm(normal)
    p_r = p_star - 0.0035 * normal  # its closest point on link 2 is p_star
    far_enough = [closest_points_on_segment(a, b, p_r[None])[1][0] for a, b in links.segments[:2]]
    assert min(far_enough) > REACH  # only link 2 feels the point
    result = generalized_repulsive_force(links, p_r[None], p_s - 0.1 * x_w, PARAMS)
    f = repulsive_force(p_star[None], p_r[None], PARAMS)[0]

    h = 1e-7
    J_point = np.zeros((3, 2))
    for j in range(2):
        dq = np.zeros(2)
        dq[j] = h
        a_p, b_p = tool_kinematics(q + dq, p_s, R_s)
        a_m, b_m = tool_kinematics(q - dq, p_s, R_s)
        J_point[:, j] = ((a_p + lam * (b_p - a_p)) - (a_m + lam * (b_m - a_m))) / (2 * h)
    np.testing.assert_allclose(result.generalized_force[4:], J_point.T @ f, rtol=1e-6, atol=1e-6)
    assert np.abs(result.generalized_force[4:]).max() > 1e-3  # a non-trivial check


def test_prepared_cloud_is_read_only_copy() -> None:
    pts = np.array([[0.0, 0.0, 1.0], [1.0, 2.0, 3.0]])
    pc = PreparedCloud(pts)
    pts[0, 0] = 5.0
    assert pc.points[0, 0] == 0.0 and len(pc) == 2
    np.testing.assert_allclose(pc.homogeneous[4], [1.0, 14.0])
    with pytest.raises(ValueError):
        pc.points[0, 0] = 1.0
    with pytest.raises(ValueError, match="points"):
        PreparedCloud(np.zeros((3, 2)))


def test_generalized_force_input_validation() -> None:
    links = straight_tool()
    with pytest.raises(ValueError, match="cloud"):
        generalized_repulsive_force(links, np.zeros((4, 2)), P_C, PARAMS)
    with pytest.raises(ValueError, match="cloud"):
        generalized_repulsive_force(links, np.array([[0.0, np.nan, 0.0]]), P_C, PARAMS)
    with pytest.raises(ValueError, match="p_c"):
        generalized_repulsive_force(links, np.zeros((1, 3)), np.zeros(2), PARAMS)
    with pytest.raises(ValueError, match="links"):
        generalized_repulsive_force("links", np.zeros((1, 3)), P_C, PARAMS)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="params"):
        generalized_repulsive_force(links, np.zeros((1, 3)), P_C, None)  # type: ignore[arg-type]


def test_tool_links_validation_names_field() -> None:
    seg = np.array(straight_tool().segments)
    x_w = np.array([1.0, 0.0, 0.0])
    jac = np.zeros((2, 6, 2))
    with pytest.raises(ValueError, match=r"ToolLinks\.segments"):
        ToolLinks(seg[:, :1], x_w, jac)
    with pytest.raises(ValueError, match=r"ToolLinks\.x_w"):
        ToolLinks(seg, np.array([1.0, 1.0, 0.0]), jac)
    with pytest.raises(ValueError, match=r"ToolLinks\.x_w"):
        ToolLinks(seg, np.array([1.0, 0.0]), jac)
    with pytest.raises(ValueError, match=r"ToolLinks\.link_jacobians"):
        ToolLinks(seg, x_w, np.zeros((2, 6, 3)))
    bad = jac.copy()
    bad[0, 3, 1] = 1.0  # J_1 depending on joint 2
    with pytest.raises(ValueError, match=r"ToolLinks\.link_jacobians\[0\]"):
        ToolLinks(seg, x_w, bad)
    nan_seg = seg.copy()
    nan_seg[1, 1, 2] = np.nan
    with pytest.raises(ValueError, match=r"ToolLinks\.segments must be finite"):
        ToolLinks(nan_seg, x_w, jac)
    links = ToolLinks(seg, x_w, jac)
    assert links.m == 2
    seg[0, 0, 0] = 9.0  # the value does not change under the caller
    assert links.segments[0, 0, 0] == -0.25


def test_generalized_force_speed_on_scene_sized_cloud() -> None:
    # Smoke budget only (generous for slow CI): a 4005-point cloud, 3 links, some points active.
    rng = np.random.default_rng(1)
    links = random_tool(rng, 2)
    cloud = np.concatenate([cloud_near(links, rng, 40, 0.01), rng.uniform(-0.3, 0.3, (3965, 3))])
    prepared = PreparedCloud(cloud)
    p_c = links.segments[0, 0] + 0.5 * (links.segments[0, 1] - links.segments[0, 0])
    generalized_repulsive_force(links, cloud, p_c, PARAMS)
    raw = min(timeit.repeat(lambda: generalized_repulsive_force(links, cloud, p_c, PARAMS), number=20, repeat=5))
    prep = min(timeit.repeat(lambda: generalized_repulsive_force(links, prepared, p_c, PARAMS), number=20, repeat=5))
    assert raw / 20 < 2e-3 and prep / 20 < 2e-3


# ------------------------------------------------------------------------------------------ pressure distance
def test_pressure_distance_cases() -> None:
    rho = 0.01
    c = np.array([0.3, -0.1, 0.7])
    offsets = np.array(
        [
            [[-0.2, 0.0, 0.0], [0.05, 0.0, 0.0]],  # through the centre: alpha = 0, delta = rho
            [[0.0, rho, -0.01], [0.0, rho, 0.01]],  # tangent: alpha = rho, delta = 0
            [[0.0, 0.02, 0.0], [0.0, 0.03, 0.0]],  # outside: 0
            [[rho / 2, -0.01, 0.0], [rho / 2, 0.01, 0.0]],  # at rho/2 from the centre: rho/2
            [[0.0, 0.0, 0.003], [0.0, 0.0, 0.02]],  # ends 3 mm from the centre: 7 mm
        ]
    )
    segments = c + offsets
    links = ToolLinks(segments, np.array([1.0, 0.0, 0.0]), np.zeros((4, 6, 4)))
    delta = pressure_distances(links, c, rho)
    np.testing.assert_allclose(delta, [rho, 0.0, 0.0, rho / 2, 0.007], atol=1e-15)
    assert delta.shape == (5,) and np.all(delta >= 0.0)


@pytest.mark.parametrize("rho", [0.0, -0.01])
def test_pressure_distance_disabled(rho: float) -> None:
    links = straight_tool()
    np.testing.assert_array_equal(pressure_distances(links, [0.005, 0.0, 0.0], rho), np.zeros(3))


def test_pressure_distance_validation() -> None:
    links = straight_tool()
    with pytest.raises(ValueError, match="center"):
        pressure_distances(links, [0.0, 0.0], 0.01)
    with pytest.raises(ValueError, match="rho"):
        pressure_distances(links, [0.0, 0.0, 0.0], math.nan)
