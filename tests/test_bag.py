"""Tests of the MCAP bag package: rosbag2 layout, independent readers, crash recovery, replay.

Expected values always come from the messages the test built, never from the writer's own output: every
bag is opened with ``rosbags`` (AnyReader, types from the bag's own schemas, with its RIHS01 hash check)
and with the ``mcap`` library, and compared field by field with what was written.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

rclpy = pytest.importorskip("rclpy")

from builtin_interfaces.msg import Duration as DurationMsg  # noqa: E402
from builtin_interfaces.msg import Time  # noqa: E402
from geometry_msgs.msg import Point, Pose, PoseArray, Quaternion  # noqa: E402
from graph_helpers import private_domain  # noqa: E402
from mcap.reader import make_reader  # noqa: E402
from rclpy.serialization import deserialize_message  # noqa: E402
from rosbags.highlevel import AnyReader  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402
from sensor_msgs.msg import JointState, PointCloud2, PointField  # noqa: E402
from std_msgs.msg import ColorRGBA, Header, String  # noqa: E402
from visualization_msgs.msg import Marker, MarkerArray  # noqa: E402

from incision_planner.bag import writer as writer_module  # noqa: E402
from incision_planner.bag.cdr import cdr_size, serialize_exact, trim_cdr  # noqa: E402
from incision_planner.bag.errors import BagError  # noqa: E402
from incision_planner.bag.qos import QosSpec, parse_qos_profiles  # noqa: E402
from incision_planner.bag.reader import (  # noqa: E402
    bag_info,
    deserialize,
    read_bag,
    read_messages,
    recover,
)
from incision_planner.bag.schema import message_schema  # noqa: E402
from incision_planner.bag.writer import BagWriter, message_type_name  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
PKG_SRC = REPO / "ros_ws" / "src" / "incision_planner"
T0 = 1_700_000_000_000_000_000  # log times: nanoseconds since the epoch


# ---------------------------------------------------------------------------------------------- helpers
def fields_of(msg: Any) -> list[str]:
    return list(type(msg).get_fields_and_field_types())


def _is_float32(slot: Any) -> bool:
    from rosidl_parser.definition import AbstractNestedType, BasicType

    if isinstance(slot, AbstractNestedType):
        slot = slot.value_type
    return isinstance(slot, BasicType) and slot.typename == "float"


def assert_same(expected: Any, actual: Any, where: str = "msg", slot: Any = None) -> None:
    """Compare an rclpy message (expected) with a rosbags or rclpy message (actual), recursively.

    float32 fields are compared after rounding the expected Python float to float32 (the wire type).
    """
    if hasattr(type(expected), "get_fields_and_field_types"):
        for name, field_slot in zip(fields_of(expected), type(expected).SLOT_TYPES, strict=True):
            assert_same(getattr(expected, name), getattr(actual, name), f"{where}.{name}", field_slot)
    elif isinstance(expected, str):
        assert actual == expected, where
    elif isinstance(expected, bool | int | float):
        if isinstance(expected, float) and _is_float32(slot):
            assert np.float32(actual) == np.float32(expected), where
        elif isinstance(expected, float) and math.isnan(expected):
            assert math.isnan(actual), where
        else:
            assert actual == expected, where
    elif isinstance(expected, bytes | bytearray):
        assert bytes(np.asarray(actual, dtype=np.uint8).tobytes()) == bytes(expected), where
    else:  # sequences: array.array, numpy arrays, lists (of messages or strings)
        exp_list = list(expected)
        act_list = list(actual)
        assert len(act_list) == len(exp_list), f"{where}: length {len(act_list)} != {len(exp_list)}"
        if exp_list and hasattr(type(exp_list[0]), "get_fields_and_field_types"):
            for i, (e, a) in enumerate(zip(exp_list, act_list, strict=True)):
                assert_same(e, a, f"{where}[{i}]")
        elif _is_float32(slot):
            np.testing.assert_array_equal(
                np.asarray(act_list, dtype=np.float32), np.asarray(exp_list, dtype=np.float32), err_msg=where
            )
        else:
            np.testing.assert_array_equal(np.asarray(act_list), np.asarray(exp_list), err_msg=where)


def stamp(i: int) -> Header:
    return Header(stamp=Time(sec=1_700_000_000 + i, nanosec=(i * 7919) % 1_000_000_000), frame_id=f"base_{i}")


def make_cloud(i: int) -> PointCloud2:
    """A cloud of x,y,z float32 points plus a 1-byte field: point_step 13 (odd-sized data)."""
    n = 3 + i % 5
    fields = [
        PointField(name="x", offset=0, datatype=PointField.FLOAT32, count=1),
        PointField(name="y", offset=4, datatype=PointField.FLOAT32, count=1),
        PointField(name="z", offset=8, datatype=PointField.FLOAT32, count=1),
        PointField(name="tag", offset=12, datatype=PointField.UINT8, count=1),
    ]
    rng = np.random.default_rng(i)
    data = bytearray()
    for k in range(n):
        data += rng.standard_normal(3).astype("<f4").tobytes() + bytes([k % 256])
    return PointCloud2(
        header=stamp(i), height=1, width=n, fields=fields, is_bigendian=False,
        point_step=13, row_step=13 * n, data=bytes(data), is_dense=bool(i % 2),
    )


def make_joint_state(i: int) -> JointState:
    n = i % 7  # 0..6 joints, also empty arrays
    rng = np.random.default_rng(100 + i)
    return JointState(
        header=stamp(i),
        name=[f"joint_{k}" + "x" * (k % 3) for k in range(n)],
        position=rng.standard_normal(n).tolist(),
        velocity=rng.standard_normal(n % 3).tolist(),
        effort=[] if i % 2 else rng.standard_normal(n).tolist(),
    )


def make_pose_array(i: int) -> PoseArray:
    poses = [
        Pose(
            position=Point(x=0.1 * k, y=-0.2 * k, z=0.3 + i),
            orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0),
        )
        for k in range(1 + i % 4)
    ]
    return PoseArray(header=stamp(i), poses=poses)


def make_markers(i: int) -> MarkerArray:
    markers = []
    for k in range(i % 3 + 1):
        m = Marker(header=stamp(i), ns=f"cand{'_' * k}", id=k, type=Marker.SPHERE_LIST, action=Marker.ADD)
        m.pose.orientation.w = 1.0
        m.scale.x = m.scale.y = m.scale.z = 0.01 * (k + 1)
        m.color = ColorRGBA(r=1.0, g=0.5, b=0.25, a=1.0)
        m.lifetime = DurationMsg(sec=k, nanosec=5)
        m.points = [Point(x=float(j), y=float(k), z=0.5) for j in range(k + i % 2)]
        m.colors = [ColorRGBA(r=0.1 * j, g=0.0, b=1.0, a=1.0) for j in range(k)]
        m.text = f"F={0.5 * i + k:.3f}"
        m.texture.format = "png" if k else ""
        m.texture.data = bytes(range(k * 3))
        m.mesh_file.filename = "m" * k
        m.mesh_file.data = bytes(k)
        markers.append(m)
    return MarkerArray(markers=markers)


def make_string(i: int) -> String:
    return String(data="é" * (i % 3) + "plan-" + "z" * i)


TOPICS: dict[str, tuple[str, Callable[[int], Any], bool]] = {
    "/scene/forbidden": ("sensor_msgs/msg/PointCloud2", make_cloud, True),
    "/rollout/joint_states": ("sensor_msgs/msg/JointState", make_joint_state, False),
    "/scene/path": ("geometry_msgs/msg/PoseArray", make_pose_array, True),
    "/planner/markers": ("visualization_msgs/msg/MarkerArray", make_markers, False),
    "/planner/status": ("std_msgs/msg/String", make_string, False),
}


def write_standard_bag(path: Path, count: int = 12, **kwargs: Any) -> list[tuple[str, Any, int]]:
    """Write ``count`` messages per topic (interleaved, increasing log time); return what was written."""
    written: list[tuple[str, Any, int]] = []
    with BagWriter(path, **kwargs) as bag:
        for topic, (type_name, _make, latched) in TOPICS.items():
            bag.add_topic(topic, type_name, latched=latched)
        t = T0
        for i in range(count):
            for topic, (_type, make, _latched) in TOPICS.items():
                msg = make(i)
                bag.write_message(topic, msg, t)
                written.append((topic, msg, t))
                t += 1_000_003
    return written


def venv_type_hash(type_name: str) -> str:
    pkg, _msg, name = type_name.split("/")
    data = json.loads((REPO / ".venv" / "share" / pkg / "msg" / f"{name}.json").read_text())
    return next(h["hash_string"] for h in data["type_hashes"] if h["type_name"] == type_name)


def read_with_rosbags(path: Path) -> list[tuple[str, str, int, Any]]:
    with AnyReader([path]) as reader:
        return [
            (c.topic, c.msgtype, t, reader.deserialize(raw, c.msgtype))
            for c, t, raw in reader.messages()
        ]


def read_with_mcap(file: Path) -> list[tuple[str, str, str, str, dict[str, str], int, bytes]]:
    with open(file, "rb") as fp:
        reader = make_reader(fp)
        header = reader.get_header()
        assert header.profile == "ros2"
        return [
            (ch.topic, sc.name, sc.encoding, ch.message_encoding, dict(ch.metadata), m.log_time, m.data)
            for sc, ch, m in reader.iter_messages(log_time_order=True)
        ]


# ---------------------------------------------------------------------------------------------- CDR
@pytest.mark.parametrize("i", range(14))
def test_exact_cdr_is_what_rosbags_serializes(i: int) -> None:
    """Exact length and zeroed padding: byte-identical to rosbags' own CDR serialization."""
    store = get_typestore(Stores.ROS2_JAZZY)
    for type_name, make, _latched in TOPICS.values():
        msg = make(i)
        data = serialize_exact(msg)
        assert len(data) == cdr_size(msg)
        decoded = store.deserialize_cdr(data, type_name)  # raises on "CDR message size mismatch"
        assert_same(msg, decoded, type_name)
        assert bytes(store.serialize_cdr(decoded, type_name)) == data
        assert_same(msg, deserialize_message(data, type(msg)), type_name)


