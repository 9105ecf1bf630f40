"""Run planner + N simulator workers + scorer in the foreground until Ctrl-C (`make graph`).

    scripts/with_ros_env.sh python scripts/run_graph.py [--workers 2] [--engine fast|reference] [--steps N]
                                                        [--namespace /or2]
"""

from __future__ import annotations

import argparse
import signal
import time
from pathlib import Path

from incision_planner.apps.local_graph import LocalGraph


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--engine", default="fast", choices=("fast", "reference"))
    parser.add_argument("--steps", type=int, default=0)
    parser.add_argument("--logs", type=Path, default=Path("out/graph_logs"))
    parser.add_argument("--namespace", default="", help="the graph's ROS namespace, e.g. /or2 (default: root)")
    args = parser.parse_args()
    graph = LocalGraph(workers=args.workers, log_dir=args.logs,
                       planner_params=[f"steps:={args.steps}"] if args.steps else [],
                       simulator_params=[f"engine:={args.engine}"], namespace=args.namespace)
    stop = False

    def request_stop(*_: object) -> None:
        nonlocal stop
        stop = True

    signal.signal(signal.SIGINT, request_stop)
    signal.signal(signal.SIGTERM, request_stop)
    graph.start()
    where = f" in namespace {args.namespace}" if args.namespace else ""
    print(f"graph running{where} ({args.workers} workers, logs in {args.logs}); `make plan-client` to plan "
          f"(the same NAMESPACE); Ctrl-C stops")
    try:
        while not stop:
            graph.check_alive()
            time.sleep(0.5)
    finally:
        print(f"stopped: {graph.stop()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
