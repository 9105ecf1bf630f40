#!/usr/bin/env python3
"""Benchmark of the engines and the graph (``make bench``): figures side by side in one run, written to bench.json.

Medians of ``--repeats`` interleaved runs: the reference and fast engines per step, the 60-candidate plan offline
and through the ROS graph (its stages, a recorded plan), the 2 mm dense grid, scaling with the cloud, the
candidates and the steps, peak memory, the compile and cache-load times, and the issue-era engine
(``ISSUE_BASELINE_COMMIT``) side by side. Every key is described in ``doc/design.md`` (Benchmarks).
Writes ``<out>/bench.json`` (``--out``, else ``$BENCH_OUT``, else ``out/bench/``) and prints a table.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

# One core, as the issue's targets are stated: no BLAS threads (set before numpy is imported).
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
PACKAGE_DIR = ROOT / "ros_ws" / "src" / "incision_planner"
if str(PACKAGE_DIR) not in sys.path:
    sys.path.insert(0, str(PACKAGE_DIR))

from incision_planner.core import fast  # noqa: E402
from incision_planner.core.engines import reference_rollout  # noqa: E402
from incision_planner.core.model import Candidates, Scene, SimulationSettings  # noqa: E402
from incision_planner.core.scene import builtin_scene  # noqa: E402
from incision_planner.core.search import plan_scene  # noqa: E402

sys.path.insert(0, str(ROOT / "scripts"))
from bench_engine import BASELINE_COMMIT, baseline_tree, bench_engine  # noqa: E402
from bench_engine import median as _median  # noqa: E402

# Candidates timed side by side with the reference: a feasible one far from the liver (exact-nearest
# fallback), two with strong repulsion, and two excluded for the forbidden region (stop at ~3000 steps).
SIDE_BY_SIDE = (0, 17, 23, 40, 41, 29)
SCALING_CANDIDATES = (0, 5, 11, 17, 23, 29, 34, 40, 46, 52)
# The commit whose fast engine issue 12 measured at 6.5-7.7 us per candidate-step (on the issue's machine).
ISSUE_BASELINE_COMMIT = BASELINE_COMMIT
ISSUE_BASELINE_US_PER_STEP = "6.5-7.7"
# Issue 25's targets: bench.json key -> its bound (ratios measured side by side in this run; seconds)
ENGINE_TARGETS = {"engine_cpu_per_step_over_caf4c76": 0.35, "dense_grid_over_caf4c76": 0.35,
                  "study_rollout_over_plan_rollout": 1.1, "first_call_s_installed": 3.0, "first_call_s_source": 3.0}


# --------------------------------------------------------------------------------------------- helpers
def densified_cloud(liver: np.ndarray, size: int, seed: int = 0) -> np.ndarray:
    """A cloud of ``size`` points on the surface of ``liver`` (N, 3): a random subset when smaller, else the
    liver points plus random points of the triangles (point, two of its 6 nearest neighbours), 0.1 mm jitter.
    """
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(seed)
    if size <= len(liver):
        return liver[rng.choice(len(liver), size, replace=False)]
    _, neighbours = cKDTree(liver).query(liver, k=7)
    extra = size - len(liver)
    i = rng.integers(0, len(liver), extra)
    j = neighbours[i, rng.integers(1, 7, extra)]
    k = neighbours[i, rng.integers(1, 7, extra)]
    u, v = rng.uniform(0, 1, (2, extra, 1))
    flip = (u + v) > 1.0
    u, v = np.where(flip, 1.0 - u, u), np.where(flip, 1.0 - v, v)
    new = liver[i] + u * (liver[j] - liver[i]) + v * (liver[k] - liver[i]) + rng.normal(0, 1e-4, (extra, 3))
    return np.vstack([liver, new])


def grid_candidates(scene: Scene, factor: int) -> Candidates:
    """Candidates on a ``factor`` times finer grid over the rectangle of eq 28 (60 * factor^2 points)."""
    points = scene.candidates.points
    y = np.linspace(points[:, 1].min(), points[:, 1].max(), 10 * factor)
    z = np.linspace(points[:, 2].min(), points[:, 2].max(), 6 * factor)
    yy, zz = np.meshgrid(y, z, indexing="ij")
    grid = np.stack([np.full(yy.size, points[0, 0]), yy.ravel(), zz.ravel()], axis=1)
    return Candidates.from_points(grid)


def dense_grid(scene: Scene, step: float = 0.002) -> Candidates:
    """Candidates every ``step`` m over the rectangle of eq 28 that the built-in grid spans (2 mm: 46 x 26 =
    1196 candidates for the paper's 9 x 5 cm region)."""
    points = scene.candidates.points
    axes = [np.linspace(points[:, a].min(), points[:, a].max(),
                        round((points[:, a].max() - points[:, a].min()) / step) + 1) for a in (1, 2)]
    yy, zz = np.meshgrid(*axes, indexing="ij")
    return Candidates.from_points(np.stack([np.full(yy.size, points[0, 0]), yy.ravel(), zz.ravel()], axis=1))


def bench_dense_grid(scene: Scene, processes: int = 2) -> dict[str, Any]:
    """One offline plan of the dense 2 mm grid (fast engine, ``processes`` processes), as ``make plan`` runs it."""
    variant = scene.with_candidates(dense_grid(scene))
    plan = plan_scene(variant, rollout=fast.fast_rollout, processes=processes)
    steps = sum(c.steps_done for c in plan.candidates)
    return {"dense_grid_s": plan.wall_time_s,
            "dense_grid": {"candidates": len(variant.candidates), "processes": processes, "steps": steps,
                           "feasible": sum(c.feasible for c in plan.candidates)}}


def time_rollouts(rollout, geometry: Scene, points: np.ndarray, settings: SimulationSettings
                  ) -> tuple[float, int]:
    """Wall time and total steps of one rollout per point."""
    started = time.perf_counter()
    steps = 0
    for point in points:
        steps += rollout(geometry, point, settings).steps_done
    return time.perf_counter() - started, steps


def _run_python(code: str, env: dict[str, str] | None = None) -> str:
    full_env = dict(os.environ)
    full_env["PYTHONPATH"] = os.pathsep.join([str(PACKAGE_DIR), full_env.get("PYTHONPATH", "")])
    if env:
        full_env.update(env)
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=full_env,
                          check=True, cwd=ROOT)
    return done.stdout.strip().splitlines()[-1]