def test_rclpy_buffer_can_be_too_long_and_trim_fixes_it() -> None:
    from rclpy.serialization import serialize_message

    msg = make_joint_state(0)
    raw = serialize_message(msg)
    exact = trim_cdr(raw, JointState)
    assert exact == serialize_exact(msg)
    assert len(raw) >= len(exact)
    get_typestore(Stores.ROS2_JAZZY).deserialize_cdr(exact, "sensor_msgs/msg/JointState")


# ---------------------------------------------------------------------------------------------- schemas
def test_schema_text_layout() -> None:
    schema = message_schema("sensor_msgs/msg/PointCloud2")
    assert schema.encoding == "ros2msg"
    root = (REPO / ".venv/share/sensor_msgs/msg/PointCloud2.msg").read_text()
    assert schema.text.startswith(root)
    sections = schema.text.split("\n" + "=" * 80 + "\n")
    names = [s.split("\n", 1)[0] for s in sections[1:]]
    assert names == ["MSG: sensor_msgs/PointField", "MSG: std_msgs/Header", "MSG: builtin_interfaces/Time"]
    assert schema.type_hash == venv_type_hash("sensor_msgs/msg/PointCloud2")
    # bare names in a .msg are in the same package (Marker uses UVCoordinate, MeshFile)
    marker = message_schema("visualization_msgs/Marker").text
    assert "\nMSG: visualization_msgs/UVCoordinate\n" in marker
    assert "\nMSG: sensor_msgs/CompressedImage\n" in marker
    assert marker.count("MSG: std_msgs/Header\n") == 1


