"""Assemble a :class:`~..model.Scene` from clinical files, and the provenance record scene.json keeps of them.

Every input is read in the patient frame (RAS, mm) by :mod:`.surfaces` / :mod:`.markups`, mapped to the robot
base frame (metres) by one :class:`~.frames.Registration`, and sampled (:mod:`.sampling`). The result is checked
by :func:`~..scene_checks.validate_scene`, as every scene is, plus the checks only clinical files need (unit
mix-ups, open meshes where a normal or an inside is needed).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..model import CandidateGrid, Candidates, Scene
from ..placement import placement_findings, with_mesh_hint
from ..readers import read_array
from ..scene import enclosing_sphere, load_scene
from ..scene_checks import validate_scene
from ..validation import SceneInputError
from .frames import LPS_TO_RAS, Registration, read_registration
from .markups import read_markups
from .path import circle_path, poses_from_frames
from .sampling import sample_surface
from .surfaces import FRAMES, Surface, read_surface

__all__ = ["BuildResult", "BuildSpec", "Source", "build_scene", "markups_path"]


@dataclass(frozen=True)
class Source:
    """One input file: ``path``, the label for a label map (value, segment name, ``a+b``), a ``name``, and the
    ``frame`` (``LPS`` / ``RAS``) its suffix states for a mesh or point file (None: the file's header says)."""

    path: Path
    label: str | None = None
    name: str = ""
    frame: str | None = None

    @staticmethod
    def parse(text: str, name: str = "") -> Source:
        """``FILE[:LABEL][@LPS|@RAS]``: the frame from exactly one of those two suffixes (any other ``@`` is part of
        the name), then the label after the last colon, if the name before it is a file."""
        frame = next((f for f in FRAMES if text.endswith(f"@{f}")), None)
        if frame is not None:
            text = text[: -len(frame) - 1]
        head, sep, tail = text.rpartition(":")
        if sep and head and Path(head).suffix:
            return Source(Path(head), tail, name or Path(head).name, frame)
        return Source(Path(text), None, name or Path(text).name, frame)


@dataclass(frozen=True, kw_only=True)
class BuildSpec:
    """What to build a scene from. Lengths in metres unless the name says otherwise.

    forbidden : the forbidden regions (label maps, meshes, point clouds), each sampled to ``spacing_mm``.
    tumour : label / mesh / points; its enclosing sphere is rho unless ``tumour_radius`` > 0.
    organ : the organ the tumour is on (the generated path's tangent plane; written as the display cloud).
    body : the skin / abdominal wall, written as ``body.stl`` for the arm-body collision check.
    registration : image (RAS mm) -> base file, or None (identity, mm -> m); ``registration_fixed``: an ITK .tfm's
        fixed space (:data:`~.frames.REGISTRATION_FIXED`, None: ``lps-world``).
    mesh_frame : ``LPS`` / ``RAS`` for a mesh or point file that states no frame (no suffix, no ``SPACE=``
        header); None: such a file is refused.
    path_markups / path_csv : the path as a markups curve with orientations, or a CSV of base-frame poses (N, 7);
        neither: generated (:func:`~.path.circle_path`) at ``path_margin`` outside rho, tilted ``path_tilt_deg``.
    candidates_markups : port sites (a markups point list); else ``candidates_on_body`` > 0: points of the body
        surface about that far apart (metres) inside ``candidates_region`` (x0, y0, z0, x1, y1, z1: a base-frame
        box); else ``grid`` (eq 28); else the base scene's.
    base_scene : the scene directory whose settings (robot, tool, gains, weights, steps) the new scene takes.
    """

    forbidden: tuple[Source, ...] = ()
    tumour: Source
    organ: Source | None = None
    body: Source | None = None
    registration: Path | None = None
    registration_fixed: str | None = None
    mesh_frame: str | None = None
    tumour_radius: float = 0.0
    path_markups: Path | None = None
    path_csv: Path | None = None
    path_margin: float = 0.001
    path_tilt_deg: float = 45.0
    path_poses: int = 361
    duration_s: float = 10.0
    candidates_markups: Path | None = None
    candidates_on_body: float = 0.0
    candidates_region: tuple[float, float, float, float, float, float] | None = None
    grid: CandidateGrid | None = None
    spacing_mm: float = 1.0
    base_scene: Path | None = None
    name: str = "clinical scene"


@dataclass(frozen=True)
class BuildResult:
    """The scene, the body mesh (vertices (V, 3) base frame m, faces) if one was given, the provenance record."""

    scene: Scene
    body: tuple[NDArray[np.float64], NDArray[np.int64]] | None
    record: dict[str, Any] = field(default_factory=dict)


@contextmanager
def _option(option: str) -> Iterator[None]:
    """Name the option a file came from in its reader's error: ``--tumour: t.nii.gz.affine: singular ...``."""
    try:
        yield
    except SceneInputError as error:
        raise SceneInputError(f"{option}: {error.field}", error.reason) from error


def _to_base(surface: Surface, registration: Registration) -> Surface:
    return replace(surface, vertices=registration.apply(surface.vertices))


def _closed_mesh(surface: Surface, what: str, source: Source) -> Any:
    """A trimesh of a watertight surface with outward normals; an open or point surface is an error here."""
    import trimesh

    if surface.faces is None:
        raise SceneInputError(f"{what} ({source.path.name})", "a point cloud has no surface: give a mesh or label")
    mesh = trimesh.Trimesh(surface.vertices, surface.faces, process=True)
    if not mesh.is_watertight:
        raise SceneInputError(f"{what} ({source.path.name})", "non-manifold mesh: not watertight, so its outward "
                                                              "normal / inside is undefined")
    trimesh.repair.fix_normals(mesh)
    return mesh


def markups_path(path: Path, registration: Registration) -> tuple[NDArray[np.float64], dict[str, Any]]:
    """Tool-tip poses (P, 7), base frame, metres, from a markups curve: positions and orientations (the columns
    of each control point's matrix are the tip frame's axes) mapped by ``registration``; and their record."""
    markups = read_markups(path, ("Curve", "ClosedCurve"))
    if markups.orientations is None:
        raise SceneInputError(f"{path.name}.controlPoints.orientation",
                              "a path curve needs an orientation at every control point (or generate the path)")
    rotations = np.einsum("ij,njk->nik", registration.rotation, markups.orientations)
    return poses_from_frames(registration.apply(markups.points), rotations), {
        "file": markups.frame, "transform": registration.source}


def _body_candidates(spec: BuildSpec, body: Surface | None) -> Candidates:
    """Candidates on the abdominal wall: the body surface (base frame, m) sampled ``candidates_on_body`` apart,
    kept inside ``candidates_region``."""
    if body is None:
        raise SceneInputError("candidates", "a grid on the abdominal wall needs the body surface (--body)")
    points = sample_surface(body, spec.candidates_on_body).points
    if spec.candidates_region is not None:
        low, high = np.asarray(spec.candidates_region[:3]), np.asarray(spec.candidates_region[3:])
        points = points[np.all((points >= low) & (points <= high), axis=1)]
    if not len(points):
        raise SceneInputError("candidates.region", f"no point of the body surface inside {spec.candidates_region}")
    return Candidates.from_points(points)


def _path(spec: BuildSpec, registration: Registration, centre: NDArray[np.float64], radius: float,
          organ: Any) -> tuple[NDArray[np.float64], dict[str, Any]]:
    """The tool-tip poses (P, 7) in the base frame and how they were made."""
    if spec.path_markups is not None:
        with _option("--path-markups"):
            return markups_path(spec.path_markups, registration)
    if spec.path_csv is not None:
        with _option("--path-csv"):
            poses = read_array(spec.path_csv, "path.poses", 7)
        return poses, {
            "file": f"{spec.path_csv.name}: poses x, y, z, qx, qy, qz, qw, base frame, metres (no conversion)"}
    if organ is None:
        raise SceneInputError("path", "no path given: a markups curve, a pose CSV, or an organ to generate it on")
    # The organ vertex nearest the centre and its (area-weighted, outward) normal: marching-cubes vertices are
    # within a voxel of each other, so this is the tangent plane there to a voxel.
    nearest = int(np.argmin(np.linalg.norm(organ.vertices - centre, axis=1)))
    closest, normal = np.asarray(organ.vertices[nearest]), np.asarray(organ.vertex_normals[nearest])
    path_radius = radius + spec.path_margin
    poses = circle_path(centre, normal, path_radius, math.radians(spec.path_tilt_deg), spec.path_poses)
    return poses, {"generated": f"circle of radius {path_radius:.6g} m (rho + {spec.path_margin} m) around the "
                                f"tumour centre in the organ's tangent plane (outward normal "
                                f"{np.round(normal, 6).tolist()} at {np.round(closest, 6).tolist()}), x_e tilted "
                                f"{spec.path_tilt_deg} deg to the plane, {spec.path_poses} poses"}


def build_scene(spec: BuildSpec, progress: Callable[[int, int, float, str], None] | None = None) -> BuildResult:
    """Read, convert, sample and check every input of ``spec``; the scene is in the base frame, metres.
    ``progress(done, total, elapsed_s, step)`` after each step (a surface read and sampled, the path, the checks).

    Raises
    ------
    SceneInputError
        Naming the file and the field: see the readers, plus a spacing not below d_c, an open mesh where its
        normal or inside is needed (organ, body), a suspected unit mismatch, a path the controller cannot track.
    """
    base = load_scene(spec.base_scene) if spec.base_scene is not None else load_scene(
        Path(__file__).resolve().parent.parent / "data" / "nephrectomy")
    d_c_mm = base.settings.repulsion.d_c * 1e3
    if not 0 < spec.spacing_mm < d_c_mm:
        raise SceneInputError("spacing_mm", f"{spec.spacing_mm} mm: must be > 0 and below d_c = {d_c_mm:g} mm, or a "
                                            "link could pass between samples unseen")
    started, steps = time.perf_counter(), [0]
    total = len(spec.forbidden) + 3 + (spec.organ is not None) + (spec.body is not None)

    def step(done_what: str) -> None:
        steps[0] += 1
        if progress is not None:
            progress(steps[0], total, time.perf_counter() - started, done_what)

    with _option("--registration"):
        registration = read_registration(spec.registration, spec.registration_fixed)
    record: dict[str, Any] = {"registration": registration.as_json(), "spacing_mm": spec.spacing_mm,
                              "forbidden": [], "frame": f"{base.frame_id}, metres"}

    def sampled(source: Source, what: str) -> tuple[Surface, NDArray[np.float64]]:
        with _option(f"--{what} {source.name}" if what == "forbidden" else f"--{what}"):
            surface = read_surface(source.path, source.label, source.frame, spec.mesh_frame)
        samples = sample_surface(surface, spec.spacing_mm)
        record_entry = {"file": str(source.path.name), "label": source.label, "frame": surface.frame,
                        "space": surface.space, "space_from": surface.space_from,
                        "transform": registration.source, "points": len(samples.points),
                        "sampling_error_mm": samples.error,
                        "marching_cubes_error_bound_mm": surface.voxel_mm / 2}
        if what == "forbidden":
            record["forbidden"].append({"name": source.name, **record_entry})
        else:
            record[what] = record_entry
        step(f"{source.name or what} sampled")
        return _to_base(surface, registration), registration.apply(samples.points)

    forbidden = [sampled(source, "forbidden")[1] for source in spec.forbidden]
    tumour_surface, tumour_points = sampled(spec.tumour, "tumour")
    centre, radius = enclosing_sphere(tumour_surface.vertices)
    radius = spec.tumour_radius or radius
    record["tumour"]["sphere"] = {"center_m": centre.tolist(), "radius_m": radius,
                                  "rho": "given" if spec.tumour_radius else "enclosing sphere"}
    organ_mesh, organ_points = None, np.zeros((0, 3))
    if spec.organ is not None:
        organ_surface, organ_points = sampled(spec.organ, "organ")
        organ_mesh = _closed_mesh(organ_surface, "organ", spec.organ)
    body, body_surface = None, None
    if spec.body is not None:
        body_surface, _ = sampled(spec.body, "body")
        body_mesh = _closed_mesh(body_surface, "body", spec.body)
        body = (np.asarray(body_mesh.vertices, dtype=float), np.asarray(body_mesh.faces, dtype=np.int64))
    poses, record["path"] = _path(spec, registration, centre, radius, organ_mesh)
    step("path")
    grid = spec.grid
    if spec.candidates_markups is not None:
        with _option("--candidates-markups"):
            markups = read_markups(spec.candidates_markups, ("Fiducial",))
        candidates = Candidates.from_points(registration.apply(markups.points))
        record["candidates"] = {"file": markups.frame, "transform": registration.source}
    elif spec.candidates_on_body > 0:
        candidates = _body_candidates(spec, body_surface)
        grid = None
        record["candidates"] = {"body surface": f"points about {spec.candidates_on_body} m apart on the body "
                                                f"surface inside the box {spec.candidates_region}"}
    elif grid is not None:
        candidates = grid.candidates()
        record["candidates"] = {"grid": "eq 28 grid, base frame, metres"}
    else:
        candidates, grid = base.candidates, base.grid
        record["candidates"] = {"grid": "the base scene's candidates"}
    forbidden_points = np.vstack(forbidden) if forbidden else np.zeros((0, 3))
    region_names = tuple(dict.fromkeys(source.name for source in spec.forbidden))  # a repeated name: one region
    regions = np.concatenate([np.zeros(0, np.int64)] + [
        np.full(len(points), region_names.index(source.name), dtype=np.int64)
        for source, points in zip(spec.forbidden, forbidden, strict=True)])
    scene = replace(base, name=spec.name, forbidden=forbidden_points, tumour_center=centre, tumour_radius=radius,
                    tumour_cloud=tumour_points, kidney_cloud=organ_points, path_poses=poses,
                    duration=spec.duration_s, candidates=candidates, grid=grid,
                    forbidden_regions=regions, region_names=region_names)
    # Checked with the body, which the scene directory keeps as a file: the placement check measures the
    # candidates against it (a mirrored mesh), raising before anything is written.
    checked = scene if body is None else replace(scene, body_vertices=body[0], body_faces=body[1])
    try:
        record["notes"] = validate_scene(checked)
    except SceneInputError as error:  # a mirrored body: say so when the mesh's own frame is the cause
        def flipped(vertices: NDArray[np.float64]) -> NDArray[np.float64]:  # base -> RAS mm, x and y flipped, back
            ras_mm = (vertices - registration.translation_m) @ registration.rotation * 1e3
            return registration.apply(ras_mm @ LPS_TO_RAS.T)

        raise with_mesh_hint(error, checked, flipped) from None
    record["placement"] = placement_findings(checked).measures
    step("checked")
    return BuildResult(scene=scene, body=body, record=record)
