"""Proximity of the tool links to point clouds: repulsion (eqs 18-21) and pressure distance (eq 27).

Every quantity is in the robot base frame, in metres; forces are in the units of the gain ``k_rep`` (newtons
in the paper). The tool is a chain of ``m + 1`` straight segments: link 0 is the shaft ``[p_w, p_s]`` and link
``k >= 1`` is ``[p_{k-1}, p_k]`` with ``p_0 = p_s`` and ``p_m = p_e`` (the tip).

A forbidden region is a cloud of centres ``p_r`` of spheres of radius ``d_c``. For every cloud point and every
link, the closest point ``p*`` of the link gets the barrier force of eq 18, active when
``||p* - p_r|| <= d_c + d_0`` and unbounded as ``||p* - p_r||`` falls to ``d_c``. Eq 20 maps these forces to
the coordinates of the RCM-constrained chain: the force along the shaft, the torque about the incision point
``p_c`` and the torques on the tool joints.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .model import RepulsionParams

__all__ = [
    "PreparedCloud",
    "RepulsionParams",
    "RepulsionResult",
    "ToolLinks",
    "closest_points_on_segment",
    "generalized_repulsive_force",
    "pressure_distances",
    "repulsive_force",
]

FloatArray = NDArray[np.float64]

# Cyclic index permutations: (u x v)_i = u_{i+1} v_{i+2} - u_{i+2} v_{i+1}. np.cross is ~10x slower on
# small inputs.
_I1 = np.array([1, 2, 0])
_I2 = np.array([2, 0, 1])

# Absolute slack [m^2] on the squared-distance cull. The cull uses the expansion
# |p - a|^2 = |p|^2 - 2 p.a + |a|^2, whose rounding error is ~1e-16 |p|^2; every kept pair is then recomputed
# by the exact formula, so the slack only has to cover that rounding.
_CULL_SLACK_SQ = 1e-10


# --------------------------------------------------------------------------------------------------- helpers
def _vec3(value: ArrayLike, name: str) -> FloatArray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (3,):
        raise ValueError(f"{name} must have shape (3,), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} must be finite, got {arr}")
    return arr


def _points(value: ArrayLike, name: str) -> FloatArray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name} must have shape (M, 3), got {arr.shape}")
    # The sum is non-finite iff an entry is (barring overflow near 1e308), and is ~3x cheaper than isfinite.
    if arr.size and not np.isfinite(arr.sum()):
        raise ValueError(f"{name} must be finite (contains NaN or inf)")
    return arr


def _cross(u: FloatArray, v: FloatArray) -> FloatArray:
    """Row-wise cross product of (K, 3) arrays."""
    return u[:, _I1] * v[:, _I2] - u[:, _I2] * v[:, _I1]


def _closest_on_segments(a: FloatArray, ab: FloatArray, points: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Unchecked core of :func:`closest_points_on_segment`; ``a``, ``ab`` broadcast against ``points``."""
    ab2 = np.einsum("...j,...j->...", ab, ab)
    num = np.einsum("...j,...j->...", points - a, ab)
    # Degenerate segment (ab2 == 0): every parameter gives the same point, take t = 0.
    t = np.divide(num, ab2, out=np.zeros(np.broadcast(num, ab2).shape), where=ab2 > 0.0)
    np.clip(t, 0.0, 1.0, out=t)
    closest = a + t[..., None] * ab
    diff = points - closest
    return closest, np.sqrt(np.einsum("...j,...j->...", diff, diff))


def _fill_homogeneous(pts: FloatArray, out: FloatArray) -> FloatArray:
    """Write rows ``[x; y; z; 1; |p|^2]`` of the points (M, 3) into ``out`` (5, M)."""
    out[:3] = pts.T
    out[3] = 1.0
    np.einsum("ij,ij->j", out[:3], out[:3], out=out[4])
    return out


