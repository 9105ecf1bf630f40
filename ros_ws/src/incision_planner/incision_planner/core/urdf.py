"""A URDF of the whole chain (robot + tool) for ``/robot_description``, so RViz / Foxglove replay the rollouts.

The KUKA model is built from DH parameters (there is no URDF file), and the tool is appended to any robot;
this writes the Pinocchio whole-chain model back as URDF: one link per joint, joint origins and axes from the
model, simple cylinder visuals from each joint to the next (the shaft and tool links included), and a fixed
``tool_tip`` link. Joint names are the model's, i.e. those of the published ``sensor_msgs/JointState``.
"""

from __future__ import annotations

from xml.sax.saxutils import quoteattr

import numpy as np
import pinocchio as pin

from .chain import ToolChain

_AXIS = {"RX": "1 0 0", "RY": "0 1 0", "RZ": "0 0 1"}


def _origin(placement: pin.SE3) -> str:
    xyz = " ".join(f"{v:.17g}" for v in placement.translation)  # round-trips float64
    rpy = " ".join(f"{v:.17g}" for v in pin.rpy.matrixToRpy(placement.rotation))
    return f'<origin xyz="{xyz}" rpy="{rpy}"/>'


def _cylinder(start: np.ndarray, end: np.ndarray, radius: float, colour: str) -> str:
    """A visual cylinder from ``start`` to ``end`` (both (3,), in the link frame)."""
    axis = end - start
    length = float(np.linalg.norm(axis))
    if length < 1e-6:
        return ""
    z = axis / length
    # a rotation taking the cylinder's z axis onto `axis`
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    rotation = np.column_stack([x, np.cross(z, x), z])
    origin = _origin(pin.SE3(rotation, (start + end) / 2))
    return (f"<visual>{origin}<geometry><cylinder radius=\"{radius:.4g}\" length=\"{length:.9g}\"/></geometry>"
            f"<material name={quoteattr(colour)}/></visual>")


def chain_urdf(chain: ToolChain, robot_name: str = "incision_planner_chain", base_link: str = "base_link") -> str:
    """URDF text of ``chain``'s whole-chain model (arm + tool), rooted at ``base_link``."""
    model = chain.model
    link_of = {0: base_link}
    for j in range(1, model.njoints):
        link_of[j] = f"{model.names[j]}_link"
    children: dict[int, list[np.ndarray]] = {j: [] for j in range(model.njoints)}
    for j in range(1, model.njoints):
        children[model.parents[j]].append(model.jointPlacements[j].translation.copy())
    tool_joints = set(chain.tool_joint_names)
    for frame in model.frames:  # the shaft (wrist -> shaft end) and the tip hang off frames, not joints
        if frame.name in ("shaft_end", "tool_tip"):
            children[frame.parentJoint].append(frame.placement.translation.copy())
    wrist = model.frames[model.getFrameId("wrist")]

    parts = [f"<?xml version=\"1.0\"?>\n<robot name={quoteattr(robot_name)}>",
             '<material name="arm"><color rgba="0.8 0.8 0.85 1"/></material>',
             '<material name="tool"><color rgba="0.2 0.2 0.2 1"/></material>']
    for j in range(model.njoints):
        visuals = []
        is_tool = model.names[j] in tool_joints
        for end in children[j]:
            start = np.zeros(3)
            if j == wrist.parentJoint and np.allclose(end, model.frames[model.getFrameId("shaft_end")]
                                                       .placement.translation):
                start = wrist.placement.translation  # the shaft starts at the wrist
                visuals.append(_cylinder(start, end, 0.004, "tool"))
                continue
            visuals.append(_cylinder(start, end, 0.0025 if is_tool else 0.035, "tool" if is_tool else "arm"))
        parts.append(f"<link name={quoteattr(link_of[j])}>{''.join(visuals)}</link>")
    for j in range(1, model.njoints):
        shortname = model.joints[j].shortname().replace("JointModel", "")
        if shortname not in _AXIS:
            raise ValueError(f"robot: joint {model.names[j]} of type {shortname} cannot be written to URDF")
        lower, upper = model.lowerPositionLimit[model.idx_qs[j]], model.upperPositionLimit[model.idx_qs[j]]
        limits = f'<limit lower="{lower:.9g}" upper="{upper:.9g}" effort="100" velocity="2"/>'
        if not (abs(lower) < 1e6 and abs(upper) < 1e6):  # the tool joints are unlimited in the model
            limits = '<limit lower="-3.14159265" upper="3.14159265" effort="100" velocity="2"/>'
        parent, child = quoteattr(link_of[model.parents[j]]), quoteattr(link_of[j])
        parts.append(
            f"<joint name={quoteattr(model.names[j])} type=\"revolute\"><parent link={parent}/><child link={child}/>"
            f"{_origin(model.jointPlacements[j])}<axis xyz=\"{_AXIS[shortname]}\"/>{limits}</joint>"
        )
    tip = model.frames[model.getFrameId("tool_tip")]
    parts.append('<link name="tool_tip"/>')
    parts.append(f'<joint name="tool_tip_fixed" type="fixed"><parent link={quoteattr(link_of[tip.parentJoint])}/>'
                 f'<child link="tool_tip"/>{_origin(tip.placement)}</joint>')
    parts.append("</robot>")
    return "\n".join(parts)
