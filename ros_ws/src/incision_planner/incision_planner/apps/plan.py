"""Offline plan: ``incision_plan`` / ``python -m incision_planner.cli``.

Plans the built-in nephrectomy scene (or a scene directory), prints a table of every candidate with the optimum
marked, and optionally writes the plan as JSON. No ROS needed.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from ..core.engines import ENGINES, rollout_engine
from ..core.metrics import parse_weight_overrides
from ..core.model import CandidateGrid, Candidates, Scene
from ..core.placement import common_failure
from ..core.plan_document import plan_to_json, with_studies
from ..core.refine import dense_grid, refine
from ..core.robots import ROBOTS
from ..core.scene import BUILTIN_SCENE_DIR, apply_overrides, load_scene
from ..core.scene_checks import validate_scene
from ..core.search import default_processes, plan_scene, run_rollouts
from ..core.studies.bases import BasePose, base_grid, run_bases
from ..core.studies.convergence import CONVERGENCE_CANDIDATES, run_convergence
from ..core.studies.uncertainty import PerturbationModel, run_uncertainty
from ..core.studies.weights import check_factor_range, weight_sensitivity
from .progress import Progress

_INDEX_RANGE = re.compile(r"\s*(-?\d+)\s*-\s*(-?\d+)\s*")  # "I0-I1", either end may be negative: "-3--1"


def _index_range(text: str, name: str) -> tuple[int, int]:
    match = _INDEX_RANGE.fullmatch(text)
    if match is None:
        raise ValueError(f"{name}: expected two integers as LOW-HIGH (e.g. -3-3), got {text!r}")
    return int(match.group(1)), int(match.group(2))


def parse_grid(text: str) -> CandidateGrid:
    """Parse ``x,y,z:step:i0-i1:j0-j1`` (axes y and z, as eq 28); index ranges may be negative (``-3-3``)."""
    try:
        origin, step, i_range, j_range = text.split(":")
        return CandidateGrid(
            origin=tuple(float(v) for v in origin.split(",")), step=float(step),  # type: ignore[arg-type]
            i_range=_index_range(i_range, "I0-I1"), j_range=_index_range(j_range, "J0-J1"),
        )
    except ValueError as error:
        raise SystemExit(f"--grid: expected X,Y,Z:STEP:I0-I1:J0-J1, got {text!r} ({error})") from error


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="incision_plan", description=__doc__)
    parser.add_argument("--scene", type=Path, default=BUILTIN_SCENE_DIR, help="scene directory (scene.json)")
    parser.add_argument("--json", type=Path, help="write the plan as JSON to this file")
    parser.add_argument("--processes", type=int, default=default_processes(), help="worker processes")
    parser.add_argument("--engine", choices=sorted(ENGINES), default="fast",
                        help="rollout engine: compiled (default) or the equation-by-equation reference")
    parser.add_argument("--steps", type=int, help="override the number of integration steps N")
    parser.add_argument("--dt", type=float, help="override the integration step (s)")
    parser.add_argument("--grid", help="candidate grid X,Y,Z:STEP:I0-I1:J0-J1 (axes y, z); "
                        "write --grid=... when X is negative")
    parser.add_argument("--candidates", type=Path, help="candidate points as an (K, 3) .npy file")
    parser.add_argument("--dense", type=float, metavar="STEP",
                        help="replace the grid by the same region sampled every STEP metres (e.g. 0.002)")
    parser.add_argument("--refine", type=int, default=0, metavar="ROUNDS",
                        help="after the grid, refine around the best candidates for ROUNDS halvings of the step")
    parser.add_argument("--weight", action="append", default=[], help="override a weight, e.g. w_x=5")
    parser.add_argument("--robot", choices=sorted(ROBOTS), help="override the robot (with its default arm seed)")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")
    parser.add_argument("--report", type=Path, metavar="DIR",
                        help="write a report (heat maps, 3-D tool trace, report.md) into DIR")
    add_study_arguments(parser)
    return parser


def add_study_arguments(parser: argparse.ArgumentParser) -> None:
    """The studies' flags, the same for the offline plan and plan_client (the graph's PlanIncision)."""
    study = parser.add_argument_group("studies (core/studies/)")
    study.add_argument("--uncertainty", type=int, default=0, metavar="N",
                       help="uncertainty study: N perturbed scenes (registration error, organ shift) per candidate")
    study.add_argument("--reg-rot-deg", type=float, default=0.0, help="registration rotation sigma per axis, deg")
    study.add_argument("--reg-trans-mm", type=float, default=0.0, help="registration translation sigma per axis, mm")
    study.add_argument("--reg-centre", help="centre of the registration rotation X,Y,Z m (default: tumour centre)")
    study.add_argument("--forbidden-shift-mm", type=float, default=0.0,
                       help="organ shift: sigma per axis of the forbidden cloud's own shift, mm")
    study.add_argument("--tumour-shift-mm", type=float, default=0.0,
                       help="organ shift: sigma per axis of the tumour's own shift, mm")
    study.add_argument("--study-seed", type=int, default=0, help="seed of the draws")
    study.add_argument("--study-candidates", type=int, default=STUDY_CANDIDATES, metavar="K",
                       help="draw for the K best nominal candidates only (0: every candidate the anatomy can "
                       f"change; default {STUDY_CANDIDATES})")
    study.add_argument("--weight-sensitivity", nargs="?", const="0.1:10", metavar="LOW:HIGH",
                       help="weight intervals over which the optimum holds, factors LOW..HIGH (default 0.1:10)")
    study.add_argument("--check-convergence", nargs="?", type=int, const=CONVERGENCE_CANDIDATES, default=0,
                       metavar="K", help="re-run the K best candidates at dt/2 and say whether the optimum, the "
                       f"runner-up order and the weight-interval ends hold (default K {CONVERGENCE_CANDIDATES})")
    study.add_argument("--bases", metavar="FILE|GRID",
                       help="base placement: X0:X1:NX,Y0:Y1:NY[,Z[,YAW_DEG]], x,y,z[,yaw_deg];... or a file of "
                       "such lines (planning frame, m, deg)")


# The uncertainty study's default bound: the best few nominal candidates are the ones a shift can reorder (on
# the built-in scene the best five lie within 3 % of each other), and 32 draws of 5 stay within a minute.
STUDY_CANDIDATES = 5


def perturbation_model(args: argparse.Namespace) -> PerturbationModel:
    """The uncertainty study's model from the CLI's flags."""
    centre = None
    if args.reg_centre:
        try:
            centre = tuple(float(v) for v in args.reg_centre.split(","))
        except ValueError as error:
            raise ValueError(f"--reg-centre: expected X,Y,Z, got {args.reg_centre!r}") from error
    model = PerturbationModel.clinical(  # the flags' deg and mm, converted to SI here
        draws=args.uncertainty, rot_sigma_deg=args.reg_rot_deg, trans_sigma_mm=args.reg_trans_mm,
        centre=centre, forbidden_shift_sigma_mm=args.forbidden_shift_mm,  # type: ignore[arg-type]
        tumour_shift_sigma_mm=args.tumour_shift_mm, seed=args.study_seed,
    )
    model.check_perturbs()
    return model


def factor_range(text: str) -> tuple[float, float]:
    """``--weight-sensitivity LOW:HIGH``, checked before anything is simulated."""
    try:
        low, high = (float(v) for v in text.split(":"))
        return check_factor_range((low, high))
    except ValueError as error:
        raise ValueError(f"--weight-sensitivity: expected LOW:HIGH with 0 < LOW <= 1 <= HIGH, got {text!r} "
                         f"({error})") from error


def read_bases(text: str) -> str:
    """``--bases``: a grid or list spec, or a file holding one (one base per line, '#' comments)."""
    path = Path(text)
    if path.is_file():
        lines = [line.split("#", 1)[0].strip() for line in path.read_text().splitlines()]
        return ";".join(line for line in lines if line)
    return text


def scene_from_args(args: argparse.Namespace) -> Scene:
    scene = load_scene(args.scene)
    scene = apply_overrides(scene, steps=args.steps, dt=args.dt, robot=args.robot,
                            weights=parse_weight_overrides(args.weight, scene.weights))
    if args.grid:
        grid = parse_grid(args.grid)
        scene = scene.with_candidates(grid.candidates(), grid)
    if args.candidates:
        scene = scene.with_candidates(Candidates.from_points(np.load(args.candidates)))
    if args.dense:
        if scene.grid is None:
            raise ValueError("--dense: the candidates are not a grid")
        grid = dense_grid(scene.grid, args.dense)
        scene = scene.with_candidates(grid.candidates(), grid)
    if args.refine and scene.grid is None:
        raise ValueError("--refine: the candidates are not a grid")
    return scene


def _fmt(value: float | None, width: int = 10) -> str:
    if value is None or not math.isfinite(value):
        return "-".rjust(width)
    return f"{value:{width}.4g}"


def format_table(plan: dict[str, Any]) -> str:
    """The candidate table of a plan (the plan.json schema): one row per candidate, the optimum marked '*', and
    the region a forbidden-region violation touched (when the scene names its regions)."""
    header = (
        f"{'':1} {'index':>8} {'point [m]':>26} {'outcome':>26} {'F':>10} {'F_f':>10} {'F_delta':>10} "
        f"{'F_kappa':>10} {'k_max':>7} {'k_mean':>7} {'rcm[m]':>9} {'tip[m]':>9}  region"
    )
    optimal = plan.get("optimal") or {}
    lines = [header, "-" * len(header)]
    for row in plan["candidates"]:
        mark = "*" if row["candidate_id"] == optimal.get("candidate_id") else " "
        point = ",".join(f"{x:+.4f}" for x in row["point"])
        lines.append(
            f"{mark} {row['index']!s:>8} {point:>26} {row['reason']:>26} {_fmt(row['F'])} {_fmt(row['F_f'])} "
            f"{_fmt(row['F_delta'])} {_fmt(row['F_kappa'])} {_fmt(row['kappa_max'], 7)} "
            f"{_fmt(row['kappa_mean'], 7)} {_fmt(row['max_rcm_error_m'], 9)} {_fmt(row['max_tip_error_m'], 9)}"
            + (f"  {row['forbidden_region']}" if row.get("forbidden_region") else "")
        )
    return "\n".join(lines)


def format_summary(plan: dict[str, Any]) -> str:
    """Optimum, exclusions, largest RCM error and wall time of a plan (the plan.json schema)."""
    rows = plan["candidates"]
    feasible = [r for r in rows if r["feasible"]]
    lines = [f"candidates: {len(rows)}, feasible: {len(feasible)}, excluded: {plan.get('excluded', {})}"]
    optimal = plan.get("optimal")
    if not optimal:
        lines.append("no feasible candidate")
        if common_failure(rows):  # every candidate failed alike: say the likeliest cause
            lines.append(common_failure(rows))
    else:
        best = next(r for r in rows if r["candidate_id"] == optimal["candidate_id"])
        lines.append(
            f"optimal incision: index {optimal['index']} point [{', '.join(f'{x:.4f}' for x in optimal['point'])}] m"
            f"  F = {optimal['F']:.6g} (F_f {optimal['F_f']:.4g}, F_delta {optimal['F_delta']:.4g}, "
            f"F_kappa {optimal['F_kappa']:.4g}; kappa max {best['kappa_max']:.3g} mean {best['kappa_mean']:.3g})"
        )
    rcm = [r["max_rcm_error_m"] for r in feasible if r["max_rcm_error_m"] is not None]
    if rcm:
        lines.append(f"largest RCM error over feasible candidates: {max(rcm):.3g} m")
    lines.append(f"wall time: {plan.get('wall_time_s', float('nan')):.1f} s")
    return "\n".join(lines)


def format_uncertainty(study: dict[str, Any], plan: dict[str, Any]) -> str:
    """The uncertainty study's answer (its plan.json section) with the robust and the nominal optimum and their
    P(feasible); ``plan`` gives the candidates' indices (the plan.json schema)."""
    rows = {r["candidate_id"]: r for r in plan["candidates"]}
    by_id = {r["candidate_id"]: r for r in study["candidates"]}
    m = study["model"]
    lines = [f"uncertainty: {m['draws']} draws (rotation sigma {m['rot_sigma_deg']:g} deg, translation sigma "
             f"{m['trans_sigma_mm']:g} mm, forbidden shift {m['forbidden_shift_sigma_mm']:g} mm, tumour shift "
             f"{m['tumour_shift_sigma_mm']:g} mm, seed {m['seed']}) for candidates {list(study['studied'])}",
             f"  {'':1} {'index':>8} {'P(feasible)':>11} {'F nominal':>10} {'F mean':>10} {'F p90':>10} "
             f"{'F worst':>10} {'worst d[mm]':>11}"]
    for cid in study["studied"]:
        r = by_id[cid]
        mark = "R" if cid == study["robust_candidate_id"] else ("N" if cid == study["nominal_candidate_id"] else " ")
        worst = r["worst_min_distance_m"]
        lines.append(f"  {mark} {rows[cid]['index']!s:>8} {r['p_feasible']:>11.3f} {_fmt(r['F_nominal'])} "
                     f"{_fmt(r['F_mean'])} {_fmt(r['F_p90'])} {_fmt(r['F_worst'])} "
                     f"{_fmt(None if worst is None else worst * 1e3, 11)}")
    for label, cid in (("robust", study["robust_candidate_id"]), ("nominal", study["nominal_candidate_id"])):
        r = by_id.get(cid)
        if cid is None or r is None:
            lines.append(f"{label} optimum: none")
            continue
        lines.append(f"{label} optimum: index {rows[cid]['index']} (candidate {cid}), P(feasible) = "
                     f"{r['p_feasible']:.3f}, F p90 = {_fmt(r['F_p90']).strip()}, F nominal = "
                     f"{_fmt(r['F_nominal']).strip()}")
    lines.append(f"rule: {study['rule']}")
    return "\n".join(lines)


