"""The placement check: a mirrored scene and a scene in millimetres read as metres get an error naming the cause,
before a scene is written (the builder) and before a plan runs (the offline plan, the planner's intake); a correct
scene gets none. Expected distances from the geometry (an isometry keeps distances; a box's distance is the
clamped offset), the reach from the robot's DH table."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import trimesh

from incision_planner.apps.plan import main as plan_main
from incision_planner.core.clinical.build import BuildSpec, Source, build_scene
from incision_planner.core.model import Candidates, Scene
from incision_planner.core.placement import (
    BODY_SURFACE_TOLERANCE_M,
    check_placement,
    common_failure,
    placement_findings,
    with_mesh_hint,
)
from incision_planner.core.robots import KUKA_LWR4_DH_D
from incision_planner.core.scene import builtin_scene, load_scene, write_scene
from incision_planner.core.scene_checks import validate_scene
from incision_planner.core.validation import SceneInputError

ROOT = Path(__file__).resolve().parents[2]
PKG_SRC = ROOT / "ros_ws/src/incision_planner"
EXAMPLE = PKG_SRC / "incision_planner/core/data/clinical_example"
SHARED_SCENES = Path("/work/shared/scenes")
RAS_LPS = np.diag([-1.0, -1.0, 1.0])  # LPS <-> RAS: x and y flipped


from test_clinical import EX  # noqa: E402  (the shipped example's generator: its analytic truth)

# The abdominal wall for the built-in scene: a box whose face x = -0.29 m holds the eq 28 grid (the candidates),
# the patient (tumour, path, organs) behind it, at x < -0.29.
BOX_LOW, BOX_HIGH = np.array([-0.60, -0.25, 0.55]), np.array([-0.29, 0.15, 0.95])


def _box() -> trimesh.Trimesh:
    return trimesh.creation.box(bounds=np.stack([BOX_LOW, BOX_HIGH]))


def _to_base(ras_mm: np.ndarray) -> np.ndarray:
    """The shipped example's registration: image RAS mm -> base m."""
    return (ras_mm @ EX.R_REG.T + EX.T_REG_MM) * 1e-3


def _mirrored(points: np.ndarray) -> np.ndarray:
    """Where a mesh lands when its LPS vertices are read as RAS: flipped in the image, then registered."""
    return _to_base(EX.to_image_ras(points) @ RAS_LPS)


def _box_distance(points: np.ndarray) -> np.ndarray:
    """Distance of points to the axis-aligned box's surface: outside, the norm of the offset beyond its faces;
    inside, the distance to the nearest face."""
    beyond = np.maximum(BOX_LOW - points, 0.0) + np.maximum(points - BOX_HIGH, 0.0)
    inside = np.minimum(points - BOX_LOW, BOX_HIGH - points).min(axis=1)
    return np.where(np.all(beyond == 0.0, axis=1), inside, np.linalg.norm(beyond, axis=1))


@pytest.fixture(scope="module")
def scene() -> Scene:
    return builtin_scene()


def _with_body(scene: Scene, vertices: np.ndarray) -> Scene:
    box = _box()
    return replace(scene, body_vertices=vertices, body_faces=np.asarray(box.faces, dtype=np.int64))


def test_a_correct_scene_gets_no_finding(scene) -> None:
    """The built-in scene, with and without the wall its candidates lie on."""
    assert check_placement(scene) == []
    assert check_placement(_with_body(scene, np.asarray(_box().vertices))) == []
    assert validate_scene(scene) == []


