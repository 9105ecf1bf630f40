"""Surfaces and point sets from clinical files, by file suffix, in the patient frame (RAS, mm).

One reader per file kind (:data:`SURFACE_READERS`, with the double suffixes ``.nii.gz``, ``.seg.nrrd``): label
maps (NIfTI via nibabel, affine voxel -> RAS; NRRD and Slicer ``.seg.nrrd`` via pynrrd, LPS or RAS as ``space``
says; a label by value or segment name) become the marching-cubes iso-surface at 0.5 (scikit-image: within half
a voxel of the true boundary); meshes (STL, OBJ, PLY with faces) via trimesh; point clouds (PLY without faces,
PCD: :func:`read_pcd`). The conventions: ``doc/design.md`` (Clinical inputs).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..validation import SceneInputError
from .frames import to_ras

__all__ = ["SURFACE_READERS", "Surface", "clinical_suffix", "read_pcd", "read_surface"]


@dataclass(frozen=True)
class Surface:
    """A surface (triangle mesh) or a point set, patient frame (RAS), millimetres.

    vertices : (V, 3).  faces : (F, 3) vertex indices, or None for a point set.
    voxel_mm : the label map's largest voxel edge (0 for meshes and clouds): the marching-cubes error bound is half.
    frame : what the file's coordinates were and how they were converted (for scene.json).
    """

    vertices: NDArray[np.float64]
    faces: NDArray[np.int64] | None
    frame: str
    voxel_mm: float = 0.0


SurfaceReader = Callable[[Path, str | None], Surface]

#: Double suffixes first: the longest suffix a name ends with picks the reader.
_DOUBLE_SUFFIXES = (".nii.gz", ".seg.nrrd", ".mrk.json")


def clinical_suffix(path: Path) -> str:
    """The suffix that names a file's kind: ``.nii.gz``, ``.seg.nrrd``, ``.mrk.json`` or the last suffix, lowercase."""
    name = path.name.lower()
    for suffix in _DOUBLE_SUFFIXES:
        if name.endswith(suffix):
            return suffix
    return path.suffix.lower()


def _label_surface(data: NDArray[np.generic], values: list[int], affine_ras: NDArray[np.float64], path: Path,
                   label: str, frame: str) -> Surface:
    """Marching cubes of ``isin(data, values)`` (padded by one empty voxel so the surface closes) -> RAS mm."""
    from skimage.measure import marching_cubes

    if data.ndim != 3:
        raise SceneInputError(f"{path.name}", f"expected a 3-D label map, got {data.ndim} dimensions {data.shape}"
                                             " (multi-layer segmentations are not supported)")
    mask = np.isin(data, values)
    if not mask.any():
        present = np.unique(data)
        raise SceneInputError(f"{path.name}: label {label}", f"empty label: no voxel has value(s) {values} "
                                                             f"(values present: {present[:20].tolist()})")
    padded = np.pad(mask.astype(np.float32), 1)
    vertices, faces, _, _ = marching_cubes(padded, level=0.5)
    vertices = vertices - 1.0  # undo the padding: voxel index coordinates
    ras = vertices @ affine_ras[:3, :3].T + affine_ras[:3, 3]
    voxel = float(np.max(np.linalg.norm(affine_ras[:3, :3], axis=0)))
    return Surface(vertices=ras, faces=faces.astype(np.int64), frame=frame, voxel_mm=voxel)


def _parse_label(label: str | None, path: Path, names: dict[str, int] | None = None) -> list[int]:
    if label is None:
        raise SceneInputError(f"{path.name}", "a label map needs a label (value, or segment name in a .seg.nrrd)")
    values = []
    for item in label.split("+"):
        if names is not None and item in names:
            values.append(names[item])
        else:
            try:
                values.append(int(item))
            except ValueError:
                known = f" (segments: {', '.join(names)})" if names else ""
                why = f"not a label value or segment name{known}"
                raise SceneInputError(f"{path.name}: label {label}", why) from None
    return values


def _read_nifti(path: Path, label: str | None) -> Surface:
    import nibabel as nib

    image: Any = nib.load(str(path))  # a Nifti1Image / Nifti2Image (nibabel types it as the base class)
    data = np.asarray(image.dataobj)
    affine = np.asarray(image.affine, dtype=np.float64)
    frame = f"{path.name}: NIfTI voxel -> RAS mm by its affine (sform/qform)"
    return _label_surface(data, _parse_label(label, path), affine, path, str(label), frame)


