"""The studies through the ROS graph (planning/study_driver.py): the same uncertainty study as offline, with one
worker and with two; its draws recorded in the bag without their joint states; a study beyond
``max_study_draws`` or with a bad sigma refused naming the field; ``plan_client --json`` (clinical flags) writes
the same study in plan.json's schema. One graph for the module (a graph start costs ~10 s): it starts with one
worker, the second joins for the last call.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
from dataclasses import replace

import pytest
from geometry_msgs.msg import Point, Vector3
from graph_helpers import RECORDING_ROOT, Client, graph_env, private_domain
from plan_schema import validate_plan
from rosbags.highlevel import AnyReader

from incision_planner.apps.local_graph import LocalGraph
from incision_planner.core.engines import rollout_engine
from incision_planner.core.model import recorded_states
from incision_planner.core.plan_document import plan_to_json, with_studies
from incision_planner.core.scene import builtin_scene
from incision_planner.core.search import plan_scene, run_rollouts
from incision_planner.core.studies.bases import base_grid, run_bases
from incision_planner.core.studies.convergence import run_convergence
from incision_planner.core.studies.uncertainty import PerturbationModel, run_uncertainty
from incision_planner.core.studies.weights import weight_sensitivity
from incision_planner.ros import topics
from incision_planner.ros.convert import scene_from_msgs
from incision_planner.ros.messages import base_pose_to_msg, settings_from_msg, weights_from_msg

pytestmark = pytest.mark.graph  # every test here starts the local graph or nodes

STEPS, DT = 1000, 0.01  # the whole 10 s path, as tests/graph/test_graph.py
PLANNER = [f"steps:={STEPS}", f"dt:={DT}", RECORDING_ROOT, "max_study_draws:=100"]
# Four candidates of the paper's grid around its optimum (the built-in scene's [2, 3] and [2, 4]), 6 draws each
I_RANGE, J_RANGE = (2, 3), (3, 4)
# 4 mm: some draws of the candidates nearest the forbidden region are infeasible (the robust rule has a choice)
BASES = "0,0,0;0.02,0,0;3,0,0"  # the plan's own base, 2 cm along x, and one out of reach
MODEL = PerturbationModel.clinical(draws=6, rot_sigma_deg=1.0, trans_sigma_mm=4.0, tumour_shift_sigma_mm=1.0, seed=7)


def _scene():
    scene = builtin_scene()
    grid = replace(scene.grid, i_range=I_RANGE, j_range=J_RANGE)
    return replace(scene.with_candidates(grid.candidates(), grid),
                   settings=replace(scene.settings, steps=STEPS, dt=DT))


def _request(**fields):
    from incision_msgs_py.srv import PlanIncision

    grid = _scene().grid
    request = PlanIncision.Request(use_grid=True)
    for name in ("origin", "axis_1", "axis_2"):
        x, y, z = getattr(grid, name)
        setattr(request.grid, name, Vector3(x=x, y=y, z=z) if name != "origin" else Point(x=x, y=y, z=z))
    request.grid.step = grid.step
    (request.grid.i_min, request.grid.i_max), (request.grid.j_min, request.grid.j_max) = I_RANGE, J_RANGE
    request.uncertainty_draws = MODEL.draws
    request.reg_rot_sigma_rad, request.reg_trans_sigma_m = math.radians(1.0), 4.0e-3  # MODEL's, in SI
    request.tumour_shift_sigma_m, request.study_seed = 1.0e-3, MODEL.seed
    request.study_candidates = 0  # every candidate the anatomy can change
    request.weight_sensitivity = True
    request.bases = [base_pose_to_msg(b) for b in base_grid(BASES)]
    for name, value in fields.items():
        setattr(request, name, value)
    return request


@pytest.fixture(scope="module")
def offline(graph):
    """The offline plan and studies of the same scene (the workers' engine), the oracle of the graph: the scene
    as the planner makes it of the published messages (its tumour centre, the default rotation centre, is the
    sphere enclosing the tumour cloud, as scene.json's own centre is only to the last bits)."""
    _, _, published = graph
    received = scene_from_msgs(_scene(), published[topics.SCENE_FORBIDDEN], published[topics.SCENE_TUMOUR],
                               published[topics.SCENE_PATH])
    scene = received.scene
    fast = rollout_engine("fast")
    plan = plan_scene(scene, rollout=fast, processes=1)
    study = run_uncertainty(scene, plan, MODEL, run=lambda jobs: run_rollouts(jobs, rollout=fast, processes=2))
    intervals = [i.to_json() for i in weight_sensitivity(plan.candidates, plan.weights, (0.1, 10.0))]
    bases = run_bases(scene, base_grid(BASES), run=lambda jobs: run_rollouts(jobs, rollout=fast, processes=2))
    return plan, with_studies(plan_to_json(plan), uncertainty=study.to_json(), weight_sensitivity=intervals,
                              bases=bases.to_json())


@pytest.fixture(scope="module")
def graph(tmp_path_factory):
    domain = private_domain()
    logs = tmp_path_factory.mktemp("study_graph_logs")
    graph = LocalGraph(workers=1, log_dir=logs, planner_params=PLANNER, simulator_params=["engine:=fast"],
                       env=graph_env(domain))
    graph.start()
    client = Client(domain)
    try:
        published = client.publish_scene(_scene())
        client.wait_for_planner_scene()
        client.wait_for_workers({"/simulator_1"})
        yield graph, client, published
    finally:
        client.close()
        codes = graph.stop()
        assert all(code == 0 for code in codes.values()), f"unclean stop {codes}; logs in {logs}"


ANSWERS: dict[int, str] = {}  # workers -> the graph's studies_json
n = MODEL.draws


def _assert_close(got: float | None, want: float | None) -> None:
    """Equal to the last bits; None (JSON's NaN: no feasible draw, an excluded draw's F) only for None."""
    assert (got is None) == (want is None)
    if want is not None:
        assert got == pytest.approx(want, rel=1e-9, abs=0)


def _assert_same_study(response, offline) -> None:
    """The graph's study is the offline study: the same draws (exactly), the same outcome of every (candidate,
    draw), the same P(feasible) and robust optimum; F and distances to the last bits (rel 1e-9), as the nominal
    plan through the graph (tests/graph/test_graph.py: the workers' rollouts of the plan scene message differ from
    the offline rollouts in the last bits)."""
    plan, document = offline
    assert response.success, response.message
    assert response.optimal_candidate_id == plan.optimal_id
    studies = json.loads(response.studies_json)
    want = document["uncertainty"]
    got = studies["uncertainty"]
    assert got["perturbations"] == want["perturbations"] and got["model"] == want["model"]
    assert got["studied"] == want["studied"] and len(got["draws"]) == len(want["draws"]) == len(got["studied"]) * n
    for g, w in zip(got["draws"], want["draws"], strict=True):
        assert (g["candidate_id"], g["draw"], g["reason"]) == (w["candidate_id"], w["draw"], w["reason"])
        for key in ("F", "min_forbidden_distance_m"):
            _assert_close(g[key], w[key])
    for g, w in zip(got["candidates"], want["candidates"], strict=True):
        assert (g["candidate_id"], g["draws"], g["p_feasible"]) == (w["candidate_id"], w["draws"], w["p_feasible"])
        assert g["p_feasible"] * n == round(g["p_feasible"] * n)  # a share of the draws
        for key in ("F_mean", "F_p90", "F_worst", "F_nominal", "worst_min_distance_m"):
            _assert_close(g[key], w[key])
    for key in ("robust_candidate_id", "nominal_candidate_id", "robust_p_feasible", "nominal_p_feasible", "rule"):
        assert got[key] == want[key], key
    intervals = studies["weight_sensitivity"]
    assert [(i["weight"], i["low_runner_up"], i["high_runner_up"]) for i in intervals] == [
        (i["weight"], i["low_runner_up"], i["high_runner_up"]) for i in document["weight_sensitivity"]]
    for g, w in zip(intervals, document["weight_sensitivity"], strict=True):
        assert (g["low_factor"], g["high_factor"]) == pytest.approx((w["low_factor"], w["high_factor"]), rel=1e-9)
    got_b, want_b = studies["bases"], document["bases"]
    assert got_b["unreachable_bases"] == want_b["unreachable_bases"] == [2]  # 3 m away: out of reach
    assert (got_b["best"]["base_index"], got_b["best"]["candidate_id"]) == (want_b["best"]["base_index"],
                                                                            want_b["best"]["candidate_id"])
    for g, w in zip(got_b["bases"], want_b["bases"], strict=True):
        assert (g["base"], g["reason"]) == (w["base"], w["reason"])
        assert g["optimal_candidate_id"] == w["optimal_candidate_id"]
        for f_got, f_want in zip(g["F"], w["F"], strict=True):
            _assert_close(f_got, f_want)
    # the typed fields are the JSON's
    robust = want["robust_candidate_id"]
    assert response.robust_candidate_id == (-1 if robust is None else robust)
    if robust is not None:
        assert list(response.robust_index) == list(_scene().candidates.indices[robust])
        assert response.robust_p_feasible == want["robust_p_feasible"]
    assert response.nominal_p_feasible == want["nominal_p_feasible"]
    _assert_typed_fields(response, studies)


def _nan_is_none(value: float) -> float | None:
    return None if math.isnan(value) else value


def _assert_typed_fields(response, studies) -> None:
    """The response's typed summaries say what its studies_json says (and its settings what the planner ran)."""
    rows = studies["uncertainty"]["candidates"]
    assert [(r.candidate_id, r.draws, r.p_feasible) for r in response.robust_scores] == [
        (c["candidate_id"], c["draws"], c["p_feasible"]) for c in rows]
    for r, c in zip(response.robust_scores, rows, strict=True):
        assert [_nan_is_none(v) for v in (r.f_mean, r.f_p90, r.f_worst, r.worst_min_distance_m, r.f_nominal)] == [
            c[k] for k in ("F_mean", "F_p90", "F_worst", "worst_min_distance_m", "F_nominal")]
    assert [(i.weight, i.value, i.low_factor, i.high_factor, i.low_runner_up, i.high_runner_up,
             i.factor_range_low, i.factor_range_high) for i in response.weight_intervals] == [
        (i["weight"], i["value"], i["low_factor"], i["high_factor"], -1 if i["low_runner_up"] is None
         else i["low_runner_up"], -1 if i["high_runner_up"] is None else i["high_runner_up"], *i["factor_range"])
        for i in studies["weight_sensitivity"]]
    bases = studies["bases"]
    assert [([b.base.origin.x, b.base.origin.y, b.base.origin.z], b.base.yaw, b.unreachable, list(b.reason))
            for b in response.base_scores] == [
        (row["base"]["origin"], row["base"]["yaw"], row["unreachable"], row["reason"]) for row in bases["bases"]]
    assert [[_nan_is_none(f) for f in b.f] for b in response.base_scores] == [row["F"] for row in bases["bases"]]
    assert (response.best_base_index, response.best_base_candidate_id) == (bases["best"]["base_index"],
                                                                           bases["best"]["candidate_id"])
    settings = settings_from_msg(response.settings)
    assert (settings.steps, settings.dt) == (STEPS, DT)
    assert weights_from_msg(response.weights).as_dict() == json.loads(response.settings_json)["weights"]





def test_a_study_through_one_worker_equals_the_offline_study_and_its_bag_holds_every_draw(graph, offline,
                                                                                            tmp_path) -> None:
    _, client, _ = graph
    response = client.call(_request(record=True, bag_dir=str(tmp_path)), timeout_s=600)
    _assert_same_study(response, offline)
    ANSWERS[1] = response.studies_json
    k = len(_scene().candidates)
    studied = json.loads(response.studies_json)["uncertainty"]["studied"]
    jobs = k + len(studied) * MODEL.draws + len(base_grid(BASES)) * k
    progress = [p for p in client.progress if p.plan_id == response.plan_id]
    assert progress and all(p.total == jobs for p in progress)  # the whole count from the first result on
    assert max(p.done for p in progress) == jobs and min(p.eta_s for p in progress if p.done == jobs) == 0.0
    client.wait_for_recording(response.plan_id)
    draws, frames, states = set(), set(), 0
    with AnyReader([tmp_path / response.plan_id]) as reader:
        for connection, _, raw in reader.messages():
            if connection.topic == topics.bag_topic(topics.RESULTS):
                msg = reader.deserialize(raw, connection.msgtype)
                if msg.job_id > k:  # past the candidates' 0..K-1 and the optimum's K
                    draws.add((msg.job_id, msg.candidate_id))
            elif connection.topic == topics.bag_topic(topics.ROLLOUT_JOINT_STATES):
                frames.add(reader.deserialize(raw, connection.msgtype).header.frame_id)
                states += 1
        answer = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages()
                  if c.topic == topics.bag_topic(topics.PLAN_RESULT)]
    bases = len(base_grid(BASES))
    assert len(draws) == len(studied) * MODEL.draws + bases * k  # every study job's result, once per job
    assert {cid for _, cid in draws} == set(range(k))
    # only the nominal candidates' joint states: a draw moves the anatomy, not the robot
    assert frames == {f"{response.plan_id}/candidate_{c}" for c in range(k)}
    assert 0 < states <= k * recorded_states(STEPS, _scene().settings.record_every)
    assert answer and json.loads(answer[-1].studies_json) == json.loads(response.studies_json)


def test_refusals_name_the_request_field(graph) -> None:
    _, client, _ = graph
    big = client.call(_request(uncertainty_draws=26), timeout_s=120)  # 26 x 4 = 104 > max_study_draws = 100
    assert not big.success
    assert big.message == "request.uncertainty_draws: 104 study rollouts, more than max_study_draws = 100"
    bad = client.call(_request(reg_rot_sigma_rad=-1.0), timeout_s=120)
    assert not bad.success and bad.message.startswith("request.reg_rot_sigma_rad: must be finite and >= 0")
    nothing = client.call(_request(reg_rot_sigma_rad=0.0, reg_trans_sigma_m=0.0, tumour_shift_sigma_m=0.0),
                          timeout_s=120)  # a study of nothing: every draw the nominal scene
    assert not nothing.success
    assert nothing.message == "uncertainty: every sigma is 0, so every draw is the nominal scene; give at least one"
    from incision_msgs_py.msg import BasePose as BasePoseMsg

    bases = client.call(_request(bases=[BasePoseMsg(), BasePoseMsg(yaw=math.nan)]), timeout_s=120)
    assert not bases.success and bases.message.startswith("request.bases[1]: base.yaw: must be finite")


def test_the_convergence_check_through_the_graph_is_the_offline_one(graph, offline) -> None:
    """``check_convergence`` = 3 alone: the workers re-run the 3 best at dt/2 (RolloutJob.dt_divisor) and the
    answer is the offline check of the same plan: the same candidates, outcomes and verdicts, F to the last bits;
    the typed fields say what the JSON says."""
    _, client, published = graph
    plan, _ = offline
    received = scene_from_msgs(_scene(), published[topics.SCENE_FORBIDDEN], published[topics.SCENE_TUMOUR],
                               published[topics.SCENE_PATH]).scene
    want = run_convergence(received, plan, run=lambda jobs: run_rollouts(jobs, rollout=rollout_engine("fast"),
                                                                          processes=1), limit=3).to_json()
    response = client.call(_request(uncertainty_draws=0, weight_sensitivity=False, bases=[], check_convergence=3),
                           timeout_s=600)
    assert response.success, response.message
    got = json.loads(response.studies_json)["convergence"]
    assert set(json.loads(response.studies_json)) == {"convergence"}
    for key in ("candidates", "outcomes_half_dt", "optimum_holds", "order_holds", "outcomes_hold", "intervals_hold",
                "holds", "dt_s", "half_dt_s"):
        assert got[key] == want[key], key
    for key in ("f_dt", "f_half_dt", "relative_f_change"):
        for g, w in zip(got[key], want[key], strict=True):
            _assert_close(g, w)
    assert response.convergence_holds == int(want["holds"])
    assert response.convergence_max_relative_f_change == pytest.approx(want["max_relative_f_change"], rel=1e-6)
    unchecked = client.call(_request(uncertainty_draws=0, weight_sensitivity=False, bases=[]), timeout_s=600)
    assert unchecked.convergence_holds == -1 and math.isnan(unchecked.convergence_max_relative_f_change)


def test_plan_client_with_the_clinical_flags_writes_the_study_in_the_plan_schema(graph, offline, tmp_path) -> None:
    """``plan_client --json`` with the CLI's deg / mm flags and --bases text: the request it sends is the SI one
    (the same draws), and the plan.json it writes follows plan.schema.json."""
    from incision_planner.apps.local_graph import executable

    graph_, _, _ = graph
    out = tmp_path / "plan.json"
    grid = _scene().grid
    x, y, z = grid.origin
    args = [str(executable("plan_client")), f"--grid={x!r},{y!r},{z!r}:{grid.step!r}:{I_RANGE[0]}-{I_RANGE[1]}:"
            f"{J_RANGE[0]}-{J_RANGE[1]}", "--uncertainty", str(MODEL.draws), "--reg-rot-deg", "1",
            "--reg-trans-mm", "4", "--tumour-shift-mm", "1", "--study-seed", str(MODEL.seed), "--study-candidates",
            "0", "--weight-sensitivity", "--bases", BASES, "--json", str(out)]
    result = subprocess.run(args, capture_output=True, text=True, timeout=600, env={**os.environ, **graph_.env})
    assert result.returncode == 0, result.stdout + result.stderr
    document = json.loads(out.read_text())
    validate_plan(document)
    _, want = offline
    assert document["format_version"] == "2.0"
    assert document["uncertainty"]["model"] == want["uncertainty"]["model"] == MODEL.to_json()
    assert document["uncertainty"]["perturbations"] == want["uncertainty"]["perturbations"]
    assert [b["base"] for b in document["bases"]["bases"]] == [b["base"] for b in want["bases"]["bases"]]


def test_a_study_through_two_workers_gives_the_same_answer(graph, offline) -> None:
    graph_, client, _ = graph
    graph_.start_worker("simulator_2")
    client.wait_for_workers({"/simulator_2"})
    response = client.call(_request(), timeout_s=600)
    _assert_same_study(response, offline)
    if 1 in ANSWERS:  # the same workers' code on the same jobs: bit for bit, however they were shared out
        assert response.studies_json == ANSWERS[1]
    assert not math.isnan(response.nominal_p_feasible)
    graph_.check_alive()
