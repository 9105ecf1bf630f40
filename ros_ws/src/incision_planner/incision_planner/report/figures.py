"""Figures of a plan: cost heat maps over the candidate grid (paper Fig. 5) and the tool's trace (Fig. 3).

Everything renders on matplotlib's Agg canvas (no pyplot: no global state, no display) at fixed pixel sizes
(figure size in inches x ``DPI``, saved without a tight bounding box), so that a cell of a heat map lands on
pixels that can be computed from the axes transform: :class:`HeatmapImage` returns them.

Heat maps follow Fig. 5: colour = log10 of the value, values of 0 drawn as ``LOG_FLOOR`` = 1e-9 (said so in the
colour bar's label), excluded candidates red, the optimum outlined in cyan. The colour map (viridis) holds
neither red nor cyan, so those marks cannot be mistaken for a value.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib import colormaps
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.cm import ScalarMappable
from matplotlib.colors import Colormap, Normalize
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, Rectangle

from ..core.metrics import term_labels
from ..core.model import Scene
from .trace import Trace

__all__ = [
    "COLORMAP",
    "DPI",
    "EXCLUDED_RGB",
    "HEATMAPS_SIZE_PX",
    "HEATMAP_SIZE_PX",
    "LOG_FLOOR",
    "METRICS",
    "MISSING_RGB",
    "OPTIMUM_RGB",
    "SCENE_SIZE_PX",
    "HeatmapImage",
    "candidates_on_grid",
    "colourbar_label",
    "heatmap_colours",
    "is_synthetic",
    "save_heatmap",
    "save_heatmaps",
    "save_scene_figure",
    "save_study_maps",
    "save_weight_intervals",
]

DPI = 100
HEATMAP_SIZE_PX = (800, 600)  # (width, height) of heatmap_<metric>.png
HEATMAPS_SIZE_PX = (1400, 1100)  # the 2x2 figure heatmaps.png
SCENE_SIZE_PX = (1400, 700)  # scene_3d.png: whole tool | near the tumour
LOG_FLOOR = 1e-9  # the paper's constant for zero values (Fig. 5 caption)
COLORMAP = "viridis"
EXCLUDED_RGB = (1.0, 0.0, 0.0)
OPTIMUM_RGB = (0.0, 1.0, 1.0)  # cyan, as Fig. 5
MISSING_RGB = (0.82, 0.82, 0.82)  # no candidate at this grid cell, or a feasible one without a finite value
OPTIMUM_INSET = 0.08  # the outline runs this far (in cells) inside the optimum's cell, so it stays on it
OPTIMUM_LINEWIDTH_PT = 3.5

_GREEK = {"alpha", "beta", "gamma", "delta", "epsilon", "kappa", "lambda", "mu", "rho", "sigma", "tau", "phi", "omega"}


def _symbol(term: str) -> str:
    """Mathtext of a term name: ``F_delta`` -> ``F_\\delta``."""
    base, _, sub = term.partition("_")
    return f"{base}_{{\\{sub}}}" if sub in _GREEK else (f"{base}_{{{sub}}}" if sub else base)


# plan.json key -> (title, mathtext symbol): F and each term of the metric table (Fig. 5a-d for the paper's).
METRICS: dict[str, tuple[str, str]] = {
    "F": ("cost F (eq 26)", "F"),
    **{term: (label, _symbol(term)) for term, label in term_labels().items()},
}


def is_synthetic(name: str) -> bool:
    """Whether a scene's name says it is synthetic (the built-in nephrectomy scene does)."""
    return "synthetic" in name.lower()


def _scene_title(plan: Mapping[str, Any], scene_name: str | None = None) -> str:
    name = scene_name or (plan.get("settings") or {}).get("scene") or "scene"
    return f"{name} (SYNTHETIC scene)" if is_synthetic(name) else name


def _index(row: Mapping[str, Any]) -> tuple[int, int]:
    i, j = row.get("index", (-1, -1))
    return int(i), int(j)


