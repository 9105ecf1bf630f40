"""The arm's links against the patient's body and against each other, with python-fcl (checks a real arm needs).

Only the tool shaft may pass through the incision: the arm's links (a URDF's ``<collision>`` geometry: meshes
read with trimesh into fcl ``BVHModel`` s, boxes, cylinders, spheres; capsules along the DH model's links for the
KUKA) must not enter the body mesh (scene.json's ``body_mesh``: the skin / abdominal wall, base frame, metres).
The tool (shaft and articulated links) is not part of the arm and is never tested, nor is anything the URDF hangs
beyond the flange (a gripper: the tool replaces it).

The check runs on the rollout's recorded trajectory (every ``record_every`` steps, the rate the joint states are
published at), after the rollout, for both engines. The fcl objects are built once per thread and robot (the arm)
or body mesh, and only their transforms change from one sample to the next.
"""

from __future__ import annotations

import hashlib
import math
import threading
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import fcl
import numpy as np
import pinocchio as pin

from .chain import ToolChain
from .robots import RobotSpec, example_robot_data_dir, resolve_urdf

# Radius of the capsules around the DH model's links (KUKA LWR4+): its links are about 0.13 m across, so
# 0.065 m encloses the housing (a conservative stand-in for the meshes the DH model does not have).
DH_LINK_RADIUS_M = 0.065


@dataclass(frozen=True)
class ArmShape:
    """One collision shape of the arm, rigidly attached to a joint of the whole-chain model.

    joint : Pinocchio joint id (0 = the fixed base).  placement : (4, 4) the shape in that joint's frame.
    name : the URDF link (or ``"link_<i>"`` for a DH capsule).  rank : position of its joint among the joints
    that carry shapes (shapes of consecutive ranks are adjacent links, never tested against each other).
    geometry : the fcl geometry.  radius : m, a sphere about the placement's origin that holds the shape (a cheap
    cull before fcl is asked).
    """

    joint: int
    placement: np.ndarray
    name: str
    rank: int
    geometry: fcl.CollisionGeometry
    radius: float


