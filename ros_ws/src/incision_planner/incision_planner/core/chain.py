"""Robot + articulated tool kinematic chain (paper section II, eqs 1-6).

An ``n``-dof manipulator whose wrist frame ``{w}`` carries a straight shaft of length ``L`` along ``x_w`` to
``{s}`` (``R_s = R_w``), then ``m`` revolute tool joints and links to the tip ``{e}``. Two Pinocchio models are
built once: the whole robot (arm + shaft-end frame + tool joints) and the tool alone (world frame ``{s}``: it
gives ``p_se``, ``R_se``, ``J_se`` and the link Jacobians ``J_k`` of eq 21); ``J_e`` is composed with eq 6.
Joint vector layout everywhere: ``q = [q_k (n robot joints), q_a (m tool joints)]``; base frame, m, rad.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from .linalg import skew
from .robots import KUKA_LWR4_LIMITS_DEG, KUKA_LWR4_VELOCITY_LIMITS_DEG_S, RobotSpec, resolve_urdf

_AXES = {"x": pin.JointModelRX, "y": pin.JointModelRY, "z": pin.JointModelRZ}


@dataclass(frozen=True)
class ToolSpec:
    """The articulated laparoscopic tool (paper Fig. 2).

    Attributes
    ----------
    shaft_length : float
        ``L``, metres, along ``x_w``.
    joint_axes : tuple of str, length m
        Axis of each tool joint in the frame of the preceding link ({s} for the first joint).
    link_lengths : tuple of float, length m
        Length of each tool link, metres, along the local x axis after its joint.
    """

    shaft_length: float = 0.25
    joint_axes: tuple[str, ...] = ("z", "y")
    link_lengths: tuple[float, ...] = (0.01, 0.01)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.shaft_length) and self.shaft_length > 0):
            raise ValueError(f"tool.shaft_length: must be a positive length, got {self.shaft_length}")
        if len(self.joint_axes) != len(self.link_lengths) or not self.joint_axes:
            raise ValueError("tool.joint_axes / tool.link_lengths: need the same number (m >= 1) of each")
        for axis in self.joint_axes:
            if axis not in _AXES:
                raise ValueError(f"tool.joint_axes: unknown axis {axis!r} (expected 'x', 'y' or 'z')")
        for length in self.link_lengths:
            if not (math.isfinite(length) and length > 0):
                raise ValueError(f"tool.link_lengths: must be positive, got {length}")

    @property
    def m(self) -> int:
        return len(self.joint_axes)


@dataclass
class ChainState:
    """Kinematic quantities of the chain at one configuration; all vectors in the base frame {0}, metres.

    Attributes
    ----------
    p_w : (3,)  wrist origin (start of the shaft).        R_w : (3, 3) wrist orientation, ``x_w = R_w[:, 0]``.
    p_s : (3,)  shaft end (tool base).                    R_s : (3, 3) equals ``R_w``.
    p_se : (3,) tip position in {s}.                      R_se : (3, 3) tip orientation in {s}.
    p_e : (3,)  tip position (eq 1).                      R_e : (3, 3) tip orientation (eq 2).
    link_ends : (m + 1, 3)  end of each link: [p_s, p_1, ..., p_e] (link 0 is the shaft).
    J_s : (6, n)   [v; omega] of {s}, base-frame axes (LOCAL_WORLD_ALIGNED).
    J_se : (6, m)  [v; omega] of {e} relative to {s}, in {s} axes.
    J_e : (6, n + m)  eq 6.
    link_jacobians : (m, 6, m)  J_k of eq 21: end of link k relative to {s}, base-frame axes, k = 1..m.
    """

    p_w: np.ndarray
    R_w: np.ndarray
    p_s: np.ndarray
    R_s: np.ndarray
    p_se: np.ndarray
    R_se: np.ndarray
    p_e: np.ndarray
    R_e: np.ndarray
    link_ends: np.ndarray
    J_s: np.ndarray
    J_se: np.ndarray
    J_e: np.ndarray
    link_jacobians: np.ndarray

    @property
    def x_w(self) -> np.ndarray:
        return self.R_w[:, 0]

    @property
    def segments(self) -> np.ndarray:
        """(m + 1, 2, 3) link segments [start, end]: shaft [p_w, p_s], then [p_{k-1}, p_k]."""
        starts = np.vstack([self.p_w, self.link_ends[:-1]])
        return np.stack([starts, self.link_ends], axis=1)


def build_dh_model(d: Sequence[float], a: Sequence[float], alpha: Sequence[float]) -> tuple[pin.Model, pin.SE3]:
    """Pinocchio model of a serial revolute arm from standard DH parameters.

    Joint i rotates about the z axis of DH frame {i-1}; the model's joint i frame is DH frame {i-1} rotated by q_i.
    A 7-joint arm is the KUKA LWR4+ and gets its datasheet's position and velocity limits; any other has
    +-180 degrees and no velocity limit (infinite).

    Returns
    -------
    model : pin.Model with len(d) revolute joints ``joint_1 .. joint_n``.
    flange : pin.SE3, placement of the DH frame {n} in the last joint's frame.
    """
    model = pin.Model()
    parent = 0
    placement = pin.SE3.Identity()
    limits = KUKA_LWR4_LIMITS_DEG if len(d) == 7 else (180.0,) * len(d)
    speeds = KUKA_LWR4_VELOCITY_LIMITS_DEG_S if len(d) == 7 else (math.inf,) * len(d)
    for i in range(len(d)):
        lim = math.radians(limits[i])
        parent = model.addJoint(
            parent, pin.JointModelRZ(), placement, f"joint_{i + 1}",
            np.full(1, 200.0), np.full(1, math.radians(speeds[i])), np.full(1, -lim), np.full(1, lim),
        )
        model.addJointFrame(parent)
        # The fixed part of T_i: Tz(d_i) Tx(a_i) Rx(alpha_i), after the joint's rotation Rz(q_i).
        placement = pin.SE3(np.eye(3), np.array([0.0, 0.0, d[i]])) * pin.SE3(
            pin.rpy.rpyToMatrix(alpha[i], 0.0, 0.0), np.array([a[i], 0.0, 0.0])
        )
    return model, placement


def _load_urdf_arm(spec: RobotSpec) -> tuple[pin.Model, int, pin.SE3]:
    """Load a URDF, lock every joint that does not move the flange, return (model, flange joint id, placement)."""
    full = pin.buildModelFromUrdf(str(resolve_urdf(spec.urdf_path)))
    if not full.existFrame(spec.flange_frame):
        raise ValueError(f"robot.flange_frame: no frame {spec.flange_frame!r} in {spec.urdf_path}")
    flange_joint = full.frames[full.getFrameId(spec.flange_frame)].parentJoint
    support = set(full.supports[flange_joint])
    locked = [j for j in range(1, full.njoints) if j not in support]
    model = pin.buildReducedModel(full, locked, pin.neutral(full)) if locked else full
    frame = model.frames[model.getFrameId(spec.flange_frame)]
    return model, frame.parentJoint, frame.placement


def _place_base(model: pin.Model, base: pin.SE3) -> None:
    """Put the arm's root at ``base`` (scene frame): every joint and frame attached to the universe moves."""
    for j in range(1, model.njoints):
        if model.parents[j] == 0:
            model.jointPlacements[j] = base * model.jointPlacements[j]
    for frame in model.frames:
        if frame.parentJoint == 0 and frame.name != "universe":
            frame.placement = base * frame.placement


