"""Write the built-in nephrectomy scene as a small MCAP bag of the three scene topics (bags/nephrectomy_scene).

    scripts/with_ros_env.sh python scripts/make_scene_bag.py [--out bags/nephrectomy_scene]

Clouds are written as float64 PointCloud2 so a plan of the replayed bag sees exactly the numbers of the
built-in scene (float32 would round them by ~1e-8 m); the path is the scene's PoseArray of tool-tip poses.
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

import numpy as np
from builtin_interfaces.msg import Time

from incision_planner.bag.writer import BagWriter
from incision_planner.core.scene import builtin_scene
from incision_planner.ros import topics
from incision_planner.ros.convert import array_to_cloud, array_to_pose_array

# A fixed recording time, so the bag is byte-for-byte reproducible.
START_NS = 1_767_225_600_000_000_000  # 2026-01-01T00:00:00Z


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("bags/nephrectomy_scene"))
    out = parser.parse_args().out
    if out.exists():
        shutil.rmtree(out)
    scene = builtin_scene()
    stamp = Time(sec=START_NS // 1_000_000_000, nanosec=0)
    messages = [
        (topics.SCENE_FORBIDDEN, array_to_cloud(scene.forbidden, scene.frame_id, stamp, dtype=np.float64)),
        (topics.SCENE_TUMOUR, array_to_cloud(scene.tumour_cloud, scene.frame_id, stamp, dtype=np.float64)),
        (topics.SCENE_PATH, array_to_pose_array(scene.path_poses, scene.frame_id, stamp)),
    ]
    with BagWriter(out) as bag:
        bag.set_custom_data("scene", scene.name + " (synthetic)")
        for offset, (topic, msg) in enumerate(messages):
            bag.add_topic(topic, f"{type(msg).__module__.split('.')[0]}/msg/{type(msg).__name__}", latched=True)
            bag.write_message(topic, msg, START_NS + offset * 1_000_000)
    print(f"wrote {out}: {', '.join(t for t, _ in messages)}")


if __name__ == "__main__":
    main()
