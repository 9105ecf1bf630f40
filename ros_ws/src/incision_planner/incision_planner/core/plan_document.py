"""THE plan.json writer and reader: one schema for the offline plan, the service's answer and re-scored bags.

A document: ``format_version`` (:data:`FORMAT_VERSION`), ``optimal`` (candidate_id, index, point, F, each F term;
or null), ``candidates`` (one row per candidate: ids, ``index`` [i, j] or [-1, -1], ``point`` base frame m,
``feasible``, ``reason``, ``reason_text``, ``F`` and each F term, ``kappa_max``, ``kappa_mean``, the errors and
distances in m, ``steps_done``, the joint-limit margins in rad and rad/s, ``forbidden_region``: the region a
violation touched), ``excluded`` {reason: count},
``settings``, ``wall_time_s``, and optional sections (``refinement``, ``plan_id``, ``weights``, ``complete``, the
studies': :func:`with_studies`). JSON has no NaN: a value that is not finite is ``null``. The layout in full:
the JSON Schema :data:`SCHEMA_FILE` (share/incision_planner/; ``schema/`` in the source tree), doc/design.md.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

from .metrics import term_names
from .model import CandidateRecord, PlanRanking, Scene
from .scene import settings_to_json

__all__ = [
    "FORMAT_VERSION",
    "SCHEMA_FILE",
    "load_plan",
    "optimal_row",
    "plan_document",
    "plan_settings",
    "plan_terms",
    "plan_to_json",
    "record_to_json",
    "with_studies",
]


#: plan.json's layout version, "MAJOR.MINOR": a reader of major M reads every M.x; a minor version only adds keys.
#: 2.0: ``format_version`` itself, the uncertainty model's SI sigmas (``rot_sigma_rad``, ``trans_sigma_m``,
#: ``forbidden_shift_sigma_m``, ``tumour_shift_sigma_m``) beside the deg / mm ones. Documents without the key are 1.x.
FORMAT_VERSION = "2.0"
#: The JSON Schema (draft 2020-12) of plan.json: installed to ``share/incision_planner/``.
SCHEMA_FILE = "plan.schema.json"


def _number(value: float | None) -> float | None:
    """JSON has no NaN/inf: such values (and excluded costs) are written as null."""
    return float(value) if value is not None and math.isfinite(value) else None


def record_to_json(record: CandidateRecord) -> dict[str, Any]:
    """One candidate as a plan.json row."""
    cost = record.cost
    row: dict[str, Any] = {
        "candidate_id": record.candidate_id,
        "index": [int(record.index[0]), int(record.index[1])],
        "point": [float(x) for x in record.point],
        "feasible": record.feasible,
        "reason": record.outcome.label,
        "reason_text": record.reason_text,
        "F": _number(cost.f) if cost else None,
    }
    # The table's terms, then any the record carries beyond them (scored where the table had more rows).
    terms = term_names() + tuple(t for t in (cost.terms if cost else {}) if t not in term_names())
    for term in terms:
        row[term] = _number(cost.terms.get(term)) if cost else None
    row.update({
        "kappa_max": _number(cost.kappa_max) if cost else None,
        "kappa_mean": _number(cost.kappa_mean) if cost else None,
        "max_rcm_error_m": _number(record.max_rcm_error_m),
        "max_tip_error_m": _number(record.max_tip_error_m),
        "min_forbidden_distance_m": _number(record.min_forbidden_distance_m),
        "steps_done": int(record.steps_done),
        "joint_limit_margin_rad": _number(record.joint_limit_margin_rad),
        "joint_velocity_margin_rad_s": _number(record.joint_velocity_margin_rad_s),
        # the region a forbidden-region violation touched, by the scene's name (null: none, or an unnamed cloud)
        "forbidden_region": record.forbidden_region or None,
    })
    return row


def plan_document(
    records: Sequence[CandidateRecord], optimal_id: int | None, settings: Mapping[str, Any], wall_time_s: float,
    **sections: Any,
) -> dict[str, Any]:
    """The plan.json document of scored candidates; ``optimal_id`` indexes ``records`` (None: no optimum).

    ``sections`` are added as they are (e.g. ``refinement=...``, ``plan_id=...``).
    """
    rows = [record_to_json(r) for r in records]
    optimal = None
    if optimal_id is not None and records[optimal_id].cost is not None:
        best = rows[optimal_id]
        optimal = {key: value for key, value in best.items()
                   if key in ("candidate_id", "index", "point", "F") or key.startswith("F_")}
    excluded: dict[str, int] = {}
    for record in records:
        if not record.feasible:
            excluded[record.outcome.label] = excluded.get(record.outcome.label, 0) + 1
    return {"format_version": FORMAT_VERSION, "optimal": optimal, "candidates": rows, "excluded": excluded,
            "settings": dict(settings), "wall_time_s": wall_time_s, **sections}


def plan_to_json(plan: PlanRanking) -> dict[str, Any]:
    """The offline plan as a plan.json document."""
    return plan_document(plan.candidates, plan.optimal_id, plan.settings, plan.wall_time_s)


STUDY_KEYS = ("uncertainty", "weight_sensitivity", "bases", "convergence")


def with_studies(document: Mapping[str, Any], **studies: Any) -> dict[str, Any]:
    """``document`` with the studies' sections (the ``to_json`` of ``core.studies``' answers).

    ``uncertainty``: ``{model, rule, robust_candidate_id, robust_p_feasible, nominal_candidate_id,
    nominal_p_feasible, studied, candidates: [{candidate_id, draws, p_feasible, F_mean, F_p90, F_worst,
    worst_min_distance_m, F_nominal}], perturbations: [...], draws: [{candidate_id, draw, reason, F,
    min_forbidden_distance_m}]}``; ``weight_sensitivity``: ``[{weight, value, factor_range, low_factor,
    high_factor, low_runner_up, high_runner_up}]``; ``bases``: ``{best, unreachable_bases, bases: [{base,
    unreachable, optimal_candidate_id, F: [...], reason: [...]}]}``; ``convergence``: the best K re-run at dt/2
    (``core.studies.convergence.ConvergenceCheck.to_json``: ``{dt_s, candidates, f_dt, f_half_dt, optimum_holds,
    order_holds, outcomes_hold, intervals_hold, holds, max_relative_f_change, weight_interval_ends, ...}``).

    Raises
    ------
    ValueError
        For a section name that is not a study's.
    """
    unknown = sorted(set(studies) - set(STUDY_KEYS))
    if unknown:
        raise ValueError(f"plan: unknown study section(s) {unknown} (known: {', '.join(STUDY_KEYS)})")
    return {**document, **studies}


def plan_settings(scene: Scene) -> dict[str, Any]:
    """Everything that determined a plan, JSON-serialisable: the scene.json layout of the settings (so
    ``scene.settings_from_json`` loads them back) and a summary of the scene the plan saw."""
    s = scene.settings
    layout = settings_to_json(s, scene.weights)
    layout["robot"] = {**asdict(s.chain.robot), **layout["robot"]}
    return {
        **layout,
        "scene": scene.name,
        "frame_id": scene.frame_id,
        "gains": asdict(s.gains),
        "repulsion": asdict(s.repulsion),
        "weights": scene.weights.as_dict(),
        "dt": s.dt,
        "steps": s.steps,
        "duration_s": scene.duration,
        "seed_q": list(s.seed_q),
        "tip_error_bound_m": s.tip_error_bound,
        "rcm_error_bound_m": s.rcm_error_bound,
        "transient_s": s.transient_s,
        "tumour_center": [float(x) for x in scene.tumour_center],
        "tumour_radius": scene.tumour_radius,
        "forbidden_points": len(scene.forbidden),
        "body_triangles": len(scene.body_faces),
        "path_poses": len(scene.path_poses),
        "candidates": len(scene.candidates),
    }


def load_plan(source: str | Path | Mapping[str, Any]) -> dict[str, Any]:
    """A plan document from a plan.json file (or an already parsed one), checked for its required keys.

    Raises
    ------
    ValueError
        Naming the file and the missing or malformed key.
    """
    where = "plan"
    if isinstance(source, Mapping):
        plan = dict(source)
    else:
        where = str(source)
        try:
            plan = json.loads(Path(source).read_text())
        except (OSError, json.JSONDecodeError) as error:
            raise ValueError(f"{where}: cannot read a plan: {error}") from error
    version = plan.get("format_version", "1.0") if isinstance(plan, dict) else "1.0"
    if not isinstance(version, str) or version.split(".")[0] not in ("1", FORMAT_VERSION.split(".")[0]):
        raise ValueError(f"{where}: 'format_version': {version!r}, this reader reads 1.x and {FORMAT_VERSION}")
    if not isinstance(plan, dict) or not isinstance(plan.get("candidates"), list):
        raise ValueError(f"{where}: 'candidates': a plan needs a list of candidate rows")
    for position, row in enumerate(plan["candidates"]):
        for key in ("candidate_id", "index", "point", "feasible", "reason", "F"):
            if not isinstance(row, dict) or key not in row:
                raise ValueError(f"{where}: candidates[{position}].{key}: missing")
    plan.setdefault("optimal", None)
    return plan


def plan_terms(plan: Mapping[str, Any]) -> list[str]:
    """The F terms a plan's rows carry, in metric-table order (terms of other tables after them)."""
    keys: dict[str, None] = {}
    for row in plan.get("candidates", []):
        keys.update(dict.fromkeys(k for k in row if k.startswith("F_")))
    known = [t for t in term_names() if t in keys]
    return known + [k for k in keys if k not in known]


def optimal_row(plan: Mapping[str, Any]) -> dict[str, Any] | None:
    """The optimum's full row (None when the plan has no optimum)."""
    optimal = plan.get("optimal")
    if not optimal:
        return None
    return next((r for r in plan["candidates"] if r["candidate_id"] == optimal["candidate_id"]), None)
