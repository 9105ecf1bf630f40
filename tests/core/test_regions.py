"""A forbidden-region violation names its region: the scene's region index per point, through both engines, into
the record, plan.json, the text table and scene.json."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from incision_planner.apps.plan import format_table
from incision_planner.core.fast import fast_rollout
from incision_planner.core.model import Candidates, Outcome, RepulsionParams, Scene
from incision_planner.core.plan_document import plan_to_json
from incision_planner.core.proximity import ToolLinks, generalized_repulsive_force
from incision_planner.core.reference_engine import simulate_candidate, solve_initial_configuration
from incision_planner.core.scene import builtin_scene, load_scene, write_scene
from incision_planner.core.scene_checks import validate_scene
from incision_planner.core.search import plan_scene
from incision_planner.core.validation import SceneInputError


@pytest.fixture(scope="module")
def scene() -> Scene:
    return builtin_scene()


@pytest.fixture(scope="module")
def chain(scene):
    return scene.settings.chain.build()


@pytest.fixture(scope="module")
def start(scene, chain):
    """The first candidate and the tool at its initial configuration (shaft through it, tip on the first pose)."""
    p_c = scene.candidates.points[0]
    q, _, failure = solve_initial_configuration(chain, p_c, scene.path_poses[0], np.array(scene.settings.seed_q))
    assert not failure
    return p_c, chain.kinematics(q)


def _with_point(scene: Scene, point: np.ndarray, names: tuple[str, ...]) -> Scene:
    """The built-in cloud as region 0 and ``point`` as region 1, named ``names``."""
    cloud = np.vstack([scene.forbidden, point])
    regions = np.r_[np.zeros(len(scene.forbidden), np.int64), 1]
    return replace(scene, forbidden=cloud, forbidden_regions=regions, region_names=names)


@pytest.mark.parametrize("names", [("liver", "vessel"), ("vessel", "liver")])
def test_a_point_on_the_shaft_names_its_region_in_both_engines(scene, chain, start, names) -> None:
    """A forbidden point half-way along the shaft at the start: step 0, link 0 (the shaft), the point's region
    (region 1, whatever its name), the same text from the reference and the fast engine."""
    p_c, state = start
    on_shaft = state.p_w + 0.5 * (state.p_s - state.p_w)
    named = _with_point(scene, on_shaft, names)
    settings = replace(scene.settings, steps=20)
    reference = simulate_candidate(chain, named, p_c, settings)
    fast = fast_rollout(named, p_c, settings)
    for result in (reference, fast):
        assert result.outcome is Outcome.VIOLATES_FORBIDDEN_REGION and result.steps_done == 0
        assert result.forbidden_region == names[1]
        assert f"link 0 (shaft) is 0.000 mm from {names[1]!r} (d_c = 2.000 mm)" in result.reason_text
    assert fast.reason_text == reference.reason_text


def test_a_point_at_the_tip_names_the_last_tool_link(scene, chain, start) -> None:
    p_c, state = start
    named = _with_point(scene, state.p_e, ("liver", "tumour bed"))
    settings = replace(scene.settings, steps=20)
    for result in (simulate_candidate(chain, named, p_c, settings), fast_rollout(named, p_c, settings)):
        assert result.forbidden_region == "tumour bed"
        assert "link 2 (tool link 2) is 0.000 mm from 'tumour bed'" in result.reason_text


def test_a_cloud_without_regions_is_one_unnamed_region(scene, chain, start) -> None:
    p_c, state = start
    plain = replace(scene, forbidden=np.vstack([scene.forbidden, state.p_w + 0.5 * (state.p_s - state.p_w)]))
    settings = replace(scene.settings, steps=20)
    for result in (simulate_candidate(chain, plain, p_c, settings), fast_rollout(plain, p_c, settings)):
        assert result.forbidden_region == ""
        assert "link 0 (shaft) is 0.000 mm from the forbidden region" in result.reason_text
    indexed = replace(plain, forbidden_regions=np.r_[np.zeros(len(scene.forbidden), np.int64), 3])
    assert indexed.region_of(len(scene.forbidden)) == "region 3"  # an index without a name


def test_the_repulsion_reports_the_nearest_point() -> None:
    """Hand-made: the shaft along x from 0 to 1, three points; the second is nearest (0.1 m below x = 0.5)."""
    links = ToolLinks(segments=np.array([[[0.0, 0, 0], [1.0, 0, 0]]]), x_w=np.array([1.0, 0, 0]),
                      link_jacobians=np.zeros((0, 6, 0)))
    cloud = np.array([[0.5, 0.0, 0.3], [0.5, -0.1, 0.0], [2.0, 0.0, 0.0]])
    result = generalized_repulsive_force(links, cloud, np.zeros(3), RepulsionParams())
    assert result.min_distance_point == 1 and result.min_distance == pytest.approx(0.1, abs=1e-15)


def test_plan_json_the_table_and_scene_json_carry_the_region(scene, start, tmp_path) -> None:
    _, state = start
    named = _with_point(scene, state.p_w + 0.5 * (state.p_s - state.p_w), ("liver", "vessel"))
    named = replace(named, settings=replace(scene.settings, steps=20)).with_candidates(
        Candidates(points=scene.candidates.points[:3], indices=scene.candidates.indices[:3]))
    plan = plan_to_json(plan_scene(named, rollout=fast_rollout))
    first = plan["candidates"][0]
    assert first["reason"] == "violates_forbidden_region" and first["forbidden_region"] == "vessel"
    for row in plan["candidates"]:  # every region is named: a violation always names one, nothing else does
        assert (row["forbidden_region"] is not None) == (row["reason"] == "violates_forbidden_region")
    table_row = format_table(plan).splitlines()[2]
    assert table_row.endswith("  vessel") and "violates_forbidden_region" in table_row

    write_scene(tmp_path / "s", named)
    loaded = load_scene(tmp_path / "s")
    np.testing.assert_array_equal(loaded.forbidden_regions, named.forbidden_regions)
    assert loaded.region_names == ("liver", "vessel")


def test_region_indices_are_checked(scene) -> None:
    wrong_count = replace(scene, forbidden_regions=np.zeros(3, np.int64))
    with pytest.raises(SceneInputError, match=r"forbidden.regions: 3 region indices for \d+ points"):
        validate_scene(wrong_count)
    unnamed = replace(scene, forbidden_regions=np.full(len(scene.forbidden), 2), region_names=("liver", "vessel"))
    with pytest.raises(SceneInputError, match=r"forbidden.region_names: region 2 has no name \(2 names: liver, "
                                              r"vessel\)"):
        validate_scene(unnamed)
    negative = replace(scene, forbidden_regions=np.full(len(scene.forbidden), -1))
    with pytest.raises(SceneInputError, match="indices are integers >= 0"):
        validate_scene(negative)
