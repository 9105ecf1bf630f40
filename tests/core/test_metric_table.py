"""The metric table drives everything: a metric added through it (no other file) reaches the offline plan.json,
the service's answer and the re-score of the plan's bag; and the settings message mirrors the settings value.

The toy metric is a constant set, ``k_one = 1`` at every step, in a term of its own ``F_one`` weighted by
``w_one`` with DIVIDE weighting: by eq 22's form ``F_one = (max^2 + mean^2) / w_one = 2 / w_one`` for every
feasible candidate, and ``F`` grows by exactly that.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from incision_planner.core import metrics
from incision_planner.core.model import SimulationSettings

ROOT = Path(__file__).resolve().parents[2]
W_ONE = 4.0
PLUGIN = textwrap.dedent(f"""
    import numpy as np
    from incision_planner.core.metrics import Metric, Weighting, register_metric

    register_metric(Metric("k_one", "F_one", "constant (test)", "w_one", {W_ONE}, Weighting.DIVIDE,
                           "one at every step", "1", from_trace=lambda trace: np.ones(len(trace.times))))
""")
STEPS, DT = 200, 0.01
GRID = "--grid=-0.29,-0.0944,0.75:0.01:2-3:3-4"  # 4 feasible candidates of the built-in scene (offline plan)


def plugin_env(tmp_path: Path) -> dict[str, str]:
    (tmp_path / "toy_metric.py").write_text(PLUGIN)
    path = os.pathsep.join(filter(None, [str(tmp_path), os.environ.get("PYTHONPATH", "")]))
    return {**os.environ, "PYTHONPATH": path, metrics.PLUGINS_ENV: "toy_metric"}


def check_rows(rows: list[dict], w_one: float) -> None:
    feasible = [r for r in rows if r["feasible"]]
    assert feasible, "the toy plan must have feasible candidates"
    for row in feasible:
        assert row["F_one"] == pytest.approx(2.0 / w_one, rel=1e-15)
        assert row["F"] == pytest.approx(row["F_f"] + row["F_delta"] + row["F_kappa"] + row["F_one"], rel=1e-12)


def test_cost_sums_the_table_terms_with_a_registered_metric(monkeypatch: pytest.MonkeyPatch) -> None:
    """In process: a registered row adds its set, weight and term; the paper's terms are untouched."""
    monkeypatch.setattr(metrics, "_table", list(metrics.METRICS))
    base_sets = metrics.StepSets(k_c=[1.0, 3.0], k_tau=[0.0, 2.0], k_a=[0.0, 1.0], k_delta=[0.0, 0.001],
                                 k_kappa=[2.0, 4.0])
    base = metrics.cost_terms(base_sets, metrics.CostWeights())
    metrics.register_metric(metrics.Metric("k_one", "F_one", "constant", "w_one", W_ONE, metrics.Weighting.DIVIDE,
                                           "one", "1", from_trace=lambda trace: np.ones(len(trace.times))))
    assert metrics.term_names() == ("F_f", "F_delta", "F_kappa", "F_one")
    assert metrics.CostWeights().w_one == W_ONE
    trace = metrics.StepTrace(times=np.array([0.0, 0.01]), link_points=np.zeros((2, 4, 3)), p_c=np.zeros(3))
    sets = metrics.StepSets.of_rollout(np.array([[1.0, 0, 0, 0, 0, 0], [3.0, 2.0, 0, 0, 1.0, 0]]),
                                       [0.0, 0.001], [2.0, 4.0], trace)
    terms = metrics.cost_terms(sets, metrics.CostWeights(w_one=2.0))
    assert terms.terms["F_one"] == 1.0  # (1 + 1) / 2
    assert (terms.f_f, terms.f_delta, terms.f_kappa) == (base.f_f, base.f_delta, base.f_kappa)
    assert terms.f == base.f + 1.0
    with pytest.raises(ValueError, match="sets: no 'k_one' set"):
        metrics.cost_terms(base_sets, metrics.CostWeights())


