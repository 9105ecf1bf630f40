"""Defect 8 (issue 13): an unchanged forbidden cloud is sent with one plan scene in a topic history's depth."""

from __future__ import annotations

import numpy as np
import pytest

from incision_planner.planning.cloud_sharing import CloudSharing


def test_an_unchanged_cloud_is_carried_once_per_history_depth() -> None:
    depth = 4
    sharing = CloudSharing(depth)
    cloud = np.arange(12.0).reshape(4, 3)
    sources = [sharing.source_for(f"p{k}", cloud) for k in range(9)]
    # carrier p0, then depth - 1 plans naming it; p4 carries again (p0 would be depth messages back), and so on
    assert sources == ["", "p0", "p0", "p0", "", "p4", "p4", "p4", ""]
    # every named carrier is at most depth - 1 messages back: a late subscriber's history of depth holds it
    for k, source in enumerate(sources):
        if source:
            assert 1 <= k - int(source[1:]) <= depth - 1


def test_a_changed_cloud_is_sent_and_an_equal_copy_is_shared() -> None:
    sharing = CloudSharing(16)
    cloud = np.arange(12.0).reshape(4, 3)
    assert sharing.source_for("a", cloud) == ""
    assert sharing.source_for("b", cloud.copy()) == "a"  # equal values, another array: still the same cloud
    moved = cloud + np.array([0.0, 0.0, 1e-9])
    assert sharing.source_for("c", moved) == ""  # any change: the new cloud goes with its plan
    assert sharing.source_for("d", moved[:3]) == ""  # another shape
    assert sharing.source_for("e", moved[:3]) == "d"


def test_a_depth_of_one_sends_every_cloud() -> None:
    sharing = CloudSharing(1)
    cloud = np.zeros((2, 3))
    assert [sharing.source_for(str(k), cloud) for k in range(3)] == ["", "", ""]
    with pytest.raises(ValueError, match="depth"):
        CloudSharing(0)
