"""A bag's /tf without tf2_msgs (bag/tf.py, bag/schema.py): the TFMessage definition and hash a bag stores, its
CDR as rosbags (an independent implementation) writes it, and the link transforms against pinocchio's forward
kinematics of the same URDF."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from incision_planner.bag.schema import message_schema, type_hash
from incision_planner.bag.tf import JointTree, UrdfJoint, tf_message_cdrs
from incision_planner.core.scene import builtin_scene
from incision_planner.core.urdf import chain_urdf

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
TF_MESSAGE = "tf2_msgs/msg/TFMessage"


def test_the_tf_message_schema_is_jazzy_s() -> None:
    """The definition parses to TFMessage's fields and the hash is rosbags' RIHS01 of Jazzy's type (rosbags'
    hash of TransformStamped equals the one rosidl installed beside its .msg: the same algorithm)."""
    schema = message_schema(TF_MESSAGE)
    assert schema.encoding == "ros2msg"
    assert schema.type_hash == type_hash(TF_MESSAGE) == TYPESTORE.hash_rihs01(TF_MESSAGE)
    assert type_hash("geometry_msgs/msg/TransformStamped") == TYPESTORE.hash_rihs01(
        "geometry_msgs/msg/TransformStamped")
    parsed = get_types_from_msg(schema.text.split("=" * 80)[0], TF_MESSAGE)
    fields = parsed[TF_MESSAGE][1]
    assert [(name, kind[0].name, kind[1][0][1]) for name, kind in fields] == [
        ("transforms", "SEQUENCE", "geometry_msgs/msg/TransformStamped")]
    for dependency in ("geometry_msgs/TransformStamped", "std_msgs/Header", "geometry_msgs/Transform",
                       "geometry_msgs/Vector3", "geometry_msgs/Quaternion", "builtin_interfaces/Time"):
        assert f"\nMSG: {dependency}\n" in schema.text


def _joint(parent: str, child: str) -> UrdfJoint:
    return UrdfJoint("j", "revolute", parent, child, np.zeros(3), np.array([0, 0, 0, 1.0]), np.array([1.0, 0, 0]))


@pytest.mark.parametrize("names", [[("base_link", "a")], [("w", "xyz"), ("xyz", "tool_tip"), ("ab", "abcdefgh")]])
def test_tf_message_cdr_is_what_rosbags_serializes(names) -> None:
    """Exact length and bytes for frame names of every padding (1-8 characters), stamps with nanoseconds."""
    rng = np.random.default_rng(3)
    joints = [_joint(p, c) for p, c in names]
    stamps = np.array([0, 1_797_870_433_689_062_946, 5_000_000_001])
    translations = rng.normal(size=(3, len(joints), 3))
    rotations = rng.normal(size=(3, len(joints), 4))
    cdrs = tf_message_cdrs(joints, stamps, translations, rotations)
    assert len(cdrs) == 3
    types = TYPESTORE.types
    msg_t, stamped_t, header_t, time_t = (TYPESTORE.types[n] for n in (
        TF_MESSAGE, "geometry_msgs/msg/TransformStamped", "std_msgs/msg/Header", "builtin_interfaces/msg/Time"))
    transform_t, vector_t, quaternion_t = (types[n] for n in (
        "geometry_msgs/msg/Transform", "geometry_msgs/msg/Vector3", "geometry_msgs/msg/Quaternion"))
    for k, data in enumerate(cdrs):
        sec, nanosec = divmod(int(stamps[k]), 1_000_000_000)
        expected = msg_t(transforms=[stamped_t(
            header=header_t(stamp=time_t(sec=sec, nanosec=nanosec), frame_id=p), child_frame_id=c,
            transform=transform_t(translation=vector_t(*translations[k, i]), rotation=quaternion_t(*rotations[k, i])))
            for i, (p, c) in enumerate(names)])
        assert data == bytes(TYPESTORE.serialize_cdr(expected, TF_MESSAGE))


def _placement(translation: np.ndarray, quaternion: np.ndarray) -> pin.SE3:
    x, y, z, w = quaternion
    return pin.SE3(pin.Quaternion(w, x, y, z).normalized().matrix(), np.asarray(translation))


def _link_poses(tree: JointTree, names: list[str], q: np.ndarray, root: str) -> dict[str, pin.SE3]:
    """Every link's pose in ``root`` composed from the tree's transforms (as a TF client chains them)."""
    joints, translations, rotations = tree.moving_transforms(names, q[None, :])
    fixed, fixed_t, fixed_r = tree.fixed_transforms()
    edges = {j.child: (j.parent, _placement(translations[0, i], rotations[0, i])) for i, j in enumerate(joints)}
    edges |= {j.child: (j.parent, _placement(fixed_t[0, i], fixed_r[0, i])) for i, j in enumerate(fixed)}
    poses = {root: pin.SE3.Identity()}

    def pose(link: str) -> pin.SE3:
        if link not in poses:
            parent, placement = edges[link]
            poses[link] = pose(parent) * placement
        return poses[link]

    return {link: pose(link) for link in edges}


def _assert_tree_is_pinocchio_s(urdf: str, root: str, draws: int = 20) -> None:
    model = pin.buildModelFromXML(urdf)
    data = model.createData()
    tree = JointTree.from_urdf(urdf)
    names = [model.names[j] for j in range(1, model.njoints)]
    rng = np.random.default_rng(7)
    for _ in range(draws):
        # joint positions by velocity index: from the neutral configuration they are the angles (a continuous
        # joint's configuration is (cos, sin)) and displacements
        positions = rng.uniform(-3.0, 3.0, size=model.nv)
        pin.forwardKinematics(model, data, pin.integrate(model, pin.neutral(model), positions))
        pin.updateFramePlacements(model, data)
        poses = _link_poses(tree, names, np.array([positions[model.idx_vs[j]] for j in range(1, model.njoints)]),
                            root)
        for frame in model.frames:
            if frame.type == pin.FrameType.BODY and frame.name in poses:
                want, got = data.oMf[model.getFrameId(frame.name)], poses[frame.name]
                np.testing.assert_allclose(got.translation, want.translation, rtol=0, atol=1e-9)
                np.testing.assert_allclose(got.rotation, want.rotation, rtol=0, atol=1e-9)
        assert set(poses) == {f.name for f in model.frames if f.type == pin.FrameType.BODY} - {root}


def test_the_project_urdf_s_links_are_pinocchio_s_forward_kinematics() -> None:
    """The planner's robot_description (arm + tool, every joint revolute, the tip fixed)."""
    _assert_tree_is_pinocchio_s(chain_urdf(builtin_scene().settings.chain.build()), "base_link")