# ------------------------------------------------------------------------------------------- sections
def bench_compile() -> dict[str, float]:
    """First-call compile time with an empty numba cache, then the load time from that cache."""
    code = "from incision_planner.core import fast; print(fast.warm_up())"
    with tempfile.TemporaryDirectory() as cache:
        empty = {"NUMBA_CACHE_DIR": cache, "INCISION_PLANNER_KERNEL_CACHE": cache}
        cold = float(_run_python(code, empty))
        cached = float(_run_python(code, empty))
    return {"first_call_compile_s": cold, "first_call_from_cache_s": cached}


def bench_side_by_side(scene: Scene, repeats: int) -> dict[str, Any]:
    geometry = scene
    points = scene.candidates.points[list(SIDE_BY_SIDE)]
    ref_runs, fast_runs, ref_steps = [], [], 0
    for _ in range(repeats):
        t_ref, ref_steps = time_rollouts(reference_rollout, geometry, points, scene.settings)
        t_fast, fast_steps = time_rollouts(fast.fast_rollout, geometry, points, scene.settings)
        assert fast_steps == ref_steps, "the engines disagree on the steps done"
        ref_runs.append(t_ref / ref_steps * 1e6)
        fast_runs.append(t_fast / fast_steps * 1e6)
    return {"candidates": list(SIDE_BY_SIDE), "steps": ref_steps, "reference_us_per_step_runs": ref_runs,
            "fast_us_per_step_runs": fast_runs, "reference_us_per_step": _median(ref_runs),
            "fast_us_per_step": _median(fast_runs)}


# Runs in the baseline's subprocess: the fast engine of the archived tree times one pass over the candidates per
# line read from stdin. Its Scene had ``rollout_scene()`` (today's engines take the Scene itself).
_BASELINE_TIMER = """
import os, sys, time
from incision_planner.core import fast
from incision_planner.core.scene import builtin_scene
assert fast.__file__.startswith(sys.argv[1]), fast.__file__
scene = builtin_scene()
geometry = scene.rollout_scene() if hasattr(scene, "rollout_scene") else scene
points = scene.candidates.points[[int(c) for c in sys.argv[2].split(",")]]
fast.fast_rollout(geometry, points[0], scene.settings)
print("ready", flush=True)
for _ in sys.stdin:
    started = time.perf_counter()
    steps = sum(fast.fast_rollout(geometry, p, scene.settings).steps_done for p in points)
    print(steps, (time.perf_counter() - started) / steps * 1e6, flush=True)
"""


