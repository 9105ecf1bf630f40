"""The scorer's CPU time per result: a real ScorerNode fed a synthetic plan in-process (no other process).

One plan of ``candidates`` feasible results of ``steps`` steps, each with its job, fed to the node's callbacks on
a synthetic clock (one result every ``spacing_s`` s, so its interim publications come as often as in a graph
whose workers deliver at that rate); the CPU time (s) of the feed divided by the results.
``python -m incision_planner.apps.bench_scorer 60 1000 10000`` prints the figures.
"""

from __future__ import annotations

import argparse
import json
import time
import uuid
from collections.abc import Iterator

import numpy as np
import rclpy
from incision_msgs_py.msg import PlannerSession, RolloutResult

from ..core.metrics import CostWeights, metric_table, weight_defaults
from ..core.model import Outcome, SimulationSettings
from ..ros.messages import make_job, make_plan_scene, point_msg, set_sets
from ..ros.scorer_node import ScorerNode

_WORKER = "/simulator_1"


class _Clock:
    """A synthetic monotonic clock (s) the node reads instead of time.monotonic."""

    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def _results(plan_id: str, session_id: str, points: np.ndarray, steps: int, seed: int) -> Iterator[RolloutResult]:
    """A feasible result per candidate: each metric set ``steps`` random values at or above its minimum."""
    rng = np.random.default_rng(seed)
    for k, point in enumerate(points):
        msg = RolloutResult(plan_id=plan_id, job_id=k, worker=_WORKER, candidate_id=k, session_id=session_id,
                            reason=int(Outcome.FEASIBLE), steps_done=steps)
        msg.index = [k, 0]
        msg.point = point_msg(point)
        set_sets(msg, {m.set_name: m.minimum + rng.random(steps) for m in metric_table()})
        msg.max_rcm_error_m = msg.max_tip_error_m = msg.min_forbidden_distance_m = 0.001
        msg.joint_limit_margin_rad = msg.joint_velocity_margin_rad_s = 0.1
        yield msg


def scorer_cpu_per_result(candidates: int, steps: int = 200, spacing_s: float = 0.005, seed: int = 0,
                          domain_id: int | None = None) -> float:
    """CPU time (s, this process, every thread) the scorer spends per result of a ``candidates``-candidate plan."""
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id)
    try:
        node = ScorerNode(context=context)
        clock = _Clock()
        node.monotonic = clock
        session_id, plan_id = uuid.uuid4().hex, "bench_plan"
        node._on_planner_session(PlannerSession(session_id=session_id))
        points = np.random.default_rng(seed).uniform(-0.1, 0.1, (candidates, 3))
        scene = make_plan_scene(plan_id, "world", np.zeros((1, 3)), np.zeros(3), 0.01, np.zeros((2, 7)), 1.0,
                                SimulationSettings(steps=steps), CostWeights(**weight_defaults()), False,
                                candidates)
        scene.session_id = session_id
        scene.candidates = [point_msg(p) for p in points]
        node._on_plan_scene(scene)
        results = list(_results(plan_id, session_id, points, steps, seed))  # built before the clock starts
        jobs = [make_job(plan_id, k, _WORKER, 0, k, (k, 0), points[k]) for k in range(candidates)]
        for job in jobs:
            job.session_id = session_id
        started = time.process_time()
        for job, result in zip(jobs, results, strict=True):
            clock.now += spacing_s
            node._on_job(job)
            node._on_result(result)
        cpu = time.process_time() - started
        scored = node.score(plan_id)
        if scored is None or len(scored[0]) != candidates:
            raise RuntimeError(f"the scorer scored {0 if scored is None else len(scored[0])} of {candidates}")
        node.destroy_node()
        return cpu / candidates
    finally:
        rclpy.try_shutdown(context=context)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sizes", nargs="*", type=int, default=[60, 1000, 10000], help="candidates per plan")
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--profile", action="store_true", help="cProfile the largest size, top 25 by cumulative")
    args = parser.parse_args(argv)
    if args.profile:
        import cProfile
        import pstats

        profiler = cProfile.Profile()
        profiler.runcall(scorer_cpu_per_result, max(args.sizes), args.steps)
        pstats.Stats(profiler).sort_stats("cumulative").print_stats(25)
        return 0
    print(json.dumps({n: scorer_cpu_per_result(n, args.steps) for n in args.sizes}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
