"""Evaluation metrics of a rollout: F_f, F_delta, F_kappa and F (eqs 22-26), and the isotropy kappa (eq 24).

A rollout of ``N`` steps for one candidate incision point records per-step sets (:class:`StepSets`); the cost
is a function of these sets and of the weights only, so a plan can be re-weighted without simulating again.
Every "mean" below is the arithmetic mean over the ``N`` steps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "CostTerms",
    "CostWeights",
    "StepSets",
    "cost_terms",
    "f_isotropy",
    "f_pressure",
    "f_repulsive",
    "isotropy",
]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class CostWeights:
    """Weights of eqs 22-23 (paper section VI values as defaults).

    Attributes
    ----------
    w_x : float
        Weight of the force along the shaft, ``K_c`` [N^2 per unit of cost].
    w_tau : float
        Weight of the torque about the incision point, ``K_tau``.
    w_a : float
        Weight of the tool joint torques, ``K_a``.
    w_delta : float
        Pressure distance considered critical [m]; ``K_delta`` is divided by it before squaring.
    """

    w_x: float = 10.0
    w_tau: float = 2.0
    w_a: float = 0.15
    w_delta: float = 0.001

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
                raise ValueError(f"CostWeights.{f.name} must be a real number, got {value!r}")
            if not math.isfinite(value) or value <= 0.0:
                raise ValueError(f"CostWeights.{f.name} must be finite and > 0, got {value!r}")
            object.__setattr__(self, f.name, float(value))


@dataclass(frozen=True, eq=False)
class StepSets:
    """Per-step sets of one rollout of ``N`` steps (section V).

    Attributes
    ----------
    k_c : ndarray, shape (N,)
        ``|F_r{1}|``: absolute repulsive force along the shaft axis.
    k_tau : ndarray, shape (N,)
        ``||F_r{2:4}||``: norm of the repulsive torque about the incision point.
    k_a : ndarray, shape (N,)
        ``||F_r{5:m+4}||``: norm of the repulsive torques on the tool joints (0 for a tool without joints).
    k_delta : ndarray, shape (N,)
        ``f_delta = sum_k delta_k``: total pressure distance of all links [m] (eq 27).
    k_kappa : ndarray, shape (N,)
        ``kappa(J_e)`` (eq 24), each ``>= 1``.

    Notes
    -----
    All arrays are 1-D of one length, finite and non-negative. ``N = 0`` is allowed (a rollout stopped before
    its first step is recorded); the cost functions need ``N >= 1``. The arrays are copied and read-only.
    """

    k_c: FloatArray
    k_tau: FloatArray
    k_a: FloatArray
    k_delta: FloatArray
    k_kappa: FloatArray

    def __post_init__(self) -> None:
        length: int | None = None
        for f in fields(self):
            arr = np.array(getattr(self, f.name), dtype=np.float64)
            if arr.ndim != 1:
                raise ValueError(f"StepSets.{f.name} must be 1-D, got shape {arr.shape}")
            if length is None:
                length = arr.shape[0]
            elif arr.shape[0] != length:
                raise ValueError(
                    f"StepSets.{f.name} has {arr.shape[0]} steps, StepSets.k_c has {length}: lengths must match"
                )
            if not np.isfinite(arr).all():
                raise ValueError(f"StepSets.{f.name} must be finite")
            if f.name == "k_kappa":
                if (arr < 1.0).any():
                    raise ValueError(f"StepSets.k_kappa must be >= 1 (a condition number), min {arr.min()!r}")
            elif (arr < 0.0).any():
                raise ValueError(f"StepSets.{f.name} must be >= 0, min {arr.min()!r}")
            arr.setflags(write=False)
            object.__setattr__(self, f.name, arr)

    def __len__(self) -> int:
        return self.k_c.shape[0]

    @staticmethod
    def from_generalized_forces(forces: ArrayLike, k_delta: ArrayLike, k_kappa: ArrayLike) -> StepSets:
        """Build the sets from the generalised repulsive forces of eq 20 at every step.

        Parameters
        ----------
        forces : array_like, shape (N, 4 + m)
            ``F_{r,phi}`` per step: ``[force along x_w; torque about p_c (3); tool joint torques (m)]``.
        k_delta : array_like, shape (N,)
            Total pressure distance per step [m].
        k_kappa : array_like, shape (N,)
            ``kappa(J_e)`` per step.

        Returns
        -------
        StepSets
        """
        f = np.asarray(forces, dtype=np.float64)
        if f.ndim != 2 or f.shape[1] < 4:
            raise ValueError(f"forces must have shape (N, 4 + m) with m >= 0, got {f.shape}")
        if not np.isfinite(f).all():
            raise ValueError("forces must be finite (a penetrated step has no force; exclude the candidate)")
        return StepSets(
            k_c=np.abs(f[:, 0]),
            k_tau=np.linalg.norm(f[:, 1:4], axis=1),
            k_a=np.linalg.norm(f[:, 4:], axis=1),  # m = 0 gives zeros
            k_delta=k_delta,
            k_kappa=k_kappa,
        )


@dataclass(frozen=True)
class CostTerms:
    """The cost of one candidate (eq 26) and its parts.

    Attributes
    ----------
    f : float
        ``F = F_f + F_delta + F_kappa`` (eq 26).
    f_f : float
        Repulsive force metric (eq 22).
    f_delta : float
        Pressure distance metric (eq 23).
    f_kappa : float
        Isotropy metric (eq 25).
    kappa_max, kappa_mean : float
        ``max`` and mean of ``K_kappa`` (the paper reports 25.4 and 12.7 at its optimum).
    """

    f: float
    f_f: float
    f_delta: float
    f_kappa: float
    kappa_max: float
    kappa_mean: float


def isotropy(jacobian: ArrayLike) -> float:
    """Isotropy measure of eq 24: ``kappa = sigma_max / sigma_min`` of a Jacobian.

    Parameters
    ----------
    jacobian : array_like, shape (6, n + m)
        ``J_e`` (any non-empty 2-D matrix is accepted); ``sigma_min`` is the smallest of its
        ``min(rows, columns)`` singular values.

    Returns
    -------
    float
        ``>= 1``; ``inf`` when the matrix is rank-deficient, i.e.
        ``sigma_min <= sigma_max * max(shape) * eps`` (numpy's ``matrix_rank`` tolerance), or zero.
    """
    jac = np.asarray(jacobian, dtype=np.float64)
    if jac.ndim != 2 or jac.size == 0:
        raise ValueError(f"jacobian must be a non-empty 2-D matrix, got shape {jac.shape}")
    if not np.isfinite(jac).all():
        raise ValueError("jacobian must be finite")
    s = np.linalg.svd(jac, compute_uv=False)  # descending
    s_max, s_min = float(s[0]), float(s[-1])
    if s_min <= s_max * max(jac.shape) * np.finfo(np.float64).eps:
        return math.inf
    return s_max / s_min


def _check_sets(sets: StepSets) -> None:
    if not isinstance(sets, StepSets):
        raise ValueError(f"sets must be a StepSets, got {type(sets).__name__}")
    if len(sets) == 0:
        raise ValueError("sets has no steps: a cost needs N >= 1 (max and mean of an empty set are undefined)")


def _check_weights(weights: CostWeights) -> None:
    if not isinstance(weights, CostWeights):
        raise ValueError(f"weights must be a CostWeights, got {type(weights).__name__}")


def _max_sq_plus_mean_sq(values: FloatArray) -> float:
    return float(values.max()) ** 2 + float(values.mean()) ** 2


def f_repulsive(sets: StepSets, weights: CostWeights) -> float:
    """Repulsive force metric ``F_f`` of eq 22.

    ``F_f = (max K_c^2 + mean(K_c)^2) / w_x + (max K_tau^2 + mean(K_tau)^2) / w_tau
    + (max K_a^2 + mean(K_a)^2) / w_a``; the mean is taken first, then squared.
    """
    _check_sets(sets)
    _check_weights(weights)
    return (
        _max_sq_plus_mean_sq(sets.k_c) / weights.w_x
        + _max_sq_plus_mean_sq(sets.k_tau) / weights.w_tau
        + _max_sq_plus_mean_sq(sets.k_a) / weights.w_a
    )


def f_pressure(sets: StepSets, weights: CostWeights) -> float:
    """Pressure distance metric ``F_delta`` of eq 23.

    ``F_delta = (max K_delta / w_delta)^2 + (mean K_delta / w_delta)^2``.
    """
    _check_sets(sets)
    _check_weights(weights)
    return _max_sq_plus_mean_sq(sets.k_delta / weights.w_delta)


def f_isotropy(sets: StepSets) -> float:
    """Isotropy metric ``F_kappa`` of eq 25: ``(max K_kappa)^2 + (mean K_kappa)^2`` (no weight)."""
    _check_sets(sets)
    return _max_sq_plus_mean_sq(sets.k_kappa)


def cost_terms(sets: StepSets, weights: CostWeights) -> CostTerms:
    """The cost ``F = F_f + F_delta + F_kappa`` of eq 26 with its parts and the kappa summary.

    Parameters
    ----------
    sets : StepSets
        The per-step sets of one rollout, ``N >= 1``.
    weights : CostWeights

    Returns
    -------
    CostTerms
    """
    f_f = f_repulsive(sets, weights)
    f_delta = f_pressure(sets, weights)
    f_kappa = f_isotropy(sets)
    return CostTerms(
        f=f_f + f_delta + f_kappa,
        f_f=f_f,
        f_delta=f_delta,
        f_kappa=f_kappa,
        kappa_max=float(sets.k_kappa.max()),
        kappa_mean=float(sets.k_kappa.mean()),
    )
