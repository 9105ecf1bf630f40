"""Fast rollout engine: the reference rollout (``reference_engine.simulate_candidate``) compiled, same results.

The per-step loop (model, metrics, exclusion rules, integration) runs in one numba function
(:func:`.kernels.rollout`, compiled for the chain's shape by :func:`.kernels.rollout_for`) on preallocated
work arrays, in the reference's order; what runs once per candidate (reachability, the initial IK, ``Z0``)
stays in Python and is the reference's. Kinematics come from the Pinocchio model read once into arrays; time
derivatives are analytic; kappa from the two extreme eigenvalues of ``J_e J_e^T``; the forbidden cloud is culled
exactly. Arrays in the base frame, metres, radians, seconds.
The method, and why the results match the reference to ~1e-9 relative: ``doc/design.md`` (Engines).
"""

from __future__ import annotations

import hashlib
import math
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace

import numpy as np

from . import kernels as fk
from .admittance import null_space_reference
from .chain import ChainSpec, ToolChain
from .metrics import StepSets, StepTrace
from .model import Outcome, RolloutResult, Scene, SimulationSettings, recorded_states
from .proximity import closest_points_on_segment
from .reference_engine import model_A, reachability_problem, solve_initial_configuration, violation_text
from .trajectory import DesiredTrajectory, NaturalCubicSpline

__all__ = [
    "DEFAULT_MARGIN",
    "ChainArrays",
    "FastCloud",
    "RolloutStats",
    "chain_arrays",
    "desired_table",
    "fast_rollout",
    "fast_rollout_batch",
    "last_stats",
    "warm_up",
]

# Cull margin [m]: a link's point set is rebuilt after one of its end points moves this far (the choice of
# 1 mm: doc/design.md, Engines).
DEFAULT_MARGIN = 1e-3
_LEAF_SIZE = 16

_AXIS_TYPES = {"JointModelRX": 0, "JointModelRY": 1, "JointModelRZ": 2}


# ------------------------------------------------------------------------------------------- the chain
@dataclass(frozen=True)
class ChainArrays:
    """The serial chain of a :class:`ToolChain` as arrays for the compiled kinematics.

    Attributes
    ----------
    n, m : arm and tool joint counts.
    jR : (n + m, 3, 3), jt : (n + m, 3)  placement of each joint in its parent joint frame.
    jax : (n + m, 3) unit axis in the joint frame.  jtype : (n + m,) 0/1/2 for x/y/z, 3 for a general axis.
    frame_R : (m + 2, 3, 3), frame_t : (m + 2, 3)  placements of [wrist, shaft_end, tool_link_1_end, ...,
        tool_link_m_end] in their parent joint (joint n for the first two, tool joint k for link k's end).
    """

    n: int
    m: int
    jR: np.ndarray
    jt: np.ndarray
    jax: np.ndarray
    jtype: np.ndarray
    frame_R: np.ndarray
    frame_t: np.ndarray