class _Scratch(threading.local):
    """Per-thread work buffers for the (links x points) arrays of the cull.

    A fresh array of a few hundred kB per call costs page faults (doc/design.md, Engines). The buffers never
    leave :func:`generalized_repulsive_force`, so reusing them is invisible to callers.
    """

    def __init__(self) -> None:
        self.buffers: dict[tuple[str, tuple[int, ...]], FloatArray] = {}

    def get(self, name: str, shape: tuple[int, ...]) -> FloatArray:
        key = (name, shape)
        buf = self.buffers.get(key)
        if buf is None:
            if len(self.buffers) > 16:  # many cloud sizes in one thread: do not hoard memory
                self.buffers.clear()
            buf = self.buffers[key] = np.empty(shape)
        return buf


_SCRATCH = _Scratch()


# --------------------------------------------------------------------------------------------- parameters


# ------------------------------------------------------------------------------------------ closest points
def closest_points_on_segment(a: ArrayLike, b: ArrayLike, points: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Closest point of the segment ``[a, b]`` to each of ``points``.

    Parameters
    ----------
    a, b : array_like, shape (3,)
        End points of the segment, base frame, metres. ``a == b`` (a point) is allowed.
    points : array_like, shape (M, 3)
        Query points, base frame, metres.

    Returns
    -------
    closest : ndarray, shape (M, 3)
        ``a + t (b - a)`` with ``t`` in ``[0, 1]`` minimising the distance to each point.
    distance : ndarray, shape (M,)
        Euclidean distance from each point to its closest point, metres.
    """
    a = _vec3(a, "a")
    b = _vec3(b, "b")
    pts = _points(points, "points")
    return _closest_on_segments(a, b - a, pts)


# --------------------------------------------------------------------------------------------------- eq 18
def _barrier_scale(distance: FloatArray, params: RepulsionParams) -> FloatArray:
    """Factor ``s`` with ``f = s (p* - p_r)`` (eqs 18-19) for ``distance > d_c``; zero from the reach on."""
    gap = np.maximum(params.reach - distance, 0.0)  # d_0 + d_c - d, clamped: no force beyond the reach
    psi = gap * (1.0 / params.d_0)
    psi *= psi
    # ln(1/(1 - psi)) = -log1p(-psi), accurate as psi -> 0 where the force fades in.
    scale = np.log1p(-psi)
    scale *= gap
    scale /= (psi - 1.0) * distance  # the two minus signs cancel
    scale *= params.k_rep / params.d_0**2
    return scale


def repulsive_force(closest: ArrayLike, cloud_points: ArrayLike, params: RepulsionParams) -> FloatArray:
    """Barrier repulsive forces of eqs 18-19 on the closest points of one link.

    ``f = k / (d_0^2 (1 - psi)) ln(1 / (1 - psi)) e`` with ``d = ||p* - p_r||``,
    ``psi = ((d_0 + d_c - d) / d_0)^2`` and ``e = (d_0 + d_c - d) (p* - p_r) / d``; zero for
    ``d >= d_c + d_0`` (the formula itself is 0 at ``d = d_c + d_0``, so the force is continuous there).
    The force points from the cloud point towards the link, pushing the link away; its magnitude grows
    strictly as ``d`` decreases and tends to infinity as ``d -> d_c``.

    Parameters
    ----------
    closest : array_like, shape (M, 3)
        Closest points ``p*`` on the link, base frame, metres.
    cloud_points : array_like, shape (M, 3)
        The cloud points ``p_r`` they are closest to, base frame, metres.
    params : RepulsionParams

    Returns
    -------
    ndarray, shape (M, 3)
        Forces ``f_r`` applied at ``closest``, base frame.

    Raises
    ------
    ValueError
        If any distance is ``<= d_c``: the link touches or enters a sphere, ``psi >= 1`` and eq 18 is
        undefined (``+inf`` at ``d = d_c`` exactly, the log of a negative number below). Callers treat such a
        configuration as a violation instead of computing a force.
    """
    if not isinstance(params, RepulsionParams):
        raise ValueError(f"params must be a RepulsionParams, got {type(params).__name__}")
    p_star = _points(closest, "closest")
    p_r = _points(cloud_points, "cloud_points")
    if p_star.shape != p_r.shape:
        raise ValueError(f"closest {p_star.shape} and cloud_points {p_r.shape} must have the same shape")
    r = p_star - p_r
    d = np.sqrt(np.einsum("ij,ij->i", r, r))
    inside = d <= params.d_c
    if inside.any():
        raise ValueError(
            f"{int(inside.sum())} point(s) at or within d_c = {params.d_c} m of the cloud (min distance"
            f" {d.min():.6g} m): eq 18 is undefined there"
        )
    return _barrier_scale(d, params)[:, None] * r


# ------------------------------------------------------------------------------------------------ the tool
@dataclass(frozen=True, eq=False)
class ToolLinks:
    """Geometry of the tool links at one step, base frame, metres.

    Attributes
    ----------
    segments : ndarray, shape (m + 1, 2, 3)
        Link ``k`` is the segment from ``segments[k, 0]`` to ``segments[k, 1]``: link 0 is the shaft
        ``[p_w, p_s]``, link 1 is ``[p_s, p_1]``, ..., link ``m`` is ``[p_{m-1}, p_e]``.
        ``segments[k, 1]`` is ``p_k``, the end of link ``k`` used in eq 21.
    x_w : ndarray, shape (3,)
        Unit shaft axis (the wrist ``x`` axis).
    link_jacobians : ndarray, shape (m, 6, m)
        ``link_jacobians[k - 1]`` is ``J_k`` of eq 21 for ``k = 1..m``, zero-padded to ``m`` columns: it maps
        the tool joint velocities ``qdot_a`` (m,) to the generalised velocity ``[v; omega]`` of the end of
        link ``k`` relative to the shaft frame {s}, expressed in the base frame
        (``diag(R_s, R_s) J_{s_k}``). Columns ``k..m-1`` (joints after link ``k``) must be exactly zero.

    Notes
    -----
    The arrays are copied and made read-only, so a value cannot change under a caller.
    """

    segments: FloatArray
    x_w: FloatArray
    link_jacobians: FloatArray

    def __post_init__(self) -> None:
        seg = np.array(self.segments, dtype=np.float64)
        if seg.ndim != 3 or seg.shape[0] < 1 or seg.shape[1:] != (2, 3):
            raise ValueError(f"ToolLinks.segments must have shape (m + 1, 2, 3) with m >= 0, got {seg.shape}")
        m = seg.shape[0] - 1
        x_w = np.array(self.x_w, dtype=np.float64)
        jac = np.array(self.link_jacobians, dtype=np.float64)
        if x_w.shape != (3,):
            raise ValueError(f"ToolLinks.x_w must have shape (3,), got {x_w.shape}")
        if jac.shape != (m, 6, m):
            raise ValueError(
                f"ToolLinks.link_jacobians must have shape (m, 6, m) = ({m}, 6, {m}) for {m + 1} segments,"
                f" got {jac.shape}"
            )
        for name, arr in (("segments", seg), ("x_w", x_w), ("link_jacobians", jac)):
            if not np.isfinite(arr).all():
                raise ValueError(f"ToolLinks.{name} must be finite")
        if abs(np.linalg.norm(x_w) - 1.0) > 1e-6:
            raise ValueError(f"ToolLinks.x_w must be a unit vector, got norm {np.linalg.norm(x_w):.9g}")
        for k in range(1, m):
            if np.any(jac[k - 1, :, k:] != 0.0):
                raise ValueError(
                    f"ToolLinks.link_jacobians[{k - 1}] (J_{k}) must have zero columns {k}..{m - 1}:"
                    f" link {k} does not move with later joints"
                )
        for name, arr in (("segments", seg), ("x_w", x_w), ("link_jacobians", jac)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    @property
    def m(self) -> int:
        """Number of tool joints (and of articulated links)."""
        return self.segments.shape[0] - 1


@dataclass(frozen=True, eq=False)
class RepulsionResult:
    """Outcome of eqs 18-21 at one step.

    Attributes
    ----------
    generalized_force : ndarray, shape (4 + m,)
        ``F_{r,phi}`` of eq 20: ``[force along x_w; torque about p_c (3, base frame); tool joint
        torques (m)]``. NaN-filled when ``penetrated``.
    min_distance : float
        Minimum over links and cloud points of ``||p* - p_r||`` [m]; ``inf`` for an empty cloud.
    min_distance_link : int
        The link attaining ``min_distance`` (0 = shaft); -1 for an empty cloud.
    min_distance_point : int
        The cloud point attaining it (its row in the cloud); -1 for an empty cloud.
    penetrated : bool
        ``min_distance <= d_c``: a link touches or enters a sphere, where eq 18 is undefined.
    """

    generalized_force: FloatArray
    min_distance: float
    min_distance_link: int
    penetrated: bool
    min_distance_point: int = -1


# ------------------------------------------------------------------------------------------------ clouds
@dataclass(frozen=True, eq=False)
class PreparedCloud:
    """A point cloud checked once and laid out for repeated proximity queries.

    A rollout queries the same forbidden cloud at every step; passing a ``PreparedCloud`` instead of the raw
    array to :func:`generalized_repulsive_force` skips the per-call check and layout of the points.

    Attributes
    ----------
    points : ndarray, shape (M, 3)
        The cloud points, base frame, metres (a read-only copy).
    homogeneous : ndarray, shape (5, M)
        Rows ``[x; y; z; 1; |p|^2]``, derived from ``points``.
    """

    points: FloatArray
    homogeneous: FloatArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        pts = np.array(_points(self.points, "points"), dtype=np.float64)
        h = _fill_homogeneous(pts, np.empty((5, pts.shape[0])))
        for name, arr in (("points", pts), ("homogeneous", h)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    def __len__(self) -> int:
        return self.points.shape[0]


# --------------------------------------------------------------------------------------------- eqs 20-21
def generalized_repulsive_force(
    links: ToolLinks, cloud: ArrayLike | PreparedCloud, p_c: ArrayLike, params: RepulsionParams
) -> RepulsionResult:
    """Generalised repulsive force of eqs 18-21 of a cloud on all tool links.

    For each cloud point ``p_r_i`` and link ``k`` the closest point ``p*_{i,k}`` gets the force
    ``f_{i,k}`` of eq 18, and ``F_r = sum_{i,k} G_{k,i} f_{i,k}`` (eq 20) with the rows of ``G`` (eq 21):

    * row 0: ``x_w^T f`` -- the force component along the shaft;
    * rows 1-3: ``(p* - p_c)^ f = (p* - p_c) x f`` -- the moment of ``f`` about the incision point;
    * rows 4..3+m: zero for the shaft (``k = 0``, it does not move with the tool joints) and
      ``J_k^T [I_3; (p* - p_k)^] f = J_k^T [f; (p* - p_k) x f]`` for ``k >= 1``.

    The last block is the joint torque that a force ``f`` applied at ``p*`` produces: ``[f; (p* - p_k) x f]``
    is the wrench of ``f`` moved to ``p_k`` (moment about ``p_k``), and ``J_k`` maps joint rates to the twist
    at ``p_k``, so ``J_k^T`` of that wrench is ``J_{p*}^T f`` with ``J_{p*} = [I_3, -(p* - p_k)^] J_k`` the
    Jacobian of the point ``p*`` (velocity ``v_k + omega x (p* - p_k)``). The paper's sign is the physical
    one.

    Parameters
    ----------
    links : ToolLinks
        The tool links at this step.
    cloud : array_like, shape (M, 3), or PreparedCloud
        Centres ``p_r`` of the forbidden spheres, base frame, metres. ``M = 0`` is allowed.
    p_c : array_like, shape (3,)
        Incision point (the RCM), base frame, metres.
    params : RepulsionParams

    Returns
    -------
    RepulsionResult
        With ``generalized_force`` of shape (4 + m,): zeros for an empty cloud or a cloud at ``d_c + d_0`` or
        more from every link, NaN when penetrated (eq 18 is undefined; the caller excludes the candidate).

    Notes
    -----
    Vectorised over the cloud: one matrix product gives the squared distance of every point to every link by
    expansion, points beyond ``d_c + d_0`` are culled, and only the kept (point, link) pairs, plus each link's
    nearest point so that ``min_distance`` is exact, are recomputed by the exact formula and turned into
    forces. Pass a :class:`PreparedCloud` when querying the same cloud many times.
    """
    if not isinstance(links, ToolLinks):
        raise ValueError(f"links must be a ToolLinks, got {type(links).__name__}")
    if not isinstance(params, RepulsionParams):
        raise ValueError(f"params must be a RepulsionParams, got {type(params).__name__}")
    h: FloatArray | None
    if isinstance(cloud, PreparedCloud):
        pts, h = cloud.points, cloud.homogeneous
    else:
        pts = _points(cloud, "cloud")
        h = _fill_homogeneous(pts, _SCRATCH.get("h", (5, pts.shape[0]))) if pts.shape[0] else None
    p_c = _vec3(p_c, "p_c")
    m = links.m
    n_links = m + 1
    n_pts = pts.shape[0]
    if n_pts == 0 or h is None:
        return RepulsionResult(np.zeros(4 + m), float("inf"), -1, False)

    seg = links.segments
    a = seg[:, 0]  # (L, 3)
    ab = seg[:, 1] - a  # (L, 3)
    ab2 = np.einsum("ij,ij->i", ab, ab)  # (L,)
    inv_ab2 = np.divide(1.0, ab2, out=np.zeros(n_links), where=ab2 > 0.0)  # 0 for a point: then t = 0

    # --- Cull. Squared distances of all points to all links by expansion, laid out (L, M) (numpy is several
    # times slower on (M, 3) arrays broadcast along the short axis) and computed in place. With
    # h = [p; 1; |p|^2], one product gives the unclipped segment parameter t_u = (p - a).ab / |ab|^2 and
    # |p - a|^2; then with t = clip(t_u, 0, 1): |p - a - t ab|^2 = |p - a|^2 + |ab|^2 t (t - 2 t_u).
    w = np.zeros((2 * n_links, 5))
    w[:n_links, :3] = ab * inv_ab2[:, None]
    w[:n_links, 3] = -np.einsum("ij,ij->i", a, ab) * inv_ab2
    w[n_links:, :3] = -2.0 * a
    w[n_links:, 3] = np.einsum("ij,ij->i", a, a)
    w[n_links:, 4] = 1.0
    prod = np.matmul(w, h, out=_SCRATCH.get("prod", (2 * n_links, n_pts)))
    t_u, dist2 = prod[:n_links], prod[n_links:]
    t = np.clip(t_u, 0.0, 1.0, out=_SCRATCH.get("t", (n_links, n_pts)))
    t_u *= -2.0
    t_u += t
    t_u *= t
    t_u *= ab2[:, None]
    dist2 += t_u
    threshold = params.reach**2 + _CULL_SLACK_SQ
    near: NDArray[np.bool_] = np.asarray((dist2 <= threshold).any(axis=0))
    nearest = np.argmin(dist2, axis=1)  # (L,)
    near[nearest] = True
    idx = np.flatnonzero(near)  # (K,), sorted
    keep = dist2[:, idx] <= threshold  # (L, K)
    keep[np.arange(n_links), np.searchsorted(idx, nearest)] = True
    k_link, j_pt = np.nonzero(keep)  # kept (link, point) pairs, sorted by link

    # --- Exact closest points for the kept pairs, (P, 3) arrays.
    p_r = pts[idx[j_pt]]
    a_k, ab_k = a[k_link], ab[k_link]
    tk = np.einsum("ij,ij->i", p_r - a_k, ab_k)
    tk *= inv_ab2[k_link]
    np.clip(tk, 0.0, 1.0, out=tk)
    p_star = a_k + tk[:, None] * ab_k
    r = p_star - p_r  # from the cloud point to the link: the force pushes the link away
    d = np.sqrt(np.einsum("ij,ij->i", r, r))
    j_min = int(np.argmin(d))
    min_distance = float(d[j_min])
    min_link, min_point = int(k_link[j_min]), int(idx[j_pt[j_min]])
    if min_distance <= params.d_c:
        return RepulsionResult(np.full(4 + m, np.nan), min_distance, min_link, True, min_point)
    if min_distance >= params.reach:
        return RepulsionResult(np.zeros(4 + m), min_distance, min_link, False, min_point)
    f = _barrier_scale(d, params)[:, None] * r  # (P, 3), eqs 18-19; zero for pairs beyond the reach

    # --- Eqs 20-21. G is linear in f, so sum per link first: the force F_k and S_k = sum_i (p* - p_c) f^T,
    # whose antisymmetric part is the moment about p_c; one (L, P) @ (P, 12) product gives both.
    rc = p_star - p_c
    stacked = np.empty((k_link.shape[0], 4, 3))
    stacked[:, 0] = f
    np.multiply(rc[:, :, None], f[:, None, :], out=stacked[:, 1:])
    onehot = (k_link == np.arange(n_links)[:, None]).astype(np.float64)  # (L, P)
    per_link = onehot @ stacked.reshape(-1, 12)  # (L, 12)
    force_k = per_link[:, :3]
    # Moments about p_c (rows :L) and about p_k (rows L:), with
    # sum (p* - p_k) f^T = S_k + (p_c - p_k) F_k^T; the moment is the axial vector of S - S^T.
    s_mat = np.empty((2 * n_links, 3, 3))
    s_mat[:n_links] = per_link[:, 3:].reshape(n_links, 3, 3)
    s_mat[n_links:] = s_mat[:n_links] + (p_c - seg[:, 1])[:, :, None] * force_k[:, None, :]
    moments = s_mat[:, _I1, _I2] - s_mat[:, _I2, _I1]  # (2L, 3)

    out = np.empty(4 + m)
    out[0] = links.x_w @ force_k.sum(axis=0)
    out[1:4] = moments[:n_links].sum(axis=0)
    if m:
        wrench = np.concatenate([force_k[1:], moments[n_links + 1 :]], axis=1)  # (m, 6), about p_k
        out[4:] = np.einsum("kji,kj->i", links.link_jacobians, wrench)
    return RepulsionResult(out, min_distance, min_link, False, min_point)


# --------------------------------------------------------------------------------------------------- eq 27
def pressure_distances(links: ToolLinks, center: ArrayLike, rho: float) -> FloatArray:
    """Pressure distance of eq 27 for each link against a tumour enclosed by a sphere.

    ``delta_k = rho - alpha_k`` if ``rho >= alpha_k`` else 0, with ``alpha_k`` the minimum distance from the
    segment of link ``k`` to the sphere centre: how deep the link reaches into the sphere.

    Parameters
    ----------
    links : ToolLinks
    center : array_like, shape (3,)
        Centre of the tumour sphere, base frame, metres.
    rho : float
        Sphere radius [m]; ``rho <= 0`` disables the metric (all zeros).

    Returns
    -------
    ndarray, shape (m + 1,)
        ``delta_k >= 0`` [m] for links ``k = 0..m`` (0 = shaft).
    """
    if not isinstance(links, ToolLinks):
        raise ValueError(f"links must be a ToolLinks, got {type(links).__name__}")
    center = _vec3(center, "center")
    rho = float(rho)
    if not np.isfinite(rho):
        raise ValueError(f"rho must be finite, got {rho!r}")
    n_links = links.m + 1
    if rho <= 0.0:
        return np.zeros(n_links)
    a = links.segments[:, 0]
    _, alpha = _closest_on_segments(a, links.segments[:, 1] - a, np.broadcast_to(center, (n_links, 3)))
    return np.maximum(rho - alpha, 0.0)