def _segment_capsule(start: np.ndarray, end: np.ndarray, radius: float) -> tuple[np.ndarray, fcl.Capsule]:
    """A capsule from ``start`` to ``end`` (3,): its placement (4, 4) (fcl capsules lie along z, centred)."""
    axis = end - start
    length = float(np.linalg.norm(axis))
    z = axis / length
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    placement = np.eye(4)
    placement[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    placement[:3, 3] = (start + end) / 2
    return placement, fcl.Capsule(radius, length)


def _dh_shapes(chain: ToolChain) -> list[ArmShape]:
    """Capsules in each joint's frame from its origin to the next joint's (the last: to the wrist), zero
    lengths (coincident DH origins) skipped."""
    model = chain.model
    shapes: list[ArmShape] = []
    for joint in range(1, chain.n + 1):
        if joint < chain.n:
            end = np.asarray(model.jointPlacements[joint + 1].translation, dtype=float)
        else:
            end = np.asarray(model.frames[model.getFrameId("wrist")].placement.translation, dtype=float)
        if float(np.linalg.norm(end)) < 1e-9:
            continue
        placement, capsule = _segment_capsule(np.zeros(3), end, DH_LINK_RADIUS_M)
        radius = DH_LINK_RADIUS_M + float(np.linalg.norm(end)) / 2
        shapes.append(ArmShape(joint, placement, f"link_{joint}", len(shapes), capsule, radius))
    return shapes


def _resolve_mesh(filename: str, urdf: Path) -> Path:
    """A URDF mesh ``filename`` (``package://pkg/...``, ``file://...`` or relative to the URDF) as a path."""
    if filename.startswith("file://"):
        return Path(filename[len("file://"):])
    if filename.startswith("package://"):
        package, _, rest = filename[len("package://"):].partition("/")
        if package == "example-robot-data":
            return example_robot_data_dir().parent / rest
        for parent in urdf.resolve().parents:  # a ROS package: the folder named like it above the URDF
            if parent.name == package:
                return parent / rest
        raise FileNotFoundError(f"robot.urdf_path: {urdf}: cannot resolve mesh {filename!r}")
    return urdf.parent / filename


def _mesh_geometry(path: Path, scale: np.ndarray) -> tuple[fcl.BVHModel, float]:
    import trimesh  # the meshes are only read when a body mesh or self-collision asks for them

    mesh = trimesh.load(str(path), force="mesh")
    if not isinstance(mesh, trimesh.Trimesh):
        raise ValueError(f"robot.urdf_path: collision mesh {path} is not a triangle mesh")
    vertices = np.asarray(mesh.vertices, dtype=np.float64) * scale
    return bvh_model(vertices, np.asarray(mesh.faces, dtype=np.int64)), float(np.linalg.norm(vertices, axis=1).max())


def _geometry(element: ET.Element, urdf: Path) -> tuple[fcl.CollisionGeometry, float] | None:
    """The fcl geometry of a URDF ``<geometry>`` element and its bounding radius about its origin, m (None for a
    kind fcl has no equivalent for). URDF boxes, cylinders and spheres are centred on their origin, as fcl's."""
    for kind in element:
        if kind.tag == "mesh":
            scale = np.array([float(s) for s in kind.get("scale", "1 1 1").split()])
            return _mesh_geometry(_resolve_mesh(kind.get("filename", ""), urdf), scale)
        if kind.tag == "box":
            size = [float(s) for s in kind.get("size", "0 0 0").split()]
            return fcl.Box(*size), float(np.linalg.norm(size)) / 2
        if kind.tag == "cylinder":
            radius, length = float(kind.get("radius", 0)), float(kind.get("length", 0))
            return fcl.Cylinder(radius, length), math.hypot(radius, length / 2)
        if kind.tag == "sphere":
            radius = float(kind.get("radius", 0))
            return fcl.Sphere(radius), radius
    return None


def _origin(element: ET.Element | None) -> np.ndarray:
    placement = np.eye(4)
    if element is not None:
        rpy = np.array([float(s) for s in element.get("rpy", "0 0 0").split()])
        placement[:3, :3] = pin.rpy.rpyToMatrix(rpy)
        placement[:3, 3] = [float(s) for s in element.get("xyz", "0 0 0").split()]
    return placement


def _urdf_shapes(chain: ToolChain, robot: RobotSpec) -> list[ArmShape]:
    """The ``<collision>`` geometry of every URDF link that is not beyond the flange link."""
    urdf = resolve_urdf(robot.urdf_path)
    root = ET.parse(urdf).getroot()
    model = chain.model
    children: dict[str, list[str]] = {}
    for joint in root.iter("joint"):
        parent, child = joint.find("parent"), joint.find("child")
        if parent is not None and child is not None:
            children.setdefault(parent.get("link", ""), []).append(child.get("link", ""))
    flange_link = model.frames[model.getFrameId(robot.flange_frame)].name
    beyond: set[str] = set()
    stack = list(children.get(flange_link, []))
    while stack:
        below = stack.pop()
        beyond.add(below)
        stack.extend(children.get(below, []))
    placed: list[tuple[int, np.ndarray, str, tuple[fcl.CollisionGeometry, float]]] = []
    for link in root.iter("link"):
        name = link.get("name", "")
        if name in beyond or not model.existFrame(name):
            continue
        frame = model.frames[model.getFrameId(name)]
        for collision in link.iter("collision"):
            element = collision.find("geometry")
            geometry = None if element is None else _geometry(element, urdf)
            if geometry is not None:
                placement = frame.placement.homogeneous @ _origin(collision.find("origin"))
                placed.append((frame.parentJoint, placement, name, geometry))
    ranks = {joint: k for k, joint in enumerate(sorted({p[0] for p in placed}))}
    return [ArmShape(joint, placement, name, ranks[joint], *geometry) for joint, placement, name, geometry in placed]


def bvh_model(vertices: np.ndarray, faces: np.ndarray) -> fcl.BVHModel:
    """An fcl BVH of a triangle mesh: vertices (V, 3) and faces (F, 3) vertex indices, any frame."""
    model = fcl.BVHModel()
    model.beginModel(len(vertices), len(faces))
    model.addSubModel(np.asarray(vertices, dtype=float), np.asarray(faces, dtype=np.int64))
    model.endModel()
    return model


@dataclass(frozen=True)
class Body:
    """The patient's body mesh as an fcl object, with its axis-aligned bounding box (lower, upper (3,), m)."""

    object: fcl.CollisionObject
    lower: np.ndarray
    upper: np.ndarray


class ArmCollision:
    """The arm's collision objects for one robot, posed from joint configurations (one per thread).

    Parameters
    ----------
    chain : ToolChain  the whole-chain model (the arm's joints come first).
    """

    def __init__(self, chain: ToolChain) -> None:
        self.chain = chain
        robot = chain.robot_spec
        self.shapes = _dh_shapes(chain) if robot.model == "kuka_lwr4plus" else _urdf_shapes(chain, robot)
        self.objects = [fcl.CollisionObject(shape.geometry, fcl.Transform()) for shape in self.shapes]
        self._data = chain.model.createData()
        self._radii = np.array([shape.radius for shape in self.shapes])
        self.centres = np.zeros((len(self.shapes), 3))  # each shape's origin at the current pose, base frame
        self._rotations = np.zeros((len(self.shapes), 3, 3))
        self._placed = np.zeros(len(self.shapes), dtype=bool)
        # Self-collision pairs: shapes whose joints are not the same or consecutive links of the chain.
        self.pairs = [(a, b) for a in range(len(self.shapes)) for b in range(a + 1, len(self.shapes))
                      if abs(self.shapes[a].rank - self.shapes[b].rank) >= 2]

    def pose(self, q: np.ndarray) -> None:
        """Move every shape to configuration ``q`` (n + m,), radians (base frame).

        Only the shapes' origins are computed here; an fcl object gets its transform when a test needs it.
        """
        model, data = self.chain.model, self._data
        pin.forwardKinematics(model, data, np.asarray(q, dtype=float))
        for k, shape in enumerate(self.shapes):
            joint = data.oMi[shape.joint]
            self._rotations[k] = joint.rotation @ shape.placement[:3, :3]
            self.centres[k] = joint.rotation @ shape.placement[:3, 3] + joint.translation
        self._placed[:] = False

    def _object(self, k: int) -> fcl.CollisionObject:
        """Shape ``k``'s fcl object at the current pose."""
        if not self._placed[k]:
            self.objects[k].setTransform(fcl.Transform(self._rotations[k], self.centres[k]))
            self._placed[k] = True
        return self.objects[k]

    def hits_body(self, body: Body) -> str:
        """The name of the first shape (at the current pose) in contact with ``body``, or "".

        fcl is only asked about the shapes whose bounding sphere reaches the body's bounding box.
        """
        gap = np.linalg.norm(np.maximum(np.maximum(body.lower - self.centres, self.centres - body.upper), 0.0),
                             axis=1)
        for k in np.flatnonzero(gap <= self._radii):
            if fcl.collide(self._object(int(k)), body.object, fcl.CollisionRequest(), fcl.CollisionResult()):
                return self.shapes[k].name
        return ""

    def self_contact(self) -> tuple[str, str] | None:
        """The first non-adjacent pair of shapes in contact at the current pose, or None."""
        for a, b in self.pairs:
            if np.linalg.norm(self.centres[a] - self.centres[b]) > self._radii[a] + self._radii[b]:
                continue  # the bounding spheres are apart
            if fcl.collide(self._object(a), self._object(b), fcl.CollisionRequest(), fcl.CollisionResult()):
                return self.shapes[a].name, self.shapes[b].name
        return None


@dataclass(frozen=True)
class CollisionReport:
    """The first recorded sample where the arm touched the body or itself (None: never).

    body_sample, body_link : sample index and arm shape.  self_sample, self_links : sample and the two shapes.
    """

    body_sample: int | None = None
    body_link: str = ""
    self_sample: int | None = None
    self_links: tuple[str, str] = ("", "")


_LOCAL = threading.local()


def _cached_arm(chain: ToolChain) -> ArmCollision:
    arms: dict[RobotSpec, ArmCollision] = _LOCAL.__dict__.setdefault("arms", {})
    key = chain.robot_spec
    if key not in arms:
        arms[key] = ArmCollision(chain)
    return arms[key]


def _cached_body(vertices: np.ndarray, faces: np.ndarray) -> Body:
    """The body's fcl object, built once per thread and mesh (a scene's arrays arrive pickled in each job)."""
    bodies: dict[str, Body] = _LOCAL.__dict__.setdefault("bodies", {})
    key = hashlib.blake2b(np.ascontiguousarray(vertices).tobytes() + np.ascontiguousarray(faces).tobytes(),
                          digest_size=16).hexdigest()
    if key not in bodies:
        bodies[key] = Body(fcl.CollisionObject(bvh_model(vertices, faces), fcl.Transform()),
                           np.min(vertices, axis=0), np.max(vertices, axis=0))
    return bodies[key]


def collision_report(
    chain: ToolChain, positions: np.ndarray, body_vertices: np.ndarray, body_faces: np.ndarray,
    self_collision: bool,
) -> CollisionReport:
    """Test the recorded configurations against the body mesh and (optionally) the arm itself.

    Parameters
    ----------
    chain : ToolChain.  positions : (K, n + m) the recorded joint positions, radians.
    body_vertices : (V, 3) base frame, m, and body_faces : (F, 3): the body mesh (V = 0: no body).
    self_collision : also test the non-adjacent arm shapes against each other.

    Returns
    -------
    CollisionReport  the first sample of each kind of contact.
    """
    has_body = len(body_vertices) > 0 and len(body_faces) > 0
    if not (has_body or self_collision) or not len(positions):
        return CollisionReport()
    arm = _cached_arm(chain)
    body = _cached_body(body_vertices, body_faces) if has_body else None
    body_sample: int | None = None
    body_link = ""
    self_sample: int | None = None
    self_links = ("", "")
    for k, q in enumerate(positions):
        arm.pose(q)
        if body is not None and body_sample is None:
            body_link = arm.hits_body(body)
            body_sample = k if body_link else None
        if self_collision and self_sample is None:
            contact = arm.self_contact()
            if contact is not None:
                self_sample, self_links = k, contact
        if (body is None or body_sample is not None) and (not self_collision or self_sample is not None):
            break
    return CollisionReport(body_sample, body_link, self_sample, self_links)


__all__ = ["DH_LINK_RADIUS_M", "ArmCollision", "ArmShape", "Body", "CollisionReport", "bvh_model",
           "collision_report"]