def chain_arrays(chain: ToolChain) -> ChainArrays:
    """Read the joints and frames of ``chain.model`` into :class:`ChainArrays` (checks it is serial)."""
    model = chain.model
    n, m = chain.n, chain.m
    nj = n + m
    if model.njoints != nj + 1 or model.nq != nj:
        raise ValueError(f"fast engine: expected {nj} one-dof joints, the model has nq = {model.nq}")
    jR = np.zeros((nj, 3, 3))
    jt = np.zeros((nj, 3))
    jax = np.zeros((nj, 3))
    jtype = np.zeros(nj, dtype=np.int64)
    for j in range(1, nj + 1):
        if model.parents[j] != j - 1 or model.joints[j].idx_q != j - 1:
            raise ValueError("fast engine: the chain must be serial with joints in configuration order")
        name = model.joints[j].shortname()
        if name in _AXIS_TYPES:
            kind = _AXIS_TYPES[name]
            axis = np.eye(3)[kind]
        elif name == "JointModelRevoluteUnaligned":
            kind = 3
            axis = np.asarray(model.joints[j].extract().axis, dtype=float)
            axis = axis / np.linalg.norm(axis)
        else:
            raise ValueError(f"fast engine: unsupported joint type {name} (only one-dof revolute joints)")
        placement = model.jointPlacements[j]
        jR[j - 1] = placement.rotation
        jt[j - 1] = placement.translation
        jax[j - 1] = axis
        jtype[j - 1] = kind
    names = ["wrist", "shaft_end"] + [f"tool_link_{k + 1}_end" for k in range(m)]
    parents = [n, n] + [n + k + 1 for k in range(m)]
    frame_R = np.zeros((m + 2, 3, 3))
    frame_t = np.zeros((m + 2, 3))
    for f, (name, parent) in enumerate(zip(names, parents, strict=True)):
        frame = model.frames[model.getFrameId(name)]
        if frame.parentJoint != parent:
            raise ValueError(f"fast engine: frame {name} hangs on joint {frame.parentJoint}, expected {parent}")
        frame_R[f] = frame.placement.rotation
        frame_t[f] = frame.placement.translation
    if not np.allclose(frame_R[1], frame_R[0], atol=1e-12):
        raise ValueError("fast engine: the shaft end must have the wrist orientation (R_s = R_w)")
    return ChainArrays(n=n, m=m, jR=jR, jt=jt, jax=jax, jtype=jtype, frame_R=frame_R, frame_t=frame_t)


# ------------------------------------------------------------------------------------------- the cloud
@dataclass(frozen=True, eq=False)
class FastCloud:
    """A forbidden cloud laid out for the compiled queries (built once per cloud).

    Attributes
    ----------
    points : (M, 3) the cloud in hierarchy order, base frame, metres (C-contiguous).
    lo, hi : (nodes, 3) node boxes.  start, end, left, right : (nodes,) node ranges / children (-1: leaf).
    """

    points: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    start: np.ndarray
    end: np.ndarray
    left: np.ndarray
    right: np.ndarray

    @staticmethod
    def build(points: np.ndarray, leaf_size: int = _LEAF_SIZE) -> FastCloud:
        pts = np.ascontiguousarray(np.asarray(points, dtype=np.float64).reshape(-1, 3))
        if pts.shape[0] and not np.isfinite(pts).all():
            raise ValueError("forbidden cloud: non-finite points")
        if pts.shape[0] == 0:
            empty_i = np.zeros(1, dtype=np.int64)
            return FastCloud(pts, np.zeros((1, 3)), np.zeros((1, 3)), empty_i, empty_i.copy(),
                             np.full(1, -1, np.int64), np.full(1, -1, np.int64))
        order, lo, hi, start, end, left, right = fk.build_bvh(pts, leaf_size)
        return FastCloud(np.ascontiguousarray(pts[order]), lo, hi, start, end, left, right)

    def __len__(self) -> int:
        return self.points.shape[0]

    @property
    def arrays(self) -> tuple[np.ndarray, ...]:
        return self.points, self.lo, self.hi, self.start, self.end, self.left, self.right


