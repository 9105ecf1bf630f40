"""Evaluation metrics of a rollout: ONE table of metrics, the per-step sets, and the cost F (eqs 22-26).

A rollout of ``N`` steps records per-step sets (:class:`StepSets`), one per row of the metric table
(:data:`METRICS`); the cost is a function of these sets and the weights only, so a plan is re-weighted without
simulating again. Every "mean" is the arithmetic mean over the ``N`` steps. The table drives the worker's sets,
the scorer's terms and weights, plan.json's columns, the report and the messages. Adding a metric is one
:class:`Metric` row plus its per-step value (in both engines' step, or from :class:`StepTrace` via
``from_trace``); plugins: modules named in ``INCISION_PLANNER_METRIC_PLUGINS`` call :func:`register_metric`.
"""

from __future__ import annotations

import enum
import importlib
import math
import os
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "METRICS",
    "PLUGINS_ENV",
    "CostTerms",
    "CostWeights",
    "Metric",
    "StepSets",
    "StepTrace",
    "Weighting",
    "cost_terms",
    "f_isotropy",
    "f_pressure",
    "f_repulsive",
    "isotropy",
    "metric_table",
    "parse_weight_overrides",
    "register_metric",
    "set_names",
    "term_labels",
    "term_names",
    "weight_contributions",
    "weight_defaults",
    "weight_names",
]

FloatArray = NDArray[np.float64]
PLUGINS_ENV = "INCISION_PLANNER_METRIC_PLUGINS"


class Weighting(enum.Enum):
    """How a set's weight enters its term (``S`` the set over the N steps, ``w`` its weight)."""

    DIVIDE = "divide"  # (max S^2 + mean(S)^2) / w            (eq 22)
    SCALE = "scale"  # (max S / w)^2 + (mean S / w)^2         (eq 23: w is a critical value of S)
    NONE = "none"  # max S^2 + mean(S)^2, no weight         (eq 25)


@dataclass(frozen=True)
class StepTrace:
    """What a rollout saw at each of its ``N`` steps, for metrics computed after the run (``Metric.from_trace``).

    Attributes
    ----------
    times : ndarray, shape (N,)
        Simulation time of each step, s.
    link_points : ndarray, shape (N, m + 2, 3)
        The tool's link end points at each step, base frame, metres: wrist, shaft end, then each tool link's end.
    p_c : ndarray, shape (3,)
        The candidate incision point, base frame, metres.
    """

    times: FloatArray
    link_points: FloatArray
    p_c: FloatArray


@dataclass(frozen=True)
class Metric:
    """One row of the metric table: a per-step set and how it enters the cost.

    Attributes
    ----------
    set_name : str
        Name of the per-step set (``k_c``); the key in messages, bags and :class:`StepSets`.
    term : str
        The F term it adds to (``F_f``); F is the sum of all terms (eq 26). Rows may share a term.
    term_label : str
        Human label of the term, for tables and figures (the same for every row of one term).
    weight : str or None
        Name of its weight (``w_x``), a scorer parameter; None for an unweighted set.
    default_weight : float or None
        The weight's default (the paper's value).
    weighting : Weighting
    label, unit : str
        What the set measures and its unit, for people.
    minimum : float
        Smallest valid value of the set (0 for magnitudes, 1 for a condition number).
    from_trace : callable or None
        ``from_trace(trace: StepTrace) -> (N,)``: the per-step values computed from the rollout's trace by both
        engines; None when the rollout step computes them itself (the paper's sets).
    """

    set_name: str
    term: str
    term_label: str
    weight: str | None
    default_weight: float | None
    weighting: Weighting
    label: str
    unit: str
    minimum: float = 0.0
    from_trace: Callable[[StepTrace], ArrayLike] | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        if (self.weight is None) != (self.weighting is Weighting.NONE):
            raise ValueError(f"metric {self.set_name}: a weight goes with DIVIDE or SCALE weighting, none with NONE")
        if self.weight is not None and not (
            self.default_weight is not None and math.isfinite(self.default_weight) and self.default_weight > 0
        ):
            raise ValueError(f"metric {self.set_name}: default_weight must be finite and > 0")