# ---------------------------------------------------------------------------------------------- round trip
@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_round_trip_independent_readers(tmp_path: Path, compression: str) -> None:
    bag_dir = tmp_path / "plan_bag"
    written = write_standard_bag(bag_dir, chunk_size=4096, compression=compression)
    mcap_file = bag_dir / "plan_bag_0.mcap"
    assert sorted(p.name for p in bag_dir.iterdir()) == ["metadata.yaml", "plan_bag_0.mcap"]

    # rosbags: rosbag2 directory, types from the bag's schemas, RIHS01 hashes checked by AnyReader
    got = read_with_rosbags(bag_dir)
    assert [(t, ts) for t, _ty, ts, _m in got] == [(t, ts) for t, _m, ts in written]
    for (topic, msg, _ts), (_t, msgtype, _ts2, decoded) in zip(written, got, strict=True):
        assert msgtype == TOPICS[topic][0]
        assert_same(msg, decoded, topic)

    # mcap library: profile, encodings, channel metadata; data deserialized by rclpy
    records = read_with_mcap(mcap_file)
    assert len(records) == len(written)
    for (topic, msg, ts), (r_topic, schema_name, s_enc, m_enc, meta, r_ts, data) in zip(
        written, records, strict=True
    ):
        assert (r_topic, schema_name, s_enc, m_enc, r_ts) == (topic, TOPICS[topic][0], "ros2msg", "cdr", ts)
        assert meta["topic_type_hash"] == venv_type_hash(TOPICS[topic][0])
        (qos,) = parse_qos_profiles(meta["offered_qos_profiles"])
        assert qos.is_latched == TOPICS[topic][2]
        assert qos.reliability == "reliable"
        assert_same(msg, deserialize_message(data, type(msg)), topic)

    with open(mcap_file, "rb") as fp:
        summary = make_reader(fp).get_summary()
        assert summary is not None
        expected_compression = "" if compression == "none" else compression
        assert {ci.compression for ci in summary.chunk_indexes} == {expected_compression}
        assert len(summary.chunk_indexes) > 1
        fp.seek(0)
        (meta_record,) = [m for m in make_reader(fp).iter_metadata() if m.name == "rosbag2"]
    assert yaml.safe_load(meta_record.metadata["serialized_metadata"])["version"] == 9

    # our own reader too
    ours = list(read_bag(bag_dir))
    assert [(m.topic, m.log_time_ns) for m in ours] == [(t, ts) for t, _m, ts in written]
    for (topic, msg, _ts), (r_topic, r_msg, _rts) in zip(written, read_messages(bag_dir), strict=True):
        assert r_topic == topic
        assert_same(msg, r_msg, topic)


