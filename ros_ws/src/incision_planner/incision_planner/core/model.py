"""The value types of a plan, with their checks and no other behaviour: everything else in core imports them.

Settings of a rollout (:class:`SimulationSettings`, :class:`AdmittanceGains`, :class:`RepulsionParams`), the
candidates (:class:`CandidateGrid`, eq 28, and :class:`Candidates`), the :class:`Scene`, one rollout's
:class:`RolloutResult` and :class:`Outcome`, one scored :class:`CandidateRecord` and a plan's
:class:`PlanRanking`. Arrays are in the robot base frame, metres and radians.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from .chain import ChainSpec
from .metrics import CostTerms, CostWeights, StepSets
from .robots import KUKA_LWR4_SEED_Q
from .validation import SceneInputError, check_candidate_points


class Outcome(enum.IntEnum):
    """What happened to a candidate; the values are those of ``incision_msgs_py/CandidateScore.REASON_*``."""

    FEASIBLE = 0
    VIOLATES_FORBIDDEN_REGION = 1
    IK_FAILED = 2
    TRACKING_DIVERGED = 3
    UNREACHABLE = 4
    NOT_EVALUATED = 5
    # The checks of the arm itself, on the recorded trajectory after the rollout (core/limits.py, collision.py).
    JOINT_LIMIT = 6
    JOINT_VELOCITY_LIMIT = 7
    ARM_BODY_COLLISION = 8
    SELF_COLLISION = 9

    @property
    def label(self) -> str:
        return self.name.lower()


@dataclass(frozen=True)
class AdmittanceGains:
    """Gains of eqs 8 and 15 (paper section VI): fast, critically damped constraint and free-space dynamics."""

    a: float = 50.0
    k1: float = 1000.0
    k2: float = 500.0
    d1: float = 63.2
    d2: float = 44.7

    def __post_init__(self) -> None:
        for name in ("a", "k1", "k2", "d1", "d2"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"gains.{name}: must be positive and finite, got {value}")


@dataclass(frozen=True)
class RepulsionParams:
    """Parameters of the barrier force of eq 18.

    Attributes
    ----------
    d_c : float
        Radius of the spheres centred at the cloud points [m]; reaching it is a violation.
    d_0 : float
        Activation distance beyond ``d_c`` [m]: the force is zero at distances of ``d_c + d_0`` and more.
    k_rep : float
        Gain ``k`` of eq 18.
    """

    d_c: float = 0.002
    d_0: float = 0.00425
    k_rep: float = 1.0

    def __post_init__(self) -> None:
        for name in ("d_c", "d_0", "k_rep"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0.0:
                raise ValueError(f"RepulsionParams.{name} must be finite and > 0, got {value!r}")

    @property
    def reach(self) -> float:
        """Distance ``d_c + d_0`` [m] from a cloud point at and beyond which no force acts."""
        return self.d_c + self.d_0


@dataclass(frozen=True)
class SimulationSettings:
    """Everything a rollout needs besides the scene geometry (defaults: the paper and ``scene.json``).

    Attributes
    ----------
    chain : ChainSpec  robot and tool.
    gains : AdmittanceGains  eqs 8, 15.
    repulsion : RepulsionParams  eqs 18-19 (d_c, d_0, k).
    dt : float  integration step, s.            steps : int  N.
    seed_q : (n + m,) tuple  IK seed [q_k, q_a], radians.
    ik_tolerance : float  residual norm (m, rad) for a converged IK.    ik_max_iterations : int
    tip_error_bound : float  m; beyond it at any step the tracking diverged.
    rcm_error_bound : float  m; likewise for the RCM error.
    transient_s : float  s; the reported max tip error is taken after it (5 time constants of eq 16-17's
        slowest pole: 1/22.35 s for d2 = 44.7, k2 = 500, rounded up).
    record_every : int  keep every k-th joint state of the trajectory (for publishing/recording); the arm's
        checks below run at this rate.
    check_joint_limits : bool  exclude a candidate whose arm leaves its joint position limits (JOINT_LIMIT).
    check_velocity_limits : bool  likewise for the joint velocity limits (JOINT_VELOCITY_LIMIT).
    self_collision : bool  exclude a candidate whose non-adjacent arm links touch (SELF_COLLISION).
    """

    chain: ChainSpec = field(default_factory=ChainSpec)
    gains: AdmittanceGains = field(default_factory=AdmittanceGains)
    repulsion: RepulsionParams = field(default_factory=RepulsionParams)
    dt: float = 0.002
    steps: int = 5000
    seed_q: tuple[float, ...] = (*KUKA_LWR4_SEED_Q, -0.08, 1.0)  # the default robot's arm seed, then q_a
    ik_tolerance: float = 1e-10
    ik_max_iterations: int = 200
    tip_error_bound: float = 0.005
    rcm_error_bound: float = 0.001
    transient_s: float = 0.25
    record_every: int = 10
    check_joint_limits: bool = True
    check_velocity_limits: bool = True
    self_collision: bool = False

    def __post_init__(self) -> None:
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"simulation.dt: must be positive, got {self.dt}")
        if int(self.steps) != self.steps or self.steps < 1:
            raise ValueError(f"simulation.steps: must be a positive integer, got {self.steps}")
        if self.record_every < 1:
            raise ValueError(f"simulation.record_every: must be >= 1, got {self.record_every}")
        for name in ("ik_tolerance", "tip_error_bound", "rcm_error_bound"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"simulation.{name}: must be positive, got {value}")


def recorded_states(steps: int, record_every: int) -> int:
    """Joint states a rollout of ``steps`` steps keeps: steps 0, k, 2k, ... below ``steps`` (k = record_every)."""
    return (steps - 1) // record_every + 1


@dataclass
class RolloutResult:
    """Outcome and per-step sets of one candidate.

    point : (3,) the candidate.  outcome, reason_text.  steps_done : steps integrated before the stop.
    sets : StepSets of the steps done (the full N steps for a feasible candidate).
    max_rcm_error_m, max_tip_error_m (after the transient), max_orientation_error_rad,
    min_forbidden_distance_m : summaries.
    q0 : (n + m,) initial configuration (None when the IK failed).
    times : (K,) s and joint_positions : (K, n + m) the trajectory, every ``record_every``-th step.
    elapsed_s : wall time of the rollout.
    joint_limit_margin_rad : least distance of an arm joint to its position limit over the trajectory, rad
        (negative: beyond it; NaN: no trajectory).
    joint_velocity_margin_rad_s : least ``v_max - |qdot|`` of the arm joints over the trajectory, rad/s.
    forbidden_region : the region (:meth:`Scene.region_of`) a VIOLATES_FORBIDDEN_REGION touched ("" otherwise, or
        an unnamed cloud).
    """

    point: np.ndarray
    outcome: Outcome
    reason_text: str
    steps_done: int
    sets: StepSets
    max_rcm_error_m: float
    max_tip_error_m: float
    max_orientation_error_rad: float
    min_forbidden_distance_m: float
    q0: np.ndarray | None
    times: np.ndarray
    joint_positions: np.ndarray
    elapsed_s: float = 0.0
    joint_limit_margin_rad: float = math.nan
    joint_velocity_margin_rad_s: float = math.nan
    forbidden_region: str = ""

    @property
    def feasible(self) -> bool:
        return self.outcome is Outcome.FEASIBLE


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


@dataclass(frozen=True)
class CandidateGrid:
    """``p(i, j) = origin + step * (i * axis_1 + j * axis_2)``, i in [i_min, i_max], j in [j_min, j_max].

    The paper's grid (eq 28): origin p_u = [-0.29, -0.0944, 0.75] m, step 1 cm, axis_1 = y, axis_2 = z,
    i = y_r in [1, 10], j = z_r in [1, 6]. Points are ordered with i outer, j inner.
    """

    origin: tuple[float, float, float] = (-0.29, -0.0944, 0.75)
    axis_1: tuple[float, float, float] = (0.0, 1.0, 0.0)
    axis_2: tuple[float, float, float] = (0.0, 0.0, 1.0)
    step: float = 0.01
    i_range: tuple[int, int] = (1, 10)
    j_range: tuple[int, int] = (1, 6)

    def __post_init__(self) -> None:
        check_grid(self)

    @property
    def count(self) -> int:
        """How many candidates :meth:`candidates` makes: exact (Python integers), nothing allocated."""
        return (int(self.i_range[1]) - int(self.i_range[0]) + 1) * (int(self.j_range[1]) - int(self.j_range[0]) + 1)

    def candidates(self) -> Candidates:
        i = np.arange(self.i_range[0], self.i_range[1] + 1)
        j = np.arange(self.j_range[0], self.j_range[1] + 1)
        ii, jj = np.meshgrid(i, j, indexing="ij")
        index = np.stack([ii.ravel(), jj.ravel()], axis=1)
        points = (
            np.asarray(self.origin)
            + self.step * index[:, :1] * np.asarray(self.axis_1)
            + self.step * index[:, 1:] * np.asarray(self.axis_2)
        )
        return Candidates(points=points, indices=index.astype(np.int64))


@dataclass(frozen=True)
class Candidates:
    """Candidate incision points: points (K, 3) base frame, metres; indices (K, 2) grid index or -1."""

    points: np.ndarray
    indices: np.ndarray

    def __post_init__(self) -> None:
        check_candidate_points(self.points, self.indices)

    @staticmethod
    def from_points(points: np.ndarray) -> Candidates:
        points = np.asarray(points, dtype=float).reshape(-1, 3)
        return Candidates(points=points, indices=np.full((len(points), 2), -1, dtype=np.int64))

    def __len__(self) -> int:
        return len(self.points)


@dataclass(frozen=True, kw_only=True)
class Scene:
    """Everything a plan needs, and all that a rollout sees: THE scene type of the offline plan, the service
    (built from the scene topics) and the workers (built from the plan scene). Arrays in the base frame
    ``frame_id``, metres.

    forbidden : (M, 3).  tumour_center : (3,).  tumour_radius : rho (<= 0 disables F_delta).
    path_poses : (P, 7) tip poses x, y, z, qx, qy, qz, qw.  duration : t_o, seconds.
    tumour_cloud, kidney_cloud : (T, 3) for display only (may be empty).
    body_vertices : (V, 3) and body_faces : (F, 3) vertex indices: the patient's body (skin / abdominal wall)
        as a triangle mesh, which no arm link may enter (V = 0: no body; scene.json's ``body_mesh``).
    forbidden_regions : (M,) int, the region index of each forbidden point, or (0,): the whole cloud is one
        unnamed region.  region_names : the name of each region index (may be empty: unnamed regions).
    """

    forbidden: np.ndarray
    tumour_center: np.ndarray
    tumour_radius: float
    path_poses: np.ndarray
    duration: float
    name: str = "scene"
    frame_id: str = "base_link"
    candidates: Candidates = field(default_factory=lambda: CandidateGrid().candidates())
    settings: SimulationSettings = field(default_factory=SimulationSettings)
    weights: CostWeights = field(default_factory=CostWeights)
    tumour_cloud: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    kidney_cloud: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    grid: CandidateGrid | None = None  # the grid the candidates come from, if they do (for a finer search)
    body_vertices: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    body_faces: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), dtype=np.int64))
    forbidden_regions: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    region_names: tuple[str, ...] = ()

    def region_of(self, point_index: int) -> str:
        """The name of the region forbidden point ``point_index`` belongs to: its name, ``"region K"`` for an index
        without a name, ``""`` for a cloud that is one unnamed region (no indices, no names) or no point (-1)."""
        if point_index < 0:
            return ""
        region = int(self.forbidden_regions[point_index]) if len(self.forbidden_regions) else 0
        if region < len(self.region_names):
            return self.region_names[region]
        return f"region {region}" if len(self.forbidden_regions) else ""

    def with_candidates(self, candidates: Candidates, grid: CandidateGrid | None = None) -> Scene:
        return replace(self, candidates=candidates, grid=grid)


@dataclass(frozen=True)
class CandidateRecord:
    """One candidate's evaluation.

    candidate_id : position in the plan's candidate list.  index : (i, j) grid index or (-1, -1).
    point : (3,) base frame, metres.  outcome / reason_text : feasibility and why.
    cost : CostTerms, or None when excluded.  sets : the rollout's per-step sets (for re-scoring).
    max_rcm_error_m, max_tip_error_m, min_forbidden_distance_m, steps_done, elapsed_s : rollout summaries.
    joint_limit_margin_rad, joint_velocity_margin_rad_s : the arm's margins to its joint limits (rad, rad/s).
    forbidden_region : the region a forbidden-region violation touched ("" otherwise, or an unnamed cloud).
    """

    candidate_id: int
    index: tuple[int, int]
    point: np.ndarray
    outcome: Outcome
    reason_text: str
    cost: CostTerms | None
    sets: StepSets
    max_rcm_error_m: float
    max_tip_error_m: float
    min_forbidden_distance_m: float
    steps_done: int
    elapsed_s: float
    joint_limit_margin_rad: float = math.nan
    joint_velocity_margin_rad_s: float = math.nan
    forbidden_region: str = ""

    @property
    def feasible(self) -> bool:
        return self.outcome is Outcome.FEASIBLE


@dataclass(frozen=True)
class PlanRanking:
    """All candidates of a plan and the optimum (``optimal_id`` is None when no candidate is feasible)."""

    candidates: tuple[CandidateRecord, ...]
    optimal_id: int | None
    weights: CostWeights
    settings: dict[str, Any]
    wall_time_s: float

    @property
    def optimal(self) -> CandidateRecord | None:
        return None if self.optimal_id is None else self.candidates[self.optimal_id]

    def exclusion_counts(self) -> dict[str, int]:
        counts: dict[str, int] = {}
        for record in self.candidates:
            if not record.feasible:
                counts[record.outcome.label] = counts.get(record.outcome.label, 0) + 1
        return counts
