"""Write the built-in nephrectomy scene as a small MCAP bag of the three scene topics (bags/nephrectomy_scene).

    scripts/with_ros_env.sh python scripts/make_scene_bag.py [--out bags/nephrectomy_scene]

Clouds are written as float64 PointCloud2 so a plan of the replayed bag sees exactly the numbers of the
built-in scene (float32 would round them by ~1e-8 m); the path is the scene's PoseArray of tool-tip poses.
The messages and the bag come from incision_planner.ros.scene_bag (shared with `incision_scene build`).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from incision_planner.core.scene import builtin_scene
from incision_planner.ros.scene_bag import write_scene_bag


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("bags/nephrectomy_scene"))
    out = parser.parse_args().out
    scene = builtin_scene()
    written = write_scene_bag(out, scene, scene.name + " (synthetic)")
    print(f"wrote {out}: {', '.join(written)}")


if __name__ == "__main__":
    main()