def candidates_on_grid(rows: Sequence[Mapping[str, Any]]) -> bool:
    """A heat map needs every candidate on a grid cell of its own; otherwise the plan is drawn as a scatter."""
    cells = [_index(r) for r in rows]
    return bool(cells) and all(i >= 0 and j >= 0 for i, j in cells) and len(set(cells)) == len(cells)


def _log_value(row: Mapping[str, Any], key: str) -> float | None:
    """log10 of a feasible candidate's value, 0 (and anything below the floor) as log10(LOG_FLOOR)."""
    value = row.get(key)
    if not row.get("feasible") or value is None or not math.isfinite(float(value)):
        return None
    return math.log10(max(float(value), LOG_FLOOR))


def _norm(logs: Sequence[float]) -> Normalize:
    if not logs:
        return Normalize(-1.0, 1.0)
    lo, hi = min(logs), max(logs)
    if hi - lo < 1e-12:  # one value: still a valid colour bar
        lo, hi = lo - 0.5, hi + 0.5
    return Normalize(lo, hi)


def heatmap_colours(
    plan: Mapping[str, Any], key: str
) -> tuple[dict[int, tuple[float, float, float]], Normalize, Colormap]:
    """The RGB each candidate is drawn with in the heat map of ``key``, the log10 norm and the colour map.

    Returns
    -------
    colours : {candidate_id: (r, g, b)} in [0, 1].   norm : log10(value) -> [0, 1].   cmap : the colour map.
    """
    if key not in METRICS:
        raise ValueError(f"metric: expected one of {sorted(METRICS)}, got {key!r}")
    rows = plan["candidates"]
    logs = {int(r["candidate_id"]): _log_value(r, key) for r in rows}
    norm = _norm([v for v in logs.values() if v is not None])
    cmap = colormaps[COLORMAP]
    colours: dict[int, tuple[float, float, float]] = {}
    for r in rows:
        cid = int(r["candidate_id"])
        if not r.get("feasible"):
            colours[cid] = EXCLUDED_RGB
        elif logs[cid] is None:
            colours[cid] = MISSING_RGB
        else:
            colours[cid] = tuple(float(c) for c in cmap(norm(logs[cid]))[:3])  # type: ignore[assignment]
    return colours, norm, cmap


@dataclass(frozen=True)
class HeatmapImage:
    """A saved heat map and where its cells landed.

    Attributes
    ----------
    path : the PNG.   size_px : (width, height).
    cell_centres_px : {candidate_id: (x, y)} image pixel coordinates (x right, y down from the top-left
        corner) of each candidate's cell centre (or scatter marker).
    cell_size_px : (width, height) of one grid cell in pixels ((0, 0) for a scatter).
    optimum_id : the optimum's candidate_id or None.
    optimum_outline_px : (x, y) a pixel on the optimum's cyan outline (middle of its left side), or None.
    on_grid : whether the candidates were drawn as a grid (else a scatter in the plane of two coordinates).
    """

    path: Path
    size_px: tuple[int, int]
    cell_centres_px: dict[int, tuple[float, float]] = field(default_factory=dict)
    cell_size_px: tuple[float, float] = (0.0, 0.0)
    optimum_id: int | None = None
    optimum_outline_px: tuple[float, float] | None = None
    on_grid: bool = True


@dataclass
class _Drawn:
    centres: dict[int, tuple[float, float]]  # data coordinates
    outline_point: tuple[float, float] | None  # data coordinates
    cell: tuple[float, float]  # cell size, data units


