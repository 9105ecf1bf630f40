"""The fast engine against commit caf4c76's (the engine before the last speed work), side by side in one run.

Sections of ``make bench`` (scripts/bench.py calls :func:`bench_engine`; every key: doc/design.md, Benchmarks):

* ``engine_cpu_per_step_paper_grid_over_caf4c76`` / ``..._dense_grid_...``: CPU per candidate-step of a whole
  offline pass over the paper's 60-candidate grid / the 2 mm dense grid (2 processes: the parent's and the
  pool's CPU), today's over caf4c76's, medians of interleaved runs; ``engine_cpu_per_step_over_caf4c76`` is the
  larger of the two.
* ``dense_grid_over_caf4c76``: the dense grid's wall time on 2 processes, today's over caf4c76's.
* ``first_call_s_installed`` / ``first_call_s_source``: a fresh process of the installed package / of the source
  tree, from its start to the end of its first rollout (the kernels from the cache ``make setup`` filled).
* ``study_rollout_over_plan_rollout``: a 32-draw uncertainty study of the 5 best candidates, offline on one
  process: its time per study rollout over the nominal plan's time per full rollout (N steps), same run.
* ``engine_machine``: the CPU (numba's name for it and its vector instruction sets) and the numba / llvmlite
  versions: numba's caches, and so these figures, are specific to them.

Both engines run the same driver in their own subprocess (:data:`_PASS_TIMER`), each on its own tree and numba
cache, after a first rollout that loads (or compiles) the kernels outside the clock.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SOURCE_PACKAGE = ROOT / "ros_ws" / "src" / "incision_planner"
BASELINE_COMMIT = "caf4c76"
PROCESSES = 2
#: instruction-set flags of /proc/cpuinfo worth naming (what LLVM may vectorise with)
_ISA_FLAGS = ("sse4_2", "avx", "avx2", "fma", "avx512f", "avx512dq", "avx512vl", "avx512_vnni", "neon", "asimd")

# One pass of the fast engine over the points of an .npy file per line read from stdin, on `processes`
# forked processes; prints steps, wall and CPU (this process and its reaped pool) as JSON. Runs on either tree:
# the Scene of caf4c76 had rollout_scene() (today's engines take the Scene itself).
_PASS_TIMER = """
import json, multiprocessing, resource, sys, time
import numpy as np
from incision_planner.core import fast
from incision_planner.core.scene import builtin_scene
assert fast.__file__.startswith(sys.argv[1]), fast.__file__
scene = builtin_scene()
geometry = scene.rollout_scene() if hasattr(scene, "rollout_scene") else scene
points = np.load(sys.argv[2])
processes = int(sys.argv[3])
fast.fast_rollout(geometry, points[0], scene.settings)


def steps_of(point):
    return fast.fast_rollout(geometry, point, scene.settings).steps_done


def children_cpu():
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


print("ready", flush=True)
for _ in sys.stdin:
    cpu, children, started = time.process_time(), children_cpu(), time.perf_counter()
    pool = multiprocessing.get_context("fork").Pool(processes)
    steps = sum(pool.map(steps_of, list(points), chunksize=1))
    pool.close()
    pool.join()
    wall = time.perf_counter() - started
    cpu = time.process_time() - cpu + children_cpu() - children
    print(json.dumps({"steps": steps, "wall_s": wall, "cpu_s": cpu}), flush=True)