def format_weight_intervals(intervals: list[dict[str, Any]], plan: dict[str, Any]) -> str:
    """The weight-sensitivity study's answer (its plan.json section)."""
    rows = {r["candidate_id"]: r for r in plan["candidates"]}

    def who(cid: int | None) -> str:
        return "holds to the range's end" if cid is None else f"then index {rows[cid]['index']} takes over"

    lines = ["weight sensitivity (factor of each weight over which the optimum holds):"]
    for i in intervals:
        lines.append(f"  {i['weight']} = {i['value']:g}: x{i['low_factor']:.4g} ({who(i['low_runner_up'])}) .. "
                     f"x{i['high_factor']:.4g} ({who(i['high_runner_up'])})")
    return "\n".join(lines)


def format_bases(study: dict[str, Any], plan: dict[str, Any]) -> str:
    """The base study's answer (its plan.json section); candidate k of each base is ``plan``'s k-th row."""
    rows = plan["candidates"]
    lines = ["base placement (base origin [m], yaw [deg]: feasible candidates, best F):"]
    for b, row in enumerate(study["bases"]):
        feasible = [(f, k) for k, f in enumerate(row["F"]) if f is not None]
        where = ", ".join(f"{x:+.3f}" for x in row["base"]["origin"])
        if row["unreachable"]:
            text = "unreachable from here for every candidate"
        else:
            text = f"{len(feasible)} feasible"
            if feasible:
                f, k = min(feasible)
                text += f", best {rows[k]['index']} F {f:.6g}"
        lines.append(f"  [{b}] ({where}) {math.degrees(row['base']['yaw']):+.1f}: {text}")
    best = study["best"]
    if best is None:
        lines.append("best (base, incision): none feasible")
    else:
        lines.append(f"best (base, incision): base [{best['base_index']}], index "
                     f"{rows[best['candidate_id']]['index']} F {best['F']:.6g}")
    return "\n".join(lines)