# ------------------------------------------------------------------------------------ desired trajectory
def desired_table(trajectory: DesiredTrajectory, dt: float, steps: int) -> np.ndarray:
    """``trajectory.sample(phi dt)`` for ``phi = 0..steps-1``, vectorised, as rows of 24 numbers.

    Layout: ``p (0:3), v (3:6), a (6:9), R_d row-major (9:18), omega (18:21), omega_dot (21:24)``, base
    frame. Same formulas as ``DesiredTrajectory.sample`` (minimum-jerk law, natural cubic splines of the
    positions and of the sign-continuous quaternions, renormalised).
    """
    t = np.arange(steps, dtype=np.float64) * dt
    duration = trajectory.duration
    tau = np.clip(t / duration, 0.0, 1.0)
    s = tau**3 * (10 - 15 * tau + 6 * tau**2)
    inside = (t > 0.0) & (t < duration)
    ds = np.where(inside, (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / duration, 0.0)
    dds = np.where(inside, (60 * tau - 180 * tau**2 + 120 * tau**3) / duration**2, 0.0)

    def spline(values: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return NaturalCubicSpline(values).evaluate_many(s)

    p, dp, ddp = spline(trajectory.poses[:, :3])
    qs, dqs, ddqs = spline(trajectory.poses[:, 3:])
    r = np.linalg.norm(qs, axis=1, keepdims=True)
    nq = qs / r
    dr = np.sum(nq * dqs, axis=1, keepdims=True)
    dn = (dqs - nq * dr) / r
    ddr = np.sum(dn * dqs, axis=1, keepdims=True) + np.sum(nq * ddqs, axis=1, keepdims=True)
    ddn = (ddqs - 2.0 * dn * dr - nq * ddr) / r
    dquat = dn * ds[:, None]
    ddquat = ddn * (ds * ds)[:, None] + dn * dds[:, None]
    conj = nq * np.array([-1.0, -1.0, -1.0, 1.0])

    def vec_of_product(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        ax, ay, az, aw = a.T
        bx, by, bz, bw = b.T
        return np.stack([aw * bx + ax * bw + ay * bz - az * by,
                         aw * by - ax * bz + ay * bw + az * bx,
                         aw * bz + ax * by - ay * bx + az * bw], axis=1)

    x, y, z, w = nq.T
    R = np.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
        2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
        2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y),
    ], axis=1)
    table = np.empty((steps, 24))
    table[:, 0:3] = p
    table[:, 3:6] = dp * ds[:, None]
    table[:, 6:9] = ddp * (ds * ds)[:, None] + dp * dds[:, None]
    table[:, 9:18] = R
    table[:, 18:21] = 2.0 * vec_of_product(dquat, conj)
    table[:, 21:24] = 2.0 * vec_of_product(ddquat, conj)
    return table


# ------------------------------------------------------------------------------------------------ caches
class _LRU:
    """A small thread-safe LRU cache (per process: the workers of a plan each build their own)."""

    def __init__(self, size: int) -> None:
        self.size = size
        self.items: OrderedDict[object, object] = OrderedDict()
        self.lock = threading.Lock()

    def get(self, key: object, make: Callable[[], object]) -> object:
        with self.lock:
            if key in self.items:
                self.items.move_to_end(key)
                return self.items[key]
        value = make()
        with self.lock:
            self.items[key] = value
            while len(self.items) > self.size:
                self.items.popitem(last=False)
        return value


_CHAINS = _LRU(16)
_CLOUDS = _LRU(4)
_TRAJECTORIES = _LRU(8)


def _digest(*arrays: np.ndarray) -> str:
    h = hashlib.blake2b(digest_size=16)
    for arr in arrays:
        a = np.ascontiguousarray(arr, dtype=np.float64)
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _chain_for(spec: ChainSpec) -> tuple[ToolChain, ChainArrays]:
    """The chain of ``spec`` for this thread (a ToolChain owns its Pinocchio Data: one per thread)."""

    def make() -> tuple[ToolChain, ChainArrays]:
        chain = spec.build()
        return chain, chain_arrays(chain)

    return _CHAINS.get((spec, threading.get_ident()), make)  # type: ignore[return-value]


def _cloud_for(points: np.ndarray) -> FastCloud:
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    return _CLOUDS.get(_digest(pts), lambda: FastCloud.build(pts))  # type: ignore[return-value]


def _trajectory_for(scene: Scene, dt: float, steps: int) -> tuple[DesiredTrajectory, np.ndarray]:
    poses = np.asarray(scene.path_poses, dtype=np.float64)
    key = (_digest(poses), float(scene.duration), float(dt), int(steps))

    def make() -> tuple[DesiredTrajectory, np.ndarray]:
        trajectory = DesiredTrajectory(poses, scene.duration)
        return trajectory, desired_table(trajectory, dt, steps)

    return _TRAJECTORIES.get(key, make)  # type: ignore[return-value]


_WORK = threading.local()
_WORK_SIZES = 4  # (chain, cloud) sizes whose work arrays a thread keeps


