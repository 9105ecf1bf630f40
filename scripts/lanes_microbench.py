#!/usr/bin/env python3
"""Microbenchmark: the scalar ``eval_step`` against ``eval_step_lanes`` on four states of the built-in scene.

Each side runs inside one numba-compiled driver loop (no Python call overhead): N calls of the scalar kernel on
the four states in turn (each state with its own workspace, so its warm start is its own), and N / LANES calls of
the lane kernel on all four at once; same process, interleaved ``--repeats`` times. Prints CPU ns per
candidate-step (this process's CPU time: on a shared machine wall time also counts the time others run) for
both and the ratio (medians), and the wall-time ratio. The states are those of real rollouts: each candidate
stepped ``--step`` steps from its initial configuration by the scalar kernel (semi-implicit Euler, as the
rollout).

    scripts/with_ros_env.sh python scripts/lanes_microbench.py [--calls 20000] [--repeats 5] [--step 200]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np
from numba import literally, njit

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "ros_ws" / "src" / "incision_planner"))

from incision_planner.core import fast_probes
from incision_planner.core import kernels as fk
from incision_planner.core.kernels.lanes import LANES, eval_step_lanes
from incision_planner.core.kernels.workspace import make_lane_workspace
from incision_planner.core.scene import builtin_scene


@njit
def scalar_driver(calls, qs, qds, des, phis, p_cs, Z0s, gains, jR, jt, jax, jtype, n, m, frame_R, frame_t, Ws,
                  out):
    """``calls`` scalar evaluations, state ``i % LANES`` at call i (its own workspace ``Ws[i % LANES]``), the
    chain's ``n, m`` literal as in the rollout kernel."""
    literally(n)
    literally(m)
    acc = 0.0
    for i in range(calls):
        s = i % LANES
        rcm, _, _ = fk.eval_step(qs[s], qds[s], des, phis[s], p_cs[s], Z0s[s], gains, jR, jt, jax, jtype, n,
                                 m, frame_R, frame_t, Ws[s], out)
        acc += rcm
    return acc


@njit
def lanes_driver(calls, q, qd, des, p_c, Z0, gains, jR, jt, jax, jtype, n, frame_R, frame_t, W, out, err, axis):
    """``calls`` lane evaluations of all LANES states."""
    acc = 0.0
    for _ in range(calls):
        eval_step_lanes(q, qd, des, p_c, Z0, gains, jR, jt, jax, jtype, n, frame_R, frame_t, W, out, err, axis)
        acc += err[0, 0]
    return acc


def rollout_states(step: int) -> tuple:
    """Four candidates of the built-in scene (far apart on the grid), each at ``step`` of its rollout:
    the chain's arrays, the desired table, the gains and per candidate ``(q, qd, p_c, Z0)``."""
    scene = builtin_scene()
    arrays, table, gains, states = fast_probes.scalar_states(scene, scene.settings, LANES, step + 1)
    return arrays, table, gains, [(qs[step], qds[step], p_c, Z0) for p_c, Z0, qs, qds in states]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=20000, help="scalar calls per timing (lanes: calls / LANES)")
    parser.add_argument("--repeats", type=int, default=5, help="interleaved timings of each")
    parser.add_argument("--step", type=int, default=200, help="rollout step the four states are taken at")
    args = parser.parse_args()
    if args.calls % LANES or args.calls <= 0:
        print(f"lanes_microbench: --calls must be a positive multiple of {LANES}", file=sys.stderr)
        return 2
    arrays, table, gains, states = rollout_states(args.step)
    chain_args = (arrays.jR, arrays.jt, arrays.jax, arrays.jtype, arrays.n, arrays.frame_R, arrays.frame_t)
    nj = arrays.n + arrays.m
    qs = np.ascontiguousarray(np.stack([s[0] for s in states]))
    qds = np.ascontiguousarray(np.stack([s[1] for s in states]))
    p_cs = np.ascontiguousarray(np.stack([s[2] for s in states]))
    Z0s = np.ascontiguousarray(np.stack([s[3] for s in states]))
    phis = np.full(LANES, args.step, dtype=np.int64)
    Ws = tuple(fk.make_workspace(arrays.n, arrays.m) for _ in range(LANES))
    out = np.zeros(nj)
    lane_des = np.ascontiguousarray(np.repeat(table[args.step][:, None], LANES, axis=1))
    W = make_lane_workspace(arrays.n, arrays.m)
    q, qd = np.ascontiguousarray(qs.T), np.ascontiguousarray(qds.T)
    p_c, Z0 = np.ascontiguousarray(p_cs.T), np.ascontiguousarray(np.moveaxis(Z0s, 0, 2))
    lane_out, err, axis = np.zeros((nj, LANES)), np.zeros((3, LANES)), np.zeros((3, LANES))

    def run_scalar(calls: int) -> tuple[float, float]:
        cpu, wall = time.process_time(), time.perf_counter()
        scalar_driver(calls, qs, qds, table, phis, p_cs, Z0s, gains, *chain_args[:5], arrays.m, *chain_args[5:], Ws,
                      out)
        return time.process_time() - cpu, time.perf_counter() - wall

    def run_lanes(calls: int) -> tuple[float, float]:
        cpu, wall = time.process_time(), time.perf_counter()
        lanes_driver(calls // LANES, q, qd, lane_des, p_c, Z0, gains, *chain_args, W, lane_out, err, axis)
        return time.process_time() - cpu, time.perf_counter() - wall

    print("compiling the drivers ...", flush=True)
    run_scalar(LANES)
    run_lanes(LANES)
    scalar_ns, lanes_ns, wall_ratios = [], [], []
    for k in range(args.repeats):
        s_cpu, s_wall = run_scalar(args.calls)
        l_cpu, l_wall = run_lanes(args.calls)
        scalar_ns.append(s_cpu / args.calls * 1e9)
        lanes_ns.append(l_cpu / args.calls * 1e9)
        wall_ratios.append(l_wall / s_wall)
        print(f"  pair {k + 1}: scalar {scalar_ns[-1]:.0f} ns, lanes {lanes_ns[-1]:.0f} ns CPU per candidate-step "
              f"(wall ratio {wall_ratios[-1]:.3f})", flush=True)
    s_med, l_med = statistics.median(scalar_ns), statistics.median(lanes_ns)
    print(f"scalar eval_step: {s_med:.0f} ns CPU per step (median of {args.repeats})")
    print(f"eval_step_lanes ({LANES} lanes): {l_med:.0f} ns CPU per candidate-step (median of {args.repeats})")
    print(f"ratio lanes / scalar: {l_med / s_med:.3f} CPU, {statistics.median(wall_ratios):.3f} wall (medians)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