def test_a_mirrored_body_mesh_is_an_error_naming_the_cause(scene, tmp_path, capsys) -> None:
    """The wall's mesh written in LPS and read as RAS: the candidates are the mirrored box's distance from it
    (an isometry: the distance of the mirror image of each candidate to the box itself)."""
    mirrored = _with_body(scene, _mirrored(np.asarray(_box().vertices)))
    # the mirror map is affine and its own inverse in the image: M^-1 = M
    expected_mm = float(_box_distance(_mirrored(scene.candidates.points)).min() * 1e3)
    assert expected_mm > BODY_SURFACE_TOLERANCE_M * 1e3  # every candidate is off the mirrored wall
    with pytest.raises(SceneInputError) as error:
        check_placement(mirrored)
    assert str(error.value) == (f"candidates: scene looks mirrored: candidates are {expected_mm:.0f} mm from the "
                                "body surface (tolerance 5 mm); check the registration's fixed frame or the mesh "
                                "frame (a mesh in LPS read as RAS?)")
    # the offline plan refuses it before a rollout, with the same line
    directory = tmp_path / "mirrored"
    trimesh.Trimesh(mirrored.body_vertices, mirrored.body_faces, process=False).export(tmp_path / "body.stl")
    write_scene(directory, mirrored, {"body_mesh": "body.stl"})
    (tmp_path / "body.stl").rename(directory / "body.stl")
    assert plan_main(["--scene", str(directory), "--steps", "10", "--engine", "fast"]) == 2  # in-process
    assert capsys.readouterr().err.strip().splitlines()[-1] == f"incision_plan: {error.value}"


def test_a_mirrored_mesh_is_named_when_its_flip_holds_the_candidates(scene) -> None:
    """The builder knows the registration: read back with x and y flipped in the image, the mirrored wall holds
    every candidate again (the flip is its own inverse), so the mesh's frame is named as the cause."""
    mirrored = _with_body(scene, _mirrored(np.asarray(_box().vertices)))
    with pytest.raises(SceneInputError) as error:
        check_placement(mirrored)
    hinted = with_mesh_hint(error.value, mirrored, _mirrored)
    assert str(hinted) == (f"{error.value}; read with its x and y flipped (LPS <-> RAS) the body mesh holds every "
                           "candidate (within 0 mm): the mesh is in the other patient frame than it was read in")
    shifted = _with_body(scene, np.asarray(_box().vertices) + [0.0, 0.0, 0.5])  # misplaced, not mirrored
    with pytest.raises(SceneInputError) as other:
        check_placement(shifted)
    assert with_mesh_hint(other.value, shifted, _mirrored) is other.value


def test_some_candidates_off_the_body_are_a_warning(scene) -> None:
    points = scene.candidates.points.copy()
    points[0, 0] += 0.02  # 2 cm in front of the wall
    moved = _with_body(replace(scene, candidates=Candidates.from_points(points)),
                       np.asarray(_box().vertices))
    assert check_placement(moved) == [f"placement: 1 of {len(points)} candidates are more than 5 mm from the body "
                                      "surface (up to 20 mm): ports off the skin?"]
    assert BODY_SURFACE_TOLERANCE_M == 0.005


def _scaled(scene: Scene, factor: float) -> Scene:
    poses = scene.path_poses.copy()
    poses[:, :3] *= factor
    return replace(scene, forbidden=scene.forbidden * factor, tumour_cloud=scene.tumour_cloud * factor,
                   kidney_cloud=scene.kidney_cloud * factor, tumour_center=scene.tumour_center * factor,
                   path_poses=poses, candidates=Candidates.from_points(scene.candidates.points * factor),
                   grid=None)


def test_millimetres_read_as_metres_is_an_error_naming_the_cause(scene, tmp_path) -> None:
    big = _scaled(scene, 1000.0)
    # the farthest point of the scaled scene and its part (1000x the built-in scene's)
    parts = {"path": big.path_poses[:, :3], "candidates": big.candidates.points, "forbidden": big.forbidden,
             "tumour": big.tumour_cloud}
    far = {name: np.linalg.norm(points, axis=1).max() for name, points in parts.items()}
    part = max(far, key=far.__getitem__)
    with pytest.raises(SceneInputError, match=rf"^{part}: suspected unit mismatch: a point of the {part} is "
                                              rf"{far[part]:.4g} m from the robot base, more than 5.0 m \(about 1000x "
                                              r"too large: a translation in millimetres read as metres\?"):
        check_placement(big)
    with pytest.raises(SceneInputError, match=r"^scene: suspected unit mismatch: the scene spans .* less than 0.005 m "
                                              r"\(metres read as millimetres\?\)"):
        check_placement(_scaled(scene, 1e-3))