def bench_issue_baseline(scene: Scene, repeats: int) -> dict[str, Any]:
    """Today's fast engine against the issue-era one (``ISSUE_BASELINE_COMMIT``), same candidates, interleaved.

    The baseline runs in a subprocess on its own tree and numba cache (compiled there once, not timed);
    each repeat times one pass of the baseline, then one of today's engine in this process. Returns the
    bench.json keys ``fast_us_per_step_issue_baseline`` (median), ``fast_us_per_step_ratio_to_issue_baseline``
    (today's median of the same interleaved runs / the baseline's) and ``issue_baseline`` (runs, steps,
    note); both figures are None, with the reason in the note, when the commit cannot be had.
    """
    points = scene.candidates.points[list(SIDE_BY_SIDE)]
    note = (f"fast engine of commit {ISSUE_BASELINE_COMMIT} (issue 12 measured {ISSUE_BASELINE_US_PER_STEP} us/step "
            f"for it on its machine), same candidates {list(SIDE_BY_SIDE)}, interleaved with today's engine; "
            f"the ratio is today / baseline on this machine")
    tree, why_not = baseline_tree()  # shared with bench_engine's section: its kernels compile once
    if why_not:
        return {"fast_us_per_step_issue_baseline": None, "fast_us_per_step_ratio_to_issue_baseline": None,
                "issue_baseline": {"commit": ISSUE_BASELINE_COMMIT, "note": f"skipped: {why_not}"}}
    package = str(tree / "ros_ws" / "src" / "incision_planner")
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tree / "numba_cache"),
               PYTHONPATH=os.pathsep.join([package, os.environ.get("PYTHONPATH", "")]))
    timer = subprocess.Popen(
        [sys.executable, "-c", _BASELINE_TIMER, package, ",".join(map(str, SIDE_BY_SIDE))],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env, cwd=tree)
    assert timer.stdin is not None and timer.stdout is not None
    try:
        if timer.stdout.readline().strip() != "ready":
            raise RuntimeError(f"the {ISSUE_BASELINE_COMMIT} engine did not start (exit {timer.wait()})")
        base_runs, today_runs = [], []
        for _ in range(repeats):
            timer.stdin.write("run\n")
            timer.stdin.flush()
            base_steps, base_us = timer.stdout.readline().split()
            base_runs.append(float(base_us))
            t_today, today_steps = time_rollouts(fast.fast_rollout, scene, points, scene.settings)
            today_runs.append(t_today / today_steps * 1e6)
    finally:
        timer.stdin.close()
        timer.wait(timeout=60)
    baseline, today = _median(base_runs), _median(today_runs)
    return {"fast_us_per_step_issue_baseline": baseline, "fast_us_per_step_ratio_to_issue_baseline": today / baseline,
            "issue_baseline": {"commit": ISSUE_BASELINE_COMMIT, "note": note, "candidates": list(SIDE_BY_SIDE),
                               "steps": int(base_steps), "today_steps": today_steps, "us_per_step_runs": base_runs,
                               "today_us_per_step_runs": today_runs, "today_us_per_step": today}}


def bench_equivalence(scene: Scene) -> dict[str, float]:
    """Max relative differences of the F terms between the engines on the side-by-side candidates (one run)."""
    from incision_planner.core.metrics import cost_terms

    geometry = scene
    worst = {"F": 0.0, "F_f": 0.0, "F_delta": 0.0, "F_kappa": 0.0}
    same = True
    for k in SIDE_BY_SIDE:
        point = scene.candidates.points[k]
        a = fast.fast_rollout(geometry, point, scene.settings)
        b = reference_rollout(geometry, point, scene.settings)
        same &= a.outcome is b.outcome and a.steps_done == b.steps_done
        if b.feasible:
            ca, cb = cost_terms(a.sets, scene.weights), cost_terms(b.sets, scene.weights)
            for key, attr in (("F", "f"), ("F_f", "f_f"), ("F_delta", "f_delta"), ("F_kappa", "f_kappa")):
                x, y = getattr(ca, attr), getattr(cb, attr)
                worst[key] = max(worst[key], abs(x - y) / abs(y) if y else abs(x - y))
    return {"same_outcomes_and_steps": bool(same), **{f"max_rel_diff_{k}": v for k, v in worst.items()}}