def _work_for(n: int, m: int, cap: int) -> tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...], np.ndarray,
                                                  np.ndarray]:
    """This thread's work arrays of the compiled rollout, ``(W, RW, buf_p, buf_d)``, made once per thread and
    size and reset to their fresh state (:func:`.kernels.reset_workspace`): the kernel allocates nothing,
    and a candidate does not fault in the cull buffers' pages again (``buf_p`` (m + 1, 3, cap), ``buf_d``
    (m + 1, cap): every entry the rollout reads it has written, so they are not reset)."""
    cache: dict[tuple[int, int, int], tuple[tuple[np.ndarray, ...], ...]] = _WORK.__dict__.setdefault("sizes", {})
    key = (n, m, cap)
    if key not in cache:
        if len(cache) >= _WORK_SIZES:
            cache.clear()
        fresh_w, fresh_rw = fk.make_workspace(n, m), fk.make_rollout_workspace(n, m)
        cache[key] = (fresh_w, fresh_rw, tuple(a.copy() for a in fresh_w), tuple(a.copy() for a in fresh_rw),
                      (np.zeros((m + 1, 3, cap)), np.zeros((m + 1, cap))))
    fresh_w, fresh_rw, W, RW, (buf_p, buf_d) = cache[key]
    fk.reset_workspace(W, fresh_w)
    fk.reset_workspace(RW, fresh_rw)
    return W, RW, buf_p, buf_d


# ------------------------------------------------------------------------------------------- the engine
def _excluded(p_c: np.ndarray, outcome: Outcome, text: str, dof: int, started: float) -> RolloutResult:
    return RolloutResult(
        point=p_c, outcome=outcome, reason_text=text, steps_done=0, sets=StepSets.empty(),
        max_rcm_error_m=math.nan, max_tip_error_m=math.nan, max_orientation_error_rad=math.nan,
        min_forbidden_distance_m=math.nan, q0=None, times=np.zeros(0), joint_positions=np.zeros((0, dof)),
        elapsed_s=time.perf_counter() - started,
    )


@dataclass
class RolloutStats:
    """Diagnostics of the last fast rollout in this thread: cull refreshes, point visits, fallback used."""

    refreshes: int = 0
    visits: int = 0
    fallback: bool = False
    kernel_s: float = 0.0


_STATS = threading.local()


def last_stats() -> RolloutStats:
    """Diagnostics of the last :func:`fast_rollout` call in this thread."""
    return getattr(_STATS, "value", RolloutStats())


