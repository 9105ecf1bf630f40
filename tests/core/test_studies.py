"""Studies (core/studies/): registration error and organ shift, weight sensitivity, base placement.

Expected values come from geometry (a translation along the closest-approach direction), from the hand formula
of two candidates' switching weight, and from invariances; the scenes are small (few candidates and steps).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from plan_schema import validate_plan

from incision_planner.core.engines import rollout_engine
from incision_planner.core.metrics import CostWeights, StepSets, cost_terms
from incision_planner.core.model import CandidateRecord, Candidates, Outcome
from incision_planner.core.scene import builtin_scene
from incision_planner.core.search import plan_scene, rescore, run_rollouts
from incision_planner.core.studies.bases import BasePose, base_grid, run_bases, scene_in_base
from incision_planner.core.studies.uncertainty import (
    Perturbation,
    PerturbationModel,
    apply_perturbation,
    run_uncertainty,
)
from incision_planner.core.studies.weights import weight_sensitivity

FAST = rollout_engine("fast")


def _run(processes: int = 1):
    return lambda jobs: run_rollouts(jobs, rollout=FAST, processes=processes)


@pytest.fixture(scope="module")
def small():
    """Two candidates of the paper's grid over the first 120 steps of the path, and their nominal plan."""
    scene = builtin_scene()
    points = scene.candidates.points[[13, 28]]
    scene = replace(scene.with_candidates(Candidates.from_points(points)),
                    settings=replace(scene.settings, steps=120, record_every=1))
    return scene, plan_scene(scene, rollout=FAST)


def test_zero_perturbation_leaves_the_scene_bit_identical(small) -> None:
    scene, _ = small
    same = apply_perturbation(scene, Perturbation(centre=(0.1, -0.2, 0.7)))
    for name in ("forbidden", "tumour_center", "tumour_cloud", "kidney_cloud", "path_poses"):
        assert np.array_equal(getattr(same, name), getattr(scene, name)), name
    assert same.candidates is scene.candidates


def test_zero_perturbation_study_reproduces_the_nominal_plan(small) -> None:
    scene, plan = small
    study = run_uncertainty(scene, plan, PerturbationModel(draws=2, seed=3), run=_run())
    assert study.studied == (0, 1)
    for draw in study.draws:
        nominal = plan.candidates[draw.candidate_id]
        assert draw.outcome is nominal.outcome
        assert draw.f == nominal.cost.f  # exactly: every draw is the nominal rollout
        assert draw.min_forbidden_distance_m == nominal.min_forbidden_distance_m
    for row in study.candidates:
        assert row.p_feasible == 1.0 and row.f_p90 == row.f_worst == row.nominal_f
    assert study.robust_id == study.nominal_id == plan.optimal_id


def _closest_approach(scene, point):
    """(m, unit direction from the forbidden point to the tool) at the rollout's closest approach, from the
    recorded configurations (record_every = 1) and the chain's link segments."""
    result = FAST(scene, point, scene.settings)
    chain = scene.settings.chain.build()
    best = (math.inf, None)
    for q in result.joint_positions:
        for a, b in chain.kinematics(q).segments:
            ab = b - a
            t = np.clip((scene.forbidden - a) @ ab / (ab @ ab), 0.0, 1.0)
            closest = a + t[:, None] * ab
            gap = closest - scene.forbidden
            d = np.linalg.norm(gap, axis=1)
            i = int(np.argmin(d))
            if d[i] < best[0]:
                best = (float(d[i]), gap[i] / d[i])
    assert best[0] == pytest.approx(result.min_forbidden_distance_m, abs=1e-12)
    return best


def test_translation_along_the_closest_approach_flips_exactly_at_m_minus_d_c(small) -> None:
    """The tool's motion does not depend on the anatomy: shifting it by s towards the tool leaves a minimum
    distance of m - s, infeasible (<= d_c) exactly when s >= m - d_c."""
    scene, _ = small
    point = scene.candidates.points[0]
    m, direction = _closest_approach(scene, point)
    d_c = scene.settings.repulsion.d_c
    assert m > d_c
    tolerance = 1e-8  # m: rounding of the shifted cloud, far below the 1 um the step resolves
    outcomes = {}
    for s in (m - d_c - tolerance, m - d_c + tolerance):
        moved = apply_perturbation(scene, Perturbation(translation=s * direction))
        result = FAST(moved, point, scene.settings)
        outcomes[s] = result.outcome
        if result.feasible:
            assert result.min_forbidden_distance_m == pytest.approx(m - s, abs=1e-9)
    assert list(outcomes.values()) == [Outcome.FEASIBLE, Outcome.VIOLATES_FORBIDDEN_REGION]