def test_metadata_yaml(tmp_path: Path) -> None:
    bag_dir = tmp_path / "meta_bag"
    written = write_standard_bag(bag_dir, count=5)
    text = (bag_dir / "metadata.yaml").read_text()
    assert "&" not in text and "*" not in text  # no anchors / aliases
    info = yaml.safe_load(text)["rosbag2_bagfile_information"]
    assert info["version"] == 9
    assert info["storage_identifier"] == "mcap"
    assert info["ros_distro"] == "jazzy"
    assert info["compression_format"] == "" and info["compression_mode"] == ""
    assert info["relative_file_paths"] == ["meta_bag_0.mcap"]
    assert info["message_count"] == len(written)
    times = [ts for _t, _m, ts in written]
    assert info["starting_time"]["nanoseconds_since_epoch"] == min(times)
    assert info["duration"]["nanoseconds"] == max(times) - min(times)
    (file_info,) = info["files"]
    assert file_info == {
        "path": "meta_bag_0.mcap",
        "starting_time": {"nanoseconds_since_epoch": min(times)},
        "duration": {"nanoseconds": max(times) - min(times)},
        "message_count": len(written),
    }
    assert "custom_data" in info
    by_name = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    assert set(by_name) == set(TOPICS)
    for topic, (type_name, _make, latched) in TOPICS.items():
        entry = by_name[topic]
        meta = entry["topic_metadata"]
        assert entry["message_count"] == sum(1 for t, _m, _ts in written if t == topic)
        assert meta["type"] == type_name
        assert meta["serialization_format"] == "cdr"
        assert meta["type_description_hash"] == venv_type_hash(type_name)
        (qos,) = meta["offered_qos_profiles"]  # v9: a YAML sequence, rmw short names
        assert qos["durability"] == ("transient_local" if latched else "volatile")
        assert qos["reliability"] == "reliable"
        assert qos["history"] == "keep_last"
        assert set(qos) == {
            "history", "depth", "reliability", "durability", "deadline", "lifespan", "liveliness",
            "liveliness_lease_duration", "avoid_ros_namespace_conventions",
        }


def test_rosbags_reads_recorded_qos(tmp_path: Path) -> None:
    from rosbags.interfaces import QosDurability, QosReliability
    from rosbags.rosbag2 import Reader

    write_standard_bag(tmp_path / "qos_bag", count=2)
    with Reader(tmp_path / "qos_bag") as reader:
        assert reader.ros_distro == "jazzy"
        assert reader.message_count == 2 * len(TOPICS)
        for conn in reader.connections:
            (qos,) = conn.ext.offered_qos_profiles
            latched = TOPICS[conn.topic][2]
            assert qos.durability == (QosDurability.TRANSIENT_LOCAL if latched else QosDurability.VOLATILE)
            assert qos.reliability == QosReliability.RELIABLE
            assert conn.digest == venv_type_hash(conn.msgtype)


def test_bag_info(tmp_path: Path) -> None:
    bag_dir = tmp_path / "info_bag"
    written = write_standard_bag(bag_dir, count=4)
    info = bag_info(bag_dir)
    assert info.complete
    assert info.message_count == len(written)
    assert info.start_ns == written[0][2] and info.end_ns == written[-1][2]
    assert info.duration_ns == written[-1][2] - written[0][2]
    assert info.size_bytes == (bag_dir / "info_bag_0.mcap").stat().st_size
    assert info.compression == ("zstd",)
    assert [t.name for t in info.topics] == list(TOPICS)
    for topic, (type_name, _make, latched) in TOPICS.items():
        rec = info.topic(topic)
        assert (rec.type_name, rec.message_count, rec.latched) == (type_name, 4, latched)
        assert rec.type_hash == venv_type_hash(type_name)