def format_convergence(check: dict[str, Any]) -> str:
    """The convergence check (its plan.json section): the verdict, then F at dt and dt/2 per candidate."""
    def kept(key: str) -> str:
        return "kept" if check[key] else "CHANGED"

    lines = [f"convergence at dt/2 = {check['half_dt_s']:g} s over {len(check['candidates'])} candidates: the "
             f"decision {'holds' if check['holds'] else 'does NOT hold'} (optimum {kept('optimum_holds')}, order "
             f"{kept('order_holds')}, outcomes {kept('outcomes_hold')}, weight-interval runners-up "
             f"{kept('intervals_hold')}); F moved by at most {100 * (check['max_relative_f_change'] or 0):.3f} %"]
    for cid, a, b, change in zip(check["candidates"], check["f_dt"], check["f_half_dt"], check["relative_f_change"],
                                 strict=True):
        lines.append(f"  candidate {cid}: F {_fmt(a)} at dt, {_fmt(b)} at dt/2"
                     + ("" if change is None else f" ({100 * change:.3f} %)"))
    for end in check["weight_interval_ends"]:
        lines.append(f"  {end['weight']}: x{end['low_factor_dt']:.4g}..x{end['high_factor_dt']:.4g} at dt, "
                     f"x{end['low_factor_half_dt']:.4g}..x{end['high_factor_half_dt']:.4g} at dt/2")
    return "\n".join(lines)