def _legend_handles(plan: Mapping[str, Any], on_grid: bool) -> list[Any]:
    rows = plan["candidates"]
    reasons = sorted({str(r.get("reason", "excluded")) for r in rows if not r.get("feasible")})
    handles: list[Any] = []
    if reasons:
        handles.append(Patch(facecolor=EXCLUDED_RGB, edgecolor="none",
                             label="excluded: " + ", ".join(s.replace("_", " ") for s in reasons)))
    optimal = plan.get("optimal")
    if optimal:
        label = f"optimum {tuple(optimal['index'])}" if on_grid else f"optimum (candidate {optimal['candidate_id']})"
        handles.append(Patch(facecolor="none", edgecolor=OPTIMUM_RGB, linewidth=2.5, label=label))
    if any(r.get("feasible") and _log_value(r, "F") is None for r in rows) or on_grid:
        handles.append(Patch(facecolor=MISSING_RGB, edgecolor="none", label="no candidate / no value"))
    return handles


def _draw_grid(ax: Axes, plan: Mapping[str, Any], key: str) -> tuple[_Drawn, Normalize, Colormap]:
    """Cells at integer (i, j): i = y_r on the horizontal axis, j = z_r vertical, origin lower left (Fig. 5)."""
    rows = plan["candidates"]
    colours, norm, cmap = heatmap_colours(plan, key)
    cells = {int(r["candidate_id"]): _index(r) for r in rows}
    i_lo, i_hi = min(i for i, _ in cells.values()), max(i for i, _ in cells.values())
    j_lo, j_hi = min(j for _, j in cells.values()), max(j for _, j in cells.values())
    image = np.empty((j_hi - j_lo + 1, i_hi - i_lo + 1, 3))
    image[:] = MISSING_RGB
    for cid, (i, j) in cells.items():
        image[j - j_lo, i - i_lo] = colours[cid]
    ax.imshow(image, origin="lower", interpolation="nearest", aspect="equal",
              extent=(i_lo - 0.5, i_hi + 0.5, j_lo - 0.5, j_hi + 0.5))
    ax.set_xticks(range(i_lo, i_hi + 1))
    ax.set_yticks(range(j_lo, j_hi + 1))
    ax.set_xlabel("grid index i = $y_r$")
    ax.set_ylabel("grid index j = $z_r$")
    # Thin white lines between cells, so that neighbours of one colour stay countable.
    for x in np.arange(i_lo - 0.5, i_hi + 1.0):
        ax.axvline(x, color="white", linewidth=0.6)
    for y in np.arange(j_lo - 0.5, j_hi + 1.0):
        ax.axhline(y, color="white", linewidth=0.6)
    outline = None
    optimal = plan.get("optimal")
    if optimal and int(optimal["candidate_id"]) in cells:
        i, j = cells[int(optimal["candidate_id"])]
        side = 1.0 - 2 * OPTIMUM_INSET
        ax.add_patch(Rectangle((i - 0.5 + OPTIMUM_INSET, j - 0.5 + OPTIMUM_INSET), side, side, fill=False,
                               edgecolor=OPTIMUM_RGB, linewidth=OPTIMUM_LINEWIDTH_PT, zorder=5))
        outline = (i - 0.5 + OPTIMUM_INSET, float(j))
    centres = {cid: (float(i), float(j)) for cid, (i, j) in cells.items()}
    return _Drawn(centres=centres, outline_point=outline, cell=(1.0, 1.0)), norm, cmap


def _scatter_axes(points: np.ndarray) -> tuple[int, int]:
    """The two base-frame coordinates along which the candidates spread most (the plane of a y/z grid)."""
    spread = np.ptp(points, axis=0) if len(points) else np.zeros(3)
    first, second = np.argsort(-spread, kind="stable")[:2]
    return tuple(sorted((int(first), int(second))))  # type: ignore[return-value]


