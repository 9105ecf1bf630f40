"""Offline plan: ``incision-plan`` / ``python -m incision_planner.cli``.

Plans the built-in nephrectomy scene (or a scene directory), prints a table of every candidate with the optimum
marked, and optionally writes the plan as JSON. No ROS needed.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from ..core.engines import ENGINES, rollout_engine
from ..core.metrics import parse_weight_overrides
from ..core.plan import plan_to_json
from ..core.refine import dense_grid, refine
from ..core.robots import ROBOTS
from ..core.scene import BUILTIN_SCENE_DIR, CandidateGrid, Candidates, Scene, apply_overrides, load_scene
from ..core.search import default_processes, plan_scene
from ..core.validation import validate_scene


def parse_grid(text: str) -> CandidateGrid:
    """Parse ``x,y,z:step:i0-i1:j0-j1`` (axes y and z, as eq 28)."""
    try:
        origin, step, i_range, j_range = text.split(":")
        return CandidateGrid(
            origin=tuple(float(v) for v in origin.split(",")), step=float(step),  # type: ignore[arg-type]
            i_range=tuple(int(v) for v in i_range.split("-")),  # type: ignore[arg-type]
            j_range=tuple(int(v) for v in j_range.split("-")),  # type: ignore[arg-type]
        )
    except ValueError as error:
        raise SystemExit(f"--grid: expected X,Y,Z:STEP:I0-I1:J0-J1, got {text!r} ({error})") from error


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="incision-plan", description=__doc__)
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
    return parser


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
    """The candidate table of a plan (the plan.json schema): one row per candidate, the optimum marked '*'."""
    header = (
        f"{'':1} {'index':>8} {'point [m]':>26} {'outcome':>26} {'F':>10} {'F_f':>10} {'F_delta':>10} "
        f"{'F_kappa':>10} {'k_max':>7} {'k_mean':>7} {'rcm[m]':>9} {'tip[m]':>9}"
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


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        scene = scene_from_args(args)
        for note in validate_scene(scene):  # the service's rules and texts; a SceneInputError is a ValueError
            print(f"incision-plan: {note}", file=sys.stderr)
    except (ValueError, FileNotFoundError) as error:
        print(f"incision-plan: {error}", file=sys.stderr)
        return 2

    def progress(done: int, total: int, elapsed: float) -> None:
        if args.quiet:
            return
        remaining = elapsed / done * (total - done)
        print(f"[{done}/{total}] {elapsed:6.1f} s elapsed, ~{remaining:5.1f} s left", file=sys.stderr, flush=True)

    print(
        f"planning {scene.name}: {len(scene.candidates)} candidates x {scene.settings.steps} steps "
        f"on {args.processes} process(es), {args.engine} engine", file=sys.stderr, flush=True,
    )
    plan = plan_scene(scene, rollout=rollout_engine(args.engine), processes=args.processes, progress=progress)
    refinement = None
    if args.refine:
        plan, refinement = refine(scene, plan, scene.grid, rollout=rollout_engine(args.engine),  # type: ignore[arg-type]
                                  rounds=args.refine, processes=args.processes)
    plan_json = plan_to_json(plan)
    if refinement is not None:
        plan_json["refinement"] = refinement.to_json()
    print(format_table(plan_json))
    print(format_summary(plan_json))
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