def bench_plans(scene: Scene, repeats: int, reference_us_per_step: float) -> dict[str, Any]:
    runs_1, runs_2, steps = [], [], 0
    for _ in range(repeats):
        plan = plan_scene(scene, rollout=fast.fast_rollout, processes=1)
        runs_1.append(plan.wall_time_s)
        steps = sum(c.steps_done for c in plan.candidates)
    runs_threads: list[float] = []

    def time_batch(into: list[float]) -> None:
        """The 60 rollouts as a batch on 2 threads, s, appended to ``into``."""
        started = time.perf_counter()
        fast.fast_rollout_batch(scene, scene.candidates.points, scene.settings, threads=2)
        into.append(time.perf_counter() - started)

    for _ in range(repeats):
        runs_2.append(plan_scene(scene, rollout=fast.fast_rollout, processes=2).wall_time_s)
        time_batch(runs_threads)
    result: dict[str, Any] = {
        "reference": reference_us_per_step * 1e-6 * steps,
        "fast": _median(runs_1),
        "fast_2_processes": _median(runs_2),
        "fast_batch_2_threads": _median(runs_threads),
        "ros_1_worker": None,
        "ros_2_workers": None,
        "fast_batch_2_threads_beside_graph": None,
        "ros_2_workers_over_fast_batch_2_threads": None,
    }
    notes = {
        "plan_s_reference_extrapolated_from": (
            f"reference_us_per_step (measured on candidates {list(SIDE_BY_SIDE)}, side by side with the fast "
            f"engine) x {steps} steps integrated by the 60-candidate plan; not a timed reference plan"),
        "plan_s_fast_runs": runs_1,
        "plan_s_fast_2_processes_runs": runs_2,
        "plan_s_fast_batch_2_threads_note": ("fast.fast_rollout_batch(threads=2) over the 60 candidates (the "
                                             "rollouts of a plan, without plan_scene's scoring)"),
        "plan_s_fast_batch_2_threads_runs": runs_threads,
        "plan_steps": steps,
    }
    bench_graph = _bench_graph()
    if bench_graph is None or not hasattr(bench_graph, "plan_times"):
        notes["plan_s_ros_note"] = ("incision_planner.apps.bench_graph.plan_times(workers) does not exist "
                                    "yet: the ROS graph timings are left null")
    else:
        beside: list[float] = []  # the batch, run again after each 2-worker plan: side by side with it
        # 5 pairs: one pair's ratio swings by +-20% on this VM (1.1-1.6 in one run, measured)
        runs_graph = {name: bench_graph.plan_times(workers, **({"repeats": 5, "between": lambda: time_batch(beside)}
                                                               if workers == 2 else {}))
                      for name, workers in (("ros_1_worker", 1), ("ros_2_workers", 2))}
        stages = {name: bench_graph.medians(times) for name, times in runs_graph.items()}
        for name, times in stages.items():
            result[name] = times["planning_s"]
        pairs = [plan / batch for plan, batch in zip(runs_graph["ros_2_workers"]["planning_s"], beside, strict=True)]
        result["fast_batch_2_threads_beside_graph"] = _median(beside)
        result["ros_2_workers_over_fast_batch_2_threads"] = _median(pairs)
        notes["plan_s_ros_2_workers_over_batch_note"] = (
            "the median over the 2-worker plans of (plan's planning_s / the batch of the 60 rollouts run right after "
            "it, the graph up and idle): each pair side by side, because this VM's speed drifts by tens of "
            "percent between the bench's stages (fast_batch_2_threads was timed minutes earlier)")
        notes["plan_s_ros_2_workers_over_batch_pairs"] = pairs
        notes["plan_s_fast_batch_2_threads_beside_graph_runs"] = beside
        notes["graph_stages_s"] = stages
        notes["graph_stages_note"] = (
            "medians of the plans' stages as the bench client sees their messages: call -> first job "
            "(dispatch_s), -> last accepted result (rollouts_s), -> the scorer's complete ranking (scoring_s), "
            "-> the answer (optimum_and_answer_s: the optimum's re-run, which publishes its trajectory, then its "
            "result)")
        recorded_runs = bench_graph.plan_times(2, record=True)
        notes["recorded"] = bench_graph.medians(recorded_runs)
        notes["recorded_runs"] = recorded_runs
        notes["recorded_note"] = (
            "bag_closed_s, report_closed_s: from the call to the recorder's statuses; bag_checked_complete: the "
            "closed status said complete and the bag, read after it, holds every trajectory the workers sent the "
            "recorder (as the bench client heard them) as JointState rows, names and positions bit-equal "
            "(1.0 in every run, else 0.0)")
    return {"plan_s": result, **notes}


def _bench_graph() -> Any:
    """``incision_planner.apps.bench_graph`` (the ROS graph's timings), None where it does not exist."""
    try:
        spec = importlib.util.find_spec("incision_planner.apps.bench_graph")
    except ModuleNotFoundError:
        spec = None
    return importlib.import_module(spec.name) if spec else None


def bench_scorer(sizes: tuple[int, ...] = (60, 1000, 10000)) -> dict[str, Any]:
    """The scorer node's CPU time per result (s) of a plan of each size, fed synthetic results in-process
    (``incision_planner.apps.bench_scorer``): ``scorer_cpu_per_result_s`` {size: s}, and its 10000 / 60 ratio."""
    from incision_planner.apps.bench_scorer import scorer_cpu_per_result

    per_result = {n: scorer_cpu_per_result(n) for n in sizes}
    return {"scorer_cpu_per_result_s": per_result,
            "scorer_cpu_ratio_largest_to_smallest": per_result[max(sizes)] / per_result[min(sizes)]}