def _draw_scatter(ax: Axes, plan: Mapping[str, Any], key: str) -> tuple[_Drawn, Normalize, Colormap]:
    """Candidates that are not on a grid: markers at their coordinates in the plane of largest spread."""
    rows = plan["candidates"]
    colours, norm, cmap = heatmap_colours(plan, key)
    points = np.array([r["point"] for r in rows], dtype=float).reshape(-1, 3)
    a, b = _scatter_axes(points)
    ids = [int(r["candidate_id"]) for r in rows]
    optimal = plan.get("optimal")
    best = int(optimal["candidate_id"]) if optimal else None
    ax.scatter(points[:, a], points[:, b], s=140, c=[colours[c] for c in ids], edgecolors="none", zorder=3)
    outline = None
    if best is not None and best in ids:
        k = ids.index(best)
        ax.scatter([points[k, a]], [points[k, b]], s=320, facecolors="none", edgecolors=[OPTIMUM_RGB],
                   linewidths=OPTIMUM_LINEWIDTH_PT, zorder=4)
    names = "xyz"
    ax.set_xlabel(f"{names[a]} [m] (base frame)")
    ax.set_ylabel(f"{names[b]} [m] (base frame)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.margins(0.15)
    centres = {cid: (float(points[k, a]), float(points[k, b])) for k, cid in enumerate(ids)}
    return _Drawn(centres=centres, outline_point=outline, cell=(0.0, 0.0)), norm, cmap


def _draw_metric(fig: Figure, ax: Axes, plan: Mapping[str, Any], key: str) -> tuple[_Drawn, bool]:
    on_grid = candidates_on_grid(plan["candidates"])
    drawn, norm, cmap = (_draw_grid if on_grid else _draw_scatter)(ax, plan, key)
    title = METRICS[key][0]
    optimal = plan.get("optimal")
    best = f"; optimum {optimal[key]:.4g}" if optimal and optimal.get(key) is not None else ""
    ax.set_title(f"{title}{best}", fontsize=11)
    colourbar = fig.colorbar(ScalarMappable(norm=norm, cmap=cmap), ax=ax, fraction=0.046, pad=0.04)
    colourbar.set_label(colourbar_label(key), fontsize=9)
    return drawn, on_grid


def colourbar_label(key: str) -> str:
    """The colour bar's label of ``key``: the log scale and the floor used for zero values (Fig. 5 caption)."""
    symbol = METRICS[key][1]
    exponent = round(math.log10(LOG_FLOOR))
    return rf"$\log_{{10}}\,{symbol}$  (values of 0 shown as $10^{{{exponent}}}$, i.e. ${exponent}$)"


def _to_pixels(fig: Figure, ax: Axes, xy: tuple[float, float]) -> tuple[float, float]:
    """Data coordinates -> image pixel coordinates (x right, y down), valid after ``fig.canvas.draw()``."""
    x, y = ax.transData.transform(xy)
    height = fig.get_size_inches()[1] * fig.dpi
    return float(x), float(height - y)


def _new_figure(size_px: tuple[int, int], nrows: int = 1, ncols: int = 1) -> tuple[Figure, np.ndarray]:
    fig = Figure(figsize=(size_px[0] / DPI, size_px[1] / DPI), dpi=DPI)
    FigureCanvasAgg(fig)  # Agg, whatever backend pyplot may have elsewhere in the process
    return fig, fig.subplots(nrows, ncols, squeeze=False)


def save_heatmap(plan: Mapping[str, Any], key: str, path: Path, *, scene_name: str | None = None) -> HeatmapImage:
    """Render the heat map of ``key`` (one of :data:`METRICS`) to ``path`` (PNG of :data:`HEATMAP_SIZE_PX`)."""
    if key not in METRICS:
        raise ValueError(f"metric: expected one of {sorted(METRICS)}, got {key!r}")
    fig, axes = _new_figure(HEATMAP_SIZE_PX)
    ax = axes[0, 0]
    drawn, on_grid = _draw_metric(fig, ax, plan, key)
    fig.suptitle(_scene_title(plan, scene_name), fontsize=10)
    fig.legend(handles=_legend_handles(plan, on_grid), loc="lower center", ncol=3, fontsize=9, frameon=False)
    fig.subplots_adjust(left=0.08, right=0.92, top=0.88, bottom=0.16)
    fig.canvas.draw()  # fixes the layout (equal aspect) before the transform is read
    centres = {cid: _to_pixels(fig, ax, xy) for cid, xy in drawn.centres.items()}
    cell = (0.0, 0.0)
    if on_grid:
        (x0, y0), (x1, y1) = _to_pixels(fig, ax, (0.0, 0.0)), _to_pixels(fig, ax, (1.0, 1.0))
        cell = (abs(x1 - x0), abs(y1 - y0))
    outline = _to_pixels(fig, ax, drawn.outline_point) if drawn.outline_point else None
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI)
    optimal = plan.get("optimal")
    return HeatmapImage(
        path=path, size_px=HEATMAP_SIZE_PX, cell_centres_px=centres, cell_size_px=cell,
        optimum_id=int(optimal["candidate_id"]) if optimal else None, optimum_outline_px=outline, on_grid=on_grid,
    )


