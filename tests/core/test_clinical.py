"""Clinical inputs: label maps, meshes, point clouds, markups and registrations -> a scene (core/clinical/).

Expected values come from the geometry: analytic spheres and ellipsoids, hand-derived frame conversions
(RAS = diag(-1, -1, 1) LPS), the ITK resampling convention written out by hand.
"""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import nibabel as nib
import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from incision_planner.apps.scene_build import main as scene_build
from incision_planner.core.clinical.build import BuildSpec, Source, build_scene, markups_path
from incision_planner.core.clinical.frames import LPS_TO_RAS, Registration, read_registration
from incision_planner.core.clinical.markups import read_markups
from incision_planner.core.clinical.path import circle_path
from incision_planner.core.clinical.sampling import sample_surface
from incision_planner.core.clinical.surfaces import Surface, read_pcd, read_surface
from incision_planner.core.linalg import quat_to_matrix
from incision_planner.core.scene import builtin_scene, load_scene, write_scene
from incision_planner.core.validation import SceneInputError

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "ros_ws/src/incision_planner/incision_planner/core/data/clinical_example"


def _example_module():  # the generator's shapes and frames: the analytic truth of the shipped example
    spec = importlib.util.spec_from_file_location("make_clinical_example", ROOT / "scripts/make_clinical_example.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


EX = _example_module()


def rotated_affine(voxel: float, shape: tuple[int, int, int], centre: np.ndarray) -> np.ndarray:
    """Voxel -> RAS mm, rotated 20 deg about (1, 2, 3), ``voxel`` mm, the volume centred on ``centre`` (mm)."""
    affine = np.eye(4)
    affine[:3, :3] = Rotation.from_rotvec(np.radians(20) * np.array([1, 2, 3]) / math.sqrt(14)).as_matrix() * voxel
    affine[:3, 3] = centre - affine[:3, :3] @ (np.array(shape) - 1) / 2
    return affine


def write_label_map(path: Path, affine: np.ndarray, shape: tuple[int, int, int],
                    shapes: list[tuple[int, np.ndarray, np.ndarray]]) -> None:
    """Labels of axis-aligned ellipsoids (value, centre mm RAS, semi-axes mm), painted in order."""
    index = np.stack(np.meshgrid(*(np.arange(s) for s in shape), indexing="ij"), axis=-1).reshape(-1, 3)
    ras = index @ affine[:3, :3].T + affine[:3, 3]
    labels = np.zeros(len(ras), dtype=np.uint8)
    for value, centre, semi in shapes:
        labels[np.sum(((ras - centre) / semi) ** 2, axis=1) <= 1] = value
    nib.save(nib.Nifti1Image(labels.reshape(shape), affine), path)


# --------------------------------------------------------------------------------------------------
# label maps: the marching-cubes surface lies on the analytic one
# --------------------------------------------------------------------------------------------------


def test_label_map_surface_lies_within_half_a_voxel_of_the_analytic_surface(tmp_path: Path) -> None:
    """A vertex of the 0.5 iso-surface of a binary mask is the midpoint of a voxel edge that the true boundary
    crosses, so it is at most half a voxel (the edge's length / 2) from the surface."""
    voxel, shape = 1.5, (36, 36, 36)
    centre = np.array([30.0, -40.0, 100.0])
    sphere_c, sphere_r = centre + [-8.0, 0.0, 0.0], 9.0
    ell_c, ell_semi = centre + [10.0, 2.0, 0.0], np.array([7.0, 11.0, 14.0])
    path = tmp_path / "labels.nii.gz"
    write_label_map(path, rotated_affine(voxel, shape, centre), shape,
                    [(1, sphere_c, np.full(3, sphere_r)), (2, ell_c, ell_semi)])
    sphere = read_surface(path, "1")
    assert sphere.voxel_mm == pytest.approx(voxel)
    distance = np.abs(np.linalg.norm(sphere.vertices - sphere_c, axis=1) - sphere_r)
    assert distance.max() <= voxel / 2 + 1e-9
    ellipsoid = read_surface(path, "2").vertices - ell_c
    # the first-order distance |g| / |grad g| of g = sum (x/a)^2 - 1, exact to second order in the distance
    g = np.sum((ellipsoid / ell_semi) ** 2, axis=1) - 1
    grad = np.linalg.norm(2 * ellipsoid / ell_semi**2, axis=1)
    assert np.max(np.abs(g) / grad) <= voxel / 2 * 1.05
    both = read_surface(path, "1+2")
    assert len(both.vertices) == len(sphere.vertices) + len(read_surface(path, "2").vertices)


def test_surface_sampling_spacing_and_reported_error() -> None:
    """Samples of a mesh lie on its facets (subdivision adds points on them); the measured sampling error is
    below the spacing; one sample per cell, so none twice."""
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=20.0)
    sampled = sample_surface(Surface(np.asarray(mesh.vertices), np.asarray(mesh.faces), "test"), 1.0)
    radii = np.linalg.norm(sampled.points, axis=1)
    normals = np.asarray(mesh.face_normals)
    nearest_facet = np.min(np.einsum("ij,ij->i", normals, np.asarray(mesh.vertices)[mesh.faces[:, 0]]))
    assert radii.max() <= 20.0 + 1e-9 and radii.min() >= nearest_facet - 1e-9  # between the facets and the sphere
    assert 0 < sampled.error < 1.0
    gaps = np.sort(np.linalg.norm(sampled.points[:, None] - sampled.points[None], axis=2), axis=1)[:, 1]
    assert gaps.min() > 0  # one sample per cell: no duplicates