def bench_study(scene: Scene, repeats: int) -> dict[str, Any]:
    """The uncertainty study of ``make plan PLAN_ARGS="--uncertainty 32 --reg-rot-deg 1 --reg-trans-mm 2"``
    (its default bound of candidates), offline on 1 and 2 processes and through the ROS graph with 1 and 2
    workers (the planning time the planner reports, the median of ``repeats`` calls after a warm-up call):
    nominal plan + draws, seconds."""
    from functools import partial

    from incision_planner.apps.plan import STUDY_CANDIDATES
    from incision_planner.core.search import run_rollouts
    from incision_planner.core.studies.uncertainty import PerturbationModel, run_uncertainty

    model = PerturbationModel.clinical(draws=32, rot_sigma_deg=1.0, trans_sigma_mm=2.0)
    runs: dict[int, list[float]] = {1: [], 2: []}
    for processes in runs:
        for _ in range(repeats):
            started = time.perf_counter()
            plan = plan_scene(scene, rollout=fast.fast_rollout, processes=processes)
            run_uncertainty(scene, plan, model, limit=STUDY_CANDIDATES,
                            run=partial(run_rollouts, rollout=fast.fast_rollout, processes=processes))
            runs[processes].append(time.perf_counter() - started)
    result: dict[str, Any] = {"offline_1_process": _median(runs[1]), "offline_2_processes": _median(runs[2]),
                              "ros_1_worker": None, "ros_2_workers": None}
    note = (f"32 draws (1 deg, 2 mm) for the {STUDY_CANDIDATES} best nominal candidates plus the nominal plan; "
            "ROS: the planner's planning time of the same study through PlanIncision")
    ros_runs: dict[str, list[float]] = {}
    bench_graph = _bench_graph()
    if bench_graph is None or not hasattr(bench_graph, "plan_times"):
        note += "; incision_planner.apps.bench_graph.plan_times does not exist here (ROS figures null)"
    else:
        fields = {"uncertainty_draws": model.draws, "reg_rot_sigma_rad": model.rot_sigma_rad,
                  "reg_trans_sigma_m": model.trans_sigma_m, "study_candidates": STUDY_CANDIDATES}
        for key, workers in (("ros_1_worker", 1), ("ros_2_workers", 2)):
            ros_runs[key] = bench_graph.plan_times(workers, repeats=repeats, fields=fields)["planning_s"]
            result[key] = _median(ros_runs[key])
    return {"study_s": result, "study_s_note": note, "study_s_runs": {**runs, **ros_runs}}


def bench_clouds(scene: Scene, repeats: int, sizes: tuple[int, ...]) -> list[dict[str, Any]]:
    points = scene.candidates.points[list(SCALING_CANDIDATES)]
    rows = []
    clouds = {size: densified_cloud(scene.forbidden, size) for size in sizes}
    runs: dict[int, list[float]] = {size: [] for size in sizes}
    build: dict[int, float] = {}
    extra: dict[int, dict[str, Any]] = {}
    for size, cloud in clouds.items():
        started = time.perf_counter()
        fast.FastCloud.build(cloud)
        build[size] = time.perf_counter() - started
    for _ in range(repeats):
        for size, cloud in clouds.items():
            geometry = replace(scene, forbidden=cloud)
            fast.fast_rollout(geometry, points[0], replace(scene.settings, steps=2))  # cloud cache + bvh
            started = time.perf_counter()
            steps = visits = refreshes = excluded = 0
            for point in points:
                result = fast.fast_rollout(geometry, point, scene.settings)
                stats = fast.last_stats()
                steps += result.steps_done
                visits += stats.visits
                refreshes += stats.refreshes
                excluded += not result.feasible
            runs[size].append((time.perf_counter() - started) / steps * 1e6)
            extra[size] = {"steps": steps, "points_visited_per_step": visits / steps,
                           "link_refreshes_per_step": refreshes / steps, "excluded": excluded}
    for size in sizes:
        rows.append({"size": size, "us_per_step": _median(runs[size]), "runs": runs[size],
                     "cloud_build_s": build[size], "candidates": len(points), **extra[size]})
    return rows


def bench_candidates(scene: Scene, repeats: int, factors: tuple[int, ...]) -> list[dict[str, Any]]:
    rows = []
    for factor in factors:
        grid = grid_candidates(scene, factor)
        variant = scene.with_candidates(grid)
        runs, walls = [], []
        for _ in range(repeats):
            plan = plan_scene(variant, rollout=fast.fast_rollout, processes=1)
            steps = sum(c.steps_done for c in plan.candidates)
            runs.append(plan.wall_time_s / steps * 1e6)
            walls.append(plan.wall_time_s)
        feasible = sum(c.feasible for c in plan.candidates)
        rows.append({"size": len(grid), "us_per_step": _median(runs), "plan_s": _median(walls),
                     "runs": runs, "feasible": feasible})
    return rows


def bench_steps(scene: Scene, repeats: int, step_counts: tuple[int, ...]) -> list[dict[str, Any]]:
    points = scene.candidates.points[list(SCALING_CANDIDATES)]
    geometry = scene
    runs: dict[int, list[float]] = {s: [] for s in step_counts}
    for _ in range(repeats):
        for count in step_counts:
            settings = replace(scene.settings, steps=count)
            fast.fast_rollout(geometry, points[0], settings)  # the desired-trajectory table of this length
            elapsed, steps = time_rollouts(fast.fast_rollout, geometry, points, settings)
            runs[count].append(elapsed / steps * 1e6)
    return [{"size": s, "us_per_step": _median(runs[s]), "runs": runs[s]} for s in step_counts]