def save_heatmaps(plan: Mapping[str, Any], path: Path, *, scene_name: str | None = None) -> Path:
    """The heat maps of F and of each term in one figure of two rows (for the paper's table: F, F_f, F_delta,
    F_kappa as 2x2, Fig. 5a-d), PNG of HEATMAPS_SIZE_PX."""
    fig, axes = _new_figure(HEATMAPS_SIZE_PX, 2, math.ceil(len(METRICS) / 2))
    on_grid = True
    for ax in axes.ravel()[len(METRICS):]:
        ax.set_axis_off()
    for ax, key in zip(axes.ravel(), METRICS, strict=False):
        _, on_grid = _draw_metric(fig, ax, plan, key)
    fig.suptitle(f"Evaluation metrics - {_scene_title(plan, scene_name)}", fontsize=12)
    fig.legend(handles=_legend_handles(plan, on_grid), loc="lower center", ncol=3, fontsize=10, frameon=False)
    fig.subplots_adjust(left=0.06, right=0.94, top=0.92, bottom=0.08, hspace=0.3, wspace=0.25)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI)
    return path


# ---- the scene and the tool's trace (Fig. 3) ----

TUMOUR_RGB = "#ff69b4"  # pink
KIDNEY_RGB = "#2ca02c"
FORBIDDEN_RGB = "#d62728"
PATH_RGB = "#ff00ff"  # magenta
SHAFT_RGB = "#4a6fa5"
TOOL_RGB = "#1f2a44"
MAX_CLOUD_POINTS = 1500  # per cloud: enough to show the surface, few enough to render fast
SHAFT_LINES = 30  # shaft positions drawn over the rollout


def _thin(points: np.ndarray, limit: int = MAX_CLOUD_POINTS) -> np.ndarray:
    """Every k-th point so that at most ``limit`` remain (deterministic: the same figure every time)."""
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    step = max(1, math.ceil(len(points) / limit))
    return points[::step]


def _sphere(ax: Any, centre: np.ndarray, radius: float, clip: bool) -> None:
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, 25), np.linspace(0, np.pi, 13))
    x = centre[0] + radius * np.cos(u) * np.sin(v)
    y = centre[1] + radius * np.sin(u) * np.sin(v)
    z = centre[2] + radius * np.cos(v)
    ax.plot_wireframe(x, y, z, color=PATH_RGB, linewidth=0.4, alpha=0.35, axlim_clip=clip)


def _set_box(ax: Any, lo: np.ndarray, hi: np.ndarray) -> None:
    """Limits [lo, hi] with the same scale on the three axes (a metre is a metre in every direction)."""
    centre, half = (lo + hi) / 2, max(float(np.max(hi - lo)) / 2, 1e-3)
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)
    ax.set_box_aspect((1, 1, 1))