def test_nrrd_lps_label_map_matches_the_same_nifti_ras(tmp_path: Path) -> None:
    """The same labels written as NRRD in LPS (space directions = F A, origin = F o) give the same RAS surface;
    a .seg.nrrd segment name selects its label value."""
    import nrrd

    voxel, shape = 2.0, (20, 20, 20)
    affine = rotated_affine(voxel, shape, np.array([5.0, 5.0, 5.0]))
    nifti = tmp_path / "a.nii.gz"
    write_label_map(nifti, affine, shape, [(3, np.array([5.0, 5.0, 5.0]), np.array([8.0, 10.0, 12.0]))])
    data = np.asarray(nib.load(nifti).dataobj)
    header = {"space": "left-posterior-superior", "space directions": (LPS_TO_RAS @ affine[:3, :3]).T,
              "space origin": LPS_TO_RAS @ affine[:3, 3], "Segment0_Name": "kidney", "Segment0_LabelValue": "3"}
    nrrd.write(str(tmp_path / "a.seg.nrrd"), data, header)
    np.testing.assert_allclose(read_surface(tmp_path / "a.seg.nrrd", "kidney").vertices,
                               read_surface(nifti, "3").vertices, atol=1e-5)  # header numbers as decimal text
    header["space"] = "scanner-xyz"
    nrrd.write(str(tmp_path / "b.nrrd"), data, header)
    with pytest.raises(SceneInputError, match=r"b.nrrd.space: unknown coordinate system 'scanner-xyz'"):
        read_surface(tmp_path / "b.nrrd", "3")