def print_studies(studies: dict[str, Any], plan: dict[str, Any]) -> None:
    """The studies' lines (the plan.json sections ``uncertainty``, ``weight_sensitivity``, ``bases``), as the
    offline plan and plan_client print them."""
    if "uncertainty" in studies:
        print(format_uncertainty(studies["uncertainty"], plan))
    if "weight_sensitivity" in studies:
        print(format_weight_intervals(studies["weight_sensitivity"], plan))
    if "bases" in studies:
        print(format_bases(studies["bases"], plan))
    if "convergence" in studies:
        print(format_convergence(studies["convergence"]))


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        scene = scene_from_args(args)
        for note in validate_scene(scene):  # the service's rules and texts; a SceneInputError is a ValueError
            print(f"incision_plan: {note}", file=sys.stderr)
        model = perturbation_model(args) if args.uncertainty else None
        factors = factor_range(args.weight_sensitivity) if args.weight_sensitivity else None
        bases = base_grid(read_bases(args.bases)) if args.bases else None
        if args.refine and (model or bases or args.check_convergence):
            raise ValueError("--refine: not with --uncertainty, --bases or --check-convergence (they re-run the "
                             "grid's candidates)")
        if args.check_convergence < 0:
            raise ValueError(f"--check-convergence: K must be >= 1, got {args.check_convergence}")
    except (ValueError, FileNotFoundError) as error:
        print(f"incision_plan: {error}", file=sys.stderr)
        return 2

    with Progress("rollouts", quiet=args.quiet) as progress:  # a bar per run on a terminal, else a few lines
        return _plan(args, scene, model, factors, bases, progress)