_RSS_CODE = """
import resource, sys, numpy as np
from dataclasses import replace
from incision_planner.core.scene import builtin_scene
from incision_planner.core import engines, fast
scene = builtin_scene()
cloud = np.load(sys.argv[1]) if len(sys.argv) > 1 and sys.argv[1] else scene.forbidden
geometry = replace(scene, forbidden=cloud)
engine = {engine!r}
for k in {candidates!r}:
    point = scene.candidates.points[k]
    if engine == "none":
        break
    if engine == "fast":
        fast.fast_rollout(geometry, point, scene.settings)
    else:
        engines.reference_rollout(geometry, point, replace(scene.settings, steps={ref_steps}))
hwm = [line.split()[1] for line in open("/proc/self/status") if line.startswith("VmHWM")]
print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, float(hwm[0]) / 1024.0 if hwm else -1.0)
"""

# Linux keeps ru_maxrss across fork/vfork + exec: a process started directly from this (large) process would
# report at least this process's peak. A small launcher in between makes the measured process's getrusage
# its own (the launcher's footprint, ~10 MB, is the floor).
_LAUNCHER = "import subprocess, sys; sys.exit(subprocess.run(sys.argv[1:]).returncode)"


def bench_rss(scene: Scene) -> dict[str, Any]:
    """Peak RSS [MB] of worker-like processes: import, build the chain, run a few rollouts."""
    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        big = Path(tmp) / "cloud_100k.npy"
        np.save(big, densified_cloud(scene.forbidden, 100_000))
        cases = {
            "fast_worker_builtin_cloud": ("fast", "", (0, 23, 41)),
            "fast_worker_100k_cloud": ("fast", str(big), (0, 23, 41)),
            "reference_worker_builtin_cloud": ("reference", "", (23,)),
            "reference_worker_100k_cloud": ("reference", str(big), (23,)),
        }
        cases["import_only_baseline"] = ("none", "", ())
        for name, (engine, cloud, candidates) in cases.items():
            code = _RSS_CODE.format(engine=engine, candidates=candidates, ref_steps=200)
            full_env = dict(os.environ)
            full_env["PYTHONPATH"] = os.pathsep.join([str(PACKAGE_DIR), full_env.get("PYTHONPATH", "")])
            done = subprocess.run([sys.executable, "-c", _LAUNCHER, sys.executable, "-c", code, cloud],
                                  capture_output=True, text=True, env=full_env, check=True, cwd=ROOT)
            maxrss, hwm = (float(x) for x in done.stdout.strip().splitlines()[-1].split())
            out[name] = maxrss
            out[f"{name}_vmhwm"] = hwm
    try:
        from incision_planner.apps.bench_graph import peak_rss_with_cloud

        graph = peak_rss_with_cloud(densified_cloud(scene.forbidden, 1_000_000))
        out["planner_1M_cloud"] = graph["planner"]
        out["worker_1M_cloud"] = graph["worker"]
        out["graph_note"] = ("/proc VmHWM [MB] of the planner and of one fast worker (separate processes of the "
                             "ROS graph) after planning a scene whose forbidden cloud has 1M points (float32 "
                             "PointCloud2), 2 candidates x 200 steps")
    except ImportError as error:  # no ROS environment: the core-only figures above still stand
        out["graph_note"] = f"ROS graph not measured: {error}"
    out["note"] = ("resource.getrusage(RUSAGE_SELF).ru_maxrss [MB] (and /proc VmHWM as a check) of a fresh "
                   "process (started through a small launcher) that imports the package, builds the chain and "
                   "runs full fast rollouts of candidates 0, 23, 41 (reference: 200 steps of candidate 23); "
                   "import_only_baseline: the same imports and scene loading, no rollout")
    return out


def _graph_targets(plan_s: dict[str, Any], rss: dict[str, Any]) -> dict[str, bool | None]:
    """The issue's targets on the ROS graph (None where the graph was not measured)."""
    one, two = plan_s.get("ros_1_worker"), plan_s.get("ros_2_workers")
    planner = rss.get("planner_1M_cloud")
    return {
        "ros_2_workers_le_5_s": None if two is None else two <= 5.0,
        "ros_2_workers_throughput_ge_1.7x": None if one is None or two is None else one / two >= 1.7,
        "worker_100k_cloud_le_1_GiB": rss["fast_worker_100k_cloud"] <= 1024.0,
        "planner_1M_cloud_le_2_GiB": None if planner is None else planner <= 2048.0,
    }