"""

# A fresh process: from its start to the end of its first full rollout (the built-in scene's first candidate).
_FIRST_CALL = """
import time
started = time.perf_counter()
import json
from incision_planner.core import fast
from incision_planner.core.scene import builtin_scene
scene = builtin_scene()
fast.fast_rollout(scene, scene.candidates.points[0], scene.settings)
print(json.dumps({"s": time.perf_counter() - started, "file": fast.__file__}))
"""


def median(values: list[float]) -> float:
    """The median of ``values`` as a float (bench.json's figures)."""
    return float(statistics.median(values))


class PassTimer:
    """A subprocess that times passes of one tree's fast engine over a fixed set of points (see the module)."""

    def __init__(self, package: Path, points_file: Path, env: dict[str, str], cwd: Path) -> None:
        env = {**env, "PYTHONPATH": os.pathsep.join([str(package), env.get("PYTHONPATH", "")])}
        self.process = subprocess.Popen([sys.executable, "-c", _PASS_TIMER, str(package), str(points_file),
                                         str(PROCESSES)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                        text=True, env=env, cwd=cwd)
        assert self.process.stdout is not None
        if self.process.stdout.readline().strip() != "ready":
            raise RuntimeError(f"the pass timer on {package} did not start (exit {self.process.wait()})")

    def run(self) -> dict[str, float]:
        assert self.process.stdin is not None and self.process.stdout is not None
        self.process.stdin.write("run\n")
        self.process.stdin.flush()
        return json.loads(self.process.stdout.readline())

    def close(self) -> None:
        if self.process.stdin is not None:
            self.process.stdin.close()
        self.process.wait(timeout=60)


def archive_baseline(dest: Path) -> str:
    """Extract the package of :data:`BASELINE_COMMIT` into ``dest``; '' when done, else why not."""
    try:
        found = subprocess.run(["git", "-C", str(ROOT), "cat-file", "-e", f"{BASELINE_COMMIT}^{{commit}}"],
                               capture_output=True, check=False)
    except OSError as error:
        return f"git is not available ({error})"
    if found.returncode != 0:
        return f"commit {BASELINE_COMMIT} is not in this clone (a shallow clone?)"
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", BASELINE_COMMIT, "ros_ws/src/incision_planner"],
                             capture_output=True, check=False)
    if archive.returncode != 0:
        return f"git archive {BASELINE_COMMIT} failed: {archive.stderr.decode(errors='replace').strip()}"
    subprocess.run(["tar", "-x", "-C", str(dest)], input=archive.stdout, check=True)
    return ""


_BASELINE: dict[str, Any] = {}  # the archived tree, made once per process (its kernels compile once)


def baseline_tree() -> tuple[Path, str]:
    """The directory holding :data:`BASELINE_COMMIT`'s ``ros_ws/src/incision_planner`` (and its numba cache,
    ``numba_cache``), extracted once per process and removed at its exit; ``(path, "")``, or ``(path, why not)``."""
    if not _BASELINE:
        _BASELINE["tmp"] = tempfile.TemporaryDirectory()  # cleaned up when the process exits
        _BASELINE["why_not"] = archive_baseline(Path(_BASELINE["tmp"].name))
    return Path(_BASELINE["tmp"].name), _BASELINE["why_not"]


def side_by_side(grids: dict[str, np.ndarray], repeats: int) -> dict[str, Any]:
    """Interleaved passes (caf4c76, then today) over each grid's points (K, 3): per grid the runs and the
    medians of CPU per candidate-step (us) and wall (s)."""
    tmp, why_not = baseline_tree()
    if why_not:
        return {"note": f"skipped: {why_not}"}
    baseline_env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp / "numba_cache"))  # compiled there, once
    with tempfile.TemporaryDirectory() as points_dir:
        rows: dict[str, Any] = {}
        for name, points in grids.items():
            points_file = Path(points_dir) / f"{name}.npy"
            np.save(points_file, points)
            timers = {"caf4c76": PassTimer(tmp / "ros_ws" / "src" / "incision_planner", points_file, baseline_env,
                                           tmp),
                      "today": PassTimer(SOURCE_PACKAGE, points_file, dict(os.environ), ROOT)}
            try:
                runs: dict[str, list[dict[str, float]]] = {key: [] for key in timers}
                for _ in range(repeats):
                    for key, timer in timers.items():
                        runs[key].append(timer.run())
            finally:
                for timer in timers.values():
                    timer.close()
            row: dict[str, Any] = {"candidates": len(points), "processes": PROCESSES, "runs": runs}
            for key, got in runs.items():
                row[f"{key}_cpu_us_per_step"] = median([r["cpu_s"] / r["steps"] * 1e6 for r in got])
                row[f"{key}_wall_s"] = median([r["wall_s"] for r in got])
                row[f"{key}_steps"] = int(got[0]["steps"])
            rows[name] = row
    return rows


def first_call_s() -> dict[str, Any]:
    """A fresh process of the installed package and one of the source tree: start to first rollout done, s."""
    figures: dict[str, Any] = {}
    for key, path in (("installed", ""), ("source", str(SOURCE_PACKAGE))):
        env = dict(os.environ)
        if path:
            env["PYTHONPATH"] = os.pathsep.join([path, env.get("PYTHONPATH", "")])
        done = subprocess.run([sys.executable, "-c", _FIRST_CALL], capture_output=True, text=True, env=env,
                              cwd=tempfile.gettempdir(), check=True)
        got = json.loads(done.stdout.strip().splitlines()[-1])
        installed = "/install/" in got["file"]
        figures[f"first_call_s_{key}"] = got["s"] if installed == (key == "installed") else None
        figures.setdefault("first_call_files", {})[key] = got["file"]
    return figures