def _plan(args: argparse.Namespace, scene: Scene, model: PerturbationModel | None, factors: tuple[float, float] | None,
          bases: tuple[BasePose, ...] | None, progress: Progress) -> int:
    """The plan and its studies of ``main``'s checked arguments; prints them, writes the files asked for."""
    started = time.perf_counter()
    print(
        f"planning {scene.name}: {len(scene.candidates)} candidates x {scene.settings.steps} steps "
        f"on {args.processes} process(es), {args.engine} engine", file=sys.stderr, flush=True,
    )
    plan = plan_scene(scene, rollout=rollout_engine(args.engine), processes=args.processes, progress=progress)
    progress.close()
    refinement = None
    if args.refine:
        plan, refinement = refine(scene, plan, scene.grid, rollout=rollout_engine(args.engine),  # type: ignore[arg-type]
                                  rounds=args.refine, processes=args.processes)
    plan_json = plan_to_json(plan)
    if refinement is not None:
        plan_json["refinement"] = refinement.to_json()

    def run(jobs: list[tuple[Scene, np.ndarray]]) -> list[Any]:
        return run_rollouts(jobs, rollout=rollout_engine(args.engine), processes=args.processes,
                            progress=progress)

    studies: dict[str, Any] = {}
    if model is not None:
        print(model.describe(), file=sys.stderr, flush=True)
        studies["uncertainty"] = run_uncertainty(scene, plan, model, run=run, limit=args.study_candidates).to_json()
    if factors is not None and plan.optimal_id is not None:
        studies["weight_sensitivity"] = [i.to_json() for i in weight_sensitivity(plan.candidates, plan.weights,
                                                                                  factors)]
    if bases is not None:
        studies["bases"] = run_bases(scene, bases, run=run).to_json()
    if args.check_convergence and plan.optimal_id is not None:
        print(f"convergence: the best {args.check_convergence} (and the weight intervals' runners-up) again at "
              f"dt/2 = {scene.settings.dt / 2:g} s", file=sys.stderr, flush=True)
        studies["convergence"] = run_convergence(scene, plan, run=run, limit=args.check_convergence,
                                                 factor_range=factors or (0.1, 10.0)).to_json()
    progress.close()
    if studies:
        plan_json = with_studies(plan_json, **studies)
    print(format_table(plan_json))
    print(format_summary(plan_json))
    print_studies(studies, plan_json)
    if studies:
        print(f"wall time with the studies: {time.perf_counter() - started:.1f} s")
    if refinement is not None:
        print(f"refinement: F {refinement.grid_best_f:.6g} on the grid -> {refinement.best_f:.6g} "
              f"({100 * refinement.improvement:.2f} % lower) with {refinement.rollouts} more rollouts in "
              f"{refinement.rounds} rounds")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(plan_json, indent=2))
        print(f"wrote {args.json}")
    if args.report:
        from ..report import write_report  # matplotlib only when a report is asked for

        files = write_report(plan_json, scene, args.report)
        print(f"wrote {files.report_md} and {len(files.paths) - 1} figures")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