def test_pcd_ascii_and_binary(tmp_path: Path) -> None:
    points = np.array([[1.0, 2.0, 3.0], [-4.5, 0.25, 1e3]])
    head = "VERSION .7\nFIELDS x y z rgb\nSIZE 4 4 4 4\nTYPE F F F U\nCOUNT 1 1 1 1\nWIDTH 2\nHEIGHT 1\n" \
           "VIEWPOINT 0 0 0 1 0 0 0\nPOINTS 2\n"
    (tmp_path / "a.pcd").write_text(head + "DATA ascii\n" + "".join(f"{x} {y} {z} 7\n" for x, y, z in points))
    np.testing.assert_allclose(read_pcd(tmp_path / "a.pcd"), points)
    record = np.zeros(2, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgb", "<u4")])
    record["x"], record["y"], record["z"] = points.T
    (tmp_path / "b.pcd").write_bytes((head + "DATA binary\n").encode() + record.tobytes())
    np.testing.assert_allclose(read_pcd(tmp_path / "b.pcd"), points.astype(np.float32))


# --------------------------------------------------------------------------------------------------
# markups and registration
# --------------------------------------------------------------------------------------------------


def _markups(kind: str, system: str, points: np.ndarray, orientations: np.ndarray | None) -> dict:
    flip = LPS_TO_RAS if system == "LPS" else np.eye(3)
    controls = [{"position": (flip @ p).tolist(),
                 **({"orientation": (flip @ orientations[i]).ravel().tolist()} if orientations is not None else {})}
                for i, p in enumerate(points)]
    return {"markups": [{"type": kind, "coordinateSystem": system, "coordinateUnits": "mm",
                         "controlPoints": controls}]}


def test_markups_curve_in_lps_and_in_ras_give_the_same_path(tmp_path: Path) -> None:
    """A curve written in LPS (x, y negated, orientation rows negated) and the same in RAS: one path, 1e-9 m."""
    scene = builtin_scene()
    rotations = np.array([quat_to_matrix(q) for q in scene.path_poses[:, 3:]])
    registration = Registration(rotation=Rotation.from_euler("xyz", [10, -30, 75], degrees=True).as_matrix(),
                                translation_m=np.array([0.1, -0.2, 0.3]), source="test")
    ras_points = (scene.path_poses[:, :3] - registration.translation_m) @ registration.rotation * 1e3
    ras_rot = np.einsum("ji,njk->nik", registration.rotation, rotations)
    for system in ("LPS", "RAS"):
        (tmp_path / f"{system}.mrk.json").write_text(json.dumps(_markups("Curve", system, ras_points, ras_rot)))
    lps, _ = markups_path(tmp_path / "LPS.mrk.json", registration)
    ras, _ = markups_path(tmp_path / "RAS.mrk.json", registration)
    np.testing.assert_allclose(lps, ras, atol=1e-9)
    np.testing.assert_allclose(lps[:, :3], scene.path_poses[:, :3], atol=1e-9)
    for got, want in zip(lps[:, 3:], rotations, strict=True):
        np.testing.assert_allclose(quat_to_matrix(got), want, atol=1e-9)


def test_markups_orientation_columns_are_the_axes(tmp_path: Path) -> None:
    """doc/design.md: [o[0], o[3], o[6]] is the x axis; in LPS it is an LPS vector, so RAS x = (-o0, -o3, o6)."""
    o = Rotation.from_euler("z", 30, degrees=True).as_matrix().ravel()
    spec = {"markups": [{"type": "Curve", "coordinateSystem": "LPS",
                         "controlPoints": [{"position": [1, 2, 3], "orientation": o.tolist()}]}]}
    (tmp_path / "c.mrk.json").write_text(json.dumps(spec))
    markups = read_markups(tmp_path / "c.mrk.json")
    np.testing.assert_allclose(markups.points[0], [-1, -2, 3])
    np.testing.assert_allclose(markups.orientations[0][:, 0], [-o[0], -o[3], o[6]])


def test_registration_moving_the_image_equals_the_inverse_moving_the_base(tmp_path: Path) -> None:
    """An image moved by T (affine T A) with the registration M T^-1 gives the same base-frame surface as the
    image A with M; the .txt, .json (RAS and LPS) and ITK .tfm spellings of M agree."""
    voxel, shape = 2.0, (16, 16, 16)
    affine = rotated_affine(voxel, shape, np.zeros(3))
    shapes = [(1, np.zeros(3), np.array([8.0, 10.0, 6.0]))]
    write_label_map(tmp_path / "a.nii.gz", affine, shape, shapes)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("zyx", [35, -20, 50], degrees=True).as_matrix()
    T[:3, 3] = [40.0, -25.0, 90.0]
    moved = T @ affine
    nib.save(nib.Nifti1Image(np.asarray(nib.load(tmp_path / "a.nii.gz").dataobj), moved), tmp_path / "b.nii.gz")
    M = np.eye(4)
    M[:3, :3] = Rotation.from_euler("xyz", [5, 15, -100], degrees=True).as_matrix()
    M[:3, 3] = [-400.0, 50.0, 700.0]
    registration = Registration.from_matrix(M, "mm", "M", "test")
    moved_registration = Registration.from_matrix(M @ np.linalg.inv(T), "mm", "M T^-1", "test")
    want = registration.apply(read_surface(tmp_path / "a.nii.gz", "1").vertices)
    got = moved_registration.apply(read_surface(tmp_path / "b.nii.gz", "1").vertices)
    np.testing.assert_allclose(got, want, atol=1e-9)

    np.savetxt(tmp_path / "m.txt", M)
    flip = np.eye(4)
    flip[:3, :3] = LPS_TO_RAS
    (tmp_path / "ras.json").write_text(json.dumps({"matrix": M.tolist(), "unit": "mm"}))
    (tmp_path / "lps.json").write_text(json.dumps({"matrix": (M @ flip).tolist(), "coordinate_system": "LPS"}))
    (tmp_path / "inv.json").write_text(json.dumps({"matrix": np.linalg.inv(M).tolist(), "direction": "base_to_image"}))
    # ITK: x_image = A (x_base - c) + t + c in LPS on both sides, the inverse of M conjugated by F
    inverse_lps = flip @ np.linalg.inv(M) @ flip
    c = np.array([10.0, -20.0, 30.0])
    t = inverse_lps[:3, 3] - c + inverse_lps[:3, :3] @ c
    (tmp_path / "m.tfm").write_text(
        "#Insight Transform File V1.0\n#Transform 0\nTransform: AffineTransform_double_3_3\n"
        f"Parameters: {' '.join(repr(float(x)) for x in (*inverse_lps[:3, :3].ravel(), *t))}\n"
        f"FixedParameters: {' '.join(repr(float(x)) for x in c)}\n")
    probe = np.array([[1.0, 2.0, 3.0], [-50.0, 20.0, 7.0]])
    for name in ("m.txt", "ras.json", "lps.json", "inv.json", "m.tfm"):
        np.testing.assert_allclose(read_registration(tmp_path / name).apply(probe), registration.apply(probe),
                                   atol=1e-12, err_msg=name)


def test_tfm_translation_by_hand(tmp_path: Path) -> None:
    """Identity matrix, translation t = (10, 20, 30) LPS: x_image = x_base + t (LPS), so in RAS
    x_base = x_image - F t = x_image + (10, 20, -30) mm."""
    (tmp_path / "t.tfm").write_text("#Insight Transform File V1.0\nTransform: AffineTransform_double_3_3\n"
                                    "Parameters: 1 0 0 0 1 0 0 0 1 10 20 30\nFixedParameters: 5 6 7\n")
    np.testing.assert_allclose(read_registration(tmp_path / "t.tfm").apply(np.array([[1.0, 1.0, 1.0]])),
                               [[0.011, 0.021, -0.029]], atol=1e-15)


# --------------------------------------------------------------------------------------------------
# the generated path, the scene writer
# --------------------------------------------------------------------------------------------------


def test_circle_path_is_the_builtin_path() -> None:
    """The built-in path (scene.json: radius 1.1 cm in the kidney's tangent plane through the tumour centre, x_e
    at 45 deg into the kidney and towards the axis, 361 poses) from its plane normal and start direction (-y
    projected on the plane): same positions and tool axes x_e. (Its roll about x_e is not stated, not compared.)"""
    scene = builtin_scene()
    centre = scene.tumour_center
    offsets = scene.path_poses[:, :3] - centre
    normal = np.linalg.svd(offsets - offsets.mean(axis=0))[2][2]
    normal *= np.sign(normal[0])  # outward: towards the abdominal wall at x = -0.29 m
    poses = circle_path(centre, normal, 0.011, math.pi / 4)
    np.testing.assert_allclose(poses[:, :3], scene.path_poses[:, :3], atol=1e-9)
    for got, want in zip(poses[:, 3:], scene.path_poses[:, 3:], strict=True):
        np.testing.assert_allclose(quat_to_matrix(got)[:, 0], quat_to_matrix(want)[:, 0], atol=1e-9)


def test_write_scene_round_trips_the_builtin_scene(tmp_path: Path) -> None:
    scene = builtin_scene()
    write_scene(tmp_path, scene, {"sources": {"what": "test"}})
    loaded = load_scene(tmp_path)
    for field in ("forbidden", "tumour_center", "path_poses", "tumour_cloud", "kidney_cloud"):
        np.testing.assert_array_equal(getattr(loaded, field), getattr(scene, field))
    np.testing.assert_array_equal(loaded.candidates.points, scene.candidates.points)
    assert (loaded.tumour_radius, loaded.duration, loaded.grid, loaded.settings, loaded.weights) == (
        scene.tumour_radius, scene.duration, scene.grid, scene.settings, scene.weights)
    with pytest.raises(ValueError, match="would replace"):
        write_scene(tmp_path, scene, {"path": {}})


# --------------------------------------------------------------------------------------------------
# building scenes: the example's shapes as a label map, a mesh and a point cloud
# --------------------------------------------------------------------------------------------------

VESSEL = next(s for s in EX.shapes() if s[0] == 4)
KIDNEY = next(s for s in EX.shapes() if s[0] == 2)
REGISTRATION = EXAMPLE / "registration.tfm"
VOXEL_MM = 1.5  # the test label map's voxel


def ellipsoid_mesh(shape: tuple, subdivisions: int, space: str = "RAS") -> trimesh.Trimesh:
    """The ellipsoid (label, centre, axes, semi-axes; base frame, m) as a mesh in the example's image RAS (or LPS:
    x and y negated), mm."""
    _, centre, axes, semi = shape
    sphere = trimesh.creation.icosphere(subdivisions=subdivisions)
    base = centre + (np.asarray(sphere.vertices) * semi) @ axes.T
    flip = LPS_TO_RAS if space == "LPS" else np.eye(3)
    return trimesh.Trimesh(EX.to_image_ras(base) @ flip.T, sphere.faces, process=False)


def export_stl(mesh: trimesh.Trimesh, path: Path, header: str = "") -> None:
    """A binary STL (trimesh) whose 80-byte header is ``header`` (3D Slicer writes ``3D Slicer output. SPACE=LPS``)."""
    data = bytearray(trimesh.exchange.stl.export_stl(mesh))
    data[:80] = header.encode("ascii").ljust(80, b"\0")
    path.write_bytes(bytes(data))


def export_ply_cloud(points: np.ndarray, path: Path, comment: str = "") -> None:
    """A PLY point cloud (trimesh) with a ``comment`` header line added, as Slicer writes ``comment SPACE=LPS``."""
    data = trimesh.PointCloud(points).export(file_type="ply")
    head, body = data.split(b"end_header\n", 1)
    lines = head.split(b"\n")
    lines.insert(2, f"comment {comment}".encode("ascii"))
    path.write_bytes(b"\n".join(lines) + b"end_header\n" + body)


@pytest.fixture(scope="module")
def inputs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The vessel as label map (1.5 mm voxels, rotated affine), STL (LPS, Slicer's SPACE=LPS header) and PLY cloud
    (LPS, ``comment SPACE=LPS``); the tumour mesh in RAS (SPACE=RAS header), the kidney's without a header (RAS:
    every use states it); 4 ports (two rows of the example's: z = 0.79 m feasible, 0.81 m through the vessel)."""
    out = tmp_path_factory.mktemp("clinical")
    export_stl(ellipsoid_mesh(VESSEL, 4, "LPS"), out / "vessel.stl", "3D Slicer output. SPACE=LPS")
    export_ply_cloud(ellipsoid_mesh(VESSEL, 6, "LPS").vertices, out / "vessel.ply", "SPACE=LPS")
    tumour = (3, EX.TUMOUR_CENTRE, np.eye(3), np.full(3, 0.01))
    export_stl(ellipsoid_mesh(tumour, 3), out / "tumour.stl", "3D Slicer output. SPACE=RAS")
    ellipsoid_mesh(KIDNEY, 3).export(out / "kidney.stl")
    shape = (80, 80, 80)
    centre_ras = EX.to_image_ras(VESSEL[1][None])[0]
    affine = rotated_affine(VOXEL_MM, shape, centre_ras)
    index = np.stack(np.meshgrid(*(np.arange(s) for s in shape), indexing="ij"), axis=-1).reshape(-1, 3)
    base = ((index @ affine[:3, :3].T + affine[:3, 3]) @ EX.R_REG.T + EX.T_REG_MM) * 1e-3
    labels = np.where(EX.ellipsoid(base, *VESSEL[1:]), 4, 0).astype(np.uint8).reshape(shape)
    assert not any(face.any() for face in (labels[[0, -1]], labels[:, [0, -1]], labels[:, :, [0, -1]]))  # all in
    nib.save(nib.Nifti1Image(labels, affine), out / "vessel.nii.gz")
    ports = read_markups(EXAMPLE / "ports.mrk.json").points
    chosen = ports[[1, 2, 10, 11]]  # i = 1 and 10, j = 4 and 6
    (out / "ports.mrk.json").write_text(json.dumps(_markups("Fiducial", "LPS", chosen, None)))
    return out


def kidney(inputs: Path) -> Source:
    """The kidney mesh, stated RAS (its file has no SPACE= header)."""
    return Source(inputs / "kidney.stl", frame="RAS")


def _spec(inputs: Path, forbidden: str, **changes: object) -> BuildSpec:
    values: dict = dict(forbidden=(Source.parse(str(inputs / forbidden), "vessel"),),
                        tumour=Source(inputs / "tumour.stl"), registration=REGISTRATION, tumour_radius=0.01,
                        path_markups=EXAMPLE / "path.mrk.json", candidates_markups=inputs / "ports.mrk.json")
    values.update(changes)
    return BuildSpec(**values)


def test_label_map_mesh_and_point_cloud_give_the_same_plan(inputs: Path) -> None:
    """The same vessel from the three kinds of file: same feasible set (but for candidates within one voxel of
    d_c) and the same optimum. A short plan (30 steps): the upper ports' shafts cross the vessel from the start."""
    from dataclasses import replace

    from incision_planner.core.engines import rollout_engine
    from incision_planner.core.search import plan_scene

    plans = {}
    for name in ("vessel.nii.gz:4", "vessel.stl", "vessel.ply"):
        scene = build_scene(_spec(inputs, name)).scene
        scene = replace(scene, settings=replace(scene.settings, steps=30))
        plans[name] = plan_scene(scene, rollout=rollout_engine("fast"))
    d_c, voxel = builtin_scene().settings.repulsion.d_c, VOXEL_MM * 1e-3
    clear = [k for k in range(4) if all(abs(p.candidates[k].min_forbidden_distance_m - d_c) > voxel
                                        for p in plans.values())]
    assert len(clear) >= 2
    feasible = {name: [plan.candidates[k].feasible for k in clear] for name, plan in plans.items()}
    assert len({tuple(v) for v in feasible.values()}) == 1, feasible
    assert any(next(iter(feasible.values()))) and not all(next(iter(feasible.values())))
    assert len({plan.optimal_id for plan in plans.values()}) == 1


def test_generated_path_on_the_organ_and_the_body_mesh(inputs: Path, tmp_path: Path) -> None:
    """No path file: a circle of radius rho + margin around the tumour centre in the kidney's tangent plane there
    (the kidney's axis n passes through the centre, so its outward normal there is n), x_e 45 deg to it."""
    result = build_scene(_spec(inputs, "vessel.stl", path_markups=None, organ=kidney(inputs),
                               body=kidney(inputs), path_margin=0.001, candidates_markups=None,
                               candidates_on_body=0.01))  # candidates on the body: the placement check's rule
    poses = result.scene.path_poses
    offsets = poses[:, :3] - result.scene.tumour_center
    np.testing.assert_allclose(np.linalg.norm(offsets, axis=1), 0.011, atol=1e-9)
    normal = EX.PLANE_NORMAL / np.linalg.norm(EX.PLANE_NORMAL)
    assert np.max(np.abs(offsets @ normal)) < 0.011 * 0.05  # the mesh's vertex normal: to a facet's angle
    x_axes = np.array([quat_to_matrix(q)[:, 0] for q in poses[:, 3:]])
    assert np.all(x_axes @ normal < -math.sin(math.radians(40)))
    assert result.body is not None and len(result.body[1]) > 0
    assert scene_build(["build", "--out", str(tmp_path / "s"), "--tumour", str(inputs / "tumour.stl"),
                        "--forbidden", f"vessel={inputs / 'vessel.stl'}", "--organ", str(inputs / "kidney.stl"),
                        "--body", str(inputs / "kidney.stl"), "--registration", str(REGISTRATION),
                        "--tumour-radius", "0.01", "--mesh-frame", "RAS", "--candidates-on-body", "0.01",
                        "--no-bag"]) == 0
    spec = json.loads((tmp_path / "s" / "scene.json").read_text())
    assert spec["body_mesh"] == "body.stl" and "generated" in spec["sources"]["path"]
    body = trimesh.load(tmp_path / "s" / "body.stl")
    np.testing.assert_allclose(body.bounds.mean(axis=0), KIDNEY[1], atol=2e-3)  # base frame, metres
    assert len(load_scene(tmp_path / "s").path_poses) == 361


def test_candidates_on_the_body_surface_inside_a_region(inputs: Path) -> None:
    """The kidney mesh standing in for the abdominal wall: every candidate is on it (between its facets and the
    analytic ellipsoid) and inside the box; neighbours about the step apart."""
    _, centre, axes, semi = KIDNEY
    region = (*(centre - [0.0, 0.05, 0.05]), *(centre + [0.05, 0.05, 0.05]))  # the half x >= the centre's
    result = build_scene(_spec(inputs, "vessel.stl", candidates_markups=None, body=kidney(inputs),
                               candidates_on_body=0.005, candidates_region=region))
    points = result.scene.candidates.points
    assert len(points) > 10 and np.all(points[:, 0] >= centre[0]) and np.all(points[:, 0] <= region[3])
    level = np.sqrt(np.sum((((points - centre) @ axes) / semi) ** 2, axis=1))  # 1 on the ellipsoid
    assert level.max() <= 1 + 1e-6 and level.min() > 0.97  # icosphere level 3: facets within 3 % inside
    gaps = np.sort(np.linalg.norm(points[:, None] - points[None], axis=2), axis=1)[:, 1]
    assert np.median(gaps) < 0.005
    with pytest.raises(SceneInputError, match=r"candidates.region: no point of the body surface"):
        build_scene(_spec(inputs, "vessel.stl", candidates_markups=None, body=kidney(inputs),
                          candidates_on_body=0.005, candidates_region=(5, 5, 5, 6, 6, 6)))


def test_bad_files_get_errors_naming_file_field_and_reason(inputs: Path, tmp_path: Path) -> None:
    with pytest.raises(SceneInputError, match=r"labels.nii.gz: label 9: empty label"):
        read_surface(EXAMPLE / "labels.nii.gz", "9")
    spec = json.loads((EXAMPLE / "ports.mrk.json").read_text())
    spec["markups"][0]["coordinateSystem"] = "XYZ"
    (tmp_path / "bad.mrk.json").write_text(json.dumps(spec))
    with pytest.raises(SceneInputError, match=r"bad.mrk.json.markups\[0\].coordinateSystem: unknown coordinate "
                                              r"system 'XYZ'"):
        read_markups(tmp_path / "bad.mrk.json")
    curve = _markups("Curve", "RAS", np.array([[0.0, 0, 0], [30, 0, 0], [60, 0, 0]]), np.tile(np.eye(3), (3, 1, 1)))
    (tmp_path / "far.mrk.json").write_text(json.dumps(curve))
    with pytest.raises(SceneInputError, match=r"^path"):
        build_scene(_spec(inputs, "vessel.stl", path_markups=tmp_path / "far.mrk.json"))
    moved = np.eye(4)
    moved[:3, 3] = EX.T_REG_MM
    (tmp_path / "m.json").write_text(json.dumps({"matrix": moved.tolist(), "unit": "m"}))
    with pytest.raises(SceneInputError, match=r"(forbidden|tumour|path|candidates): suspected unit mismatch: .* 1000x "
                                              r"too large"):
        build_scene(_spec(inputs, "vessel.stl", registration=tmp_path / "m.json", path_markups=None,
                          organ=kidney(inputs)))
    big = _markups("Fiducial", "RAS", read_markups(inputs / "ports.mrk.json").points * 1e3, None)  # m as mm
    (tmp_path / "big.mrk.json").write_text(json.dumps(big))
    with pytest.raises(SceneInputError, match=r"candidates: suspected unit mismatch: a point of the candidates .* "
                                              r"1000x too large"):
        build_scene(_spec(inputs, "vessel.stl", candidates_markups=tmp_path / "big.mrk.json"))
    closed = trimesh.load(inputs / "kidney.stl")
    trimesh.Trimesh(closed.vertices, closed.faces[10:], process=False).export(tmp_path / "open.stl")
    with pytest.raises(SceneInputError, match=r"organ \(open.stl\): non-manifold mesh"):
        build_scene(_spec(inputs, "vessel.stl", path_markups=None, organ=Source(tmp_path / "open.stl", frame="RAS")))
    with pytest.raises(SceneInputError, match=r"spacing_mm: 2.0 mm: must be > 0 and below d_c = 2 mm"):
        build_scene(_spec(inputs, "vessel.stl", spacing_mm=2.0))