class ToolChain:
    """Forward kinematics and Jacobians of robot + articulated tool (eqs 1-6).

    Build once per robot/tool; each instance owns its Pinocchio ``Data`` so it is not shared between threads.

    Parameters
    ----------
    robot : RobotSpec
    tool : ToolSpec
    """

    def __init__(self, robot: RobotSpec | None = None, tool: ToolSpec | None = None) -> None:
        self.robot_spec = robot or RobotSpec()
        self.tool_spec = tool or ToolSpec()
        if self.robot_spec.model == "kuka_lwr4plus":
            arm, flange = build_dh_model(self.robot_spec.dh_d, self.robot_spec.dh_a, self.robot_spec.dh_alpha)
            flange_joint = arm.njoints - 1
        else:
            arm, flange_joint, flange = _load_urdf_arm(self.robot_spec)
        self.n = arm.nq
        self.m = self.tool_spec.m
        if arm.nv != self.n:
            raise ValueError("robot: only arms with one-dof joints (nq == nv) are supported")
        if self.n < 3:
            raise ValueError(f"robot: need n >= 3 joints for an RCM with a free space, got {self.n}")
        self.arm_joint_names = [arm.names[j] for j in range(1, arm.njoints)]
        self.base_placement = pin.SE3(pin.rpy.rpyToMatrix(np.array(self.robot_spec.base_rpy, dtype=float)),
                                      np.array(self.robot_spec.base_xyz, dtype=float))
        _place_base(arm, self.base_placement)

        wrist = flange * pin.SE3(pin.rpy.rpyToMatrix(np.array(self.robot_spec.wrist_rpy)),
                                 np.array(self.robot_spec.mount_xyz, dtype=float))
        shaft_end = wrist * pin.SE3(np.eye(3), np.array([self.tool_spec.shaft_length, 0.0, 0.0]))

        # Whole-chain model: the arm with frames {w}, {s} and the tool joints appended after the flange.
        self.model = arm.copy()
        self.model.addFrame(pin.Frame("wrist", flange_joint, wrist, pin.FrameType.OP_FRAME))
        self.model.addFrame(pin.Frame("shaft_end", flange_joint, shaft_end, pin.FrameType.OP_FRAME))
        self.tool_model = pin.Model()
        parent_chain, parent_tool = flange_joint, 0
        place_chain, place_tool = shaft_end, pin.SE3.Identity()
        self.tool_joint_names = [f"tool_joint_{k + 1}" for k in range(self.m)]
        for k, (axis, length) in enumerate(zip(self.tool_spec.joint_axes, self.tool_spec.link_lengths, strict=True)):
            parent_chain = self.model.addJoint(parent_chain, _AXES[axis](), place_chain, self.tool_joint_names[k])
            parent_tool = self.tool_model.addJoint(parent_tool, _AXES[axis](), place_tool, self.tool_joint_names[k])
            link_end = pin.SE3(np.eye(3), np.array([length, 0.0, 0.0]))
            self.model.addFrame(pin.Frame(f"tool_link_{k + 1}_end", parent_chain, link_end, pin.FrameType.OP_FRAME))
            self.tool_model.addFrame(
                pin.Frame(f"tool_link_{k + 1}_end", parent_tool, link_end, pin.FrameType.OP_FRAME)
            )
            place_chain = place_tool = link_end
        self.model.addFrame(pin.Frame("tool_tip", parent_chain, place_chain, pin.FrameType.OP_FRAME))
        self.joint_names = self.arm_joint_names + self.tool_joint_names

        self.data = self.model.createData()
        self.tool_data = self.tool_model.createData()
        self._fid_wrist = self.model.getFrameId("wrist")
        self._fid_shaft = self.model.getFrameId("shaft_end")
        self._fid_tip = self.model.getFrameId("tool_tip")
        self._tool_link_fids = [self.tool_model.getFrameId(f"tool_link_{k + 1}_end") for k in range(self.m)]

    @property
    def dof(self) -> int:
        """n + m."""
        return self.n + self.m

    @property
    def lower_limits(self) -> np.ndarray:
        return np.asarray(self.model.lowerPositionLimit, dtype=float)

    @property
    def upper_limits(self) -> np.ndarray:
        return np.asarray(self.model.upperPositionLimit, dtype=float)

    @property
    def arm_velocity_limits(self) -> np.ndarray:
        """(n,) the arm joints' velocity limits, rad/s (the URDF's ``velocity``; the KUKA's datasheet)."""
        return np.asarray(self.model.velocityLimit, dtype=float)[: self.n].copy()

    def kinematics(self, q: np.ndarray) -> ChainState:
        """All chain quantities at ``q`` (shape (n + m,), radians)."""
        q = np.asarray(q, dtype=float)
        if q.shape != (self.dof,):
            raise ValueError(f"q: expected shape ({self.dof},), got {q.shape}")
        model, data = self.model, self.data
        pin.computeJointJacobians(model, data, q)  # also runs the forward kinematics
        pin.updateFramePlacements(model, data)
        o_w = data.oMf[self._fid_wrist]
        o_s = data.oMf[self._fid_shaft]
        J_s = pin.getFrameJacobian(model, data, self._fid_shaft, pin.LOCAL_WORLD_ALIGNED)[:, : self.n].copy()

        tmodel, tdata = self.tool_model, self.tool_data
        q_a = q[self.n :]
        pin.computeJointJacobians(tmodel, tdata, q_a)
        pin.updateFramePlacements(tmodel, tdata)
        R_s = o_s.rotation.copy()
        p_s = o_s.translation.copy()
        s_tip = tdata.oMf[self._tool_link_fids[-1]]
        p_se = s_tip.translation.copy()
        R_se = s_tip.rotation.copy()
        J_se = pin.getFrameJacobian(tmodel, tdata, self._tool_link_fids[-1], pin.LOCAL_WORLD_ALIGNED).copy()

        p_e = p_s + R_s @ p_se  # eq 1
        R_e = R_s @ R_se  # eq 2
        J_e = compose_tip_jacobian(J_s, J_se, R_s, p_se)  # eq 6

        link_ends = np.empty((self.m + 1, 3))
        link_ends[0] = p_s
        link_jacobians = np.empty((self.m, 6, self.m))
        for k, fid in enumerate(self._tool_link_fids):
            link_ends[k + 1] = p_s + R_s @ tdata.oMf[fid].translation
            J_k = pin.getFrameJacobian(tmodel, tdata, fid, pin.LOCAL_WORLD_ALIGNED)
            link_jacobians[k, :3] = R_s @ J_k[:3]
            link_jacobians[k, 3:] = R_s @ J_k[3:]
        return ChainState(
            p_w=o_w.translation.copy(), R_w=o_w.rotation.copy(), p_s=p_s, R_s=R_s, p_se=p_se, R_se=R_se,
            p_e=p_e, R_e=R_e, link_ends=link_ends, J_s=J_s, J_se=J_se, J_e=J_e, link_jacobians=link_jacobians,
        )

    def tip_jacobian_whole_chain(self, q: np.ndarray) -> np.ndarray:
        """(6, n + m) tip Jacobian of the whole-chain Pinocchio model, LOCAL_WORLD_ALIGNED (a check of eq 6)."""
        pin.computeJointJacobians(self.model, self.data, np.asarray(q, dtype=float))
        pin.updateFramePlacements(self.model, self.data)
        return pin.getFrameJacobian(self.model, self.data, self._fid_tip, pin.LOCAL_WORLD_ALIGNED).copy()

    def tip_placement_whole_chain(self, q: np.ndarray) -> pin.SE3:
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        return self.data.oMf[self._fid_tip].copy()

    def base_reach(self) -> tuple[np.ndarray, float]:
        """A sphere that contains every point the shaft can reach: (centre (3,), radius), base frame.

        Centre: the shoulder (origin of joint 2); radius: the sum of the joint offsets after it plus the flange
        to shaft-end distance (a cheap, conservative bound used to call a candidate unreachable).
        """
        q0 = pin.neutral(self.model)
        pin.forwardKinematics(self.model, self.data, q0)
        origins = [self.data.oMi[j].translation.copy() for j in range(1, self.model.njoints)]
        centre = origins[min(1, len(origins) - 1)]  # the shoulder: origin of joint 2
        radius = sum(float(np.linalg.norm(self.model.jointPlacements[j].translation))
                     for j in range(3, self.n + 1))
        radius += float(np.linalg.norm(self.model.frames[self._fid_shaft].placement.translation))
        return centre, radius


