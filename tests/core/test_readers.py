"""Scene array files are read by suffix: the same scene written as .npy and as .csv loads to the same arrays,
a reader registered for a new suffix is used with no other change, and bad files name the field and the file."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from incision_planner.core import readers
from incision_planner.core.scene import BUILTIN_SCENE_DIR, load_scene


def copy_scene(tmp_path: Path) -> Path:
    target = tmp_path / "scene"
    shutil.copytree(BUILTIN_SCENE_DIR, target)
    return target


def rename_arrays(directory: Path, suffix: str, write) -> None:
    """Rewrite every .npy the scene names as ``suffix`` with ``write(path, array)`` and point scene.json at it."""
    spec_path = directory / "scene.json"
    text = spec_path.read_text()
    for npy in sorted(directory.glob("*.npy")):
        write(npy.with_suffix(suffix), np.load(npy))
        text = text.replace(npy.name, npy.with_suffix(suffix).name)
        npy.unlink()
    spec_path.write_text(text)


def test_csv_scene_equals_npy_scene(tmp_path: Path) -> None:
    reference = load_scene(BUILTIN_SCENE_DIR)
    directory = copy_scene(tmp_path)
    rename_arrays(directory, ".csv", lambda p, a: np.savetxt(p, a, delimiter=",", fmt="%.17g"))
    scene = load_scene(directory)
    for name in ("forbidden", "path_poses", "tumour_cloud", "kidney_cloud", "tumour_center"):
        np.testing.assert_array_equal(getattr(scene, name), getattr(reference, name), err_msg=name)


def test_a_registered_reader_is_used_by_load_scene(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(readers, "READERS", dict(readers.READERS))
    readers.register_reader(".bin", lambda path: np.fromfile(path, dtype="<f8").reshape(-1, 3 if
                                                                                       "pose" not in path.name else 7))
    reference = load_scene(BUILTIN_SCENE_DIR)
    directory = copy_scene(tmp_path)
    rename_arrays(directory, ".bin", lambda p, a: np.ascontiguousarray(a, dtype="<f8").tofile(p))
    scene = load_scene(directory)
    np.testing.assert_array_equal(scene.forbidden, reference.forbidden)
    np.testing.assert_array_equal(scene.path_poses, reference.path_poses)


def test_bad_array_files_name_the_field_and_the_file(tmp_path: Path) -> None:
    directory = copy_scene(tmp_path)
    spec = json.loads((directory / "scene.json").read_text())
    cloud = spec["forbidden"]["cloud"]
    np.save(directory / cloud, np.zeros((4, 2)))
    with pytest.raises(ValueError, match=rf"forbidden\.cloud: expected an \(N, 3\) array in {cloud}"):
        load_scene(directory)
    spec["forbidden"]["cloud"] = "liver.xyz"
    (directory / "scene.json").write_text(json.dumps(spec))
    with pytest.raises(ValueError, match=r"forbidden\.cloud: liver\.xyz: no reader for '\.xyz'"):
        load_scene(directory)
    spec["forbidden"]["cloud"] = "missing.npy"
    (directory / "scene.json").write_text(json.dumps(spec))
    with pytest.raises(ValueError, match=r"forbidden\.cloud: .*missing\.npy: no such file"):
        load_scene(directory)


def test_a_broken_scene_json_names_the_file(tmp_path: Path) -> None:
    directory = copy_scene(tmp_path)
    spec_path = directory / "scene.json"
    spec = json.loads(spec_path.read_text())
    spec_path.write_text(spec_path.read_text()[:40])  # cut mid-document, as an interrupted copy leaves it
    with pytest.raises(ValueError, match=rf"^{spec_path}: not valid JSON \("):
        load_scene(directory)
    del spec["path"]
    spec_path.write_text(json.dumps(spec))
    with pytest.raises(ValueError, match=rf"^{spec_path}: path: missing"):
        load_scene(directory)