def test_metadata_written_at_open(tmp_path: Path) -> None:
    bag = BagWriter(tmp_path / "early")
    bag.add_topic("/a", "std_msgs/msg/String")
    info = yaml.safe_load((tmp_path / "early" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9
    assert [t["topic_metadata"]["name"] for t in info["topics_with_message_count"]] == ["/a"]
    bag.close()
    bag.close()  # idempotent


# ---------------------------------------------------------------------------------------------- errors
def test_refuses_non_empty_directory(tmp_path: Path) -> None:
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "old.txt").write_text("x")
    with pytest.raises(BagError, match="not empty") as err:
        BagWriter(tmp_path / "busy")
    assert str(tmp_path / "busy") in str(err.value)
    BagWriter(tmp_path / "empty_ok").close()  # a missing dir is created
    (tmp_path / "empty").mkdir()
    BagWriter(tmp_path / "empty").close()  # an empty one is accepted


def test_unwritable_directory_raises_bag_error(tmp_path: Path) -> None:
    blocker = tmp_path / "a_file"
    blocker.write_text("not a directory")
    target = blocker / "bag"
    with pytest.raises(BagError) as err:
        BagWriter(target)
    assert str(target) in str(err.value)
    assert "Not a directory" in str(err.value)


@pytest.mark.skipif(os.geteuid() == 0, reason="root ignores directory permissions")
def test_read_only_directory_raises_bag_error(tmp_path: Path) -> None:
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        with pytest.raises(BagError, match=str(ro / "bag")):
            BagWriter(ro / "bag")
    finally:
        ro.chmod(0o700)


def test_disk_full_raises_bag_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A real ENOSPC (the storage file is /dev/full) surfaces as BagError naming the file."""
    if not Path("/dev/full").exists():
        pytest.skip("no /dev/full")

    class FullSink(writer_module._UnbufferedSink):
        def __init__(self, path: Path) -> None:
            super().__init__(path)
            self._file.close()
            self._file = open("/dev/full", "wb", buffering=0)

    monkeypatch.setattr(writer_module, "_open_sink", FullSink)
    target = tmp_path / "full_bag"
    with pytest.raises(BagError) as err:
        bag = BagWriter(target)
        bag.add_topic("/s", "std_msgs/msg/String")
        for i in range(100):
            bag.write_message("/s", make_string(i), T0 + i)
        bag.flush()
    assert str(target) in str(err.value)
    assert "No space left on device" in str(err.value)


def test_write_errors_are_clear(tmp_path: Path) -> None:
    with BagWriter(tmp_path / "b") as bag:
        bag.add_topic("/s", "std_msgs/msg/String")
        with pytest.raises(ValueError, match="unknown topic"):
            bag.write("/nope", b"\x00\x01\x00\x00", T0)
        with pytest.raises(ValueError, match="records std_msgs/msg/String"):
            bag.write_message("/s", make_joint_state(1), T0)
        with pytest.raises(BagError, match="already recorded"):
            bag.add_topic("/s", "sensor_msgs/msg/JointState")
        with pytest.raises(BagError, match=r"no \.msg"):
            bag.add_topic("/x", "no_such_pkg/msg/Nothing")
    with pytest.raises(BagError, match="closed"):
        bag.write("/s", serialize_exact(make_string(1)), T0)


# ---------------------------------------------------------------------------------------------- recovery
def chunk_messages(file: Path, cut: int) -> list[tuple[str, int, bytes]]:
    """Messages of the chunks that lie entirely before byte ``cut``, per the complete file's index."""
    out: list[tuple[str, int, bytes]] = []
    with open(file, "rb") as fp:
        reader = make_reader(fp)
        summary = reader.get_summary()
        assert summary is not None
        keep = [ci for ci in summary.chunk_indexes if ci.chunk_start_offset + ci.chunk_length <= cut]
        ends = {ci.message_start_time for ci in keep}
        assert len(ends) == len(keep)
        fp.seek(0)
        for _sc, ch, m in make_reader(fp).iter_messages(log_time_order=True):
            if any(ci.message_start_time <= m.log_time <= ci.message_end_time for ci in keep):
                out.append((ch.topic, m.log_time, m.data))
    return out


@pytest.mark.parametrize("fraction", [0.3, 0.55, 0.8, 0.999])
def test_recover_truncated_copy(tmp_path: Path, fraction: float) -> None:
    """Truncate a finished file mid-way (as a kill would) and recover the complete chunks."""
    src = tmp_path / "full"
    write_standard_bag(src, count=30, chunk_size=2048)
    full_file = src / "full_0.mcap"
    data = full_file.read_bytes()
    cut = int(len(data) * fraction)
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "broken_0.mcap").write_bytes(data[:cut])
    shutil.copy(src / "metadata.yaml", broken / "metadata.yaml")

    expected = chunk_messages(full_file, cut)
    assert expected, "the cut should leave at least one complete chunk"
    with pytest.raises(BagError, match="incomplete"):
        list(read_bag(broken))
    assert not bag_info(broken).complete

    report = recover(broken)
    assert report.output == tmp_path / "broken_recovered"
    assert report.message_count == len(expected)
    assert not report.source_complete
    got = read_with_rosbags(report.output)  # a valid rosbag2 bag again
    assert [(t, ts) for t, _ty, ts, _m in got] == [(t, ts) for t, ts, _d in expected]
    mcap_got = read_with_mcap(report.output / "broken_recovered_0.mcap")
    assert [(r[0], r[5], r[6]) for r in mcap_got] == expected
    assert [(m.topic, m.log_time_ns, m.data) for m in read_bag(broken, allow_truncated=True)] == expected
    # the channels keep their QoS and type hash
    info = bag_info(report.output)
    for rec in info.topics:
        assert rec.type_hash == venv_type_hash(TOPICS[rec.name][0])
        assert rec.latched == TOPICS[rec.name][2]


def test_recover_complete_bag_is_lossless(tmp_path: Path) -> None:
    written = write_standard_bag(tmp_path / "ok", count=6)
    report = recover(tmp_path / "ok", tmp_path / "copy")
    assert report.source_complete and report.bytes_discarded == 0
    assert report.message_count == len(written)
    for (topic, msg, ts), (r_topic, _ty, r_ts, decoded) in zip(
        written, read_with_rosbags(tmp_path / "copy"), strict=True
    ):
        assert (r_topic, r_ts) == (topic, ts)
        assert_same(msg, decoded, topic)