def _clip_segment(a: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray | None:
    """The part of segment [a, b] (3,) inside the box [lo, hi], as (2, 3), or None (Liang-Barsky).

    mplot3d's own clipping drops a whole line once a vertex leaves the axes, which would hide the shaft.
    """
    t0, t1 = 0.0, 1.0
    d = b - a
    for k in range(3):
        if abs(d[k]) < 1e-15:
            if not lo[k] <= a[k] <= hi[k]:
                return None
            continue
        ta, tb = sorted(((lo[k] - a[k]) / d[k], (hi[k] - a[k]) / d[k]))
        t0, t1 = max(t0, ta), min(t1, tb)
        if t0 > t1:
            return None
    return np.vstack([a + t0 * d, a + t1 * d])


def _draw_scene(
    ax: Any, scene: Scene, plan: Mapping[str, Any] | None, trace: Trace | None,
    box: tuple[np.ndarray, np.ndarray] | None = None,
) -> None:
    """Draw everything into a 3-D axes; ``box`` (lo, hi) clips to a zoomed view."""
    clip = box is not None
    kw = {"axlim_clip": clip}
    if len(scene.forbidden):
        ax.scatter(*_thin(scene.forbidden).T, s=1.5, c=FORBIDDEN_RGB, alpha=0.35, depthshade=False, **kw)
    if len(scene.kidney_cloud):
        ax.scatter(*_thin(scene.kidney_cloud).T, s=1.5, c=KIDNEY_RGB, alpha=0.35, depthshade=False, **kw)
    if len(scene.tumour_cloud):
        ax.scatter(*_thin(scene.tumour_cloud).T, s=3, c=TUMOUR_RGB, alpha=0.8, depthshade=False, **kw)
    if scene.tumour_radius > 0:
        _sphere(ax, np.asarray(scene.tumour_center, float), scene.tumour_radius, clip)
    path = np.asarray(scene.path_poses, float)[:, :3]
    ax.plot(*path.T, color=PATH_RGB, linewidth=3.0, **kw)
    if plan is not None:
        points = np.array([r["point"] for r in plan["candidates"]], dtype=float).reshape(-1, 3)
        ax.scatter(*points.T, s=6, c="0.55", depthshade=False, **kw)
    if trace is not None and len(trace):
        for k in np.unique(np.linspace(0, len(trace) - 1, SHAFT_LINES).round().astype(int)):
            shaft = np.vstack([trace.p_w[k], trace.p_s[k]])
            if box is not None:
                shaft = _clip_segment(shaft[0], shaft[1], *box)
            if shaft is not None:
                ax.plot(*shaft.T, color=SHAFT_RGB, linewidth=0.9, alpha=0.5, **kw)
            ax.plot(*trace.link_ends[k].T, color=TOOL_RGB, linewidth=1.2, alpha=0.8, **kw)
        # Drawn over the planned path, which it follows to micrometres: dotted, so that both stay visible.
        ax.plot(*trace.p_e.T, color="black", linewidth=1.0, linestyle=":", **kw)
        if box is None:
            ax.plot(*trace.p_w.T, color=SHAFT_RGB, linewidth=1.0, alpha=0.8, **kw)
    if trace is not None:
        incision = trace.point
    elif plan is not None and plan.get("optimal"):
        incision = np.asarray(plan["optimal"]["point"], float)
    else:
        incision = None
    if incision is not None:
        ax.scatter(*incision.reshape(3, 1), s=45, c="black", depthshade=False, zorder=10, **kw)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")


def _scene_legend() -> list[Any]:
    return [
        Line2D([], [], color=FORBIDDEN_RGB, marker="o", linestyle="none", label="forbidden region"),
        Line2D([], [], color=KIDNEY_RGB, marker="o", linestyle="none", label="kidney"),
        Line2D([], [], color=TUMOUR_RGB, marker="o", linestyle="none", label="tumour (sphere of radius rho)"),
        Line2D([], [], color=PATH_RGB, linewidth=2.5, label="planned path"),
        Line2D([], [], color=SHAFT_RGB, linewidth=1.0, label="tool shaft over time"),
        Line2D([], [], color=TOOL_RGB, linewidth=1.2, label="articulated links"),
        Line2D([], [], color="black", linestyle=":", label="tip path"),
        Line2D([], [], color="black", marker="o", linestyle="none", label="incision point (RCM)"),
        Line2D([], [], color="0.55", marker="o", markersize=3, linestyle="none", label="candidates"),
    ]


def save_scene_figure(
    scene: Scene, path: Path, *, plan: Mapping[str, Any] | None = None, trace: Trace | None = None,
    view: tuple[float, float] = (18.0, -125.0),
) -> Path:
    """The scene in 3-D with the tool's trace (paper Fig. 3): whole tool on the left, the tumour on the right.

    Parameters
    ----------
    scene : Scene  clouds, tumour and path (base frame, metres).
    path : the PNG to write (:data:`SCENE_SIZE_PX`).
    plan : the plan.json dict (candidate points, the optimum) or None.
    trace : the optimum's :class:`Trace` or None (then only the incision point is drawn).
    view : (elevation, azimuth) in degrees.
    """
    fig = Figure(figsize=(SCENE_SIZE_PX[0] / DPI, SCENE_SIZE_PX[1] / DPI), dpi=DPI)
    FigureCanvasAgg(fig)
    whole = fig.add_subplot(1, 2, 1, projection="3d")
    near = fig.add_subplot(1, 2, 2, projection="3d")
    centre = np.asarray(scene.tumour_center, float)
    half = max(3.0 * scene.tumour_radius, 0.025)
    _draw_scene(whole, scene, plan, trace)
    _draw_scene(near, scene, plan, trace, box=(centre - half, centre + half))
    clouds = [c for c in (scene.forbidden, scene.kidney_cloud, scene.tumour_cloud,
                          np.asarray(scene.path_poses)[:, :3]) if len(c)]
    every = list(clouds)
    if trace is not None and len(trace):
        every += [trace.p_w, trace.p_e, trace.point.reshape(1, 3)]
    stacked = np.vstack(every)
    _set_box(whole, stacked.min(axis=0), stacked.max(axis=0))
    _set_box(near, centre - half, centre + half)
    for ax in (whole, near):
        ax.view_init(elev=view[0], azim=view[1])
        ax.tick_params(labelsize=7)
    whole.set_title("whole tool", fontsize=10)
    near.set_title("near the tumour", fontsize=10)
    optimal = (plan or {}).get("optimal")
    what = "tool trace"
    if trace is not None and trace.index != (-1, -1):
        what += f" for the optimal incision (i, j) = {trace.index}"
    elif optimal:
        what += f" for the optimal incision, candidate {optimal['candidate_id']}"
    if trace is None:
        what = "scene and incision (no trace)"
    fig.suptitle(f"{what} - {_scene_title(plan or {}, scene.name)}", fontsize=11)
    fig.legend(handles=_scene_legend(), loc="lower center", ncol=5, fontsize=8, frameon=False)
    fig.subplots_adjust(left=0.02, right=0.98, top=0.9, bottom=0.1, wspace=0.05)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI)
    return path


