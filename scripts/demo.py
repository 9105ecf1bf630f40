"""The main job on the built-in nephrectomy scene, through the ROS graph (what `make demo` runs).

Starts planner + 2 simulators + scorer (the installed executables, config/ YAML), replays bags/nephrectomy_scene
into them (the replay holds its publishers until the planner's scene status shows the scene), calls PlanIncision
with recording on, prints the optimum and the table, writes OUT/plan.json and the bag as OUT/bag/plan_<...>/, and
stops every process. ``--scene DIR`` plans any scene directory instead (published by the
scene publisher node); ``--namespace /or2`` runs the graph and its clients in that ROS namespace.

    scripts/with_ros_env.sh python scripts/demo.py OUT [--workers 2] [--steps N] [--engine fast|reference]
                                                   [--scene DIR] [--namespace NS]
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

from incision_planner.apps.local_graph import LocalGraph, executable
from incision_planner.bag.reader import bag_info

ROOT = Path(__file__).resolve().parent.parent
SCENE_BAG = ROOT / "bags" / "nephrectomy_scene"


#: s; how long the scene hand-over may take (the planner's scene status confirms it), and the call's wait for it
SCENE_WAIT_S = 180


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("out", type=Path)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--steps", type=int, default=0, help="override N (0 = the scene's 5000)")
    parser.add_argument("--engine", default="fast", choices=("fast", "reference"))
    parser.add_argument("--scene", type=Path, help="plan this scene directory (published by scene_publisher)")
    parser.add_argument("--namespace", default="", help="the graph's ROS namespace, e.g. /or2 (default: root)")
    args = parser.parse_args()
    in_namespace = ["-r", f"__ns:={args.namespace}"] if args.namespace else []  # the clients' ROS arguments
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    for stale in (out / "bag").glob("plan_*"):
        subprocess.run(["rm", "-rf", str(stale)], check=True)

    started = time.monotonic()
    planner_params = [f"bag_dir:={out / 'bag'}"] + ([f"steps:={args.steps}"] if args.steps else [])
    if args.scene:
        scene = json.loads((args.scene / "scene.json").read_text())
        radius = float(scene.get("tumour", {}).get("radius", 0.0))
        planner_params += [f"scene_file:={args.scene.resolve()}", f"tumour_radius:={radius!r}"]
    graph = LocalGraph(workers=args.workers, log_dir=out / "logs", planner_params=planner_params,
                       simulator_params=[f"engine:={args.engine}"], namespace=args.namespace)
    graph.start()
    publisher = None
    try:
        if args.scene:
            # Latched: the planner gets the scene whenever it subscribes; the publisher lives until the end.
            publisher = subprocess.Popen([str(executable("scene_publisher")), "--ros-args", "-p",
                                          f"scene:={args.scene.resolve()}", *in_namespace])
        else:
            # Replay the recorded scene (latched); it holds its publishers until the planner reports the scene.
            subprocess.run([str(executable("replay")), str(SCENE_BAG), "--wait-scene", str(SCENE_WAIT_S),
                            *(["--ros-args", *in_namespace] if in_namespace else [])], check=True,
                           timeout=SCENE_WAIT_S + 60)
        graph.check_alive()
        ready = time.monotonic()
        # The recording root is OUT/bag (the planner's bag_dir): no --bag-dir, the bag is OUT/bag/plan_<...>
        client = subprocess.run(
            [str(executable("plan_client")), "--json", str(out / "plan.json"), "--record", "--wait-service", "60",
             "--wait-scene", str(SCENE_WAIT_S), "--wait-bag",
             *(["--ros-args", *in_namespace] if in_namespace else [])],
            timeout=3600,
        )
        done = time.monotonic()
    finally:
        if publisher is not None:
            publisher.send_signal(signal.SIGINT)
            publisher.wait(timeout=30)
        codes = graph.stop()
    plan = json.loads((out / "plan.json").read_text()) if (out / "plan.json").exists() else {}
    print(f"\nstart-up (processes, scene replay): {ready - started:.1f} s; plan_client: {done - ready:.1f} s")
    nan = float("nan")
    print(f"planning time (the planner's): {plan.get('wall_time_s', nan):.2f} s; call (request to answer): "
          f"{plan.get('call_s', nan):.2f} s; bag closed: {plan.get('bag_closed_s', nan):.2f} s and report written: "
          f"{plan.get('report_closed_s', nan):.2f} s after the request")
    if plan.get("bag_path"):
        bag = Path(plan["bag_path"])
        shown = bag.relative_to(Path.cwd()) if bag.is_relative_to(Path.cwd()) else bag
        info = bag_info(bag)
        print(f"bag {shown}: {info.size_bytes / 1e6:.2f} MB, {info.message_count} messages")
        for record in info.topics:
            print(f"  {record.name:45s} {record.type_name:40s} {record.message_count:6d}")
    print(f"processes stopped: {codes}")
    if any(code not in (0, None) for code in codes.values()):
        print("demo: a process did not stop cleanly (see the logs in the output directory)", file=sys.stderr)
        return 1
    return client.returncode


if __name__ == "__main__":
    raise SystemExit(main())