def _run_kernel(
    kernel: Callable[..., int], arrays: ChainArrays, q0: np.ndarray, p_c: np.ndarray, Z0: np.ndarray,
    table: np.ndarray, settings: SimulationSettings, cloud: FastCloud, scene: Scene, margin: float,
) -> tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One call of a compiled rollout (:func:`.kernels.rollout_for`) from ``q0`` (n + m,) over the desired
    ``table`` (steps, 24) on this thread's work arrays. Returns ``(records, forces (steps, 4 + m), k_delta,
    k_kappa (steps,), rec_q (records', n + m), seg_hist (steps, m + 2, 3), info (INFO_SIZE,))``."""
    n, m = arrays.n, arrays.m
    steps = table.shape[0]
    gains, rep = settings.gains, settings.repulsion
    forces, k_delta, k_kappa = np.zeros((steps, 4 + m)), np.zeros(steps), np.zeros(steps)
    rec_q = np.zeros((recorded_states(steps, settings.record_every), n + m))
    seg_hist = np.zeros((steps, m + 2, 3))
    W, RW, buf_p, buf_d = _work_for(n, m, max(1, len(cloud)))
    info = np.zeros(fk.INFO_SIZE)
    n_rec = kernel(
        q0, p_c, Z0, np.array([gains.a, gains.k1, gains.k2, gains.d1, gains.d2]), table, float(settings.dt),
        math.ceil(settings.transient_s / settings.dt), int(settings.record_every),
        float(settings.tip_error_bound), float(settings.rcm_error_bound),
        arrays.jR, arrays.jt, arrays.jax, arrays.jtype, arrays.frame_R, arrays.frame_t, W, RW,
        float(rep.d_c), float(rep.d_0), float(rep.k_rep), *cloud.arrays, float(margin), buf_p, buf_d,
        np.asarray(scene.tumour_center, dtype=float).reshape(3), float(scene.tumour_radius),
        forces, k_delta, k_kappa, rec_q, seg_hist, info,
    )
    return n_rec, forces, k_delta, k_kappa, rec_q, seg_hist, info


def fast_rollout(
    scene: Scene, point: np.ndarray, settings: SimulationSettings, *, margin: float = DEFAULT_MARGIN
) -> RolloutResult:
    """Drop-in replacement of ``engines.reference_rollout`` (an ``engines.RolloutFunction``).

    Parameters
    ----------
    scene : Scene  the geometry (base frame, metres).
    point : (3,) candidate incision point.
    settings : SimulationSettings
    margin : cull margin [m] (changes the speed only, never the result).

    Returns
    -------
    RolloutResult  with the outcome, reason text, per-step sets, summaries and recorded trajectory of
    ``rollout.simulate_candidate``.
    """
    started = time.perf_counter()
    p_c = np.asarray(point, dtype=float).reshape(3).copy()
    chain, arrays = _chain_for(settings.chain)
    steps = int(settings.steps)
    trajectory, table = _trajectory_for(scene, settings.dt, steps)
    dof = chain.dof

    start = initial_state(chain, p_c, trajectory.poses[0], settings)
    if isinstance(start[0], Outcome):
        return _excluded(p_c, start[0], str(start[1]), dof, started)
    q0, Z0 = start
    cloud = _cloud_for(scene.forbidden)

    kernel_started = time.perf_counter()
    n_rec, forces, k_delta, k_kappa, rec_q, seg_hist, info = _run_kernel(
        fk.rollout_for(arrays.n, arrays.m), arrays, q0, p_c, Z0, table, settings, cloud, scene, margin)
    _STATS.value = RolloutStats(
        refreshes=int(info[fk.I_REFRESHES]), visits=int(info[fk.I_VISITS]), fallback=bool(info[fk.I_FALLBACK]),
        kernel_s=time.perf_counter() - kernel_started,
    )
    status = int(info[fk.I_STATUS])
    done = int(info[fk.I_DONE])
    outcome, text = Outcome.FEASIBLE, ""
    if status == fk.ST_NONFINITE:
        outcome, text = Outcome.TRACKING_DIVERGED, f"non-finite state at step {done}"
    elif status == fk.ST_TRACKING:
        outcome = Outcome.TRACKING_DIVERGED
        text = (f"step {done}: tip error {info[fk.I_BREAK_TIP]:.3g} m, RCM error {info[fk.I_BREAK_RCM]:.3g} m "
                f"exceed the bounds")
    elif status == fk.ST_SINGULAR:
        outcome, text = Outcome.TRACKING_DIVERGED, f"step {done}: J_e is singular (kappa = inf)"
    region = ""
    if status == fk.ST_PENETRATION:
        outcome = Outcome.VIOLATES_FORBIDDEN_REGION
        link = int(info[fk.I_MIN_LINK])
        region = scene.region_of(_nearest_point(scene.forbidden, seg_hist[done, link], seg_hist[done, link + 1]))
        text = violation_text(done, settings.dt, link, float(info[fk.I_BREAK_TIP]), settings.repulsion.d_c,
                              region)
    trace = StepTrace(times=np.arange(done, dtype=np.float64) * settings.dt, link_points=seg_hist[:done], p_c=p_c)
    sets = StepSets.of_rollout(forces[:done], k_delta[:done], k_kappa[:done], trace)
    times = np.array([phi * settings.dt for phi in range(0, steps, settings.record_every)][:n_rec])
    return RolloutResult(
        point=p_c, outcome=outcome, reason_text=text, steps_done=done, sets=sets,
        max_rcm_error_m=float(info[fk.I_MAX_RCM]), max_tip_error_m=float(info[fk.I_MAX_TIP]),
        max_orientation_error_rad=float(info[fk.I_MAX_ORIENT]),
        min_forbidden_distance_m=float(info[fk.I_MIN_DIST]), q0=q0, times=times,
        joint_positions=rec_q[:n_rec].copy(), elapsed_s=time.perf_counter() - started, forbidden_region=region,
    )


def initial_state(chain: ToolChain, p_c: np.ndarray, first_pose: np.ndarray, settings: SimulationSettings
                  ) -> tuple[np.ndarray, np.ndarray] | tuple[Outcome, str]:
    """What runs once per candidate before the loop, as the reference runs it: ``(q0 (n + m,) rad, Z0 (n - 2, n))``
    at the path's ``first_pose`` (7,) for the incision ``p_c`` (3,), base frame; or ``(outcome, why)`` when the
    candidate is unreachable or its IK fails."""
    unreachable = reachability_problem(chain, p_c, first_pose[:3])
    if unreachable:
        return Outcome.UNREACHABLE, unreachable
    q, _, failure = solve_initial_configuration(
        chain, p_c, np.asarray(first_pose, dtype=float), np.asarray(settings.seed_q, dtype=float),
        settings.ik_tolerance, settings.ik_max_iterations,
    )
    if failure:
        return Outcome.IK_FAILED, failure
    return q.copy(), np.ascontiguousarray(null_space_reference(model_A(chain, q, p_c)))


def _nearest_point(cloud: np.ndarray, a: np.ndarray, b: np.ndarray) -> int:
    """The row of ``cloud`` (M, 3) nearest the segment [a, b] (the first on a tie), as the reference finds it: the
    kernel keeps the cloud in its hierarchy's order and reports the link, so the point is found here, once per
    violating candidate, by the reference's formula."""
    return int(np.argmin(closest_points_on_segment(a, b, cloud)[1]))


def fast_rollout_batch(
    scene: Scene, points: Sequence[np.ndarray] | np.ndarray, settings: SimulationSettings,
    *, threads: int = 1, margin: float = DEFAULT_MARGIN,
) -> list[RolloutResult]:
    """:func:`fast_rollout` for several candidates, in order, optionally on ``threads`` threads.

    The compiled loop runs without the GIL and the per-thread parts (IK, result assembly) are short, so
    threads scale like processes without their start-up cost and share the cloud / trajectory caches.
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    if threads <= 1 or len(pts) <= 1:
        return [fast_rollout(scene, p, settings, margin=margin) for p in pts]
    with ThreadPoolExecutor(max_workers=threads) as pool:
        return list(pool.map(lambda p: fast_rollout(scene, p, settings, margin=margin), pts))


def warm_up() -> float:
    """Compile (or load from numba's cache) every kernel: a 3-step rollout of the built-in scene's first
    candidate, then a call without steps of the rollout of each registry robot's chain (with the built-in
    tool: :data:`.kernels.SPECIALISED_SHAPES`) and of the generic one, which other shapes run. Returns the
    seconds it took (the first call in a fresh environment is the compile time)."""
    from .robots import ROBOTS, robot_spec  # only the warm-up builds every robot
    from .scene import builtin_scene  # and loads a scene

    started = time.perf_counter()
    scene = builtin_scene()
    settings = replace(scene.settings, steps=3)
    fast_rollout(scene, scene.candidates.points[0], settings)
    shapes: dict[tuple[int, int], ChainArrays] = {}
    for name in ROBOTS:
        arrays = _chain_for(replace(settings.chain, robot=robot_spec(name)))[1]
        shapes[(arrays.n, arrays.m)] = arrays
    builtin = _chain_for(settings.chain)[1]  # the generic kernel's types do not depend on the shape
    kernels = [(fk.rollout_for(n, m), arrays) for (n, m), arrays in shapes.items()]
    kernels.append((fk.generic_rollout(builtin.n, builtin.m), builtin))
    cloud = _cloud_for(scene.forbidden)
    for kernel, arrays in kernels:
        _run_kernel(kernel, arrays, np.zeros(arrays.n + arrays.m), np.zeros(3), np.zeros((arrays.n - 2, arrays.n)),
                    np.zeros((0, 24)), settings, cloud, scene, DEFAULT_MARGIN)
    return time.perf_counter() - started