def test_the_builder_refuses_a_registration_in_millimetres_read_as_metres(tmp_path) -> None:
    """The shipped example with its registration's translation (mm) stated in metres: nothing is written."""
    moved = np.eye(4)
    moved[:3, :3], moved[:3, 3] = EX.R_REG, EX.T_REG_MM
    (tmp_path / "mm_as_m.json").write_text(json.dumps({"matrix": moved.tolist(), "unit": "m"}))
    spec = BuildSpec(forbidden=(Source.parse(str(EXAMPLE / "labels.nii.gz:1"), "liver"),),
                     tumour=Source.parse(str(EXAMPLE / "labels.nii.gz:3"), "tumour"), tumour_radius=0.01,
                     registration=tmp_path / "mm_as_m.json", path_csv=None,
                     organ=Source.parse(str(EXAMPLE / "labels.nii.gz:2"), "organ"))
    with pytest.raises(SceneInputError, match=r"^(forbidden|tumour|path|candidates): suspected unit mismatch: "
                                              r".*about 1000x too large"):
        build_scene(spec)


def test_regions_out_of_the_tool_s_reach(scene) -> None:
    """The tool (shaft 0.25 m + links 2 x 0.01 m) plus d_c (2 mm) is 272 mm: a region farther from the path can
    never be touched. One such region among near ones is a warning; every region so far an error."""
    far = scene.tumour_center + np.array([0.0, 0.6, 0.0])
    spleen = far + 0.001 * np.eye(3)
    cloud = np.vstack([scene.forbidden, spleen])
    named = replace(scene, forbidden=cloud, region_names=("liver", "spleen"),
                    forbidden_regions=np.r_[np.zeros(len(scene.forbidden), np.int64), np.ones(3, np.int64)])
    spleen_mm = np.linalg.norm(spleen[:, None] - scene.path_poses[None, :, :3], axis=2).min() * 1e3
    assert check_placement(named) == [f"placement: forbidden region(s) out of the tool's reach of the path ('spleen' "
                                      f"{spleen_mm:.0f} mm; reach 272 mm): they can never constrain the plan; check "
                                      "their frame"]
    moved = replace(scene, forbidden=scene.forbidden + np.array([0.0, 0.6, 0.0]))
    with pytest.raises(SceneInputError, match=r"^forbidden: scene looks mirrored: the forbidden regions are out of "
                                              r"the tool's reach of the path \('the forbidden region' \d+ mm; "
                                              r"reach 272 mm: none can ever constrain the plan\)"):
        check_placement(moved)


def test_a_tumour_out_of_the_tool_s_reach_and_a_path_out_of_the_arm_s(scene) -> None:
    tumour = replace(scene, tumour_center=scene.tumour_center + np.array([0.0, 0.0, 0.5]))
    gap_mm = (np.linalg.norm(scene.path_poses[:, :3] - tumour.tumour_center, axis=1).min() - scene.tumour_radius) * 1e3
    with pytest.raises(SceneInputError, match=rf"^tumour: scene looks misplaced: the tumour is {gap_mm:.0f} mm from "
                                              r"the path, beyond the tool's reach of 270 mm"):
        check_placement(tumour)
    # the KUKA LWR4+'s reach of the tip from its shoulder: d3 + d5 + d7 of its DH table, the shaft, the two links
    reach_mm = (KUKA_LWR4_DH_D[2] + KUKA_LWR4_DH_D[4] + KUKA_LWR4_DH_D[6] + 0.25 + 0.02) * 1e3
    shifted = _scaled(scene, 1.0)
    offset = np.array([1.5, 0.0, 0.0])
    poses = shifted.path_poses.copy()
    poses[:, :3] += offset
    shifted = replace(shifted, path_poses=poses, forbidden=scene.forbidden + offset,
                      tumour_cloud=scene.tumour_cloud + offset, tumour_center=scene.tumour_center + offset,
                      kidney_cloud=scene.kidney_cloud + offset,
                      candidates=Candidates.from_points(scene.candidates.points + offset))
    with pytest.raises(SceneInputError, match=rf"^path: scene looks misplaced: the path is \d+ mm from the arm's "
                                              rf"shoulder, beyond its reach of {reach_mm:.0f} mm \(from the robot "
                                              r"model\)"):
        check_placement(shifted)
    assert placement_findings(scene).measures["arm_reach_m"] == pytest.approx(reach_mm * 1e-3, abs=1e-12)


