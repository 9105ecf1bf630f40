"""Write the shipped clinical example (core/data/clinical_example/): a synthetic CT label map and its markups.

    scripts/with_ros_env.sh python scripts/make_clinical_example.py [--out DIR]

Analytic shapes, defined in the robot base frame around the built-in scene's tumour (metres), then written in
the patient frame (RAS, mm) that a hospital's files use:
- ``labels.nii.gz`` (nibabel): uint8 labels 1 liver (ellipsoid), 2 kidney (ellipsoid with one axis along the
  built-in path's plane normal, the tumour centre on its surface), 3 tumour (sphere, r = 1 cm), 4 vessel (a thin
  ellipsoid across the upper ports' shafts); 2 mm voxels, an affine rotated 15 deg about z and 10 deg about x.
- ``registration.tfm``: the ITK resampling transform (robot base -> image, LPS mm, centre of rotation in
  FixedParameters), as 3D Slicer saves it: its fixed space is an LPS world (``--registration-fixed lps-world``).
- ``path.mrk.json``: the built-in path (core/data/nephrectomy/path_poses.npy) as a markups curve in LPS with
  orientations; ``ports.mrk.json``: 12 port sites of the eq 28 grid as a markups point list, in RAS.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import nibabel as nib
import numpy as np
from scipy.spatial.transform import Rotation

from incision_planner.core.clinical.frames import LPS_TO_RAS
from incision_planner.core.linalg import quat_to_matrix
from incision_planner.core.scene import builtin_scene

OUT = Path(__file__).resolve().parent.parent / "ros_ws/src/incision_planner/incision_planner/core/data/clinical_example"
#: image RAS mm -> base mm: the patient lies rotated in the robot's frame.
R_REG = Rotation.from_rotvec(np.radians(40.0) * np.array([1.0, 1.0, 1.0]) / np.sqrt(3.0)).as_matrix()
#: The base point (mm) the image's RAS origin maps to.
T_REG_MM = np.array([-420.0, -90.0, 740.0])
VOXEL_MM = 2.0
SHAPE = (130, 130, 130)
TUMOUR_CENTRE = np.array([-0.41, -0.11, 0.71])
#: The built-in path's plane normal (the kidney's outward normal at the tumour centre).
PLANE_NORMAL = np.array([0.94154983, 0.12240148, 0.31384994])


def ellipsoid(points: np.ndarray, centre: np.ndarray, axes: np.ndarray, semi: np.ndarray) -> np.ndarray:
    """Inside test of the ellipsoid with columns of ``axes`` as principal directions, base frame metres."""
    local = (points - centre) @ axes
    return np.sum((local / semi) ** 2, axis=-1) <= 1.0


def shapes() -> list[tuple[int, np.ndarray, np.ndarray, np.ndarray]]:
    """(label, centre, axes, semi-axes) of each shape in the base frame, metres, in painting order."""
    n = PLANE_NORMAL / np.linalg.norm(PLANE_NORMAL)
    u = np.cross(n, [0.0, 0.0, 1.0])
    u /= np.linalg.norm(u)
    kidney_axes = np.stack([n, u, np.cross(n, u)], axis=1)
    return [
        (1, np.array([-0.45, -0.08, 0.79]), np.eye(3), np.array([0.05, 0.04, 0.03])),
        (2, TUMOUR_CENTRE - 0.025 * n, kidney_axes, np.array([0.025, 0.035, 0.055])),
        (4, np.array([-0.33, -0.06, 0.778]), np.eye(3), np.array([0.006, 0.05, 0.006])),
        (3, TUMOUR_CENTRE, np.eye(3), np.array([0.01, 0.01, 0.01])),
    ]


def image_affine() -> np.ndarray:
    """Voxel -> RAS mm: 2 mm voxels, rotated, centred on the image point that maps to the tumour."""
    rotation = Rotation.from_euler("zx", [15.0, 10.0], degrees=True).as_matrix()
    affine = np.eye(4)
    affine[:3, :3] = rotation * VOXEL_MM
    centre_ras = R_REG.T @ (TUMOUR_CENTRE * 1e3 + np.array([0.0, 30.0, 40.0]) - T_REG_MM)
    affine[:3, 3] = centre_ras - affine[:3, :3] @ (np.array(SHAPE) - 1) / 2
    return affine


def write_tfm(path: Path) -> None:
    """The ITK resampling transform base -> image in LPS mm: x_img = A (x_base - c) + t + c (Slicer's .tfm)."""
    flip = LPS_TO_RAS
    # image -> base in RAS: p_b = R p + T; base -> image: p = R^T (p_b - T); to LPS on both sides: F . F
    a_lps = flip @ R_REG.T @ flip
    offset_lps = flip @ (-R_REG.T @ T_REG_MM)
    centre = np.array([-400.0, 100.0, 700.0])  # any centre: the offset absorbs it
    translation = offset_lps + a_lps @ centre - centre
    parameters = " ".join(f"{x:.17g}" for x in (*a_lps.ravel(), *translation))
    path.write_text("#Insight Transform File V1.0\n#Transform 0\nTransform: AffineTransform_double_3_3\n"
                    f"Parameters: {parameters}\nFixedParameters: {' '.join(f'{x:.17g}' for x in centre)}\n")


def to_image_ras(points_m: np.ndarray) -> np.ndarray:
    return (np.asarray(points_m) * 1e3 - T_REG_MM) @ R_REG


def markups(kind: str, system: str, points: np.ndarray, orientations: np.ndarray | None) -> dict:
    flip = LPS_TO_RAS if system == "LPS" else np.eye(3)
    controls = []
    for i, point in enumerate(points):
        control = {"id": str(i + 1), "label": f"{kind[0]}-{i + 1}", "position": (flip @ point).tolist(),
                   "positionStatus": "defined"}
        if orientations is not None:
            control["orientation"] = (flip @ orientations[i]).ravel().tolist()
        controls.append(control)
    return {"@schema": "https://raw.githubusercontent.com/slicer/slicer/main/Modules/Loadable/Markups/Resources/"
                       "Schema/markups-schema-v1.0.3.json#",
            "markups": [{"type": kind, "coordinateSystem": system, "coordinateUnits": "mm", "controlPoints": controls}]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=OUT)
    out = parser.parse_args().out
    out.mkdir(parents=True, exist_ok=True)
    affine = image_affine()
    index = np.stack(np.meshgrid(*(np.arange(s) for s in SHAPE), indexing="ij"), axis=-1).reshape(-1, 3)
    base = ((index @ affine[:3, :3].T + affine[:3, 3]) @ R_REG.T + T_REG_MM) * 1e-3
    labels = np.zeros(len(base), dtype=np.uint8)
    for value, centre, axes, semi in shapes():
        labels[ellipsoid(base, centre, axes, semi)] = value
    image = nib.Nifti1Image(labels.reshape(SHAPE), affine)
    image.header.set_xyzt_units("mm")
    nib.save(image, out / "labels.nii.gz")
    write_tfm(out / "registration.tfm")
    scene = builtin_scene()
    rotations = np.array([quat_to_matrix(q) for q in scene.path_poses[:, 3:]])
    path_ras = to_image_ras(scene.path_poses[:, :3])
    (out / "path.mrk.json").write_text(json.dumps(
        markups("Curve", "LPS", path_ras, np.einsum("ji,njk->nik", R_REG, rotations)), separators=(",", ":")))
    ports = np.array([p for p, (i, j) in zip(scene.candidates.points, scene.candidates.indices, strict=True)
                      if i in (1, 4, 7, 10) and j in (2, 4, 6)])
    (out / "ports.mrk.json").write_text(json.dumps(markups("Fiducial", "RAS", to_image_ras(ports), None),
                                                   separators=(",", ":")))
    print(f"wrote {out}: {', '.join(sorted(p.name for p in out.iterdir()))}")


if __name__ == "__main__":
    main()