def test_same_seed_same_answer_on_one_or_two_processes(small) -> None:
    scene, plan = small
    model = PerturbationModel.clinical(draws=3, rot_sigma_deg=1.0, trans_sigma_mm=2.0, forbidden_shift_sigma_mm=1.0,
                                       seed=11)
    assert [p.to_json() for p in model.sample(scene)] == [p.to_json() for p in model.sample(scene)]
    one = run_uncertainty(scene, plan, model, run=_run(1)).to_json()
    two = run_uncertainty(scene, plan, model, run=_run(2)).to_json()
    assert one == two
    other = replace(model, seed=12).sample(scene)
    assert [p.to_json() for p in other] != one["perturbations"]
    # the stated statistics of each candidate, from its draws
    for row in one["candidates"]:
        draws = [d for d in one["draws"] if d["candidate_id"] == row["candidate_id"]]
        feasible = [d["F"] for d in draws if d["reason"] == "feasible"]
        assert row["p_feasible"] == len(feasible) / 3
        if feasible:
            assert row["F_worst"] == max(feasible)
            assert min(feasible) <= row["F_p90"] <= max(feasible)


def test_robust_rule_and_fallback() -> None:
    """Least 90th-percentile F among candidates feasible in >= 95 % of draws; else the most often feasible."""
    from incision_planner.core.studies.uncertainty import DrawResult, summarize_uncertainty

    scene = builtin_scene()
    plan = _plan_of([(1.0, 1.0), (1.0, 2.0), (1.0, 3.0)])
    perturbations = PerturbationModel(draws=20).sample(scene)
    # candidate 0: F 1 but infeasible in 2 of 20 draws; 1: always feasible, F 5; 2: always feasible, F 4 .. 6
    results = {}
    for d in range(20):
        results[(0, d)] = DrawResult(0, d, Outcome.VIOLATES_FORBIDDEN_REGION if d < 2 else Outcome.FEASIBLE,
                                     math.nan if d < 2 else 1.0, 0.001)
        results[(1, d)] = DrawResult(1, d, Outcome.FEASIBLE, 5.0, 0.004)
        results[(2, d)] = DrawResult(2, d, Outcome.FEASIBLE, 4.0 + d / 10, 0.003)
    study = summarize_uncertainty(plan, PerturbationModel(draws=20), perturbations, results, (0, 1, 2))
    assert study.of(0).p_feasible == 0.9
    # candidate 2's 90th percentile: 4 + 17.1 / 10 = 5.71 > 5 -> candidate 1
    assert study.of(2).f_p90 == pytest.approx(5.71)
    assert study.robust_id == 1 and study.nominal_id == 0
    assert study.of(0).worst_min_distance_m == 0.001
    for d in range(20):  # nobody clears 95 %: the most often feasible
        results[(1, d)] = replace(results[(1, d)], outcome=Outcome.VIOLATES_FORBIDDEN_REGION, f=math.nan)
        results[(2, d)] = replace(results[(2, d)], outcome=Outcome.VIOLATES_FORBIDDEN_REGION, f=math.nan)
    assert summarize_uncertainty(plan, PerturbationModel(draws=20), perturbations, results,
                                 (0, 1, 2)).robust_id == 0


def _record(candidate_id: int, sets: StepSets, weights: CostWeights) -> CandidateRecord:
    return CandidateRecord(
        candidate_id=candidate_id, index=(candidate_id, 0), point=np.zeros(3), outcome=Outcome.FEASIBLE,
        reason_text="", cost=cost_terms(sets, weights), sets=sets, max_rcm_error_m=0.0, max_tip_error_m=0.0,
        min_forbidden_distance_m=0.01, steps_done=len(sets), elapsed_s=0.0,
    )


def _constant_sets(k_c: float = 0.0, k_delta: float = 0.0, kappa: float = 1.0, n: int = 4) -> StepSets:
    """Constant sets: each term is 2 v^2 (max^2 + mean^2) over its weight as eqs 22-25 say."""
    zero = np.zeros(n)
    return StepSets(np.full(n, k_c), zero, zero, np.full(n, k_delta), np.full(n, kappa))


