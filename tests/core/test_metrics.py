"""Evaluation metrics (eqs 22-26) and the isotropy measure (eq 24), with expected values worked by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from incision_planner.core.metrics import (
    CostTerms,
    CostWeights,
    StepSets,
    cost_terms,
    f_isotropy,
    f_pressure,
    f_repulsive,
    isotropy,
)

PAPER = CostWeights()  # w_x = 10, w_tau = 2, w_a = 0.15, w_delta = 0.001


def hand_sets() -> StepSets:
    return StepSets(
        k_c=np.array([1.0, 3.0, 2.0]),  # max 3, mean 2
        k_tau=np.array([0.0, 4.0, 2.0]),  # max 4, mean 2
        k_a=np.array([1.0, 1.0, 4.0]),  # max 4, mean 2
        k_delta=np.array([0.0, 0.002, 0.001]),  # max 2 mm, mean 1 mm
        k_kappa=np.array([2.0, 4.0, 6.0]),  # max 6, mean 4
    )


# ------------------------------------------------------------------------------------------------ isotropy
def random_orthogonal(rng: np.random.Generator, n: int) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(n, n)))
    return q * np.sign(np.diag(r))


@pytest.mark.parametrize("seed", range(5))
def test_isotropy_known_singular_values(seed: int) -> None:
    rng = np.random.default_rng(seed)
    s = np.array([5.0, 4.0, 3.0, 2.0, 1.5, 0.5])
    U, V = random_orthogonal(rng, 6), random_orthogonal(rng, 9)
    J = U @ np.hstack([np.diag(s), np.zeros((6, 3))]) @ V.T  # (6, n + m) = (6, 9), singular values s
    assert isotropy(J) == pytest.approx(5.0 / 0.5, rel=1e-12)


def test_isotropy_identity_and_scaled_orthogonal() -> None:
    assert isotropy(np.eye(6)) == pytest.approx(1.0, abs=1e-15)
    rng = np.random.default_rng(0)
    assert isotropy(3.0 * random_orthogonal(rng, 6)[:, :6]) == pytest.approx(1.0, rel=1e-12)


def test_isotropy_rank_deficient_is_inf() -> None:
    rng = np.random.default_rng(1)
    J = rng.normal(size=(6, 9))
    J[5] = 2.0 * J[0] - J[3]  # rank 5
    assert isotropy(J) == math.inf
    assert isotropy(np.zeros((6, 9))) == math.inf
    J_exact = np.hstack([np.diag([1.0, 1, 1, 1, 1, 0]), np.zeros((6, 3))])
    assert isotropy(J_exact) == math.inf


@pytest.mark.parametrize("bad", [np.zeros(6), np.zeros((0, 6)), np.full((6, 9), np.nan)])
def test_isotropy_rejects_bad_input(bad: np.ndarray) -> None:
    with pytest.raises(ValueError, match="jacobian"):
        isotropy(bad)


# ------------------------------------------------------------------------------------------ the three terms
def test_f_repulsive_by_hand() -> None:
    # (max^2 + mean^2) / w for each set: K_c (9 + 4)/10, K_tau (16 + 4)/2, K_a (16 + 4)/0.15
    expected = 13.0 / 10.0 + 20.0 / 2.0 + 20.0 / 0.15
    assert f_repulsive(hand_sets(), PAPER) == pytest.approx(expected, rel=1e-14)


def test_f_repulsive_squares_the_mean_not_the_mean_of_squares() -> None:
    sets = StepSets(
        k_c=np.array([0.0, 2.0]), k_tau=np.zeros(2), k_a=np.zeros(2), k_delta=np.zeros(2), k_kappa=np.ones(2)
    )
    # max 2, mean 1: (4 + 1) / 10 = 0.5 (the mean of squares would give (4 + 2) / 10)
    assert f_repulsive(sets, PAPER) == pytest.approx(0.5, rel=1e-15)


def test_f_pressure_by_hand() -> None:
    # (max / w_delta)^2 + (mean / w_delta)^2 = (0.002 / 0.001)^2 + (0.001 / 0.001)^2 = 4 + 1
    assert f_pressure(hand_sets(), PAPER) == pytest.approx(5.0, rel=1e-12)


def test_f_isotropy_by_hand() -> None:
    assert f_isotropy(hand_sets()) == pytest.approx(6.0**2 + 4.0**2, rel=1e-15)


def test_cost_terms_sum_and_kappa_summary() -> None:
    terms = cost_terms(hand_sets(), PAPER)
    f_f = 13.0 / 10.0 + 20.0 / 2.0 + 20.0 / 0.15
    assert terms.f_f == pytest.approx(f_f, rel=1e-14)
    assert terms.f_delta == pytest.approx(5.0, rel=1e-12)
    assert terms.f_kappa == pytest.approx(52.0, rel=1e-15)
    assert terms.f == pytest.approx(f_f + 5.0 + 52.0, rel=1e-14)
    assert terms.f == terms.f_f + terms.f_delta + terms.f_kappa
    assert (terms.kappa_max, terms.kappa_mean) == (6.0, 4.0)
    assert isinstance(terms, CostTerms)


def test_zero_repulsion_and_pressure_leave_only_isotropy() -> None:
    # The paper's optimum has F_f = 0 and F_delta = 0 (the tool never enters d_0, never touches the sphere).
    sets = StepSets(
        k_c=np.zeros(4),
        k_tau=np.zeros(4),
        k_a=np.zeros(4),
        k_delta=np.zeros(4),
        k_kappa=np.array([1, 2, 3, 6.0]),
    )
    terms = cost_terms(sets, PAPER)
    assert terms.f_f == 0.0 and terms.f_delta == 0.0
    assert terms.f == terms.f_kappa == pytest.approx(36.0 + 3.0**2)


def test_reweighting_changes_only_the_weighted_terms() -> None:
    sets = hand_sets()
    base = cost_terms(sets, PAPER)
    heavier_delta = cost_terms(sets, PAPER.replace(w_delta=0.002))
    assert heavier_delta.f_delta == pytest.approx(base.f_delta / 4.0)  # (1/w)^2
    assert (heavier_delta.f_f, heavier_delta.f_kappa) == (base.f_f, base.f_kappa)

    # doubling w_x halves only the K_c part: 13/10 -> 13/20
    heavier_x = cost_terms(sets, PAPER.replace(w_x=20.0))
    assert heavier_x.f_f == pytest.approx(base.f_f - 13.0 / 20.0)
    assert (heavier_x.f_delta, heavier_x.f_kappa) == (base.f_delta, base.f_kappa)

    heavier_a = cost_terms(sets, PAPER.replace(w_a=0.3, w_tau=4.0))
    assert heavier_a.f_f == pytest.approx(13.0 / 10.0 + 20.0 / 4.0 + 20.0 / 0.3)
    assert heavier_a.f_kappa == base.f_kappa


# ------------------------------------------------------------------------------------------------ the sets
def test_sets_from_generalized_forces() -> None:
    forces = np.array(
        [
            [-3.0, 1.0, 2.0, 2.0, 0.0, 0.0],  # |F1| = 3, ||(1, 2, 2)|| = 3, tool 0
            [2.0, 0.0, 0.0, 0.0, 3.0, -4.0],  # 2, 0, ||(3, -4)|| = 5
        ]
    )
    sets = StepSets.from_generalized_forces(forces, [0.0, 0.001], [1.5, 2.5])
    np.testing.assert_array_equal(sets.k_c, [3.0, 2.0])
    np.testing.assert_allclose(sets.k_tau, [3.0, 0.0])
    np.testing.assert_allclose(sets.k_a, [0.0, 5.0])
    np.testing.assert_array_equal(sets.k_delta, [0.0, 0.001])
    np.testing.assert_array_equal(sets.k_kappa, [1.5, 2.5])
    assert len(sets) == 2


def test_sets_from_forces_without_tool_joints_and_empty() -> None:
    sets = StepSets.from_generalized_forces(np.array([[1.0, 0.0, 3.0, 4.0]]), [0.0], [1.0])  # m = 0
    np.testing.assert_allclose([sets.k_c[0], sets.k_tau[0], sets.k_a[0]], [1.0, 5.0, 0.0])
    empty = StepSets.from_generalized_forces(np.zeros((0, 6)), np.zeros(0), np.zeros(0))
    assert len(empty) == 0


def test_sets_from_forces_rejects_bad_forces() -> None:
    with pytest.raises(ValueError, match="forces"):
        StepSets.from_generalized_forces(np.zeros((3, 3)), np.zeros(3), np.ones(3))
    with pytest.raises(ValueError, match="forces"):
        StepSets.from_generalized_forces(np.full((1, 6), np.nan), np.zeros(1), np.ones(1))


def test_costs_need_at_least_one_step() -> None:
    empty = StepSets(*(np.zeros(0) for _ in range(5)))
    for fn in (lambda s: cost_terms(s, PAPER), lambda s: f_repulsive(s, PAPER), f_isotropy):
        with pytest.raises(ValueError, match="no steps"):
            fn(empty)


def test_sets_are_read_only_copies() -> None:
    k_c = np.array([1.0, 2.0])
    sets = StepSets(k_c=k_c, k_tau=np.zeros(2), k_a=np.zeros(2), k_delta=np.zeros(2), k_kappa=np.ones(2))
    k_c[0] = 99.0
    assert sets.k_c[0] == 1.0
    with pytest.raises(ValueError):
        sets.k_c[0] = 5.0


# ------------------------------------------------------------------------------------------------ validation
@pytest.mark.parametrize("name", ["w_x", "w_tau", "w_a", "w_delta"])
@pytest.mark.parametrize("value", [0.0, -1.0, math.nan, math.inf, "1.0", True])
def test_weights_validation_names_field(name: str, value: object) -> None:
    with pytest.raises(ValueError, match=rf"CostWeights\.{name}"):
        CostWeights(**{name: value})  # type: ignore[arg-type]


def test_weights_accept_ints_and_numpy_floats() -> None:
    w = CostWeights(w_x=10, w_tau=np.float64(2.0))
    assert isinstance(w.w_x, float) and w.w_x == 10.0 and w.w_tau == 2.0


def sets_kwargs() -> dict[str, np.ndarray]:
    return {
        "k_c": np.zeros(3),
        "k_tau": np.zeros(3),
        "k_a": np.zeros(3),
        "k_delta": np.zeros(3),
        "k_kappa": np.ones(3),
    }


@pytest.mark.parametrize("name", ["k_c", "k_tau", "k_a", "k_delta", "k_kappa"])
@pytest.mark.parametrize(
    ("bad", "why"),
    [
        (np.zeros(2), "lengths must match"),
        (np.zeros((3, 1)), "1-D"),
        (np.array([0.0, np.nan, 1.0]), "finite"),
        (np.array([1.0, np.inf, 1.0]), "finite"),
        (np.array([1.0, -0.5, 1.0]), ">= "),
    ],
)
def test_sets_validation_names_field(name: str, bad: np.ndarray, why: str) -> None:
    kwargs = sets_kwargs()
    kwargs[name] = bad
    # A short k_c is reported as "StepSets.k_tau has 3 steps, StepSets.k_c has 2: lengths must match".
    with pytest.raises(ValueError, match=rf"StepSets\.{name}.*{why}"):
        StepSets(**kwargs)


def test_sets_kappa_below_one_rejected() -> None:
    kwargs = sets_kwargs()
    kwargs["k_kappa"] = np.array([1.0, 0.99, 2.0])
    with pytest.raises(ValueError, match=r"StepSets\.k_kappa must be >= 1"):
        StepSets(**kwargs)


def test_cost_functions_check_argument_types() -> None:
    with pytest.raises(ValueError, match="weights"):
        cost_terms(hand_sets(), {"w_x": 1.0})  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="sets"):
        f_isotropy([1.0, 2.0])  # type: ignore[arg-type]