# ---- the studies (core/studies/): P(feasible), the robust score, the weight intervals ----

STUDY_SIZE_PX = (1400, 600)  # study_maps.png: P(feasible) | log10 F p90
WEIGHTS_SIZE_PX = (900, 500)  # weight_intervals.png


def save_study_maps(plan: Mapping[str, Any], path: Path) -> Path:
    """Two heat maps of the uncertainty study over the candidate grid: the probability of staying feasible
    (0..1) and the robust score (log10 of the 90th-percentile F); cells without draws grey, the robust optimum
    outlined in cyan, the nominal one in white."""
    study = plan["uncertainty"]
    by_id = {int(r["candidate_id"]): r for r in study["candidates"]}
    rows = plan["candidates"]
    on_grid = candidates_on_grid(rows)
    fig, axes = _new_figure(STUDY_SIZE_PX, 1, 2)
    points = np.array([r["point"] for r in rows], dtype=float).reshape(-1, 3)
    a, b = _scatter_axes(points)
    cells = {int(r["candidate_id"]): (_index(r) if on_grid else (points[k, a], points[k, b]))
             for k, r in enumerate(rows)}
    p90 = {cid: math.log10(max(float(r["F_p90"]), LOG_FLOOR)) for cid, r in by_id.items()
           if r["draws"] and r["F_p90"] is not None}
    maps = (
        ("P(feasible) over the draws", {cid: float(r["p_feasible"]) for cid, r in by_id.items() if r["draws"]},
         Normalize(0.0, 1.0), "probability of staying feasible"),
        ("robust score: 90th-percentile F", p90, _norm(list(p90.values())), r"$\log_{10}$ F (90th percentile)"),
    )
    cmap = colormaps[COLORMAP]
    for ax, (title, values, norm, label) in zip(axes[0], maps, strict=True):
        for cid, (x, y) in cells.items():
            colour = cmap(norm(values[cid]))[:3] if cid in values else MISSING_RGB
            ax.add_patch(Rectangle((x - 0.5, y - 0.5) if on_grid else (x - 0.004, y - 0.004),
                                   1.0 if on_grid else 0.008, 1.0 if on_grid else 0.008, facecolor=colour,
                                   edgecolor="white", linewidth=0.6))
        for key, rgb in (("nominal_candidate_id", (1.0, 1.0, 1.0)), ("robust_candidate_id", OPTIMUM_RGB)):
            cid = study.get(key)
            if cid is not None and int(cid) in cells:
                x, y = cells[int(cid)]
                size = (1.0 if on_grid else 0.008) * (1 - 2 * OPTIMUM_INSET)
                ax.add_patch(Rectangle((x - size / 2, y - size / 2), size, size, fill=False, edgecolor=rgb,
                                       linewidth=OPTIMUM_LINEWIDTH_PT, zorder=5))
        ax.autoscale_view()
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("grid index i = $y_r$" if on_grid else f"{'xyz'[a]} [m]")
        ax.set_ylabel("grid index j = $z_r$" if on_grid else f"{'xyz'[b]} [m]")
        ax.set_title(title, fontsize=11)
        fig.colorbar(ScalarMappable(norm=norm, cmap=cmap), ax=ax, fraction=0.046, pad=0.04).set_label(label)
    model = study["model"]
    fig.suptitle(f"Uncertainty study: {model['draws']} draws, rotation {model['rot_sigma_deg']:g} deg, translation "
                 f"{model['trans_sigma_mm']:g} mm (robust optimum cyan, nominal white, grey: no draws)", fontsize=10)
    fig.subplots_adjust(left=0.06, right=0.95, wspace=0.4)  # room for the left colour bar's label
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI)
    return path


