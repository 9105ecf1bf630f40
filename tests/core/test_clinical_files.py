"""Clinical files as 3D Slicer, ITK and pynrrd write them: every file's frame stated, NRRD per its specification,
registrations in both ITK conventions, damaged files refused in one line (core/clinical/, apps/scene_build.py).

Every file is written here by the library that defines its format (trimesh: STL, PLY, OBJ; pynrrd; nibabel) with
the header lines 3D Slicer writes (``3D Slicer output. SPACE=LPS`` in an STL header, ``comment SPACE=LPS`` in a
PLY). Expected points are derived by hand: RAS = diag(-1, -1, 1) LPS, and the ITK resampling transform
``x_image = A (x_fixed - c) + t + c`` inverted for the point at hand.
"""

from __future__ import annotations

import gzip
import json
from pathlib import Path

import nibabel as nib
import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation
from test_clinical import EXAMPLE, REGISTRATION, _markups, _spec, export_ply_cloud, export_stl, inputs  # noqa: F401

from incision_planner.apps.scene_build import main as scene_build
from incision_planner.core.clinical.build import Source, build_scene
from incision_planner.core.clinical.frames import LPS_TO_RAS, read_registration
from incision_planner.core.clinical.markups import read_markups
from incision_planner.core.clinical.surfaces import read_surface
from incision_planner.core.validation import SceneInputError

F = LPS_TO_RAS
MM = 1e-6  # 1e-9 m in millimetres: the tolerance of every imported point


def _vertices() -> tuple[np.ndarray, np.ndarray]:
    """An icosphere of 20 mm around (30, -40, 100) mm, its coordinates float32 (what STL stores): exact truth."""
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=20.0)
    vertices = (np.asarray(sphere.vertices) + [30.0, -40.0, 100.0]).astype(np.float32).astype(np.float64)
    return vertices, np.asarray(sphere.faces)


def assert_same_points(got: np.ndarray, want: np.ndarray, message: str = "") -> None:
    """The same set of points to 1e-9 m (an STL repeats each vertex per facet: compared as sets)."""
    np.testing.assert_allclose(np.unique(got, axis=0), np.unique(want, axis=0), rtol=0, atol=MM, err_msg=message)


# --------------------------------------------------------------------------------------------------
# meshes and point files: a stated frame
# --------------------------------------------------------------------------------------------------


def test_stl_with_slicers_space_lps_header_is_flipped_and_without_one_is_refused(tmp_path: Path) -> None:
    """Slicer 4.11+: ``3D Slicer output. SPACE=LPS`` in the 80-byte header; RAS = (-x, -y, z) of the file's."""
    vertices, faces = _vertices()
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    export_stl(mesh, tmp_path / "lps.stl", "3D Slicer output. SPACE=LPS")
    export_stl(mesh, tmp_path / "ras.stl", "3D Slicer output. SPACE=RAS")
    export_stl(mesh, tmp_path / "none.stl")
    lps = read_surface(tmp_path / "lps.stl")
    assert_same_points(lps.vertices, vertices * [-1.0, -1.0, 1.0])
    assert (lps.space, lps.space_from) == ("LPS", "header SPACE=LPS")
    assert_same_points(read_surface(tmp_path / "ras.stl").vertices, vertices)
    with pytest.raises(SceneInputError) as refused:
        read_surface(tmp_path / "none.stl")
    assert str(refused.value) == (
        "none.stl: no frame stated: the file has no SPACE= header and no @LPS/@RAS suffix; state it: FILE@LPS or "
        "FILE@RAS (e.g. --forbidden NAME=FILE@LPS), or --mesh-frame LPS|RAS for every file that states none (3D "
        "Slicer 4.11+ writes SPACE=LPS in the header; older Slicer saved RAS)")
    # the build's default for a file that states none; a header wins over it, a suffix over both
    assert_same_points(read_surface(tmp_path / "none.stl", default_frame="LPS").vertices, vertices * [-1, -1, 1])
    assert_same_points(read_surface(tmp_path / "lps.stl", default_frame="RAS").vertices, vertices * [-1, -1, 1])
    overridden = read_surface(tmp_path / "lps.stl", frame="RAS", default_frame="LPS")
    assert_same_points(overridden.vertices, vertices)
    assert overridden.space_from == "suffix @RAS (overrides the header's SPACE=LPS)"


