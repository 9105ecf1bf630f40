"""The Scene value type, candidate grids (eq 28), the built-in partial-nephrectomy scene, the CLI/planner overrides.

A scene directory holds a ``scene.json`` with every number and the point clouds / path as ``.npy`` files, all
in the robot base frame, metres (see ``data/nephrectomy/README.md``). The built-in scene is *synthetic*: the
paper publishes no geometry, so it was built to match the paper's description.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from .chain import ChainSpec, ToolSpec
from .metrics import CostWeights, weight_names
from .model import AdmittanceGains, CandidateGrid, Candidates, RepulsionParams, Scene, SimulationSettings
from .readers import read_array
from .robots import RobotSpec, robot_entry
from .validation import MIN_TUMOUR_RADIUS, SceneInputError, check_body_mesh, check_tumour_points

BUILTIN_SCENE_DIR = Path(__file__).resolve().parent / "data" / "nephrectomy"


def _angle(value: float | str) -> float:
    """Parse an angle given as a number or as a string like "+pi/2", "-pi/2", "0"."""
    if isinstance(value, (int, float)):
        return float(value)
    text = value.replace(" ", "")
    match = re.fullmatch(r"([+-]?)(\d*\.?\d*)\*?(pi)?(?:/(\d+\.?\d*))?", text)
    if not match or not (match.group(2) or match.group(3)):
        raise ValueError(f"angle: cannot parse {value!r}")
    sign = -1.0 if match.group(1) == "-" else 1.0
    number = float(match.group(2)) if match.group(2) else 1.0
    number *= math.pi if match.group(3) else 1.0
    number /= float(match.group(4)) if match.group(4) else 1.0
    return sign * number


def _load_cloud(directory: Path, name: str | None, what: str) -> np.ndarray:
    if not name:
        return np.zeros((0, 3))
    return read_array(directory / name, what, 3)


def _load_regions(directory: Path, spec: Mapping[str, Any]) -> dict[str, Any]:
    """scene.json's ``forbidden.regions`` (an ``.npy`` of one region index per forbidden point) and
    ``forbidden.region_names`` (the name of each index), as Scene fields; both absent: one unnamed region."""
    fields: dict[str, Any] = {}
    if spec.get("regions"):
        path = directory / spec["regions"]
        try:
            regions = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as error:
            raise SceneInputError("forbidden.regions", f"{path}: cannot be read: {error}") from error
        if regions.ndim != 1 or (regions.size and not np.issubdtype(regions.dtype, np.integer)):
            raise SceneInputError("forbidden.regions", f"{path.name}: expected (M,) integers, got {regions.shape} "
                                                       f"{regions.dtype}")
        fields["forbidden_regions"] = regions.astype(np.int64)
    names = spec.get("region_names", [])
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise SceneInputError("forbidden.region_names", f"expected a list of names, got {names!r:.60}")
    if names:
        fields["region_names"] = tuple(names)
    return fields


def load_body_mesh(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """scene.json's ``body_mesh``: a triangle mesh file trimesh reads (STL, OBJ, PLY, ...), base frame, metres.

    Returns vertices (V, 3) and faces (F, 3). Raises a SceneInputError naming ``body_mesh`` when the file is
    missing, unreadable, not a triangle mesh, or fails :func:`~.validation.check_body_mesh`.
    """
    import trimesh  # only scenes with a body read meshes

    if not path.is_file():
        raise SceneInputError("body_mesh", f"no such file {str(path)!r}")
    try:
        mesh = trimesh.load(str(path), force="mesh")
    except Exception as error:  # trimesh raises many kinds for a bad file
        raise SceneInputError("body_mesh", f"{path}: cannot read a mesh ({error})") from error
    vertices = np.asarray(getattr(mesh, "vertices", np.zeros((0, 3))), dtype=float)
    faces = np.asarray(getattr(mesh, "faces", np.zeros((0, 3))), dtype=np.int64)
    if not len(faces):
        raise SceneInputError("body_mesh", f"{path}: no triangles")
    check_body_mesh(vertices, faces)
    return vertices, faces


def _robot_from_json(spec: dict[str, Any]) -> tuple[RobotSpec, tuple[float, ...] | None]:
    """scene.json's ``robot``: a registered name (:data:`~.robots.ROBOTS`; a DH robot takes ``dh_standard`` if
    given) or ``"urdf"`` with ``urdf_path`` and ``flange_frame``. Returns the spec and the registry's arm seed
    (None for a URDF: the scene's ``seed_q`` or the default's)."""
    model = spec.get("model", "kuka_lwr4plus")
    # The base pose and the tool mounting apply to any robot (registered or not); missing keys keep identity.
    placement: dict[str, Any] = {key: tuple(float(v) for v in spec[key])
                                 for key in ("base_xyz", "base_rpy", "mount_xyz") if key in spec}
    if model == "urdf":
        robot = RobotSpec(
            model="urdf", urdf_path=spec["urdf_path"], flange_frame=spec["flange_frame"],
            wrist_rpy=tuple(spec.get("wrist_rpy", (0.0, -math.pi / 2, 0.0))), **placement,
        )
        return robot, None
    entry = robot_entry(model)
    robot = replace(entry.build(), **placement)
    dh = spec.get("dh_standard", {})
    if dh and robot.model == "kuka_lwr4plus":
        robot = replace(
            robot, dh_d=tuple(float(x) for x in dh["d"]), dh_a=tuple(float(x) for x in dh["a"]),
            dh_alpha=tuple(_angle(x) for x in dh["alpha"]),
        )
    return robot, entry.seed_q


def settings_from_json(spec: dict[str, Any]) -> tuple[SimulationSettings, CostWeights]:
    """Simulation settings and weights from a scene.json-like dict (missing entries keep the defaults)."""
    params = spec.get("params", {})
    robot, arm_seed = _robot_from_json(spec.get("robot", {}))
    tool_spec = spec.get("tool", {})
    tool = ToolSpec(
        shaft_length=float(params.get("L", tool_spec.get("shaft_length", 0.25))),
        link_lengths=tuple(float(x) for x in tool_spec.get("link_lengths", (params.get("l1", 0.01),
                                                                              params.get("l2", 0.01)))),
        joint_axes=tuple(tool_spec.get("joint_axes", ("z", "y"))),
    )
    gains = AdmittanceGains(**{k: float(params[k]) for k in ("a", "k1", "k2", "d1", "d2") if k in params})
    repulsion = RepulsionParams(
        d_c=float(params.get("d_c", 0.002)), d_0=float(params.get("d_0", 0.00425)),
        k_rep=float(params.get("k_rep", 1.0)),
    )
    simulation = spec.get("simulation", {})
    initial = spec.get("initial_configuration", {})
    defaults = SimulationSettings()
    if arm_seed is None:
        arm_seed = defaults.seed_q[: -tool.m]
    seed = tuple(float(x) for x in initial.get("seed_q", arm_seed))
    seed += tuple(float(x) for x in initial.get("seed_qa", defaults.seed_q[-tool.m :]))
    exclusion = spec.get("exclusion_bounds", {})
    checks = spec.get("arm_checks", {})
    settings = SimulationSettings(
        chain=ChainSpec(robot=robot, tool=tool), gains=gains, repulsion=repulsion,
        dt=float(simulation.get("dt", defaults.dt)), steps=int(simulation.get("steps", defaults.steps)),
        seed_q=seed,
        tip_error_bound=float(exclusion.get("tip_error_m", defaults.tip_error_bound)),
        rcm_error_bound=float(exclusion.get("rcm_error_m", defaults.rcm_error_bound)),
        record_every=int(simulation.get("record_every", defaults.record_every)),
        transient_s=float(simulation.get("transient_s", defaults.transient_s)),
        ik_tolerance=float(initial.get("ik_tolerance", defaults.ik_tolerance)),
        ik_max_iterations=int(initial.get("ik_max_iterations", defaults.ik_max_iterations)),
        check_joint_limits=bool(checks.get("joint_limits", defaults.check_joint_limits)),
        check_velocity_limits=bool(checks.get("velocity_limits", defaults.check_velocity_limits)),
        self_collision=bool(checks.get("self_collision", defaults.self_collision)),
    )
    weights = CostWeights(**{k: float(params[k]) for k in weight_names() if k in params})
    return settings, weights


def grid_from_json(spec: dict[str, Any]) -> CandidateGrid:
    """A CandidateGrid from scene.json's ``candidates.grid`` (the y/z axes of eq 28 unless given)."""
    def vector(key: str, default: tuple[float, float, float]) -> tuple[float, float, float]:
        x, y, z = (float(v) for v in spec.get(key, default))
        return x, y, z

    def index_range(key: str, default: tuple[int, int]) -> tuple[int, int]:
        low, high = (int(v) for v in spec.get(key, default))
        return low, high

    return CandidateGrid(
        origin=vector("p_u", CandidateGrid.origin), axis_1=vector("axis_1", (0.0, 1.0, 0.0)),
        axis_2=vector("axis_2", (0.0, 0.0, 1.0)), step=float(spec.get("step", 0.01)),
        i_range=index_range("y_r", (1, 10)), j_range=index_range("z_r", (1, 6)),
    )