def save_weight_intervals(plan: Mapping[str, Any], path: Path) -> Path:
    """One bar per weight: the factor interval (log axis) over which the nominal optimum stays the optimum."""
    intervals = plan["weight_sensitivity"]
    fig, axes = _new_figure(WEIGHTS_SIZE_PX)
    ax = axes[0, 0]
    for y, item in enumerate(intervals):
        low, high = item["factor_range"]
        ax.plot([low, high], [y, y], color=MISSING_RGB, linewidth=8, solid_capstyle="butt")
        ax.plot([item["low_factor"], item["high_factor"]], [y, y], color=colormaps[COLORMAP](0.6), linewidth=8,
                solid_capstyle="butt")
        for factor, who, align in ((item["low_factor"], item["low_runner_up"], "right"),
                                   (item["high_factor"], item["high_runner_up"], "left")):
            if who is not None:
                ax.annotate(f"#{who}", (factor, y + 0.2), ha=align, fontsize=8)
    ax.axvline(1.0, color="black", linewidth=0.8)
    ax.set_ylim(-0.7, len(intervals) - 0.3)  # room for the runner-up labels above each bar
    ax.set_xscale("log")
    ax.set_yticks(range(len(intervals)), [f"{i['weight']} = {i['value']:g}" for i in intervals])
    ax.set_xlabel("factor on the weight (the optimum holds over the coloured part; #id takes over beyond)")
    ax.set_title("Weight sensitivity of the optimum (re-scored, no new rollouts)", fontsize=11)
    fig.subplots_adjust(left=0.2, right=0.95, bottom=0.15)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI)
    return path