def test_ascii_stl_ply_obj_and_pcd_state_their_frame_in_their_header(tmp_path: Path) -> None:
    """ASCII STL: ``solid ... SPACE=LPS``; PLY (mesh and cloud): ``comment SPACE=LPS``; OBJ and PCD: a ``#`` line."""
    vertices, faces = _vertices()
    want = vertices * [-1.0, -1.0, 1.0]
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    ascii_stl = trimesh.exchange.stl.export_stl_ascii(mesh).split("\n", 1)[1]
    (tmp_path / "a.stl").write_text("solid 3D Slicer output. SPACE=LPS\n" + ascii_stl)
    export_ply_cloud(vertices, tmp_path / "cloud.ply", "SPACE=LPS")
    ply = trimesh.exchange.ply.export_ply(mesh, encoding="binary")
    (tmp_path / "mesh.ply").write_bytes(ply.replace(b"format binary_little_endian 1.0\n",
                                                    b"format binary_little_endian 1.0\ncomment SPACE=LPS\n", 1))
    (tmp_path / "m.obj").write_text("# 3D Slicer output. SPACE=LPS\n" + trimesh.exchange.obj.export_obj(mesh))
    pcd = ("# .PCD v0.7\n# SPACE=LPS\nVERSION .7\nFIELDS x y z\nSIZE 8 8 8\nTYPE F F F\nCOUNT 1 1 1\n"
           f"WIDTH {len(vertices)}\nHEIGHT 1\nPOINTS {len(vertices)}\nDATA ascii\n")
    (tmp_path / "p.pcd").write_text(pcd + "".join(f"{float(x)!r} {float(y)!r} {float(z)!r}\n" for x, y, z in vertices))
    for name in ("a.stl", "cloud.ply", "mesh.ply", "m.obj", "p.pcd"):
        surface = read_surface(tmp_path / name)
        assert (surface.space, surface.space_from) == ("LPS", "header SPACE=LPS"), name
        assert_same_points(surface.vertices, want, name)
    assert read_surface(tmp_path / "cloud.ply").faces is None and read_surface(tmp_path / "mesh.ply").faces is not None
    (tmp_path / "q.pcd").write_text(pcd.replace("# SPACE=LPS\n", "") + "1 2 3\n" * len(vertices))
    with pytest.raises(SceneInputError, match=r"^q.pcd: no frame stated"):
        read_surface(tmp_path / "q.pcd")
    np.testing.assert_allclose(read_surface(tmp_path / "q.pcd", frame="LPS").vertices[0], [-1, -2, 3], atol=MM)


def test_the_frame_suffix_is_exactly_at_lps_or_at_ras() -> None:
    """``[NAME=]FILE[:LABEL][@LPS|@RAS]``: only those two suffixes; any other ``@`` is part of the file's name."""
    assert Source.parse("a/vessel.stl@LPS") == Source(Path("a/vessel.stl"), None, "vessel.stl", "LPS")
    assert Source.parse("seg.seg.nrrd:liver@RAS") == Source(Path("seg.seg.nrrd"), "liver", "seg.seg.nrrd", "RAS")
    assert Source.parse("scan@home/v.stl") == Source(Path("scan@home/v.stl"), None, "v.stl", None)
    assert Source.parse("v.stl@lps").frame is None and Source.parse("v.stl@lps").path == Path("v.stl@lps")
    assert Source.parse("v@RAS.stl") == Source(Path("v@RAS.stl"), None, "v@RAS.stl", None)
    assert Source.parse("labels.nii.gz:3", "tumour") == Source(Path("labels.nii.gz"), "3", "tumour", None)