def _plan_of(pairs):
    """A plan of constant-set candidates (k_c, kappa) with the default weights."""
    from incision_planner.core.model import PlanRanking
    from incision_planner.core.search import rank

    weights = CostWeights()
    records = tuple(_record(k, _constant_sets(k_c=a, kappa=kappa), weights) for k, (a, kappa) in enumerate(pairs))
    return PlanRanking(candidates=records, optimal_id=rank(records), weights=weights, settings={}, wall_time_s=0.0)


def test_divide_weight_switching_point_is_the_hand_formula() -> None:
    """A: F_f = 2 a^2 / w_x, F_kappa = 2 kA^2; B: F_f = 0, F_kappa = 2 kB^2. They tie at
    w_x* = 2 a^2 / (F_kappa,B - F_kappa,A) = a^2 / (kB^2 - kA^2)."""
    weights = CostWeights()
    a, kA, kB = 3.0, 2.0, 2.5
    records = [_record(0, _constant_sets(k_c=a, kappa=kA), weights), _record(1, _constant_sets(kappa=kB), weights)]
    assert records[0].cost.f_f == 2 * a**2 / weights.w_x and records[1].cost.f_kappa == 2 * kB**2
    w_star = a**2 / (kB**2 - kA**2)
    intervals = {i.weight: i for i in weight_sensitivity(records, weights)}
    w_x = intervals["w_x"]
    assert w_x.low == pytest.approx(w_star / weights.w_x, rel=1e-12) and w_x.low_runner_up == 1
    assert w_x.high == 10.0 and w_x.high_runner_up is None
    for other in ("w_tau", "w_a", "w_delta"):  # equal (zero) contributions: the optimum holds over the range
        assert (intervals[other].low, intervals[other].high) == (0.1, 10.0)
    # and re-scoring either side of the edge agrees
    plan = _plan_of([(a, kA), (0.0, kB)])
    for factor, winner in ((w_x.low * 0.999, 1), (w_x.low * 1.001, 0)):
        assert rescore(plan, weights.replace(w_x=weights.w_x * factor)).optimal_id == winner


def test_scale_weight_switching_point_is_the_hand_formula() -> None:
    """A: F_delta = 2 (delta / w_delta)^2; with w_delta scaled by s it equals B's extra F_kappa at
    s* = delta / (w_delta sqrt(kB^2 - kA^2))."""
    weights = CostWeights()
    delta, kA, kB = 0.0012, 2.0, 2.5
    records = [_record(0, _constant_sets(k_delta=delta, kappa=kA), weights),
               _record(1, _constant_sets(kappa=kB), weights)]
    s_star = delta / (weights.w_delta * math.sqrt(kB**2 - kA**2))
    interval = {i.weight: i for i in weight_sensitivity(records, weights)}["w_delta"]
    assert interval.low == pytest.approx(s_star, rel=1e-12) and interval.low_runner_up == 1
    assert interval.high == 10.0


def test_weight_sensitivity_rejects_a_bad_range() -> None:
    weights = CostWeights()
    records = [_record(0, _constant_sets(kappa=2.0), weights)]
    with pytest.raises(ValueError, match="factor_range"):
        weight_sensitivity(records, weights, (2.0, 10.0))


def test_base_moved_with_the_whole_scene_gives_the_same_costs(small) -> None:
    scene, plan = small
    t = np.array([0.3, -0.2, 0.05])
    moved = replace(
        scene, forbidden=scene.forbidden + t, tumour_center=scene.tumour_center + t,
        tumour_cloud=scene.tumour_cloud + t, kidney_cloud=scene.kidney_cloud + t,
        path_poses=np.hstack([scene.path_poses[:, :3] + t, scene.path_poses[:, 3:]]),
        candidates=Candidates.from_points(scene.candidates.points + t),
    )
    far = BasePose(origin=(5.0, 0.0, 0.0))
    study = run_bases(moved, [BasePose(origin=tuple(t)), far], run=_run())
    for record, nominal in zip(study.table[0], plan.candidates, strict=True):
        assert record.outcome is nominal.outcome
        assert record.cost.f == pytest.approx(nominal.cost.f, rel=1e-7)
        assert record.min_forbidden_distance_m == pytest.approx(nominal.min_forbidden_distance_m, abs=1e-9)
    assert study.unreachable == (1,)
    assert all(r.outcome is Outcome.UNREACHABLE for r in study.table[1])
    assert study.best == (0, plan.optimal_id)
    document = study.to_json()
    assert document["unreachable_bases"] == [1] and document["bases"][1]["optimal_candidate_id"] is None