def test_the_shipped_clinical_example_gets_no_finding() -> None:
    spec = BuildSpec(forbidden=(Source.parse(str(EXAMPLE / "labels.nii.gz:1"), "liver"),
                                Source.parse(str(EXAMPLE / "labels.nii.gz:4"), "vessel")),
                     tumour=Source.parse(str(EXAMPLE / "labels.nii.gz:3"), "tumour"), tumour_radius=0.01,
                     organ=Source.parse(str(EXAMPLE / "labels.nii.gz:2"), "organ"),
                     registration=EXAMPLE / "registration.tfm", path_markups=EXAMPLE / "path.mrk.json",
                     candidates_markups=EXAMPLE / "ports.mrk.json")
    result = build_scene(spec)
    assert result.record["notes"] == []
    assert set(result.record["placement"]["regions_from_path_m"]) == {"liver", "vessel"}
    assert result.scene.region_names == ("liver", "vessel")
    counts = [entry["points"] for entry in result.record["forbidden"]]
    assert np.bincount(result.scene.forbidden_regions).tolist() == counts


@pytest.mark.skipif(not SHARED_SCENES.is_dir(), reason="no shared scenes on this machine")
def test_the_shared_scenes_get_no_finding() -> None:
    directories = [d for d in sorted(SHARED_SCENES.iterdir()) if (d / "scene.json").is_file()]
    assert directories
    for directory in directories:
        assert check_placement(load_scene(directory)) == [], directory


def test_a_plan_whose_every_candidate_failed_alike_says_why() -> None:
    rows = [{"reason": "violates_forbidden_region", "feasible": False, "forbidden_region": name}
            for name in ("vessel", "vessel", "liver")]
    assert common_failure(rows) == ("every candidate (3) failed for one reason, violates_forbidden_region (mostly "
                                    "'vessel'): the anatomy is likely misplaced relative to the robot and the "
                                    "candidates (a mirrored scene: check the registration's fixed frame and the "
                                    "mesh frames)")
    mixed = [*rows, {"reason": "unreachable", "feasible": False, "forbidden_region": None}]
    assert common_failure(mixed) == ""
    assert common_failure([{"reason": "feasible", "feasible": True}]) == ""
    assert common_failure([{"reason": "arm_body_collision", "feasible": False}] * 2).startswith(
        "every candidate (2) failed for one reason, arm_body_collision: the body mesh is likely in another frame")


def test_the_offline_summary_says_why_every_candidate_failed() -> None:
    from incision_planner.apps.plan import format_summary

    rows = [{"candidate_id": k, "reason": "unreachable", "feasible": False, "forbidden_region": None,
             "max_rcm_error_m": None} for k in range(4)]
    lines = format_summary({"candidates": rows, "optimal": None, "excluded": {"unreachable": 4},
                            "wall_time_s": 1.0}).splitlines()
    assert lines[1:3] == ["no feasible candidate", "every candidate (4) failed for one reason, unreachable: the scene "
                          "is likely out of the arm's workspace (check the registration's translation and unit, and "
                          "the robot base)"]