# The paper's five sets (section V), in the order the engines produce them.
METRICS: tuple[Metric, ...] = (
    Metric("k_c", "F_f", "repulsion F_f (eq 22)", "w_x", 10.0, Weighting.DIVIDE,
           "|F_r{1}|: repulsive force along the shaft", "N"),
    Metric("k_tau", "F_f", "repulsion F_f (eq 22)", "w_tau", 2.0, Weighting.DIVIDE,
           "||F_r{2:4}||: repulsive torque about the incision", "N m"),
    Metric("k_a", "F_f", "repulsion F_f (eq 22)", "w_a", 0.15, Weighting.DIVIDE,
           "||F_r{5:m+4}||: repulsive torques on the tool joints", "N m"),
    Metric("k_delta", "F_delta", "pressure F_delta (eq 23)", "w_delta", 0.001, Weighting.SCALE,
           "total pressure distance of the links (eq 27)", "m"),
    Metric("k_kappa", "F_kappa", "isotropy F_kappa (eq 25)", None, None, Weighting.NONE,
           "isotropy kappa(J_e) (eq 24)", "1", minimum=1.0),
)
_ENGINE_SETS = tuple(m.set_name for m in METRICS)  # what the rollout steps compute themselves
_table: list[Metric] = list(METRICS)


def register_metric(metric: Metric) -> None:
    """Add a row to the metric table (a plugin's metric); its per-step values must come ``from_trace``."""
    if any(m.set_name == metric.set_name for m in _table):
        raise ValueError(f"metric {metric.set_name}: already in the metric table")
    if metric.from_trace is None:
        raise ValueError(f"metric {metric.set_name}: a registered metric needs from_trace (the engines' steps "
                         f"compute only the built-in sets)")
    if metric.weight is not None and metric.weight in weight_names():
        raise ValueError(f"metric {metric.set_name}: weight {metric.weight} is already used")
    _table.append(metric)


def metric_table() -> tuple[Metric, ...]:
    """Every metric, in table order (built-in rows first, then registered ones)."""
    return tuple(_table)


def set_names() -> tuple[str, ...]:
    return tuple(m.set_name for m in _table)


def term_names() -> tuple[str, ...]:
    """The F terms, in table order of their first row (``F_f``, ``F_delta``, ``F_kappa``, ...)."""
    return tuple(dict.fromkeys(m.term for m in _table))


def term_labels() -> dict[str, str]:
    """Each F term's label, in :func:`term_names` order."""
    labels: dict[str, str] = {}
    for metric in _table:
        labels.setdefault(metric.term, metric.term_label)
    return labels


def weight_names() -> tuple[str, ...]:
    return tuple(m.weight for m in _table if m.weight is not None)


def weight_defaults() -> dict[str, float]:
    return {m.weight: float(m.default_weight) for m in _table if m.weight is not None and m.default_weight}