def load_scene(directory: str | Path) -> Scene:
    """Load a scene directory (``scene.json`` + ``.npy`` files). Errors name the file and the field.

    The tumour sphere is ``tumour.center`` and ``tumour.radius`` (else ``params.rho``); without a centre but with a
    ``tumour.cloud`` it is the sphere enclosing that cloud (:func:`enclosing_sphere`, its radius unless one is
    given), as the planner makes it from the tumour topic.
    """
    directory = Path(directory)
    json_path = directory / "scene.json"
    if not json_path.is_file():
        raise FileNotFoundError(f"scene: no scene.json in {directory}")
    try:
        spec = json.loads(json_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise SceneInputError(str(json_path), f"not valid JSON ({error})") from None
    if not isinstance(spec, dict) or "path" not in spec:
        raise SceneInputError(f"{json_path}: path", "missing (the path's poses file is required)")
    settings, weights = settings_from_json(spec)
    candidate_spec = spec.get("candidates", {})
    grid = None
    if "points" in candidate_spec:
        candidates = Candidates.from_points(np.asarray(candidate_spec["points"], dtype=float))
    else:
        grid = grid_from_json(candidate_spec.get("grid", {"p_u": CandidateGrid().origin}))
        candidates = grid.candidates()
    tumour = spec.get("tumour", {})
    tumour_cloud = _load_cloud(directory, tumour.get("cloud"), "tumour.cloud")
    centre = np.asarray(tumour.get("center", (0.0, 0.0, 0.0)), dtype=float)
    radius = float(tumour.get("radius", spec.get("params", {}).get("rho", 0.0)))
    if "center" not in tumour and len(tumour_cloud):
        centre, fitted = enclosing_sphere(tumour_cloud)
        radius = radius or fitted
    path = spec["path"]
    poses = read_array(directory / path["poses"], "path.poses", 7)
    body = load_body_mesh(directory / spec["body_mesh"]) if spec.get("body_mesh") else None
    body_arrays: dict[str, Any] = {} if body is None else {"body_vertices": body[0], "body_faces": body[1]}
    return Scene(
        name=spec.get("name", directory.name), frame_id=spec.get("frame_id", "base_link"),
        forbidden=_load_cloud(directory, spec.get("forbidden", {}).get("cloud"), "forbidden.cloud"),
        **_load_regions(directory, spec.get("forbidden", {})),
        tumour_center=centre, tumour_radius=radius,
        path_poses=poses, duration=float(path["duration_s"]), candidates=candidates, settings=settings,
        weights=weights, tumour_cloud=tumour_cloud,
        kidney_cloud=_load_cloud(directory, spec.get("kidney", {}).get("cloud"), "kidney.cloud"), grid=grid,
        **body_arrays,
    )


def apply_overrides(scene: Scene, *, steps: int | None = None, dt: float | None = None, robot: str | None = None,
                    duration: float | None = None, weights: Mapping[str, float] | None = None) -> Scene:
    """``scene`` with the overrides of the CLI's options and the planner's parameters; None keeps the scene's.

    Parameters
    ----------
    scene : Scene
        The loaded scene (its settings and weights are the defaults).
    steps : int, optional
        N, the number of integration steps.
    dt : float, optional
        The integration step, seconds.
    robot : str, optional
        A name of the robot registry (:data:`~.robots.ROBOTS`). Its robot and its arm seed replace the scene's
        (the scene's seed belongs to the scene's robot); the tool and the tool joints' seed are kept.
    duration : float, optional
        t_o, the path's duration, seconds.
    weights : mapping of str to float, optional
        Weight name (a weight of the metric table: ``w_x``, ...) -> value; the weights not named are kept.

    Raises
    ------
    ValueError
        An unknown robot (``robot: unknown robot ...``) or weight name, or a value the settings reject.
    """
    settings = scene.settings
    if steps is not None:
        settings = replace(settings, steps=steps)
    if dt is not None:
        settings = replace(settings, dt=dt)
    if robot is not None:
        entry = robot_entry(robot)
        tool_seed = settings.seed_q[-settings.chain.tool.m :]
        settings = replace(settings, chain=replace(settings.chain, robot=entry.build()),
                           seed_q=(*entry.seed_q, *tool_seed))
    new_weights = scene.weights.replace(**weights) if weights else scene.weights
    return replace(scene, settings=settings, weights=new_weights,
                   duration=scene.duration if duration is None else duration)


def builtin_scene() -> Scene:
    """The built-in (synthetic) partial-nephrectomy scene shipped with the package."""
    return load_scene(BUILTIN_SCENE_DIR)


def settings_to_json(settings: SimulationSettings, weights: CostWeights) -> dict[str, Any]:
    """The inverse of :func:`settings_from_json`: the settings in scene.json's layout (round-trips exactly)."""
    robot = settings.chain.robot
    tool = settings.chain.tool
    if robot.model == "kuka_lwr4plus":
        robot_json: dict[str, Any] = {
            "model": "kuka_lwr4plus",
            "dh_standard": {"d": list(robot.dh_d), "a": list(robot.dh_a), "alpha": list(robot.dh_alpha)},
        }
    else:
        robot_json = {"model": "urdf", "urdf_path": robot.urdf_path, "flange_frame": robot.flange_frame,
                      "wrist_rpy": list(robot.wrist_rpy)}
    robot_json.update(base_xyz=list(robot.base_xyz), base_rpy=list(robot.base_rpy), mount_xyz=list(robot.mount_xyz))
    m = tool.m
    return {
        "robot": robot_json,
        "tool": {"shaft_length": tool.shaft_length, "link_lengths": list(tool.link_lengths),
                 "joint_axes": list(tool.joint_axes)},
        "params": {
            "L": tool.shaft_length, "d_c": settings.repulsion.d_c, "d_0": settings.repulsion.d_0,
            "k_rep": settings.repulsion.k_rep, "a": settings.gains.a, "k1": settings.gains.k1,
            "k2": settings.gains.k2, "d1": settings.gains.d1, "d2": settings.gains.d2, **weights.as_dict(),
        },
        "simulation": {"dt": settings.dt, "steps": settings.steps, "record_every": settings.record_every,
                       "transient_s": settings.transient_s},
        "arm_checks": {"joint_limits": settings.check_joint_limits,
                       "velocity_limits": settings.check_velocity_limits,
                       "self_collision": settings.self_collision},
        "initial_configuration": {"seed_q": list(settings.seed_q[:-m]), "seed_qa": list(settings.seed_q[-m:]),
                                  "ik_tolerance": settings.ik_tolerance,
                                  "ik_max_iterations": settings.ik_max_iterations},
        "exclusion_bounds": {"tip_error_m": settings.tip_error_bound, "rcm_error_m": settings.rcm_error_bound},
    }


#: The Scene fields that hold point clouds (the large arrays of a scene).
CLOUD_FIELDS: tuple[str, ...] = ("forbidden", "tumour_cloud", "kidney_cloud")


def share_clouds(scene: Scene, previous: Scene | None) -> Scene:
    """``scene`` holding ``previous``'s cloud arrays where they are equal (shape and values): plans of an unchanged
    scene share one copy of each cloud (a 5-million-point forbidden cloud is 120 MB) instead of one per plan."""
    if previous is None:
        return scene
    same = {name: getattr(previous, name) for name in CLOUD_FIELDS
            if np.array_equal(getattr(scene, name), getattr(previous, name))}
    return replace(scene, **same) if same else scene


def enclosing_sphere(points: np.ndarray, notes: list[str] | None = None) -> tuple[np.ndarray, float]:
    """A sphere enclosing a tumour cloud: (centre (3,), radius), same frame as ``points`` (T, 3), T >= 4, metres.

    The centre is the least-squares sphere through the points (|p|^2 = 2 c.p + k is linear in c and k; exact
    for a sampled sphere surface such as the built-in scene's tumour), the radius the distance to the farthest
    point, so that every point is enclosed (the paper encloses the tumour in a sphere, section VI).

    A degenerate cloud has no such sphere: coincident, collinear or coplanar points (the fit is rank-deficient
    and its minimum-norm solution puts the centre anywhere along the missing directions), or a fit whose centre
    lies outside the cloud's bounding box (a nearly flat cloud). Its sphere is centred on the bounding box's
    centre instead (the midpoint of a segment, the centre of a symmetric disc), and a finding is appended to
    ``notes``. The radius is at least MIN_TUMOUR_RADIUS, so that a point-like tumour still counts (noted too).

    Raises
    ------
    SceneInputError
        ``"tumour: need at least 4 points (T, 3) to fit a sphere, got (3, 3)"`` (a ValueError).
    """
    points = np.asarray(points, dtype=float)
    check_tumour_points(points)
    findings = []
    low, high = points.min(axis=0), points.max(axis=0)
    extent = np.linalg.svd(points - points.mean(axis=0), compute_uv=False)  # (3,) descending
    span = int(np.sum(extent > 1e-9 * max(float(extent[0]), 1e-300)))  # dimensions the cloud spans: 0..3
    centre = None
    if span == 3:
        design = np.hstack([2.0 * points, np.ones((len(points), 1))])
        solution, *_ = np.linalg.lstsq(design, np.einsum("ij,ij->i", points, points), rcond=None)
        margin = 1e-6 * float(np.linalg.norm(high - low))
        if np.all(np.isfinite(solution)) and np.all(solution[:3] >= low - margin) \
                and np.all(solution[:3] <= high + margin):
            centre = solution[:3]
    if centre is None:
        centre = 0.5 * (low + high)
        shape = ("coincident", "collinear", "coplanar", "nearly flat")[span]
        findings.append(f"tumour: the {len(points)} points are {shape}, no sphere fits them: using the sphere "
                        f"about their bounding box's centre that encloses them")
    radius = float(np.max(np.linalg.norm(points - centre, axis=1)))
    if radius < MIN_TUMOUR_RADIUS:
        findings.append(f"tumour: enclosing radius {radius:.3g} m raised to the minimum {MIN_TUMOUR_RADIUS:g} m")
        radius = MIN_TUMOUR_RADIUS
    if notes is not None:
        notes += findings
    return centre, radius


def grid_to_json(grid: CandidateGrid) -> dict[str, Any]:
    """The inverse of :func:`grid_from_json`: scene.json's ``candidates.grid``."""
    return {"p_u": list(grid.origin), "axis_1": list(grid.axis_1), "axis_2": list(grid.axis_2), "step": grid.step,
            "y_r": list(grid.i_range), "z_r": list(grid.j_range)}


def write_scene(directory: str | Path, scene: Scene, extra: Mapping[str, Any] | None = None) -> Path:
    """Write ``scene`` as a scene directory that :func:`load_scene` reads back to the same Scene.

    The arrays go to ``.npy`` files (forbidden, tumour and kidney clouds, path poses, the forbidden points' region
    indices when the scene has them; the region names go to ``forbidden.region_names``), every number to
    ``scene.json`` (the settings by :func:`settings_to_json`, the candidates as their grid or their points, the
    tumour sphere). ``extra`` adds top-level keys (e.g. where each array came from: ``sources``); it may not
    replace the keys the loader reads.

    Returns
    -------
    Path
        The scene.json written.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    arrays = {"forbidden_cloud.npy": scene.forbidden, "tumour_cloud.npy": scene.tumour_cloud,
              "kidney_cloud.npy": scene.kidney_cloud, "path_poses.npy": scene.path_poses}
    for name, array in arrays.items():
        np.save(directory / name, np.asarray(array, dtype=np.float64))
    forbidden: dict[str, Any] = {"cloud": "forbidden_cloud.npy"}
    if len(scene.forbidden_regions):
        np.save(directory / "forbidden_regions.npy", np.asarray(scene.forbidden_regions, dtype=np.int64))
        forbidden["regions"] = "forbidden_regions.npy"
    if scene.region_names:
        forbidden["region_names"] = list(scene.region_names)
    candidates: dict[str, Any] = (
        {"grid": grid_to_json(scene.grid)} if scene.grid is not None
        else {"points": np.asarray(scene.candidates.points).tolist()}
    )
    spec: dict[str, Any] = {
        "name": scene.name, "frame_id": scene.frame_id, "frame": f"{scene.frame_id}, metres",
        **settings_to_json(scene.settings, scene.weights),
        "candidates": candidates,
        "forbidden": forbidden,
        "tumour": {"center": np.asarray(scene.tumour_center).tolist(), "radius": scene.tumour_radius,
                   "cloud": "tumour_cloud.npy"},
        "kidney": {"cloud": "kidney_cloud.npy", "what": "for display only"},
        "path": {"poses": "path_poses.npy", "duration_s": scene.duration,
                 "pose_layout": "N x 7: x, y, z, qx, qy, qz, qw (tool-tip frame {e} in the base frame)"},
    }
    clash = sorted(set(extra or {}) & set(spec))
    if clash:
        raise ValueError(f"write_scene: extra keys {clash} would replace the scene's own")
    spec.update(extra or {})
    path = directory / "scene.json"
    path.write_text(json.dumps(spec, indent=2) + "\n")
    return path
