"""The plan report: heat maps, the scene with the tool's trace, and ``report.md`` in one directory.

``write_report(plan, scene, out_dir)`` takes a plan in the plan.json schema (``core.plan_document.plan_to_json``, also
what the ROS service returns as JSON), so a plan can be reported long after it was made.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..core.engines import RolloutFunction
from ..core.model import Scene
from ..core.plan_document import load_plan, plan_terms
from .figures import (
    LOG_FLOOR,
    METRICS,
    HeatmapImage,
    candidates_on_grid,
    is_synthetic,
    save_heatmap,
    save_heatmaps,
    save_scene_figure,
    save_study_maps,
    save_weight_intervals,
)
from .trace import Trace, optimal_trace

__all__ = ["ReportFiles", "format_markdown", "study_lines", "write_report"]

SYNTHETIC_NOTE = (
    "**Synthetic scene.** The paper publishes no geometry: this scene was built to match its description "
    "(section VI). Its numbers show what the planner does, not a clinical result."
)


@dataclass(frozen=True)
class ReportFiles:
    """What :func:`write_report` wrote.

    report_md : the markdown report.   heatmaps : {metric key: HeatmapImage} (``heatmap_<key>.png``).
    heatmaps_grid : the 2x2 figure ``heatmaps.png``.   scene_3d : ``scene_3d.png``.
    trace : the trace drawn in scene_3d (None when there was no optimum or it was not re-simulated).
    """

    out_dir: Path
    report_md: Path
    heatmaps: dict[str, HeatmapImage] = field(default_factory=dict)
    heatmaps_grid: Path | None = None
    scene_3d: Path | None = None
    trace: Trace | None = None

    @property
    def paths(self) -> list[Path]:
        """Every file written, the report first."""
        found = [self.report_md, *(h.path for h in self.heatmaps.values())]
        return found + [p for p in (self.heatmaps_grid, self.scene_3d) if p is not None]


def _cell(text: Any) -> str:
    """A markdown table cell: pipes escaped, newlines flattened."""
    return str(text).replace("|", "\\|").replace("\n", " ")


def _num(value: Any, digits: int = 4) -> str:
    if value is None:
        return "-"
    value = float(value)
    return f"{value:.{digits}g}" if math.isfinite(value) else "-"


def _index_text(row: Mapping[str, Any]) -> str:
    i, j = (int(v) for v in row.get("index", (-1, -1)))
    return f"({i}, {j})" if i >= 0 and j >= 0 else "-"


def _settings_lines(settings: Mapping[str, Any]) -> list[str]:
    lines = []
    for key, value in settings.items():
        text = json.dumps(value, sort_keys=True) if isinstance(value, (dict, list)) else str(value)
        lines.append(f"- `{key}`: {_cell(text)}")
    return lines


def format_markdown(
    plan: Mapping[str, Any], *, scene_name: str | None = None, figures: Mapping[str, str] | None = None,
    notes: Sequence[str] = (),
) -> str:
    """The report's markdown: optimum, exclusions by reason, figures, candidate table, settings.

    Parameters
    ----------
    plan : the plan.json dict.   scene_name : shown in the title (default: ``plan["settings"]["scene"]``).
    figures : {caption: relative path} of the images to link.   notes : extra lines under the figures.
    """
    rows = plan["candidates"]
    terms = plan_terms(plan)
    settings = plan.get("settings") or {}
    name = scene_name or settings.get("scene") or "scene"
    optimal = plan.get("optimal")
    lines = [f"# Incision plan: {name}", ""]
    if is_synthetic(name):
        lines += [SYNTHETIC_NOTE, ""]
    feasible = sum(1 for r in rows if r.get("feasible"))
    wall = plan.get("wall_time_s")
    lines += [f"{len(rows)} candidates, {feasible} feasible, {len(rows) - feasible} excluded"
              + (f"; planned in {float(wall):.1f} s." if wall is not None else "."), ""]

    lines += ["## Optimum", ""]
    if not optimal:
        lines += ["No feasible candidate: every candidate was excluded.", ""]
    else:
        best = next((r for r in rows if r["candidate_id"] == optimal["candidate_id"]), {})
        point = ", ".join(f"{float(x):.4f}" for x in optimal["point"])
        lines += [
            f"- candidate {optimal['candidate_id']}, grid index (i, j) = {_index_text(optimal)}",
            f"- incision point [{point}] m" + (f" (frame {settings['frame_id']})" if settings.get("frame_id") else ""),
            f"- F = {_num(optimal.get('F'), 6)} ("
            + ", ".join(f"{term} = {_num(optimal.get(term))}" for term in terms) + ")",
        ]
        if best:
            lines += [
                f"- isotropy kappa: max {_num(best.get('kappa_max'), 3)}, mean {_num(best.get('kappa_mean'), 3)}",
                f"- largest RCM error {_num(best.get('max_rcm_error_m'), 3)} m, "
                f"largest tip error {_num(best.get('max_tip_error_m'), 3)} m (after the transient)",
            ]
        lines.append("")

    lines += ["## Exclusions", ""]
    excluded = [r for r in rows if not r.get("feasible")]
    if not excluded:
        lines += ["None: every candidate is feasible.", ""]
    else:
        by_reason: dict[str, list[Mapping[str, Any]]] = {}
        for r in excluded:
            by_reason.setdefault(str(r.get("reason", "excluded")), []).append(r)
        lines += ["| reason | count | candidates (i, j) |", "|---|---:|---|"]
        for reason, members in sorted(by_reason.items()):
            where = ", ".join(_index_text(r) if _index_text(r) != "-" else f"#{r['candidate_id']}" for r in members)
            lines.append(f"| {_cell(reason.replace('_', ' '))} | {len(members)} | {_cell(where)} |")
        lines.append("")

    if figures:
        lines += ["## Figures", "",
                  f"Heat maps: colour = log10 of the value; values of 0 are drawn as {LOG_FLOOR:g} (log10 = "
                  f"{math.log10(LOG_FLOOR):g}), as in the paper's Fig. 5; excluded candidates red, the optimum "
                  "outlined in cyan.", ""]
        for caption, rel in figures.items():
            lines += [f"![{caption}]({rel})", ""]
    for note in notes:
        lines += [note, ""]

    lines += ["## Candidates", "",
              "| | id | (i, j) | point [m] | outcome | F | " + "".join(f"{t} | " for t in terms)
              + "kappa max | kappa mean | RCM err [m] | tip err [m] |",
              "|---|---:|---|---|---|---:|" + "---:|" * len(terms) + "---:|---:|---:|---:|"]
    best_id = optimal["candidate_id"] if optimal else None
    for r in rows:
        mark = "**\\***" if r["candidate_id"] == best_id else ""
        point = ", ".join(f"{float(x):+.4f}" for x in r["point"])
        outcome = str(r.get("reason", "")).replace("_", " ")
        if r.get("reason_text"):
            outcome += f": {r['reason_text']}"
        lines.append(
            f"| {mark} | {r['candidate_id']} | {_index_text(r)} | {point} | {_cell(outcome)} | {_num(r.get('F'))} "
            + "".join(f"| {_num(r.get(t))} " for t in terms)
            + f"| {_num(r.get('kappa_max'), 3)} | {_num(r.get('kappa_mean'), 3)} "
            f"| {_num(r.get('max_rcm_error_m'), 3)} | {_num(r.get('max_tip_error_m'), 3)} |"
        )
    lines += ["", "\\* the optimum.", ""]

    lines += ["## Settings", ""]
    lines += _settings_lines(settings) if settings else ["(none recorded)"]
    lines.append("")
    return "\n".join(lines)


def study_lines(plan: Mapping[str, Any]) -> list[str]:
    """The studies' sections of the report (core/studies/): robust vs nominal optimum, the weight intervals,
    the base x incision table. Empty when the plan has no study."""
    rows = {r["candidate_id"]: r for r in plan["candidates"]}

    def where(cid: Any) -> str:
        return "-" if cid is None else f"#{cid} {_index_text(rows[cid])}"

    lines: list[str] = []
    study = plan.get("uncertainty")
    if study:
        lines += ["## Uncertainty study", "", f"Rule: {study['rule']}.", "",
                  f"- robust optimum {where(study['robust_candidate_id'])}: P(feasible) "
                  f"{_num(study['robust_p_feasible'], 3)}",
                  f"- nominal optimum {where(study['nominal_candidate_id'])}: P(feasible) "
                  f"{_num(study['nominal_p_feasible'], 3)}", "",
                  "| candidate | draws | P(feasible) | F nominal | F mean | F p90 | F worst | worst distance [m] |",
                  "|---|---:|---:|---:|---:|---:|---:|---:|"]
        for r in study["candidates"]:
            if r["draws"]:
                lines.append(f"| {where(r['candidate_id'])} | {r['draws']} | {_num(r['p_feasible'], 3)} | "
                             f"{_num(r['F_nominal'])} | {_num(r['F_mean'])} | {_num(r['F_p90'])} | "
                             f"{_num(r['F_worst'])} | {_num(r['worst_min_distance_m'], 3)} |")
        lines.append("")
    intervals = plan.get("weight_sensitivity")
    if intervals:
        lines += ["## Weight sensitivity", "", "| weight | value | optimum holds for factors | below: | above: |",
                  "|---|---:|---|---|---|"]
        for i in intervals:
            lines.append(f"| {i['weight']} | {i['value']:g} | {_num(i['low_factor'])} .. {_num(i['high_factor'])} "
                         f"| {where(i['low_runner_up'])} | {where(i['high_runner_up'])} |")
        lines.append("")
    bases = plan.get("bases")
    if bases:
        ids = list(rows)
        lines += ["## Base placement (F of each incision from each base)", "",
                  "| base [m], yaw [rad] | " + " | ".join(where(c) for c in ids) + " |",
                  "|---|" + "---:|" * len(ids)]
        for row in bases["bases"]:
            base = ", ".join(f"{x:+.3f}" for x in row["base"]["origin"]) + f"; {row['base']['yaw']:+.3f}"
            cells = ("unreachable" if row["unreachable"] else _num(f) if f is not None else r.replace("_", " ")
                     for f, r in zip(row["F"], row["reason"], strict=True))
            lines.append(f"| {base} | " + " | ".join(cells) + " |")
        best = bases.get("best")
        lines += ["", f"Best (base, incision): base {best['base_index']}, {where(best['candidate_id'])}, F "
                      f"{_num(best['F'], 6)}." if best else "No feasible (base, incision) pair.", ""]
    return lines


def write_report(
    plan: Mapping[str, Any], scene: Scene, out_dir: Path, *, trace: Trace | None = None, resimulate: bool = True,
    rollout: RolloutFunction | None = None,
) -> ReportFiles:
    """Write the plan report into ``out_dir`` (created): heat maps, ``scene_3d.png``, ``report.md``.

    Parameters
    ----------
    plan : the plan.json dict (``core.plan_document.plan_to_json`` or the ROS service's JSON).
    scene : the scene it was made on (clouds, path and settings for the 3-D figure and the trace).
    out_dir : the directory to write into.
    trace : the optimum's trace; when None and ``resimulate``, it is re-simulated (:func:`optimal_trace`).
    resimulate : re-simulate the optimum for the trace when none is given (False: the 3-D figure shows the
        scene and the incision only).
    rollout : the engine for the re-simulation (default: fast if it imports, else the reference).

    Returns
    -------
    ReportFiles  the paths written.
    """
    plan = load_plan(plan)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if trace is None and resimulate and plan.get("optimal"):
        trace = optimal_trace(scene, plan, rollout=rollout)

    heatmaps: dict[str, HeatmapImage] = {}
    grid_path: Path | None = None
    figures: dict[str, str] = {}
    if plan["candidates"]:
        grid_path = save_heatmaps(plan, out_dir / "heatmaps.png", scene_name=scene.name)
        figures[", ".join(METRICS) + " (Fig. 5a-d)"] = grid_path.name
        for key in METRICS:
            heatmaps[key] = save_heatmap(plan, key, out_dir / f"heatmap_{key}.png", scene_name=scene.name)
            figures[f"{METRICS[key][0]}"] = heatmaps[key].path.name
        if not candidates_on_grid(plan["candidates"]):
            figures = {f"{k} (candidates not on a grid: scatter)": v for k, v in figures.items()}
    if plan.get("uncertainty"):
        figures["uncertainty: P(feasible) and the robust score"] = save_study_maps(
            plan, out_dir / "study_maps.png").name
    if plan.get("weight_sensitivity"):
        figures["weight intervals"] = save_weight_intervals(plan, out_dir / "weight_intervals.png").name
    scene_path = save_scene_figure(scene, out_dir / "scene_3d.png", plan=plan, trace=trace)
    figures["scene and tool trace (Fig. 3)"] = scene_path.name
    notes = []
    if trace is not None:
        notes.append(f"The tool trace in `{scene_path.name}` was re-simulated with the core for the optimum: "
                     f"{len(trace)} joint states, outcome {trace.outcome.replace('_', ' ')}.")
    studies = study_lines(plan)
    if studies:  # one note: its table rows must not be separated by blank lines
        notes.append("\n".join(studies))
    report_md = out_dir / "report.md"
    report_md.write_text(format_markdown(plan, scene_name=scene.name, figures=figures, notes=notes))
    return ReportFiles(out_dir=out_dir, report_md=report_md, heatmaps=heatmaps, heatmaps_grid=grid_path,
                       scene_3d=scene_path, trace=trace)