def test_a_base_turned_with_the_scene_is_the_identity() -> None:
    """scene_in_base with a yaw: points and orientations in the base frame, the inverse of turning them."""
    scene = builtin_scene()
    base = BasePose(origin=(0.1, 0.2, 0.0), yaw=math.pi / 2)
    inside = scene_in_base(scene, base)
    # a point p of the planning frame is at R^T (p - o): for yaw 90 deg, (x, y) -> (y - 0.2, -(x - 0.1))
    p = scene.candidates.points[0]
    assert np.allclose(inside.candidates.points[0], [p[1] - 0.2, -(p[0] - 0.1), p[2]], atol=1e-15)
    assert np.allclose(inside.grid.candidates().points, inside.candidates.points, atol=1e-12)


def test_the_body_mesh_moves_with_the_anatomy_and_into_the_base_frame() -> None:
    """The skin is anatomy: a registration error moves its vertices as it moves the forbidden cloud (no organ
    shift), and a base pose puts them in the base frame as every other point (found: both left it behind)."""
    body = np.array([[0.1, 0.0, 0.5], [0.0, 0.2, 0.6], [-0.1, 0.1, 0.7]])
    scene = replace(builtin_scene(), body_vertices=body, body_faces=np.array([[0, 1, 2]]))
    turn = Perturbation(rotation_vector=(0.0, 0.0, math.pi / 2), centre=(0.0, 0.0, 0.5), translation=(0.0, 0.0, 0.01),
                        forbidden_shift=(0.02, 0.0, 0.0))
    moved = apply_perturbation(scene, turn)
    # about the z axis through (0, 0, 0.5) by 90 deg, then up 1 cm: (x, y, z) -> (-y, x, z + 0.01)
    np.testing.assert_allclose(moved.body_vertices, np.c_[-body[:, 1], body[:, 0], body[:, 2] + 0.01], atol=1e-15)
    np.testing.assert_array_equal(moved.body_faces, scene.body_faces)
    inside = scene_in_base(scene, BasePose(origin=(0.1, 0.2, 0.0), yaw=math.pi / 2))
    np.testing.assert_allclose(inside.body_vertices, np.c_[body[:, 1] - 0.2, -(body[:, 0] - 0.1), body[:, 2]],
                               atol=1e-15)


def test_the_clinical_units_convert_to_si_at_the_edge() -> None:
    """deg -> rad by math.radians, mm -> m by x 1e-3 (as the draws were always scaled: the same draws, bit for
    bit; hand-picked values); plan.json keeps the clinical keys with the values given, beside the SI ones."""
    model = PerturbationModel.clinical(draws=2, rot_sigma_deg=3.0, trans_sigma_mm=4.5, forbidden_shift_sigma_mm=0.9,
                                       tumour_shift_sigma_mm=1.3, seed=2)
    assert model.rot_sigma_rad == math.radians(3.0) == pytest.approx(0.05235987755982988, rel=1e-15)
    assert (model.trans_sigma_m, model.forbidden_shift_sigma_m, model.tumour_shift_sigma_m) == pytest.approx(
        (0.0045, 0.0009, 0.0013), rel=1e-15)
    assert model == PerturbationModel(draws=2, rot_sigma_rad=math.radians(3.0), trans_sigma_m=4.5 * 1e-3,
                                      forbidden_shift_sigma_m=0.9 * 1e-3, tumour_shift_sigma_m=1.3 * 1e-3, seed=2)
    document = model.to_json()
    assert [document[k] for k in ("rot_sigma_deg", "trans_sigma_mm", "forbidden_shift_sigma_mm",
                                  "tumour_shift_sigma_mm")] == [3.0, 4.5, 0.9, 1.3]
    assert document["rot_sigma_rad"] == math.radians(3.0) and document["trans_sigma_m"] == model.trans_sigma_m
    with pytest.raises(ValueError, match=r"^uncertainty\.trans_sigma_mm: must be finite and >= 0"):
        PerturbationModel.clinical(trans_sigma_mm=-1.0)
    with pytest.raises(ValueError, match=r"^uncertainty\.rot_sigma_rad: must be finite and >= 0"):
        PerturbationModel(rot_sigma_rad=math.nan)