def _speed_targets(fast_us: float, plans: dict[str, Any], dense_grid_s: float) -> dict[str, bool | None]:
    """Issue 12's targets (None where the graph was not measured)."""
    recorded, plan_s = plans.get("recorded"), plans["plan_s"]
    ratio = plan_s.get("ros_2_workers_over_fast_batch_2_threads")  # side by side (bench_plans)
    runs = plans.get("recorded_runs") or {}
    return {
        "recorded_call_over_planning_le_1.3": None if recorded is None else
        recorded["call_s"] / recorded["planning_s"] <= 1.3,
        # issue 23: the bag and the report close with the answer, the bag checked complete after its closed status
        "recorded_bag_closed_le_1.5x_planning_plus_1_s": None if recorded is None else
        recorded["bag_closed_s"] <= 1.5 * recorded["planning_s"] + 1.0
        and min(runs.get("bag_checked_complete", [0.0])) == 1.0,
        "recorded_report_closed_le_2.5x_planning_plus_2_s": None if recorded is None else
        recorded["report_closed_s"] <= 2.5 * recorded["planning_s"] + 2.0,
        "ros_2_workers_over_fast_batch_2_threads_le_1.5": None if ratio is None else ratio <= 1.5,
        "fast_le_5_us_per_step": fast_us <= 5.0,
        "dense_grid_le_20_s": dense_grid_s <= 20.0,
    }


