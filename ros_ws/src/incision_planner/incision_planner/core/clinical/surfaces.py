"""Surfaces and point sets from clinical files, by file suffix, in the patient frame (RAS, mm).

One reader per file kind (:data:`SURFACE_READERS`, with the double suffixes ``.nii.gz``, ``.seg.nrrd``): label
maps (NIfTI via nibabel, affine voxel -> RAS; NRRD and Slicer ``.seg.nrrd``, 3-D or 4-D layered, via pynrrd, in
the ``space`` it names; a label by value or segment name) become the marching-cubes iso-surface at 0.5; meshes
(STL, OBJ, PLY) via trimesh and point clouds (PLY without faces, PCD: :func:`read_pcd`) in the frame they state
(:func:`mesh_space`: a suffix, else Slicer's ``SPACE=`` header, else the build's default, else refused).
Every failure is a :class:`SceneInputError` naming the file and the field. Conventions: ``doc/design.md``.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..validation import SceneInputError
from .frames import LPS_TO_RAS, to_ras

__all__ = ["FRAMES", "LABEL_MAP_SUFFIXES", "NRRD_SPACES", "SURFACE_READERS", "Surface", "clinical_suffix",
           "header_space", "mesh_space", "read_pcd", "read_surface"]

#: The frames a mesh or point file may be stated in (a suffix ``@LPS`` / ``@RAS``, ``--mesh-frame``).
FRAMES = ("LPS", "RAS")
#: How to state a mesh's frame, for the refusal of a file that states none.
_HOW_TO_STATE = ("state it: FILE@LPS or FILE@RAS (e.g. --forbidden NAME=FILE@LPS), or --mesh-frame LPS|RAS for "
                 "every file that states none (3D Slicer 4.11+ writes SPACE=LPS in the header; older Slicer saved RAS)")

#: NRRD ``space`` values (the format's long names and their short forms) -> a point in that space to RAS.
NRRD_SPACES: dict[str, tuple[str, NDArray[np.float64]]] = {
    "right-anterior-superior": ("RAS", np.eye(3)), "ras": ("RAS", np.eye(3)),
    "left-anterior-superior": ("LAS", np.diag([-1.0, 1.0, 1.0])), "las": ("LAS", np.diag([-1.0, 1.0, 1.0])),
    "left-posterior-superior": ("LPS", LPS_TO_RAS), "lps": ("LPS", LPS_TO_RAS),
}


@dataclass(frozen=True)
class Surface:
    """A surface (triangle mesh) or a point set, patient frame (RAS), millimetres.

    vertices : (V, 3).  faces : (F, 3) vertex indices, or None for a point set.
    voxel_mm : the label map's largest voxel edge (0 for meshes and clouds): the marching-cubes error bound is half.
    frame : what the file's coordinates were and how they were converted (for scene.json).
    space : the frame the file's coordinates were taken in (``LPS``, ``RAS``, ...); ``space_from`` : who said so
        (the format, a ``SPACE=`` header, a suffix, the build's default).
    """

    vertices: NDArray[np.float64]
    faces: NDArray[np.int64] | None
    frame: str
    voxel_mm: float = 0.0
    space: str = "RAS"
    space_from: str = ""


#: A reader: (path, label, stated frame or None, the build's default frame or None) -> Surface.
SurfaceReader = Callable[[Path, str | None, str | None, str | None], Surface]

#: Double suffixes first: the longest suffix a name ends with picks the reader.
_DOUBLE_SUFFIXES = (".nii.gz", ".seg.nrrd", ".mrk.json")
#: Label maps: their frame is their header's (NIfTI affine RAS, NRRD ``space``), never a suffix's.
LABEL_MAP_SUFFIXES = (".nii", ".nii.gz", ".nrrd", ".seg.nrrd")


def clinical_suffix(path: Path) -> str:
    """The suffix that names a file's kind: ``.nii.gz``, ``.seg.nrrd``, ``.mrk.json`` or the last suffix, lowercase."""
    name = path.name.lower()
    for suffix in _DOUBLE_SUFFIXES:
        if name.endswith(suffix):
            return suffix
    return path.suffix.lower()


def _check_affine(affine_ras: NDArray[np.float64], field: str) -> None:
    """A voxel -> RAS affine must be finite and invertible, or every voxel collapses onto a plane or a point."""
    if not np.all(np.isfinite(affine_ras)):
        raise SceneInputError(field, "not finite")
    edges = np.linalg.svd(affine_ras[:3, :3], compute_uv=False)
    if edges[0] == 0 or edges[-1] <= 1e-9 * edges[0]:
        raise SceneInputError(field, f"singular (voxel axes' singular values {np.round(edges, 9).tolist()} mm): the "
                                     "voxels have no extent along some axis (a damaged or zeroed header)")


def _label_surface(mask: NDArray[np.bool_], affine_ras: NDArray[np.float64], frame: str, space: str,
                   space_from: str) -> Surface:
    """Marching cubes of the binary ``mask`` (I, J, K), padded by one empty voxel so the surface closes, -> RAS mm
    by ``affine_ras`` (4, 4), voxel index -> RAS mm."""
    from skimage.measure import marching_cubes

    padded = np.pad(mask.astype(np.float32), 1)
    vertices, faces, _, _ = marching_cubes(padded, level=0.5)
    vertices = vertices - 1.0  # undo the padding: voxel index coordinates
    ras = vertices @ affine_ras[:3, :3].T + affine_ras[:3, 3]
    voxel = float(np.max(np.linalg.norm(affine_ras[:3, :3], axis=0)))
    return Surface(vertices=ras, faces=faces.astype(np.int64), frame=frame, voxel_mm=voxel, space=space,
                   space_from=space_from)


def _mask(data: NDArray[np.generic], values: list[int], path: Path, label: str) -> NDArray[np.bool_]:
    """``isin(data, values)`` of a 3-D label map; an empty one is an error listing the values present."""
    if data.ndim != 3:
        raise SceneInputError(f"{path.name}", f"expected a 3-D label map, got {data.ndim} dimensions {data.shape}")
    mask = np.isin(data, values)
    if not mask.any():
        present = np.unique(data)
        raise SceneInputError(f"{path.name}: label {label}", f"empty label: no voxel has value(s) {values} "
                                                             f"(values present: {present[:20].tolist()})")
    return mask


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


def _read_nifti(path: Path, label: str | None, stated: str | None, default: str | None) -> Surface:
    import nibabel as nib

    try:
        image: Any = nib.load(str(path))  # a Nifti1Image / Nifti2Image (nibabel types it as the base class)
        data = np.asarray(image.dataobj)  # read here: a truncated or non-gzip file fails here, not at load
        affine = np.asarray(image.affine, dtype=np.float64)
    except Exception as error:  # nibabel raises EOFError, gzip/zlib errors, ImageFileError, ValueError, ...
        raise SceneInputError(f"{path.name}", f"cannot read as NIfTI: {_reason(error)}") from error
    _check_affine(affine, f"{path.name}.affine (sform/qform)")
    if data.ndim > 3 and all(size == 1 for size in data.shape[3:]):
        data = data.reshape(data.shape[:3])  # (X, Y, Z, 1): one time point or component, the 3-D map
    frame = f"{path.name}: NIfTI voxel -> RAS mm by its affine (sform/qform)"
    mask = _mask(data, _parse_label(label, path), path, str(label))
    return _label_surface(mask, affine, frame, "RAS", "the format (NIfTI affine: RAS)")


def _reason(error: BaseException) -> str:
    """One line of an exception from a library reader: its text, or its type when it has none."""
    text = " ".join(str(error).split())
    return f"{type(error).__name__}: {text}" if text else type(error).__name__


def _read_nrrd(path: Path, label: str | None, stated: str | None, default: str | None) -> Surface:
    """NRRD and Slicer ``.seg.nrrd``: 3-D, or 4-D layered (``kinds: list domain domain domain``, Slicer's file
    when segments overlap; a segment is ``SegmentN_Layer`` + ``SegmentN_LabelValue``)."""
    import nrrd

    try:
        data, header = nrrd.read(str(path))
    except Exception as error:  # pynrrd raises NRRDError, gzip/zlib errors, ValueError, ...
        raise SceneInputError(f"{path.name}", f"cannot read as NRRD: {_reason(error)}") from error
    given = header.get("space")
    if given is None:
        raise SceneInputError(f"{path.name}.space", "missing: without a named space (only 'space dimension') the "
                                                    "file has no patient frame; expected LPS, RAS or LAS")
    if str(given).lower() not in NRRD_SPACES:
        raise SceneInputError(f"{path.name}.space", f"unknown coordinate system {given!r} (expected one of "
                                                    f"{', '.join(sorted(k for k in NRRD_SPACES if '-' in k))} or "
                                                    "their short forms RAS, LAS, LPS)")
    space, to_ras_matrix = NRRD_SPACES[str(given).lower()]
    layered = data.ndim == 4
    try:
        directions = np.asarray(header.get("space directions"), dtype=float)
        origin = np.asarray(header.get("space origin", np.zeros(3)), dtype=float).reshape(3)
    except (TypeError, ValueError) as error:
        raise SceneInputError(f"{path.name}.space directions", f"not numbers: {error}") from error
    if layered and directions.shape == (4, 3) and not np.isfinite(directions[0]).any():
        directions = directions[1:]  # the layer axis ("none")
    if directions.shape != (3, 3):
        raise SceneInputError(f"{path.name}.space directions", f"expected 3 vectors of 3 (or 'none' and 3 for a "
                                                               f"layered file), got {directions.shape}")
    affine = np.eye(4)
    # NRRD: row i of "space directions" is the step of index i in space; to RAS by the space's flip.
    affine[:3, :3] = (directions @ to_ras_matrix.T).T
    affine[:3, 3] = to_ras_matrix @ origin
    _check_affine(affine, f"{path.name}.space directions")
    segments = _segments(header, path)
    frame = f"{path.name}: NRRD index -> {space} mm by space directions/origin ('space: {given}'), converted to RAS"
    mask = _segment_mask(data, label, segments, path) if layered else _mask(
        data, _parse_label(label, path, {name: value for name, (_, value) in segments.items()}), path, str(label))
    return _label_surface(mask, affine, frame, space, f"the format (NRRD space: {given})")


def _segments(header: dict[str, Any], path: Path) -> dict[str, tuple[int, int]]:
    """Segment name -> (layer, label value) of a Slicer ``.seg.nrrd`` header (layer 0 when not stated)."""
    segments = {}
    for key in header:
        if key.startswith("Segment") and key.endswith("_Name"):
            prefix = key[: -len("_Name")]
            if f"{prefix}_LabelValue" not in header:
                continue
            try:
                segments[str(header[key])] = (int(header.get(f"{prefix}_Layer", 0)),
                                              int(header[f"{prefix}_LabelValue"]))
            except ValueError as error:
                raise SceneInputError(f"{path.name}.{prefix}_LabelValue", f"not an integer: {error}") from error
    return segments


def _segment_mask(data: NDArray[np.generic], label: str | None, segments: dict[str, tuple[int, int]],
                  path: Path) -> NDArray[np.bool_]:
    """The union of the named segments of a layered (L, I, J, K) label map: a name picks its layer and value."""
    if label is None:
        raise SceneInputError(f"{path.name}", "a label map needs a label (a segment name in a layered .seg.nrrd)")
    mask = np.zeros(data.shape[1:], dtype=bool)
    for item in label.split("+"):
        if item not in segments:
            raise SceneInputError(f"{path.name}: label {label}", f"{item!r} is not a segment name (a layered file's "
                                                                 "label values repeat across layers: name the "
                                                                 f"segment; segments: {', '.join(segments)})")
        layer, value = segments[item]
        if not 0 <= layer < data.shape[0]:
            raise SceneInputError(f"{path.name}: segment {item}", f"layer {layer} of {data.shape[0]}")
        mask |= data[layer] == value
    if not mask.any():
        raise SceneInputError(f"{path.name}: label {label}", "empty label: no voxel of its layer has its value")
    return mask


_SPACE_TAG = re.compile(rb"SPACE=([A-Za-z]+)")


def header_space(path: Path) -> str | None:
    """The frame a mesh or point file's header states, as 3D Slicer writes and reads it: ``SPACE=LPS`` (or RAS)
    in the STL header (binary: its 80 bytes; ASCII: the ``solid`` line), in a PLY ``comment``/``obj_info`` line,
    in an OBJ or PCD ``#`` comment line before the data; None when it states none.

    Raises
    ------
    SceneInputError
        ``"<file>: header SPACE=XYZ: unknown (expected LPS or RAS)"``.
    """
    with path.open("rb") as stream:
        head = stream.read(1 << 16)
    suffix = clinical_suffix(path)
    if suffix == ".stl":
        texts = [head[:80], head.split(b"\n", 1)[0][:1024]]
    elif suffix == ".ply":
        lines = head.split(b"end_header", 1)[0].splitlines()
        texts = [line for line in lines if line.startswith((b"comment", b"obj_info"))]
    else:  # OBJ and PCD: the comment lines of the header
        texts = [line for line in head.splitlines()[:200] if line.lstrip().startswith(b"#")]
    for text in texts:
        found = _SPACE_TAG.search(text)
        if found:
            value = found.group(1).decode("ascii")
            if value.upper() not in FRAMES:
                raise SceneInputError(f"{path.name}", f"header SPACE={value}: unknown (expected LPS or RAS)")
            return value.upper()
    return None


def mesh_space(path: Path, stated: str | None, default: str | None) -> tuple[str, str]:
    """The frame a mesh or point file is taken in and who said so: the ``stated`` suffix wins, then the file's
    ``SPACE=`` header (:func:`header_space`), then the build's ``default``; neither is an error saying how."""
    header = header_space(path)
    if stated is not None:
        if stated not in FRAMES:
            raise SceneInputError(f"{path.name}@{stated}", f"unknown frame (expected {' or '.join(FRAMES)})")
        overridden = f" (overrides the header's SPACE={header})" if header is not None and header != stated else ""
        return stated, f"suffix @{stated}{overridden}"
    if header is not None:
        return header, f"header SPACE={header}"
    if default is not None:
        if default not in FRAMES:
            raise SceneInputError("mesh frame", f"unknown {default!r} (expected {' or '.join(FRAMES)})")
        return default, f"the build's default (--mesh-frame {default}): the file states none"
    raise SceneInputError(f"{path.name}", f"no frame stated: the file has no SPACE= header and no @LPS/@RAS "
                                          f"suffix; {_HOW_TO_STATE}")


def _read_mesh(path: Path, label: str | None, stated: str | None, default: str | None) -> Surface:
    """STL / OBJ / PLY via trimesh; a PLY without faces is a point cloud. In the frame :func:`mesh_space` says."""
    import trimesh

    space, space_from = mesh_space(path, stated, default)
    try:
        loaded: Any = trimesh.load(str(path), process=False)
        if isinstance(loaded, trimesh.Scene):  # an OBJ of several objects: one mesh of them all
            loaded = loaded.dump(concatenate=True)
        vertices = np.asarray(loaded.vertices, dtype=np.float64)
        faces = getattr(loaded, "faces", None)
    except Exception as error:  # trimesh raises ValueError, KeyError, IndexError, struct.error, ... on bad files
        raise SceneInputError(f"{path.name}", f"cannot read as {clinical_suffix(path)[1:].upper()}: "
                                              f"{_reason(error)}") from error
    if vertices.ndim != 2 or not len(vertices):
        raise SceneInputError(f"{path.name}", "no vertices")
    if not np.all(np.isfinite(vertices)):
        raise SceneInputError(f"{path.name}", "vertices not finite (NaN or Inf)")
    faces = np.asarray(faces, dtype=np.int64) if faces is not None and len(faces) else None
    kind = "mesh" if faces is not None else "point cloud"
    return Surface(vertices=to_ras(vertices, space, f"{path.name}"), faces=faces,
                   frame=f"{path.name}: {kind} in {space} mm ({space_from}), converted to RAS", space=space,
                   space_from=space_from)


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


def _read_pcd_surface(path: Path, label: str | None, stated: str | None, default: str | None) -> Surface:
    space, space_from = mesh_space(path, stated, default)
    try:
        points = read_pcd(path)
    except SceneInputError:
        raise
    except (ValueError, IndexError, KeyError, TypeError) as error:  # a damaged header or body
        raise SceneInputError(f"{path.name}", f"cannot read as PCD: {_reason(error)}") from error
    if not len(points) or not np.all(np.isfinite(points)):
        raise SceneInputError(f"{path.name}", f"{len(points)} points, or some not finite")
    return Surface(vertices=to_ras(points, space, f"{path.name}"), faces=None,
                   frame=f"{path.name}: PCD point cloud in {space} mm ({space_from}), converted to RAS", space=space,
                   space_from=space_from)


SURFACE_READERS: dict[str, SurfaceReader] = {
    ".nii": _read_nifti, ".nii.gz": _read_nifti, ".nrrd": _read_nrrd, ".seg.nrrd": _read_nrrd,
    ".stl": _read_mesh, ".obj": _read_mesh, ".ply": _read_mesh, ".pcd": _read_pcd_surface,
}


def read_surface(path: str | Path, label: str | None = None, frame: str | None = None,
                 default_frame: str | None = None) -> Surface:
    """The surface or point set in ``path`` (patient frame RAS, mm), the reader chosen by :func:`clinical_suffix`.

    ``label``: for label maps, a value, a segment name, or several joined by ``+``; ignored otherwise.
    ``frame``: ``LPS`` / ``RAS`` of a mesh or point file, stated by its suffix (wins over its header);
    ``default_frame``: the build's default for a mesh or point file that states none (:func:`mesh_space`).

    Raises
    ------
    SceneInputError
        Naming the file: no such file, no reader for the suffix, a damaged file, a singular affine, an empty label,
        an unknown space, no frame stated, a frame suffix on a label map, no vertices.
    """
    path = Path(path)
    suffix = clinical_suffix(path)
    reader = SURFACE_READERS.get(suffix)
    if reader is None:
        known = ", ".join(sorted(SURFACE_READERS))
        raise SceneInputError(f"{path.name}", f"no reader for {suffix!r} (readers: {known})")
    if not path.is_file():
        raise SceneInputError(f"{path}", "no such file")
    if frame is not None and suffix in LABEL_MAP_SUFFIXES:
        raise SceneInputError(f"{path.name}@{frame}", "a label map's frame is its header's (NIfTI: RAS by its "
                                                      "affine; NRRD: its space field): drop the suffix")
    return reader(path, label, frame, default_frame)