def test_a_frame_suffix_on_a_label_map_is_refused(tmp_path: Path) -> None:
    with pytest.raises(SceneInputError) as refused:
        read_surface(EXAMPLE / "labels.nii.gz", "3", frame="LPS")
    assert str(refused.value) == ("labels.nii.gz@LPS: a label map's frame is its header's (NIfTI: RAS by its "
                                  "affine; NRRD: its space field): drop the suffix")


def test_the_build_prints_and_records_each_files_frame(inputs: Path, tmp_path: Path,  # noqa: F811
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    """vessel.stl: Slicer's SPACE=LPS header; tumour.stl: SPACE=RAS; kidney.stl: no header, --mesh-frame RAS."""
    out = tmp_path / "scene"
    code = scene_build(["build", "--out", str(out), "--tumour", str(inputs / "tumour.stl"), "--forbidden",
                        f"vessel={inputs / 'vessel.stl'}", "--forbidden", f"cloud={inputs / 'vessel.ply'}@LPS",
                        "--organ", str(inputs / "kidney.stl"), "--mesh-frame", "RAS", "--registration",
                        str(REGISTRATION), "--tumour-radius", "0.01", "--path-markups",
                        str(EXAMPLE / "path.mrk.json"), "--candidates-markups", str(inputs / "ports.mrk.json"),
                        "--no-bag"])
    printed = capsys.readouterr().out
    assert code == 0, printed
    assert "  vessel (vessel.stl, LPS: header SPACE=LPS):" in printed
    assert "  cloud (vessel.ply, LPS: suffix @LPS):" in printed
    assert "  tumour (tumour.stl, RAS: header SPACE=RAS):" in printed
    assert "  organ (kidney.stl, RAS: the build's default (--mesh-frame RAS): the file states none):" in printed
    assert "  registration: registration.tfm (ITK resampling transform fixed -> image LPS, fixed = lps-world" in printed
    sources = json.loads((out / "scene.json").read_text())["sources"]
    assert [(e["name"], e["space"], e["space_from"]) for e in sources["forbidden"]] == [
        ("vessel", "LPS", "header SPACE=LPS"), ("cloud", "LPS", "suffix @LPS")]
    assert (sources["organ"]["space"], sources["tumour"]["space"]) == ("RAS", "RAS")
    assert sources["registration"]["fixed_space"].startswith("lps-world: an LPS world")


# --------------------------------------------------------------------------------------------------
# NRRD per its specification
# --------------------------------------------------------------------------------------------------


def _box_labels(shape: tuple[int, int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Two overlapping boxes (voxel index ranges): masks of shape ``shape``."""
    a, b = np.zeros(shape, dtype=np.uint8), np.zeros(shape, dtype=np.uint8)
    a[2:7, 3:8, 2:9] = 1
    b[5:10, 4:9, 6:10] = 1
    return a, b


def test_nrrd_short_and_long_space_names_give_the_same_surface(tmp_path: Path) -> None:
    """``space: LPS`` is ``left-posterior-superior`` (the NRRD format allows both); RAS ones the same surface when
    the directions and origin are the LPS ones flipped. The truth: the NIfTI of the same voxels and RAS affine."""
    import nrrd

    a, _ = _box_labels((12, 12, 12))
    affine = np.eye(4)
    affine[:3, :3] = Rotation.from_euler("zyx", [20, -10, 35], degrees=True).as_matrix() @ np.diag([1.5, 2.0, 2.5])
    affine[:3, 3] = [12.0, -30.0, 44.0]
    nib.save(nib.Nifti1Image(a, affine), tmp_path / "truth.nii.gz")
    truth = read_surface(tmp_path / "truth.nii.gz", "1").vertices
    for space, flip in (("LPS", F), ("left-posterior-superior", F), ("RAS", np.eye(3)),
                        ("right-anterior-superior", np.eye(3))):
        header = {"space": space, "space directions": (flip @ affine[:3, :3]).T, "space origin": flip @ affine[:3, 3]}
        nrrd.write(str(tmp_path / f"{space}.nrrd"), a, header)
        surface = read_surface(tmp_path / f"{space}.nrrd", "1")
        np.testing.assert_allclose(surface.vertices, truth, rtol=0, atol=1e-5, err_msg=space)  # decimal header text
    assert read_surface(tmp_path / "LPS.nrrd", "1").space_from == "the format (NRRD space: LPS)"


def test_a_4d_layered_seg_nrrd_selects_a_segment_by_its_layer_and_label_value(tmp_path: Path) -> None:
    """Slicer writes overlapping segments as layers (``kinds: list domain domain domain``, ``space directions:
    none ...``): segment name -> ``SegmentN_Layer`` + ``SegmentN_LabelValue``; here both segments have value 1."""
    import nrrd

    shape = (12, 12, 12)
    a, b = _box_labels(shape)
    directions = np.diag([-1.2, -0.8, 2.0])  # LPS
    origin = np.array([10.0, 20.0, -5.0])
    header = {"space": "left-posterior-superior", "kinds": ["list", "domain", "domain", "domain"],
              "space directions": np.vstack([np.full(3, np.nan), directions]), "space origin": origin,
              "Segment0_Name": "liver", "Segment0_Layer": "0", "Segment0_LabelValue": "1",
              "Segment1_Name": "vessel", "Segment1_Layer": "1", "Segment1_LabelValue": "1"}
    nrrd.write(str(tmp_path / "layers.seg.nrrd"), np.stack([a, b]), header)
    affine = np.eye(4)  # the same voxels as a NIfTI: voxel -> RAS = F (directions^T i + origin)
    affine[:3, :3], affine[:3, 3] = F @ directions.T, F @ origin
    for name, mask in (("liver", a), ("vessel", b), ("liver+vessel", a | b)):
        nib.save(nib.Nifti1Image(mask.astype(np.uint8), affine), tmp_path / "truth.nii.gz")
        np.testing.assert_allclose(read_surface(tmp_path / "layers.seg.nrrd", name).vertices,
                                   read_surface(tmp_path / "truth.nii.gz", "1").vertices, rtol=0, atol=MM,
                                   err_msg=name)
    with pytest.raises(SceneInputError) as refused:
        read_surface(tmp_path / "layers.seg.nrrd", "1")
    assert str(refused.value) == ("layers.seg.nrrd: label 1: '1' is not a segment name (a layered file's label values "
                                  "repeat across layers: name the segment; segments: liver, vessel)")


# --------------------------------------------------------------------------------------------------
# registrations: both sides stated
# --------------------------------------------------------------------------------------------------


def _tfm(path: Path, a: np.ndarray, t: np.ndarray, c: np.ndarray) -> Path:
    path.write_text("#Insight Transform File V1.0\n#Transform 0\nTransform: AffineTransform_double_3_3\n"
                    f"Parameters: {' '.join(repr(float(x)) for x in (*a.ravel(), *t))}\n"
                    f"FixedParameters: {' '.join(repr(float(x)) for x in c)}\n")
    return path


def test_itk_tfm_in_each_convention_with_a_centre(tmp_path: Path) -> None:
    """``x_image_lps = A (x_fixed - c) + t + c``, so ``x_fixed = A^-1 (x_image_lps - t - c) + c`` with
    ``x_image_lps = F p`` (p the image point, RAS mm). ``robot``: the fixed point is the base point in mm;
    ``lps-world``: it is the base point in LPS, ``F x_base``."""
    a = Rotation.from_euler("xyz", [12, -40, 70], degrees=True).as_matrix()
    t, c = np.array([15.0, -250.0, 40.0]), np.array([-120.0, 60.0, 310.0])
    path = _tfm(tmp_path / "r.tfm", a, t, c)
    p = np.array([[1.0, 2.0, 3.0], [-50.0, 20.0, 7.0], [200.0, -100.0, 40.0]])
    fixed = (np.linalg.inv(a) @ (p @ F.T - t - c).T).T + c
    np.testing.assert_allclose(read_registration(path, "robot").apply(p), fixed * 1e-3, rtol=0, atol=1e-12)
    np.testing.assert_allclose(read_registration(path, "lps-world").apply(p), fixed @ F.T * 1e-3, rtol=0, atol=1e-12)
    np.testing.assert_allclose(read_registration(path).apply(p), fixed @ F.T * 1e-3, rtol=0, atol=1e-12)
    # by hand, A = I: robot x_base = F p - t; p = (1, 1, 1), t = (10, 20, 30) -> (-11, -21, -29) mm
    simple = _tfm(tmp_path / "s.tfm", np.eye(3), np.array([10.0, 20.0, 30.0]), np.array([5.0, 6.0, 7.0]))
    np.testing.assert_allclose(read_registration(simple, "robot").apply(np.ones((1, 3))), [[-0.011, -0.021, -0.029]],
                               rtol=0, atol=1e-15)
    registration = read_registration(path, "robot")
    assert registration.fixed == "robot" and "fixed = robot" in registration.source
    assert registration.as_json()["fixed_space"].startswith("robot: the robot base frame as is")


def test_the_example_registration_in_the_robot_convention_builds_the_same_scene(inputs: Path,  # noqa: F811
                                                                                tmp_path: Path) -> None:
    """The shipped .tfm (fixed = an LPS world, ``x_image = A x_f + o``) rewritten with the robot points as the
    fixed set: ``x_f = F x_base`` so ``A' = A F``, the same offset o, another centre; the same scene to 1e-9 m.
    Read with the wrong fixed space it is the scene mirrored (x and y of the base negated, then moved)."""
    values = dict(line.split(":", 1) for line in REGISTRATION.read_text().splitlines() if ":" in line)
    parameters = np.array(values["Parameters"].split(), dtype=float)
    centre = np.array(values["FixedParameters"].split(), dtype=float)
    a = parameters[:9].reshape(3, 3)
    offset = parameters[9:] + centre - a @ centre
    a_robot, c_robot = a @ F, np.array([-350.0, -80.0, 760.0])
    robot = _tfm(tmp_path / "robot.tfm", a_robot, offset - c_robot + a_robot @ c_robot, c_robot)
    want = build_scene(_spec(inputs, "vessel.stl")).scene
    got = build_scene(_spec(inputs, "vessel.stl", registration=robot, registration_fixed="robot")).scene
    for field in ("forbidden", "tumour_cloud", "path_poses"):
        np.testing.assert_allclose(getattr(got, field), getattr(want, field), rtol=0, atol=1e-9, err_msg=field)
    np.testing.assert_allclose(got.candidates.points, want.candidates.points, rtol=0, atol=1e-9)
    probe = np.array([[10.0, -20.0, 30.0]])
    wrong = read_registration(robot, "lps-world").apply(probe)
    assert np.linalg.norm(wrong - read_registration(REGISTRATION).apply(probe)) > 0.1  # tens of cm: mirrored


def test_json_registration_unknown_keys_and_fixed_space_on_other_files(tmp_path: Path) -> None:
    (tmp_path / "r.json").write_text(json.dumps({"matrix": np.eye(4).tolist(), "from": "image", "to": "robot"}))
    with pytest.raises(SceneInputError) as refused:
        read_registration(tmp_path / "r.json")
    assert str(refused.value) == ("registration (r.json): unknown key(s) from, to (known: matrix, coordinate_system, "
                                  "unit, direction)")
    (tmp_path / "ok.json").write_text(json.dumps({"matrix": np.eye(4).tolist()}))
    with pytest.raises(SceneInputError, match=r"^registration fixed space: 'robot' applies to an ITK \.tfm only"):
        read_registration(tmp_path / "ok.json", "robot")


# --------------------------------------------------------------------------------------------------
# bad files: one line naming the option, the file, the field and the reason; nothing half-written
# --------------------------------------------------------------------------------------------------


def test_markups_orientations_must_be_rotations(tmp_path: Path) -> None:
    """det +1 and orthonormal to 1e-6: a reflection and a scaling are refused naming ``orientation``."""
    points = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    rotation = Rotation.from_euler("z", 30, degrees=True).as_matrix()
    for name, bad, reason in (
            ("reflection", rotation @ np.diag([1.0, 1.0, -1.0]), "not a rotation: det -1 (a reflection: a "
                                                                  "rotation's det is +1)"),
            ("scaled", rotation * 1.001, "not a rotation: singular values [1.001, 1.001, 1.001] (a scaling or "
                                         "shear; a rotation's are all 1 to 1e-6)")):
        (tmp_path / f"{name}.mrk.json").write_text(json.dumps(_markups("Curve", "RAS", points,
                                                                       np.stack([rotation, bad]))))
        with pytest.raises(SceneInputError) as refused:
            read_markups(tmp_path / f"{name}.mrk.json")
        assert str(refused.value) == f"{name}.mrk.json.markups[0].controlPoints[1].orientation: {reason}"
    (tmp_path / "fine.mrk.json").write_text(json.dumps(_markups("Curve", "LPS", points, np.stack([rotation] * 2))))
    assert read_markups(tmp_path / "fine.mrk.json").orientations is not None


def test_damaged_label_maps_get_one_line_naming_the_option(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A truncated .nii.gz, one that is not gzip, one whose affine is all zero: exit 2, one line (an exception out
    of ``main`` would be the traceback)."""
    good = (EXAMPLE / "labels.nii.gz").read_bytes()
    (tmp_path / "truncated.nii.gz").write_bytes(good[: len(good) // 2])
    (tmp_path / "plain.nii.gz").write_bytes(gzip.decompress(good))  # a NIfTI, but not gzip-compressed
    labels = np.zeros((8, 8, 8), dtype=np.uint8)
    labels[2:5, 2:5, 2:5] = 3
    zero = nib.Nifti1Image(labels, np.eye(4))
    zero.set_sform(np.zeros((4, 4)), code=1)
    zero.set_qform(None, code=0)
    nib.save(zero, tmp_path / "zero.nii.gz")
    assert not np.asarray(nib.load(tmp_path / "zero.nii.gz").affine)[:3, :3].any()  # what the file says
    expected = {
        "truncated.nii.gz": "incision_scene build: --tumour: truncated.nii.gz: cannot read as NIfTI: ",
        "plain.nii.gz": "incision_scene build: --tumour: plain.nii.gz: cannot read as NIfTI: ",
        "zero.nii.gz": "incision_scene build: --tumour: zero.nii.gz.affine (sform/qform): singular (voxel axes' "
                       "singular values [0.0, 0.0, 0.0] mm): the voxels have no extent along some axis (a damaged "
                       "or zeroed header)",
    }
    for name, start in expected.items():
        assert scene_build(["build", "--out", str(tmp_path / "out"), "--tumour", f"{tmp_path / name}:3"]) == 2
        lines = [line for line in capsys.readouterr().err.splitlines() if not line.startswith("scene build: ")]
        assert len(lines) == 1 and lines[0].startswith(start), lines
        assert not (tmp_path / "out").exists()


def test_out_that_is_a_file_is_refused_before_any_work(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "scene").write_text("not a scene")
    assert scene_build(["build", "--out", str(tmp_path / "scene"), "--tumour", "missing.stl"]) == 2
    assert capsys.readouterr().err == (f"incision_scene build: --out {tmp_path / 'scene'}: exists and is not a "
                                       "directory (a scene is a directory)\n")
    assert (tmp_path / "scene").read_text() == "not a scene"
    assert scene_build(["build", "--out", str(tmp_path / "scene" / "sub"), "--tumour", "missing.stl"]) == 2
    assert capsys.readouterr().err == (f"incision_scene build: --out {tmp_path / 'scene' / 'sub'}: "
                                       f"{tmp_path / 'scene'} is not a directory\n")


def test_a_failed_build_or_bag_leaves_the_earlier_scene_as_it_was(inputs: Path, tmp_path: Path,  # noqa: F811
                                                                  monkeypatch: pytest.MonkeyPatch,
                                                                  capsys: pytest.CaptureFixture[str]) -> None:
    """The scene is written to a temporary sibling and moved in only when complete: a bad input, or a scene bag
    that cannot be written (the disk full: the writer's OSError), leaves ``--out`` as it was and no sibling; a
    rebuild replaces the scene's files and leaves the user's other files in the directory."""
    out = tmp_path / "scene"
    out.mkdir()
    (out / "notes.txt").write_text("the surgeon's notes")
    args = ["build", "--out", str(out), "--tumour", str(inputs / "tumour.stl"), "--forbidden",
            f"vessel={inputs / 'vessel.stl'}", "--registration", str(REGISTRATION), "--tumour-radius", "0.01",
            "--path-markups", str(EXAMPLE / "path.mrk.json"), "--candidates-markups", str(inputs / "ports.mrk.json")]
    assert scene_build([*args, "--no-bag"]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    capsys.readouterr()
    bad = [*args[:6], f"vessel={inputs / 'kidney.stl'}", *args[7:]]  # kidney.stl states no frame
    assert scene_build(bad) == 2
    assert capsys.readouterr().err.splitlines()[-1].startswith(
        "incision_scene build: --forbidden vessel: kidney.stl: no frame stated: the file has no SPACE= header")
    import incision_planner.ros.scene_bag as scene_bag

    def disk_full(*_: object, **__: object) -> list[str]:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(scene_bag, "write_scene_bag", disk_full)
    assert scene_build(args) == 2
    last = capsys.readouterr().err.splitlines()[-1]  # after the progress line
    assert last == (f"incision_scene build: --out {out}: not written (OSError: [Errno 28] No space left on device); "
                    "it is as it was")
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene"]  # no temporary sibling left
    monkeypatch.undo()
    assert scene_build([*args, "--name", "second"]) == 0
    assert json.loads((out / "scene.json").read_text())["name"] == "second" and (out / "scene_bag").is_dir()
    assert (out / "notes.txt").read_text() == "the surgeon's notes"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene"]


def test_a_nifti_with_one_time_point_is_its_3d_label_map(tmp_path: Path) -> None:
    """(X, Y, Z, 1), as some tools save a label map: the same surface as the (X, Y, Z) one; (X, Y, Z, 2) refused."""
    labels = np.zeros((8, 8, 8), dtype=np.uint8)
    labels[2:6, 3:6, 1:7] = 2
    affine = np.diag([1.5, 2.0, 0.5, 1.0])
    nib.save(nib.Nifti1Image(labels, affine), tmp_path / "a.nii.gz")
    nib.save(nib.Nifti1Image(labels[..., None], affine), tmp_path / "b.nii.gz")
    np.testing.assert_array_equal(read_surface(tmp_path / "b.nii.gz", "2").vertices,
                                  read_surface(tmp_path / "a.nii.gz", "2").vertices)
    nib.save(nib.Nifti1Image(np.stack([labels, labels], axis=-1), affine), tmp_path / "c.nii.gz")
    with pytest.raises(SceneInputError, match=r"^c.nii.gz: expected a 3-D label map, got 4 dimensions \(8, 8, 8, 2\)$"):
        read_surface(tmp_path / "c.nii.gz", "2")