def test_base_grid_and_list() -> None:
    grid = base_grid("0:0.2:3,-0.1:0.1:2,0.0,90")
    assert len(grid) == 6 and grid[0].origin == (0.0, -0.1, 0.0) and grid[0].yaw == pytest.approx(math.pi / 2)
    listed = base_grid("0,0,0;0.5,0,0,45")
    assert [b.origin for b in listed] == [(0.0, 0.0, 0.0), (0.5, 0.0, 0.0)]
    with pytest.raises(ValueError, match="--bases"):
        base_grid("0,0")


def test_cli_prints_the_studies_and_writes_them_to_plan_json_and_the_report(tmp_path, capsys) -> None:
    from incision_planner.apps.plan import main

    out, report = tmp_path / "plan.json", tmp_path / "report"
    code = main(["--steps", "60", "--grid=-0.29,-0.0944,0.75:0.01:2-3:3-4", "--processes", "1", "--quiet",
                 "--uncertainty", "3", "--reg-rot-deg", "1", "--reg-trans-mm", "2", "--weight-sensitivity",
                 "--bases", "0,0,0;5,0,0", "--json", str(out), "--report", str(report)])
    captured = capsys.readouterr()
    text = captured.out
    assert code == 0
    assert ("uncertainty model: 3 draws per candidate, registration rotation sigma 1 deg per axis about the tumour "
            "centre, translation sigma 2 mm, forbidden shift sigma 0 mm, tumour shift sigma 0 mm") in captured.err
    assert "robust optimum: index" in text and "nominal optimum: index" in text and "P(feasible)" in text
    assert "[1] (+5.000, +0.000, +0.000) +0.0: unreachable from here for every candidate" in text
    import json

    plan = json.loads(out.read_text())
    validate_plan(plan)  # incision-plan --json with every study follows plan.schema.json
    study = plan["uncertainty"]
    assert study["nominal_candidate_id"] == plan["optimal"]["candidate_id"]
    assert len(study["draws"]) == 3 * len(study["studied"]) and study["model"]["draws"] == 3
    assert [i["weight"] for i in plan["weight_sensitivity"]] == list(CostWeights())
    assert plan["bases"]["unreachable_bases"] == [1]
    # the base at the planning frame's origin is the plan itself
    assert plan["bases"]["bases"][0]["F"] == [row["F"] for row in plan["candidates"]]
    markdown = (report / "report.md").read_text()
    assert "## Uncertainty study" in markdown and "## Weight sensitivity" in markdown
    assert "## Base placement" in markdown and "unreachable" in markdown
    assert (report / "study_maps.png").is_file() and (report / "weight_intervals.png").is_file()


def test_cli_rejects_a_bad_study_flag_before_simulating(capsys) -> None:
    from incision_planner.apps.plan import main

    assert main(["--weight-sensitivity", "2:10"]) == 2
    assert "--weight-sensitivity" in capsys.readouterr().err
    assert main(["--bases", "1,2"]) == 2
    assert "--bases" in capsys.readouterr().err
    assert main(["--uncertainty", "2", "--reg-rot-deg", "-1"]) == 2
    assert "rot_sigma_deg" in capsys.readouterr().err
    assert main(["--uncertainty", "2"]) == 2  # every sigma 0: a study of nothing
    assert capsys.readouterr().err == ("incision_plan: uncertainty: every sigma is 0, so every draw is the nominal "
                                       "scene; give at least one\n")


def test_a_candidate_excluded_by_its_own_motion_gets_no_draws() -> None:
    """The anatomy does not move the robot: unreachable / IK / tracking exclusions hold in every draw."""
    from incision_planner.core.studies.uncertainty import contenders

    plan = _plan_of([(1.0, 3.0), (1.0, 2.0), (1.0, 4.0), (1.0, 5.0)])
    moved = list(plan.candidates)
    moved[2] = replace(moved[2], outcome=Outcome.UNREACHABLE, cost=None)
    moved[3] = replace(moved[3], outcome=Outcome.VIOLATES_FORBIDDEN_REGION, cost=None)
    plan = replace(plan, candidates=tuple(moved))
    assert contenders(plan) == [1, 0, 3]  # feasible by F, then the forbidden region's, never the unreachable
    assert contenders(plan, limit=2) == [1, 0]