HAND_URDF = """<?xml version="1.0"?>
<robot name="hand">
  <link name="base"/><link name="slider"/><link name="arm"/><link name="tip"/>
  <joint name="slide" type="prismatic"><parent link="base"/><child link="slider"/>
    <origin xyz="0.1 -0.2 0.3" rpy="0.3 -0.7 1.9"/><axis xyz="0 0.6 0.8"/>
    <limit lower="-5" upper="5" effort="1" velocity="1"/></joint>
  <joint name="turn" type="continuous"><parent link="slider"/><child link="arm"/>
    <origin xyz="0 0 0.5" rpy="-1.2 0.4 0.0"/><axis xyz="1 1 0"/></joint>
  <joint name="tip_fixed" type="fixed"><parent link="arm"/><child link="tip"/>
    <origin xyz="0.2 0 0" rpy="0 1.5707963267948966 0"/></joint>
</robot>"""


def test_prismatic_continuous_and_rpy_origins_are_pinocchio_s() -> None:
    """A hand-written URDF: a prismatic joint on a tilted axis, a continuous joint on a non-unit axis, rpy
    origins on every joint."""
    _assert_tree_is_pinocchio_s(HAND_URDF, "base")


def test_joints_without_a_position_are_left_out() -> None:
    tree = JointTree.from_urdf(HAND_URDF)
    joints, translations, _ = tree.moving_transforms(["turn"], np.array([[0.5]]))
    assert [j.name for j in joints] == ["turn"] and translations.shape == (1, 1, 3)


@pytest.mark.parametrize(("text", "message"), [
    ("<robot", "robot_description: not XML"),
    ("<model/>", "the root element is <model>"),
    ('<robot><joint name="j" type="fixed"><parent link="a"/></joint></robot>', "joint 'j' lacks its parent or child"),
    ('<robot><joint name="j" type="revolute"><parent link="a"/><child link="b"/><origin xyz="1 2"/></joint></robot>',
     "joint 'j' origin xyz '1 2' is not 3"),
    ('<robot><joint name="j" type="revolute"><parent link="a"/><child link="b"/><axis xyz="0 0 0"/></joint>'
     '</robot>', "joint 'j' has a zero axis"),
])
def test_a_bad_urdf_is_named(text: str, message: str) -> None:
    with pytest.raises(ValueError, match=message.replace("(", r"\(")):
        JointTree.from_urdf(text)