def test_settings_message_mirrors_the_settings_value() -> None:
    """SimulationSettings.msg holds the dataclass field by field, nested values included, so it cannot drift."""
    from incision_msgs_py.msg import SimulationSettings as SettingsMsg

    from incision_planner.ros.messages import settings_from_msg, settings_to_msg

    def fields_of(value: object) -> dict:
        return {f.name: (fields_of(getattr(value, f.name)) if dataclasses.is_dataclass(getattr(value, f.name))
                         else None) for f in dataclasses.fields(value)}

    def msg_fields(msg: object) -> dict:
        return {name: (msg_fields(getattr(msg, name)) if hasattr(getattr(msg, name), "get_fields_and_field_types")
                       else None) for name in msg.get_fields_and_field_types()}

    settings = SimulationSettings()
    assert fields_of(settings) == msg_fields(SettingsMsg())
    changed = dataclasses.replace(settings, steps=123, dt=0.004, seed_q=tuple(np.linspace(-1, 1, 9)))
    assert settings_from_msg(settings_to_msg(changed)) == changed


@pytest.mark.graph
def test_a_metric_added_through_the_table_reaches_plan_json_service_and_bag(tmp_path: Path) -> None:
    """The toy metric as a plugin module (the table's extension point), nothing else changed: the offline CLI
    (reference engine), a real graph (planner, a fast-engine worker, scorer over DDS) with a recorded plan, and
    the bag's offline re-score."""
    env = plugin_env(tmp_path)
    out = tmp_path / "offline.json"
    cli = subprocess.run(
        [sys.executable, "-m", "incision_planner.cli", "--steps", str(STEPS), "--dt", str(DT), GRID, "--engine",
         "reference", "--processes", "1", "--quiet", "--json", str(out)],
        env=env, capture_output=True, text=True, timeout=300, cwd=ROOT,
    )
    assert cli.returncode == 0, cli.stderr
    offline = json.loads(out.read_text())
    check_rows(offline["candidates"], W_ONE)
    assert offline["optimal"]["F_one"] == pytest.approx(2.0 / W_ONE)

    from graph_helpers import RECORDING_ROOT, Client, graph_env, private_domain
    from incision_msgs_py.msg import GridSpec
    from incision_msgs_py.srv import PlanIncision

    from incision_planner.apps.local_graph import LocalGraph, executable
    from incision_planner.core.scene import builtin_scene
    from incision_planner.ros.messages import plan_json_from_scores

    scene = builtin_scene()
    scene = dataclasses.replace(scene, settings=dataclasses.replace(scene.settings, steps=STEPS, dt=DT))
    domain = private_domain()
    graph_environment = {**graph_env(domain), "PYTHONPATH": env["PYTHONPATH"], metrics.PLUGINS_ENV: "toy_metric"}
    graph = LocalGraph(workers=1, log_dir=tmp_path / "logs",
                       planner_params=[f"steps:={STEPS}", f"dt:={DT}", RECORDING_ROOT],
                       simulator_params=["engine:=fast"], env=graph_environment)
    graph.start()
    client = Client(domain)
    try:
        client.publish_scene(scene)
        client.wait_for_planner_scene()
        client.wait_for_workers({"/simulator_1"})
        request = PlanIncision.Request(use_grid=True, record=True, bag_dir=str(tmp_path / "bags"))
        request.grid = GridSpec(step=0.01, i_min=2, i_max=3, j_min=3, j_max=4)
        request.grid.origin.x, request.grid.origin.y, request.grid.origin.z = -0.29, -0.0944, 0.75
        request.grid.axis_1.y = request.grid.axis_2.z = 1.0
        response = client.call(request, timeout_s=300)
        client.wait_for_recording(response.plan_id)
    finally:
        client.close()
        graph.stop()
    assert response.success, response.message
    assert list(response.term_names) == ["F_f", "F_delta", "F_kappa", "F_one"]
    assert response.term_values[3] == pytest.approx(2.0 / W_ONE)
    service = plan_json_from_scores(response.candidates, response.optimal_candidate_id, {}, 0.0)
    check_rows(service["candidates"], W_ONE)
    for got, want in zip(service["candidates"], offline["candidates"], strict=True):
        assert got["F"] == pytest.approx(want["F"], rel=1e-9) if want["F"] is not None else got["F"] is None

    rescored = tmp_path / "rescored.json"
    run = subprocess.run([str(executable("rescore")), response.bag_path, "--weight", "w_one=1", "--json",
                          str(rescored)], env=env, capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stdout + run.stderr
    check_rows(json.loads(rescored.read_text())["candidates"], 1.0)