KILLED_WRITER = textwrap.dedent(
    """
    import sys, time
    from incision_planner.bag.writer import BagWriter
    sys.path.insert(0, {tests!r})
    from test_bag import TOPICS, T0
    bag = BagWriter(sys.argv[1], chunk_size=3000, flush_interval_s=None, flush_latched=False)
    for topic, (type_name, _make, latched) in TOPICS.items():
        bag.add_topic(topic, type_name, latched=latched)
    t, n = T0, 0
    for i in range(40):
        for topic, (_type, make, _latched) in TOPICS.items():
            bag.write_message(topic, make(i), t)
            t += 1_000_003
            n += 1
    bag.flush()
    print("flushed", n, flush=True)
    bag.write_message("/planner/status", TOPICS["/planner/status"][1](99), t)  # stays in the open chunk
    print("more", flush=True)
    time.sleep(60)
    """
)


@pytest.mark.graph
def test_recover_after_sigkill(tmp_path: Path) -> None:
    """A real writer process killed with SIGKILL: every flushed message is recovered."""
    script = tmp_path / "killed_writer.py"
    script.write_text(KILLED_WRITER.format(tests=str(Path(__file__).parent)))
    bag_dir = tmp_path / "killed"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(PKG_SRC), os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.Popen(
        [sys.executable, str(script), str(bag_dir)], stdout=subprocess.PIPE, text=True, env=env
    )
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        assert line.startswith("flushed"), line
        flushed = int(line.split()[1])
        assert proc.stdout.readline().strip() == "more"
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == -signal.SIGKILL
    assert (bag_dir / "metadata.yaml").is_file()  # written at open
    assert not bag_info(bag_dir).complete

    report = recover(bag_dir)
    assert report.message_count == flushed
    expected = []
    t = T0
    for i in range(40):
        for topic, (_type, make, _latched) in TOPICS.items():
            expected.append((topic, make(i), t))
            t += 1_000_003
    got = read_with_rosbags(report.output)
    assert len(got) == len(expected)
    for (topic, msg, ts), (r_topic, _ty, r_ts, decoded) in zip(expected, got, strict=True):
        assert (r_topic, r_ts) == (topic, ts)
        assert_same(msg, decoded, topic)
    meta = yaml.safe_load((report.output / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["message_count"] == flushed


# ---------------------------------------------------------------------------------------------- project types
def test_incision_msgs_types(tmp_path: Path) -> None:
    msgs = pytest.importorskip("incision_msgs_py.msg")
    from incision_planner.bag.schema import find_interface_file

    if find_interface_file("incision_msgs_py/msg/RolloutResult", ".msg") is None:
        pytest.skip("incision_msgs_py is importable but its share/ is not on AMENT_PREFIX_PATH")
    try:
        msgs.RolloutResult.__class__.__import_type_support__()
    except Exception as exc:  # typesupport .so not on LD_LIBRARY_PATH (install/setup.bash not sourced)
        pytest.skip(f"incision_msgs_py typesupport cannot be loaded: {exc}")
    result = msgs.RolloutResult()
    result.header = stamp(3)
    result.plan_id = "plan-1"
    result.job_id = 7
    result.index = [2, -1]
    result.set_names = ["k_c", "k_kappa"]
    result.set_values = [0.5, 1.5, 3.0, 3.5]
    score = msgs.CandidateScore(candidate_id=4, feasible=False, reason=msgs.CandidateScore.REASON_IK_FAILED)
    score.reason_text = "no RCM-consistent start"
    scene = msgs.PlanScene(plan_id="p", forbidden=make_cloud(5), path=make_pose_array(2), tumour_radius=0.02)
    sent = [("/rollout/result", result), ("/planner/score", score), ("/plan/scene", scene)]
    with BagWriter(tmp_path / "own") as bag:
        for i, (topic, msg) in enumerate(sent):
            bag.add_topic(topic, message_type_name(msg), latched=topic == "/plan/scene")
            bag.write_message(topic, msg, T0 + i)
    got = read_with_rosbags(tmp_path / "own")
    for (topic, msg), (r_topic, msgtype, _ts, decoded) in zip(sent, got, strict=True):
        assert (r_topic, msgtype) == (topic, message_type_name(msg))
        assert_same(msg, decoded, topic)
    for (topic, msg), m in zip(sent, read_bag(tmp_path / "own"), strict=True):
        assert_same(msg, deserialize(m.type_name, m.data), topic)


# ---------------------------------------------------------------------------------------------- replay
@pytest.fixture
def ros_context() -> Iterator[tuple[Any, int]]:
    domain = private_domain()
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    try:
        yield context, domain
    finally:
        context.try_shutdown()


@pytest.mark.graph
def test_replay_subprocess(tmp_path: Path, ros_context: tuple[Any, int]) -> None:
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    context, domain = ros_context
    period_ns = 50_000_000
    n_js = 20
    bag_dir = tmp_path / "replay_bag"
    latched_cloud = make_cloud(3)
    latched_path = make_pose_array(2)
    js_sent = [make_joint_state(i) for i in range(n_js)]
    markers_sent = [make_markers(i) for i in range(3)]
    with BagWriter(bag_dir) as bag:
        bag.add_topic("/scene/forbidden", "sensor_msgs/msg/PointCloud2", latched=True)
        bag.add_topic("/scene/path", "geometry_msgs/msg/PoseArray", latched=True)
        bag.add_topic("/rollout/joint_states", "sensor_msgs/msg/JointState")
        bag.add_topic("/planner/markers", "visualization_msgs/msg/MarkerArray")
        bag.write_message("/scene/forbidden", latched_cloud, T0)
        bag.write_message("/scene/path", latched_path, T0 + 1)
        for i, js in enumerate(js_sent):
            bag.write_message("/rollout/joint_states", js, T0 + 10_000_000 + i * period_ns)
        for i, ma in enumerate(markers_sent):
            bag.write_message("/planner/markers", ma, T0 + 20_000_000 + i * 300_000_000)

    node = rclpy.create_node("bag_replay_test", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    received: dict[str, list[tuple[float, Any]]] = {}

    def collector(topic: str) -> Callable[[Any], None]:
        def callback(msg: Any) -> None:
            received.setdefault(topic, []).append((time.monotonic(), msg))

        return callback

    latched_qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
    node.create_subscription(PointCloud2, "/scene/forbidden", collector("/scene/forbidden"), latched_qos)
    node.create_subscription(PoseArray, "/scene/path", collector("/scene/path"), latched_qos)
    node.create_subscription(JointState, "/rollout/joint_states", collector("/rollout/joint_states"), 50)
    node.create_subscription(MarkerArray, "/planner/markers", collector("/planner/markers"), 10)

    env = dict(
        os.environ,
        ROS_DOMAIN_ID=str(domain),
        ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
        PYTHONPATH=os.pathsep.join([str(PKG_SRC), os.environ.get("PYTHONPATH", "")]),
    )
    cmd = [
        sys.executable, "-m", "incision_planner.ros.replay_node", str(bag_dir), "--rate", "2",
        "--wait-subscribers", "1", "--wait-timeout", "30", "--hold", "30",
    ]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 40
        while time.monotonic() < deadline and (
            len(received.get("/rollout/joint_states", [])) < n_js
            or len(received.get("/planner/markers", [])) < len(markers_sent)
            or "/scene/path" not in received
            or "/scene/forbidden" not in received
        ):
            assert proc.poll() is None, proc.communicate()[0]
            executor.spin_once(timeout_sec=0.05)

        js_got = received.get("/rollout/joint_states", [])
        assert len(js_got) == n_js, f"got {len(js_got)} joint states"
        for sent, (_t, got) in zip(js_sent, js_got, strict=True):
            assert_same(sent, got, "joint_states")
        assert len(received["/planner/markers"]) == len(markers_sent)
        for sent, (_t, got) in zip(markers_sent, received["/planner/markers"], strict=True):
            assert_same(sent, got, "markers")
        assert_same(latched_cloud, received["/scene/forbidden"][0][1], "cloud")
        assert_same(latched_path, received["/scene/path"][0][1], "path")

        # Pacing is not asserted against the wall clock here (a loaded machine delays any delivery):
        # the schedule itself, offset / rate, is checked without ROS in test_replay_timeline_and_qos_need_no_ros.

        # a late subscriber still gets the latched topics (the player holds its publishers)
        late = rclpy.create_node("bag_replay_late", context=context)
        executor.add_node(late)
        late_got: dict[str, Any] = {}
        late.create_subscription(PointCloud2, "/scene/forbidden",
                                 lambda m: late_got.setdefault("cloud", m), latched_qos)
        late.create_subscription(PoseArray, "/scene/path",
                                 lambda m: late_got.setdefault("path", m), latched_qos)
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline and len(late_got) < 2:
            executor.spin_once(timeout_sec=0.05)
        assert set(late_got) == {"cloud", "path"}
        assert_same(latched_cloud, late_got["cloud"], "late cloud")
        assert_same(latched_path, late_got["path"], "late path")
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        executor.shutdown()
    output = proc.communicate()[0] if proc.stdout and not proc.stdout.closed else ""
    assert proc.returncode == 0, output


def test_replay_arguments() -> None:
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

    from incision_planner.bag.writer import TopicRecord
    from incision_planner.ros.replay_node import parse_args, qos_profile_for

    opts = parse_args(["bag", "--rate", "0.5", "--topics", "/a", "/b", "--wait-subscribers", "2", "--loop"])
    assert (opts.rate, opts.topics, opts.wait_subscribers, opts.loop) == (0.5, ("/a", "/b"), 2, True)
    with pytest.raises(SystemExit):
        parse_args(["bag", "--rate", "0"])
    latched = qos_profile_for(TopicRecord("/a", "std_msgs/msg/String", (QosSpec.latched(),), ""))
    assert latched.durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert latched.reliability == ReliabilityPolicy.RELIABLE
    assert latched.depth == 1
    volatile = qos_profile_for(TopicRecord("/b", "std_msgs/msg/String", (), ""))
    assert volatile.durability == DurabilityPolicy.VOLATILE and volatile.depth == 10


@pytest.mark.graph
def test_replay_timeline_and_qos_need_no_ros(tmp_path: Path) -> None:
    """bag.replay is ROS-free: playback times are the log-time offsets over the rate; the QoS a replay offers."""
    from incision_planner.bag.replay import replay_qos, timeline
    from incision_planner.bag.writer import TopicRecord

    bag_dir = tmp_path / "bag"
    data = serialize_exact(String(data="x"))
    with BagWriter(bag_dir) as bag:
        bag.add_topic("/a", "std_msgs/msg/String")
        bag.add_topic("/b", "std_msgs/msg/String", latched=True)
        for topic, log_time_ns in (("/a", T0), ("/b", T0 + 250_000_000), ("/a", T0 + 1_000_000_000)):
            bag.write(topic, data, log_time_ns)
    played = list(timeline(bag_dir, rate=2.0))
    # 0.25 s and 1 s after the first message, at twice the speed
    assert [(t, topic) for t, topic, _ in played] == [(0.0, "/a"), (0.125, "/b"), (0.5, "/a")]
    assert all(d == data for _, _, d in played)
    assert [t for t, _, _ in timeline(bag_dir, ["/a"], rate=0.5)] == [0.0, 2.0]

    def offered(*qos: QosSpec) -> QosSpec:
        return replay_qos(TopicRecord("/a", "std_msgs/msg/String", qos, ""))

    assert offered() == QosSpec.volatile()
    assert offered(QosSpec.latched(depth=3)) == QosSpec.latched(depth=3)
    assert offered(QosSpec(durability="transient_local", depth=0)).depth == 1  # unknown depth of a latched topic
    assert offered(QosSpec(depth=0)).depth == 10
    assert offered(QosSpec.latched(), QosSpec.volatile(depth=5)) == QosSpec.volatile()  # durabilities differ
    assert offered(QosSpec(history="keep_all", depth=0)) == QosSpec(history="keep_all", depth=0)

    # the library imports no ROS node machinery, nor rclpy at all until a message is (de)serialized
    above = ("incision_planner.ros", "incision_planner.apps", "incision_planner.cli")
    probe = ("import sys, incision_planner.bag, incision_planner.bag.replay, incision_planner.bag.recover; "
             f"print(sorted(m for m in sys.modules if m.split('.')[0] == 'rclpy' or m.startswith({above!r})))")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(PKG_SRC), os.environ.get("PYTHONPATH", "")]))
    out = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", f"bag/ imports {out.stdout.strip()}"