def _read_nrrd(path: Path, label: str | None) -> Surface:
    import nrrd

    data, header = nrrd.read(str(path))
    space = str(header.get("space", "")).lower()
    systems = {"left-posterior-superior": "LPS", "right-anterior-superior": "RAS"}
    if space not in systems:
        raise SceneInputError(f"{path.name}.space", f"unknown coordinate system {header.get('space')!r} "
                                                    "(expected left-posterior-superior or right-anterior-superior)")
    directions = np.asarray(header.get("space directions"), dtype=float)
    if directions.shape != (3, 3):
        raise SceneInputError(f"{path.name}.space directions", f"expected 3 vectors of 3, got {directions.shape}")
    affine = np.eye(4)
    # NRRD: row i of "space directions" is the step of index i in space; to RAS by the space's flip.
    affine[:3, :3] = to_ras(directions, systems[space], f"{path.name}.space").T
    affine[:3, 3] = to_ras(np.asarray(header.get("space origin", np.zeros(3)), dtype=float)[None],
                           systems[space], f"{path.name}.space")[0]
    names = {str(header[key]): int(header[key.replace("_Name", "_LabelValue")])
             for key in header if key.startswith("Segment") and key.endswith("_Name")
             and key.replace("_Name", "_LabelValue") in header}
    frame = f"{path.name}: NRRD index -> {systems[space]} mm by space directions/origin, converted to RAS"
    return _label_surface(data, _parse_label(label, path, names), affine, path, str(label), frame)


def _read_mesh(path: Path, label: str | None) -> Surface:
    """STL / OBJ / PLY via trimesh; a PLY without faces is a point cloud. Coordinates taken as RAS mm."""
    import trimesh

    loaded: Any = trimesh.load(str(path), process=False)
    if isinstance(loaded, trimesh.Scene):  # an OBJ of several objects: one mesh of them all
        loaded = loaded.dump(concatenate=True)
    vertices = np.asarray(loaded.vertices, dtype=np.float64)
    if not len(vertices):
        raise SceneInputError(f"{path.name}", "no vertices")
    faces = getattr(loaded, "faces", None)
    faces = np.asarray(faces, dtype=np.int64) if faces is not None and len(faces) else None
    kind = "mesh" if faces is not None else "point cloud"
    return Surface(vertices=vertices, faces=faces, frame=f"{path.name}: {kind}, coordinates as RAS mm")


def read_pcd(path: Path) -> NDArray[np.float64]:
    """The x, y, z fields of a PCL ``.pcd`` file (DATA ascii or binary; binary_compressed is refused).

    A small reader of its own: the maintained one on the registry (pypcd4) pulls in pydantic and a compiled LZF
    module for the compressed variant, heavier than the ~30 lines the two plain layouts need.
    """
    raw = path.read_bytes()
    header: dict[str, list[str]] = {}
    offset = 0
    while True:
        end = raw.index(b"\n", offset)
        line = raw[offset:end].decode("ascii", errors="replace").strip()
        offset = end + 1
        if line and not line.startswith("#"):
            key, *values = line.split()
            header[key.upper()] = values
            if key.upper() == "DATA":
                break
    fields, sizes, types = header.get("FIELDS", []), header.get("SIZE", []), header.get("TYPE", [])
    counts = [int(c) for c in header.get("COUNT", ["1"] * len(fields))]
    points = int(header.get("POINTS", ["0"])[0])
    missing = [axis for axis in "xyz" if axis not in fields]
    if missing:
        raise SceneInputError(f"{path.name}.FIELDS", f"no {', '.join(missing)} field (have: {', '.join(fields)})")
    layout = header["DATA"][0].lower()
    if layout == "ascii":
        table = np.loadtxt(raw[offset:].decode("ascii").splitlines(), dtype=float, ndmin=2)
        columns = np.cumsum([0, *counts])
        return np.stack([table[:, columns[fields.index(a)]] for a in "xyz"], axis=1)
    if layout != "binary":
        raise SceneInputError(f"{path.name}.DATA", f"unsupported layout {layout!r} (ascii or binary)")
    kinds = {"F": "f", "I": "i", "U": "u"}
    layout_of = zip(fields, sizes, types, counts, strict=True)
    dtype = np.dtype([(name, f"<{kinds[t]}{s}", (c,)) for name, s, t, c in layout_of])
    records = np.frombuffer(raw, dtype=dtype, count=points, offset=offset)
    return np.stack([records[a][:, 0].astype(float) for a in "xyz"], axis=1)


def _read_pcd_surface(path: Path, label: str | None) -> Surface:
    return Surface(vertices=read_pcd(path), faces=None, frame=f"{path.name}: PCD point cloud, coordinates as RAS mm")


SURFACE_READERS: dict[str, SurfaceReader] = {
    ".nii": _read_nifti, ".nii.gz": _read_nifti, ".nrrd": _read_nrrd, ".seg.nrrd": _read_nrrd,
    ".stl": _read_mesh, ".obj": _read_mesh, ".ply": _read_mesh, ".pcd": _read_pcd_surface,
}


def read_surface(path: str | Path, label: str | None = None) -> Surface:
    """The surface or point set in ``path`` (patient frame RAS, mm), the reader chosen by :func:`clinical_suffix`.

    ``label``: for label maps, a value, a segment name, or several joined by ``+``; ignored otherwise.

    Raises
    ------
    SceneInputError
        Naming the file: no such file, no reader for the suffix, an empty label, an unknown space, no vertices.
    """
    path = Path(path)
    suffix = clinical_suffix(path)
    reader = SURFACE_READERS.get(suffix)
    if reader is None:
        known = ", ".join(sorted(SURFACE_READERS))
        raise SceneInputError(f"{path.name}", f"no reader for {suffix!r} (readers: {known})")
    if not path.is_file():
        raise SceneInputError(f"{path}", "no such file")
    return reader(path, label)