def compose_tip_jacobian(J_s: np.ndarray, J_se: np.ndarray, R_s: np.ndarray, p_se: np.ndarray) -> np.ndarray:
    """Eq 6: the whole-chain tip Jacobian from the shaft-end Jacobian and the articulated-part Jacobian.

    Parameters
    ----------
    J_s : (6, n), [v; omega] of {s}, base axes.
    J_se : (6, m), [v; omega] of {e} w.r.t. {s}, {s} axes.
    R_s : (3, 3), orientation of {s} in the base frame.
    p_se : (3,), tip position in {s}.

    Returns
    -------
    J_e : (6, n + m), [v; omega] of the tip, base axes.
    """
    n, m = J_s.shape[1], J_se.shape[1]
    J_e = np.empty((6, n + m))
    J_e[:3, :n] = J_s[:3] - skew(R_s @ p_se) @ J_s[3:]
    J_e[3:, :n] = J_s[3:]
    J_e[:3, n:] = R_s @ J_se[:3]
    J_e[3:, n:] = R_s @ J_se[3:]
    return J_e


@dataclass(frozen=True)
class ChainSpec:
    """Robot and tool together: the value nodes and configs carry around."""

    robot: RobotSpec = field(default_factory=RobotSpec)
    tool: ToolSpec = field(default_factory=ToolSpec)

    def build(self) -> ToolChain:
        return ToolChain(self.robot, self.tool)