# ------------------------------------------------------------------------------------------------ main
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=os.environ.get("BENCH_OUT", "out/bench/"), help="output directory")
    parser.add_argument("--repeats", type=int, default=3, help="runs per measurement (median; >= 3)")
    parser.add_argument("--quick", action="store_true", help="smoke test: 1 run, small scalings")
    parser.add_argument("--issue-baseline-only", action="store_true",
                        help=f"only today's engine against commit {ISSUE_BASELINE_COMMIT}'s: print it, write nothing")
    args = parser.parse_args(argv)
    repeats = 1 if args.quick else max(3, args.repeats)
    if args.issue_baseline_only:
        fast.warm_up()
        print(json.dumps(bench_issue_baseline(builtin_scene(), repeats), indent=2))
        return 0
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()

    def log(message: str) -> None:
        print(f"[{time.perf_counter() - started:7.1f} s] {message}", flush=True)

    scene = builtin_scene()
    log("compile time (fresh numba cache in a subprocess) ...")
    compile_s = bench_compile()
    fast.warm_up()
    log(f"  {compile_s}")
    log(f"reference vs fast, candidates {SIDE_BY_SIDE}, {repeats} interleaved runs ...")
    side = bench_side_by_side(scene, repeats)
    log(f"  reference {side['reference_us_per_step']:.0f} us/step, fast {side['fast_us_per_step']:.2f} us/step")
    equivalence = bench_equivalence(scene)
    log(f"  equivalence {equivalence}")
    log(f"today's fast engine vs commit {ISSUE_BASELINE_COMMIT}'s, {repeats} interleaved runs ...")
    issue_baseline = bench_issue_baseline(scene, repeats)
    log(f"  baseline {issue_baseline['fast_us_per_step_issue_baseline']} us/step, "
        f"ratio {issue_baseline['fast_us_per_step_ratio_to_issue_baseline']}")
    log(f"the engine against commit {ISSUE_BASELINE_COMMIT}'s: CPU per step of whole grids, first calls, studies ...")
    engine = bench_engine(scene.candidates.points, dense_grid(scene).points, repeats, log)
    log("  " + ", ".join(f"{k} {engine.get(k)}" for k in ENGINE_TARGETS))
    log("plans of the 60 candidates ...")
    plans = bench_plans(scene, repeats, side["reference_us_per_step"])
    log(f"  {plans['plan_s']}")
    log("dense 2 mm grid, offline ...")
    dense = bench_dense_grid(scene)
    log(f"  {dense['dense_grid_s']:.1f} s for {dense['dense_grid']['candidates']} candidates")
    log("scorer CPU per result at 60, 1000, 10000 candidates ...")
    scorer = bench_scorer()
    log(f"  {scorer['scorer_cpu_per_result_s']}")
    log("uncertainty study ...")
    study = bench_study(scene, repeats)
    log(f"  {study['study_s']}")
    log("cloud scaling ...")
    cloud_sizes = (1_000, 4_005, 10_000, 100_000)
    clouds = bench_clouds(scene, repeats, cloud_sizes)
    log("candidate scaling ...")
    candidates = bench_candidates(scene, repeats, (1, 2) if args.quick else (1, 2, 4))
    log("steps scaling ...")
    steps = bench_steps(scene, repeats, (1000, 2500, 5000))
    log("peak RSS ...")
    rss = bench_rss(scene)

    fast_us, ref_us = side["fast_us_per_step"], side["reference_us_per_step"]
    cloud_rows = [r for r in clouds if r["size"] in (1_000, 10_000, 100_000)]
    report: dict[str, Any] = {
        "reference_us_per_step": ref_us,
        "fast_us_per_step": fast_us,
        "speedup": ref_us / fast_us,
        **issue_baseline,
        **engine,
        **plans,
        **dense,
        **study,
        **scorer,
        "cloud_scaling": cloud_rows,
        "cloud_scaling_builtin_4005": [r for r in clouds if r["size"] == 4_005],
        "cloud_scaling_growth_1k_to_100k": cloud_rows[-1]["us_per_step"] / cloud_rows[0]["us_per_step"],
        "candidate_scaling": candidates,
        "steps_scaling": steps,
        "peak_rss_mb": rss,
        "compile_s": compile_s,
        "equivalence": equivalence,
        "side_by_side": side,
        "targets": {
            "speedup_ge_30": ref_us / fast_us >= 30.0,
            "fast_le_20_us_per_step": fast_us <= 20.0,
            "cloud_growth_1k_to_100k_le_2": cloud_rows[-1]["us_per_step"] / cloud_rows[0]["us_per_step"] <= 2.0,
            "scorer_cpu_10000_le_2x_60": scorer["scorer_cpu_ratio_largest_to_smallest"] <= 2.0,
            "f_terms_within_1e-6": max(v for k, v in equivalence.items() if k.startswith("max_rel")) <= 1e-6,
            **_graph_targets(plans["plan_s"], rss),
            **_speed_targets(fast_us, plans, dense["dense_grid_s"]),
            **{f"{key}_le_{bound:g}": None if engine.get(key) is None else engine[key] <= bound
               for key, bound in ENGINE_TARGETS.items()},
        },
        "machine": {"python": platform.python_version(), "platform": platform.platform(),
                    "cpus": len(os.sched_getaffinity(0)), "repeats": repeats,
                    "cull_margin_m": fast.DEFAULT_MARGIN},
        "bench_wall_s": time.perf_counter() - started,
    }
    (out_dir / "bench.json").write_text(json.dumps(report, indent=2) + "\n")

    print()
    print(f"{'measure':<44}{'value':>16}")
    print("-" * 60)
    rows = [
        ("reference us/step (same candidates)", f"{ref_us:.0f}"),
        ("fast us/step", f"{fast_us:.2f}"),
        ("speedup", f"{ref_us / fast_us:.0f}x"),
        (f"fast us/step, commit {ISSUE_BASELINE_COMMIT} (today / it)",
         f"{issue_baseline['fast_us_per_step_issue_baseline'] or float('nan'):.2f} "
         f"({issue_baseline['fast_us_per_step_ratio_to_issue_baseline'] or float('nan'):.2f})"),
        *[(key[:44], f"{engine.get(key) or float('nan'):.3f}") for key in ENGINE_TARGETS],
        ("plan of 60: reference s (extrapolated)", f"{plans['plan_s']['reference']:.0f}"),
        ("plan of 60: fast s, 1 process", f"{plans['plan_s']['fast']:.2f}"),
        ("plan of 60: fast s, 2 processes", f"{plans['plan_s']['fast_2_processes']:.2f}"),
        ("60 rollouts: fast batch s, 2 threads", f"{plans['plan_s']['fast_batch_2_threads']:.2f}"),
        ("plan of 60: ROS 1 / 2 workers s", f"{plans['plan_s']['ros_1_worker']} / {plans['plan_s']['ros_2_workers']}"),
        ("ROS 2 workers / batch beside it (batch s)",
         f"{plans['plan_s'].get('ros_2_workers_over_fast_batch_2_threads') or float('nan'):.2f} "
         f"({plans['plan_s'].get('fast_batch_2_threads_beside_graph') or float('nan'):.2f})"),
        *[(f"recorded plan of 60: {k}", f"{v:.2f}") for k, v in plans.get("recorded", {}).items()],
        ("dense 2 mm grid offline s", f"{dense['dense_grid_s']:.1f}"),
        *[(f"scorer CPU ms per result, {n} candidates", f"{v * 1e3:.2f}")
          for n, v in scorer["scorer_cpu_per_result_s"].items()],
        *[(f"cloud {r['size']:>7} pts: us/step", f"{r['us_per_step']:.2f}") for r in clouds],
        *[(f"candidates {r['size']:>4}: us/step (plan s)", f"{r['us_per_step']:.2f} ({r['plan_s']:.1f})")
          for r in candidates],
        *[(f"steps {r['size']:>5}: us/step", f"{r['us_per_step']:.2f}") for r in steps],
        *[(f"peak RSS {k[:28]} MB", f"{v:.0f}") for k, v in rss.items()
          if isinstance(v, float) and not k.endswith("_vmhwm")],
        ("numba compile s (cold / from cache)",
         f"{compile_s['first_call_compile_s']:.1f} / {compile_s['first_call_from_cache_s']:.1f}"),
        ("max rel diff F / F_f / F_kappa", f"{equivalence['max_rel_diff_F']:.1e} / "
         f"{equivalence['max_rel_diff_F_f']:.1e} / {equivalence['max_rel_diff_F_kappa']:.1e}"),
    ]
    for name, value in rows:
        print(f"{name:<44}{value:>16}")
    print(f"\nwrote {out_dir / 'bench.json'} in {time.perf_counter() - started:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