def test_plan_bags_keep_the_scene_inputs_under_their_own_names() -> None:
    """Issue 13: a plan bag's scene inputs are recorded under /incision_planner/input/..., every other topic under
    its live name, and ``replay --scene`` maps both a plan bag's recorded inputs and a scene bag's topics back to
    /scene/*, nothing else."""
    from incision_planner.ros import topics
    from incision_planner.ros.replay_node import parse_args

    inputs = {t.name for t in topics.SCENE_INPUTS}
    assert inputs == {"scene/forbidden", "scene/tumour", "scene/path", "scene/candidates",
                      "scene/forbidden_regions"}  # relative
    for namespace in ("/", "/or2", "/site/or2"):
        prefix = namespace.rstrip("/")
        for topic in topics.RECORDED:
            name = topics.bag_topic(topic.name, namespace)
            if topic.name in inputs:
                assert name == f"{prefix}/incision_planner/input/{topic.name}"
            elif topic.name.startswith("/"):  # ROS's own absolute names (/tf): the same in every namespace
                assert name == topic.name
            else:
                assert name == f"{prefix}/{topic.name}"
            assert topics.scene_input_of(name) == (topic.name if topic.name in inputs else None)
            assert topics.relative_of(name) == topics.recorded_name(topic.name)  # whatever the bag's namespace
            # a scene bag's own topic
            assert topics.scene_input_of(f"{prefix}/{topic.name}") == (topic.name if topic.name in inputs else None)
        # no recorded name is a topic any node of the live graph subscribes to as a scene input
        assert not {topics.bag_topic(t.name, namespace) for t in topics.RECORDED} & {
            topics.qualified(name, namespace) for name in inputs}
    # in the root namespace, the names of before namespaces (old bags replay unchanged)
    assert topics.bag_topic(topics.SCENE_PATH) == "/incision_planner/input/scene/path"
    assert topics.bag_topic(topics.ROBOT_DESCRIPTION) == "/robot_description"
    # an absolute row (a plan bag's /tf) is itself in every namespace; a name of no row is None
    assert topics.relative_of("/tf") == "/tf" and topics.qualified("/tf", "/or2") == "/tf"
    assert topics.relative_of("/rosout") is None and topics.relative_of("/or2/tf") is None
    assert parse_args(["bag", "--scene"]).scene and parse_args(["bag"]).scene is False
    with pytest.raises(SystemExit):
        parse_args(["bag", "--scene", "--topics", "/scene/path"])
