"""The forbidden cloud's region field and the region names through the messages: scene topics, plan scene,
rollout results and candidate scores (real rclpy message types, no graph)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from incision_msgs_py.msg import RegionNames, RolloutJob

from incision_planner.core.metrics import StepSets
from incision_planner.core.model import Outcome, RolloutResult
from incision_planner.core.scene import builtin_scene
from incision_planner.core.search import record_from_rollout
from incision_planner.core.validation import SceneInputError
from incision_planner.ros import topics
from incision_planner.ros.convert import array_to_cloud, cloud_to_array, scene_from_msgs
from incision_planner.ros.messages import (
    make_plan_scene,
    plan_scene_to_core,
    record_to_score,
    rollout_from_result_msg,
    rollout_result_to_msg,
    score_to_record,
)
from incision_planner.ros.scene_bag import scene_messages

POINTS = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [np.nan, 0.0, 0.0], [0.0, 1.0, 0.0]])


@pytest.mark.parametrize(("dtype", "big_endian"), [(np.uint32, False), (np.int16, True), (np.uint8, False)])
def test_the_region_field_is_read_in_any_integer_layout(dtype, big_endian) -> None:
    """Each kept point keeps its own region; the non-finite point and its index are dropped together."""
    msg = array_to_cloud(POINTS, "base", extra_fields={"region": np.array([0, 2, 1, 1], dtype=dtype)},
                         field_order=["region", "z", "x", "y"], big_endian=big_endian, dtype=np.float64)
    cloud = cloud_to_array(msg, "forbidden")
    np.testing.assert_array_equal(cloud.points, POINTS[[0, 1, 3]])
    np.testing.assert_array_equal(cloud.regions, [0, 2, 1])


def test_a_cloud_without_the_field_has_no_regions_and_a_bad_field_is_named() -> None:
    assert cloud_to_array(array_to_cloud(POINTS[:2], "base"), "forbidden").regions.size == 0
    floats = array_to_cloud(POINTS[:2], "base", extra_fields={"region": np.array([0.0, 1.0], np.float32)})
    with pytest.raises(SceneInputError, match=r"forbidden.fields\[3\] \('region'\).datatype: 7 \(FLOAT32\) is not "
                                              r"an integer type"):
        cloud_to_array(floats, "forbidden")
    negative = array_to_cloud(POINTS[:2], "base", extra_fields={"region": np.array([0, -1], np.int8)})
    with pytest.raises(SceneInputError, match=r"region index -1: indices are >= 0"):
        cloud_to_array(negative, "forbidden")


def _named_scene():
    scene = builtin_scene()
    regions = (np.arange(len(scene.forbidden)) % 3).astype(np.int64)
    return replace(scene, forbidden_regions=regions, region_names=("liver", "vessel", "bowel"))


def test_the_scene_topics_carry_the_regions_and_their_names() -> None:
    """scene_messages (the scene publisher's and the scene bag's) -> scene_from_msgs (the planner's intake)."""
    assert [t.name for t in topics.SCENE_INPUTS] == [  # the order the planner unpacks them in
        topics.SCENE_FORBIDDEN, topics.SCENE_TUMOUR, topics.SCENE_PATH, topics.SCENE_CANDIDATES,
        topics.SCENE_FORBIDDEN_REGIONS]
    scene = _named_scene()
    msgs = dict(scene_messages(scene, None, candidates=False))
    assert isinstance(msgs[topics.SCENE_FORBIDDEN_REGIONS], RegionNames)
    received = scene_from_msgs(scene, msgs[topics.SCENE_FORBIDDEN], msgs[topics.SCENE_TUMOUR],
                               msgs[topics.SCENE_PATH], None, msgs[topics.SCENE_FORBIDDEN_REGIONS]).scene
    np.testing.assert_array_equal(received.forbidden_regions, scene.forbidden_regions)
    assert received.region_names == scene.region_names and received.region_of(4) == "vessel"
    plain = dict(scene_messages(builtin_scene(), None))
    assert topics.SCENE_FORBIDDEN_REGIONS not in plain  # nothing to name: the topics of before


def test_the_plan_scene_carries_the_regions_to_the_workers() -> None:
    scene = _named_scene()
    msg = make_plan_scene("p", scene.frame_id, scene.forbidden, scene.tumour_center, scene.tumour_radius,
                          scene.path_poses, scene.duration, scene.settings, scene.weights, False, 1,
                          regions=scene.forbidden_regions, region_names=scene.region_names)
    worker_scene, _ = plan_scene_to_core(msg)
    np.testing.assert_array_equal(worker_scene.forbidden_regions, scene.forbidden_regions)
    assert worker_scene.region_names == ("liver", "vessel", "bowel")
    # a plan scene that names its cloud's carrier: the worker's cached cloud and regions
    shared, _ = plan_scene_to_core(msg, scene.forbidden[:5], scene.forbidden_regions[:5])
    assert [shared.region_of(k) for k in range(5)] == ["liver", "vessel", "bowel", "liver", "vessel"]


def test_the_result_and_the_score_name_the_region() -> None:
    result = RolloutResult(point=np.zeros(3), outcome=Outcome.VIOLATES_FORBIDDEN_REGION, reason_text="step 0: ...",
                           steps_done=0, sets=StepSets.empty(), max_rcm_error_m=0.0, max_tip_error_m=0.0,
                           max_orientation_error_rad=0.0, min_forbidden_distance_m=0.001, q0=None,
                           times=np.zeros(0), joint_positions=np.zeros((0, 9)), forbidden_region="vessel")
    job = RolloutJob(plan_id="p", job_id=0, candidate_id=4)
    back = rollout_from_result_msg(rollout_result_to_msg(job, "w", result))
    assert back.forbidden_region == "vessel"
    record = record_from_rollout(4, (1, 2), back, builtin_scene().weights)
    score = record_to_score(record)
    assert score.forbidden_region == "vessel" and score_to_record(score).forbidden_region == "vessel"


def test_the_planner_s_intake_runs_the_placement_check() -> None:
    """scene_from_msgs (what the planner does first on a call) refuses a scene whose path the arm cannot reach,
    with the offline plan's text: the scene topics 3 m off in y, the planner's scene file (the built-in) as base."""
    scene = builtin_scene()
    offset = np.array([0.0, 3.0, 0.0])
    poses = scene.path_poses.copy()
    poses[:, :3] += offset
    moved = replace(scene, forbidden=scene.forbidden + offset, tumour_cloud=scene.tumour_cloud + offset,
                    path_poses=poses)
    msgs = dict(scene_messages(moved, None))
    with pytest.raises(SceneInputError, match=r"^path: scene looks misplaced: the path is \d+ mm from the arm's "
                                              r"shoulder, beyond its reach of 1138 mm"):
        scene_from_msgs(scene, msgs[topics.SCENE_FORBIDDEN], msgs[topics.SCENE_TUMOUR], msgs[topics.SCENE_PATH])