def study_rollout_ratio(repeats: int) -> dict[str, Any]:
    """The 32-draw study of the 5 best candidates and its nominal plan, offline on one process, timed apart:
    time per study rollout over the plan's time per full rollout (its wall time x N / its steps)."""
    sys.path.insert(0, str(SOURCE_PACKAGE))
    from incision_planner.apps.plan import STUDY_CANDIDATES
    from incision_planner.core import fast
    from incision_planner.core.scene import builtin_scene
    from incision_planner.core.search import plan_scene, run_rollouts
    from incision_planner.core.studies.uncertainty import PerturbationModel, run_uncertainty

    scene = builtin_scene()
    model = PerturbationModel.clinical(draws=32, rot_sigma_deg=1.0, trans_sigma_mm=2.0)
    ratios, per_study, per_plan, counted = [], [], [], {"rollouts": 0, "steps": 0}

    def run(jobs: list) -> list:
        results = run_rollouts(jobs, rollout=fast.fast_rollout, processes=1)
        counted["rollouts"], counted["steps"] = len(results), sum(r.steps_done for r in results)
        return results

    fast.warm_up()
    for _ in range(repeats):
        started = time.perf_counter()
        plan = plan_scene(scene, rollout=fast.fast_rollout, processes=1)
        planned = time.perf_counter()
        run_uncertainty(scene, plan, model, limit=STUDY_CANDIDATES, run=run)
        studied = time.perf_counter()
        full_rollouts = sum(c.steps_done for c in plan.candidates) / scene.settings.steps
        per_plan.append((planned - started) / full_rollouts)
        per_study.append((studied - planned) / counted["rollouts"])
        ratios.append(per_study[-1] / per_plan[-1])
    return {"study_rollout_over_plan_rollout": median(ratios),
            "study_rollouts": {"per_study_rollout_s": per_study, "per_full_plan_rollout_s": per_plan,
                               "study_rollouts": counted["rollouts"], "study_steps": counted["steps"],
                               "candidates": STUDY_CANDIDATES, "draws": model.draws, "processes": 1}}


def machine() -> dict[str, Any]:
    """The CPU as numba compiles for it, its vector instruction sets, and the compiler versions."""
    import llvmlite
    import llvmlite.binding as llvm
    import numba

    flags: list[str] = []
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith(("flags", "Features")):
                present = set(line.split(":", 1)[1].split())
                flags = [f for f in _ISA_FLAGS if f in present]
                break
    except OSError:
        pass
    return {"cpu_name": llvm.get_host_cpu_name(), "isa": flags, "numba": numba.__version__,
            "llvmlite": llvmlite.__version__}


def bench_engine(paper_grid: np.ndarray, dense_grid: np.ndarray, repeats: int,
                 log: Callable[[str], None] = print) -> dict[str, Any]:
    """Every key of this module's text; ``paper_grid`` (60, 3) and ``dense_grid`` (K, 3) candidates, base frame."""
    log(f"  today vs {BASELINE_COMMIT}: paper and 2 mm grids, {repeats} interleaved passes each ...")
    rows = side_by_side({"paper_grid": paper_grid, "dense_grid": dense_grid}, repeats)
    report: dict[str, Any] = {"engine_vs_caf4c76": rows}
    if "note" not in rows:
        ratios = {name: row["today_cpu_us_per_step"] / row["caf4c76_cpu_us_per_step"] for name, row in rows.items()}
        report.update({
            "engine_cpu_per_step_paper_grid_over_caf4c76": ratios["paper_grid"],
            "engine_cpu_per_step_dense_grid_over_caf4c76": ratios["dense_grid"],
            "engine_cpu_per_step_over_caf4c76": max(ratios.values()),
            "dense_grid_over_caf4c76": rows["dense_grid"]["today_wall_s"] / rows["dense_grid"]["caf4c76_wall_s"],
        })
    log("  first rollout of a fresh process (installed, source) ...")
    report.update(first_call_s())
    log("  study rollouts against plan rollouts ...")
    report.update(study_rollout_ratio(repeats))
    report["engine_machine"] = machine()
    return report


if __name__ == "__main__":  # the section alone: python scripts/bench_engine.py [repeats]
    sys.path.insert(0, str(SOURCE_PACKAGE))
    sys.path.insert(0, str(ROOT / "scripts"))
    from bench import builtin_scene as _scene
    from bench import dense_grid as _dense

    scene = _scene()
    print(json.dumps(bench_engine(scene.candidates.points, _dense(scene).points,
                                  int(sys.argv[1]) if len(sys.argv) > 1 else 3), indent=2))