def _check_weight(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ValueError(f"CostWeights.{name} must be a real number, got {value!r}")
    if not math.isfinite(value) or value <= 0.0:
        raise ValueError(f"CostWeights.{name} must be finite and > 0, got {value!r}")
    return float(value)


class CostWeights(Mapping[str, float]):
    """The weights of the cost, one per weighted row of the metric table (defaults: the paper's section VI).

    ``CostWeights(w_x=5)`` takes the defaults for the others; read them as ``weights.w_x`` or ``weights["w_x"]``.
    The paper's: ``w_x`` (force along the shaft ``K_c``, eq 22), ``w_tau`` (torque about the incision), ``w_a``
    (tool joint torques), ``w_delta`` (pressure distance considered critical, m, eq 23). Immutable and hashable.
    """

    __slots__ = ("_values",)
    _values: dict[str, float]

    def __init__(self, **values: float) -> None:
        defaults = weight_defaults()
        for name in values:
            if name not in defaults:
                raise ValueError(f"weights: unknown weight {name!r} (known: {', '.join(defaults)})")
        merged = {name: _check_weight(name, values.get(name, default)) for name, default in defaults.items()}
        object.__setattr__(self, "_values", merged)

    def __getitem__(self, name: str) -> float:
        return self._values[name]

    def __getattr__(self, name: str) -> float:
        try:
            return object.__getattribute__(self, "_values")[name]
        except KeyError:
            raise AttributeError(name) from None

    def __setattr__(self, name: str, value: object) -> None:
        raise AttributeError("CostWeights is immutable: use .replace(...)")

    def __iter__(self) -> Iterator[str]:
        return iter(self._values)

    def __len__(self) -> int:
        return len(self._values)

    def __hash__(self) -> int:
        return hash(tuple(self._values.items()))

    def __eq__(self, other: object) -> bool:
        return isinstance(other, CostWeights) and self._values == other._values

    def __repr__(self) -> str:
        return "CostWeights(" + ", ".join(f"{k}={v!r}" for k, v in self._values.items()) + ")"

    def __reduce__(self) -> tuple[Callable[..., CostWeights], tuple[dict[str, float]]]:
        return (_weights_from_dict, (dict(self._values),))

    def replace(self, **values: float) -> CostWeights:
        """A copy with some weights changed (validated)."""
        return CostWeights(**{**self._values, **values})

    def as_dict(self) -> dict[str, float]:
        return dict(self._values)


def _weights_from_dict(values: dict[str, float]) -> CostWeights:
    return CostWeights(**values)


def parse_weight_overrides(items: list[str], base: CostWeights, option: str = "--weight") -> CostWeights:
    """``base`` with ``NAME=VALUE`` overrides (command-line ``--weight w_x=5``); errors name the option."""
    values: dict[str, float] = {}
    names = "|".join(weight_names())
    for item in items:
        key, _, text = item.partition("=")
        if key not in base or not text:
            raise ValueError(f"{option}: expected {names}=VALUE, got {item!r}")
        try:
            values[key] = float(text)
        except ValueError as error:
            raise ValueError(f"{option}: {key}: not a number: {text!r}") from error
    return base.replace(**values)


class StepSets:
    """Per-step sets of one rollout of ``N`` steps (section V), by set name: ``sets["k_c"]`` or ``sets.k_c``.

    The paper's sets (see :data:`METRICS`): ``k_c`` ``|F_r{1}|``, the absolute repulsive force along the shaft;
    ``k_tau`` ``||F_r{2:4}||``, the repulsive torque about the incision; ``k_a`` ``||F_r{5:m+4}||``, the tool
    joint torques (0 for a tool without joints); ``k_delta`` the total pressure distance of all links [m]
    (eq 27); ``k_kappa`` ``kappa(J_e)`` (eq 24), each ``>= 1``. Positional arguments are taken in that order.

    Every array is 1-D, shape (N,), of one length, finite and at least its metric's minimum. ``N = 0`` is allowed
    (a rollout stopped before its first step is recorded); the cost functions need ``N >= 1``. The arrays are
    copied and read-only.
    """

    __slots__ = ("_sets",)
    _sets: dict[str, FloatArray]

    def __init__(self, *positional: ArrayLike, **named: ArrayLike) -> None:
        if len(positional) > len(_ENGINE_SETS):
            raise ValueError(f"StepSets: at most {len(_ENGINE_SETS)} positional sets ({', '.join(_ENGINE_SETS)})")
        values = dict(zip(_ENGINE_SETS, positional, strict=False))
        for name, value in named.items():
            if name in values:
                raise ValueError(f"StepSets.{name} given twice")
            values[name] = value
        minimum = {m.set_name: m.minimum for m in _table}
        sets: dict[str, FloatArray] = {}
        length: int | None = None
        first = ""
        for name, value in values.items():
            arr = np.array(value, dtype=np.float64)
            if arr.ndim != 1:
                raise ValueError(f"StepSets.{name} must be 1-D, got shape {arr.shape}")
            if length is None:
                length, first = arr.shape[0], name
            elif arr.shape[0] != length:
                raise ValueError(
                    f"StepSets.{name} has {arr.shape[0]} steps, StepSets.{first} has {length}: lengths must match"
                )
            if not np.isfinite(arr).all():
                raise ValueError(f"StepSets.{name} must be finite")
            low = minimum.get(name, 0.0)
            if (arr < low).any():
                what = " (a condition number)" if low == 1.0 else ""
                raise ValueError(f"StepSets.{name} must be >= {low:g}{what}, min {arr.min()!r}")
            arr.setflags(write=False)
            sets[name] = arr
        object.__setattr__(self, "_sets", sets)

    def __getitem__(self, name: str) -> FloatArray:
        try:
            return self._sets[name]
        except KeyError:
            raise ValueError(f"sets: no {name!r} set (have: {', '.join(self._sets) or 'none'})") from None

    def __getattr__(self, name: str) -> FloatArray:
        sets = object.__getattribute__(self, "_sets")
        if name in sets:
            return sets[name]
        raise AttributeError(name)

    def __setattr__(self, name: str, value: object) -> None:
        raise AttributeError("StepSets is immutable")

    def __getstate__(self) -> dict[str, FloatArray]:
        return self._sets

    def __setstate__(self, state: dict[str, FloatArray]) -> None:
        object.__setattr__(self, "_sets", state)

    def __len__(self) -> int:
        """N, the number of steps."""
        return next(iter(self._sets.values())).shape[0] if self._sets else 0

    def __contains__(self, name: object) -> bool:
        return name in self._sets

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self._sets)

    def items(self) -> Iterator[tuple[str, FloatArray]]:
        return iter(self._sets.items())

    def with_sets(self, **more: ArrayLike) -> StepSets:
        """These sets and some more (the trace metrics of a rollout)."""
        return StepSets(**self._sets, **more)

    @staticmethod
    def empty() -> StepSets:
        """The sets of a rollout stopped before its first step: every table set with no steps."""
        return StepSets(**{name: np.zeros(0) for name in set_names()})

    @staticmethod
    def from_generalized_forces(forces: ArrayLike, k_delta: ArrayLike, k_kappa: ArrayLike) -> StepSets:
        """The paper's sets from the generalised repulsive forces of eq 20 at every step.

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

    @staticmethod
    def of_rollout(forces: ArrayLike, k_delta: ArrayLike, k_kappa: ArrayLike, trace: StepTrace) -> StepSets:
        """Every table set of a rollout: the paper's (computed in its steps) and the trace metrics.

        ``trace`` holds the same N steps as ``forces``; each row with ``from_trace`` is evaluated on it.
        """
        sets = StepSets.from_generalized_forces(forces, k_delta, k_kappa)
        traced = {m.set_name: m.from_trace(trace) for m in _table if m.from_trace is not None}
        return sets.with_sets(**traced) if traced else sets


@dataclass(frozen=True)
class CostTerms:
    """The cost of one candidate (eq 26) and its parts.

    Attributes
    ----------
    f : float
        ``F``, the sum of the terms (eq 26: ``F_f + F_delta + F_kappa`` for the paper's table).
    terms : dict of str to float
        Each F term by name, in table order (``F_f`` eq 22, ``F_delta`` eq 23, ``F_kappa`` eq 25, ...).
    kappa_max, kappa_mean : float
        ``max`` and mean of ``K_kappa`` (the paper reports 25.4 and 12.7 at its optimum).
    """

    f: float
    terms: dict[str, float]
    kappa_max: float
    kappa_mean: float

    @property
    def f_f(self) -> float:
        return self.terms["F_f"]

    @property
    def f_delta(self) -> float:
        return self.terms["F_delta"]

    @property
    def f_kappa(self) -> float:
        return self.terms["F_kappa"]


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


def _contribution(metric: Metric, sets: StepSets, weights: CostWeights) -> float:
    values = sets[metric.set_name]
    if metric.weighting is Weighting.DIVIDE:
        return _max_sq_plus_mean_sq(values) / weights[metric.weight]  # type: ignore[index]
    if metric.weighting is Weighting.SCALE:
        return _max_sq_plus_mean_sq(values / weights[metric.weight])  # type: ignore[index]
    return _max_sq_plus_mean_sq(values)


def _term(sets: StepSets, weights: CostWeights, term: str) -> float:
    total = 0.0
    for metric in _table:
        if metric.term == term:
            total += _contribution(metric, sets, weights)
    return total


def f_repulsive(sets: StepSets, weights: CostWeights) -> float:
    """Repulsive force metric ``F_f`` of eq 22.

    ``F_f = (max K_c^2 + mean(K_c)^2) / w_x + (max K_tau^2 + mean(K_tau)^2) / w_tau
    + (max K_a^2 + mean(K_a)^2) / w_a``; the mean is taken first, then squared.
    """
    _check_sets(sets)
    _check_weights(weights)
    return _term(sets, weights, "F_f")


def f_pressure(sets: StepSets, weights: CostWeights) -> float:
    """Pressure distance metric ``F_delta`` of eq 23: ``(max K_delta / w_delta)^2 + (mean K_delta / w_delta)^2``."""
    _check_sets(sets)
    _check_weights(weights)
    return _term(sets, weights, "F_delta")


def f_isotropy(sets: StepSets) -> float:
    """Isotropy metric ``F_kappa`` of eq 25: ``(max K_kappa)^2 + (mean K_kappa)^2`` (no weight)."""
    _check_sets(sets)
    return _term(sets, CostWeights(), "F_kappa")


def cost_terms(sets: StepSets, weights: CostWeights) -> CostTerms:
    """The cost ``F`` (eq 26) as the sum of the table's terms, with the terms and the kappa summary.

    Parameters
    ----------
    sets : StepSets
        The per-step sets of one rollout, ``N >= 1``, one per row of the metric table.
    weights : CostWeights

    Returns
    -------
    CostTerms
    """
    _check_sets(sets)
    _check_weights(weights)
    terms = {term: _term(sets, weights, term) for term in term_names()}
    kappa = sets["k_kappa"]
    return CostTerms(
        f=sum(terms.values()), terms=terms, kappa_max=float(kappa.max()), kappa_mean=float(kappa.mean()),
    )


def weight_contributions(sets: StepSets, weights: CostWeights) -> dict[str, tuple[Weighting, float]]:
    """Each weight's share of ``F`` at ``weights``: weight name -> (how it enters, its rows' contribution).

    F is affine in ``1 / w`` for a DIVIDE weight and in ``1 / w^2`` for a SCALE weight, so scaling ``w`` by a
    factor ``s`` scales its contribution by ``1 / s`` or ``1 / s^2`` with every other term unchanged (the weight
    sensitivity of ``core.studies`` solves for its switching points with this).
    """
    _check_sets(sets)
    _check_weights(weights)
    shares: dict[str, tuple[Weighting, float]] = {}
    for metric in _table:
        if metric.weight is not None:
            _, before = shares.get(metric.weight, (metric.weighting, 0.0))
            shares[metric.weight] = (metric.weighting, before + _contribution(metric, sets, weights))
    return shares


def _load_plugins() -> None:
    for module in filter(None, (name.strip() for name in os.environ.get(PLUGINS_ENV, "").split(","))):
        importlib.import_module(module)


_load_plugins()
