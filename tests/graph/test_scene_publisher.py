"""The scene publisher node publishes a scene directory and the graph plans it (one short graph test).

A scene built by core.clinical from small files (the vessel of the clinical example as a mesh, 4 port sites),
written with write_scene, published by ``scene_publisher -p scene:=DIR``; a planner + 1 worker + scorer plan it
(30 steps): the answer is the offline plan of the same scene directory, and names the region of each violation.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import time
from pathlib import Path

import pytest
from graph_helpers import Client, graph_env, private_domain
from test_clinical import _spec, inputs  # noqa: F401  (the module fixture of the clinical files)

from incision_planner.apps.local_graph import LocalGraph, executable
from incision_planner.core.clinical.build import build_scene
from incision_planner.core.engines import rollout_engine
from incision_planner.core.model import Outcome
from incision_planner.core.scene import apply_overrides, load_scene, write_scene
from incision_planner.core.search import plan_scene
from incision_planner.ros import topics

pytestmark = pytest.mark.graph  # every test here starts the local graph or nodes

STEPS = 30


def test_scene_publisher_publishes_a_scene_directory_that_the_graph_plans(inputs: Path, tmp_path: Path) -> None:  # noqa: F811
    scene_dir = tmp_path / "scene"
    write_scene(scene_dir, build_scene(_spec(inputs, "vessel.stl")).scene)
    offline = plan_scene(apply_overrides(load_scene(scene_dir), steps=STEPS), rollout=rollout_engine("fast"))

    domain = private_domain()
    env = graph_env(domain)
    graph = LocalGraph(workers=1, log_dir=tmp_path / "logs", env=env,
                       planner_params=[f"steps:={STEPS}", f"scene_file:={scene_dir}", "tumour_radius:=0.01"])
    graph.start()
    log = (tmp_path / "logs" / "publisher.log").open("w")
    publisher = subprocess.Popen([str(executable("scene_publisher")), "--ros-args", "-p", f"scene:={scene_dir}"],
                                 stdout=log, stderr=subprocess.STDOUT, env={**os.environ, **env})
    client = Client(domain)
    try:
        planner_log = tmp_path / "logs" / "planner.log"
        wanted = {topics.qualified(topic.name) for topic in topics.SCENE_INPUTS}  # logged as on the graph
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            seen = set(re.findall(r"received (\S+)$", planner_log.read_text(errors="replace"), re.MULTILINE))
            if wanted <= seen:
                break
            time.sleep(0.5)
        assert wanted <= seen, f"the planner received only {seen}"
        answer = client.call(timeout_s=600)
    finally:
        client.close()
        publisher.send_signal(signal.SIGINT)
        assert publisher.wait(timeout=30) == 0
        codes = graph.stop()
    assert answer.success, answer.message
    assert all(code in (0, None) for code in codes.values()), codes
    assert answer.optimal_candidate_id == offline.optimal_id
    feasible = {c.candidate_id for c in answer.candidates if c.feasible}
    assert feasible == {r.candidate_id for r in offline.candidates if r.feasible}
    assert answer.f == pytest.approx(offline.optimal.cost.f, rel=1e-9)
    # the scene names its region (`--forbidden vessel=...`): the scores say which region a violation touched
    scores = {c.candidate_id: c for c in answer.candidates}
    assert any(r.outcome is Outcome.VIOLATES_FORBIDDEN_REGION for r in offline.candidates)
    for record in offline.candidates:
        violates = record.outcome is Outcome.VIOLATES_FORBIDDEN_REGION
        assert record.forbidden_region == ("vessel" if violates else "")
        assert scores[record.candidate_id].forbidden_region == record.forbidden_region
