"""planning/diagnostics.py: the statuses from the values, without ROS."""

from __future__ import annotations

import math

from incision_planner.planning.diagnostics import ERROR, OK, WARN, planner_statuses, scorer_status, worker_status

GIB = 1 << 30


def test_a_healthy_planner_and_its_workers_are_ok() -> None:
    statuses = planner_statuses("/planner", 1, 2, 8, True, 10 * GIB, GIB, {"/simulator_1": 0.4, "/w2": 1.0}, 3.0)
    assert [s.level for s in statuses] == [OK, OK, OK]
    assert statuses[0].name == "incision_planner: planner" and statuses[0].hardware_id == "/planner"
    assert "1 plan(s) running, 2 waiting, 2 worker(s)" == statuses[0].message


def test_a_silent_worker_the_recorder_gone_and_a_full_disk_are_named() -> None:
    statuses = planner_statuses("/planner", 0, 0, 8, False, GIB // 2, GIB, {"/simulator_1": 0.4, "/w2": 3.5}, 3.0)
    planner, first, second = statuses
    assert planner.level == ERROR and "recorder is gone" in planner.message and "disk nearly full" in planner.message
    assert first.level == OK and second.level == ERROR and "/w2" in second.name
    assert "no heartbeat for 3.5 s" in second.message


def test_a_disk_under_twice_the_floor_warns_and_no_worker_warns() -> None:
    (planner,) = planner_statuses("/planner", 0, 0, 8, True, 3 * GIB // 2, GIB, {}, 3.0)
    assert planner.level == WARN and "disk nearly full" in planner.message and "no live" in planner.message


def test_worker_and_scorer_statuses() -> None:
    worker = worker_status("/simulator_1", "fast", "ready", 3, math.inf, False, 0)
    assert worker.level == OK and worker.name == "incision_planner: simulator_1"
    assert dict(worker.values)["s since the last job"] == "never"
    assert worker_status("/s", "reference", "unavailable", 0, 1.0, True, 2).level == WARN
    assert dict(scorer_status("/scorer", 3, 32).values)["plans held"] == "3"
