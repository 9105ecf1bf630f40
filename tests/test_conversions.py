"""Tests of the message <-> array conversions (ros/convert/) and the scene rules they apply (core/validation.py).

Expected values are built independently of the code under test: cloud bytes are packed by hand with
``struct`` or a numpy structured dtype, decoded by a test-side structured-dtype reader, spacing bounds
are computed from the formula in the docstring by hand.
"""

from __future__ import annotations

import math
import struct
import time
from pathlib import Path

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, Pose, PoseArray, Quaternion
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from sensor_msgs.msg import PointCloud2, PointField
from std_msgs.msg import Header

from incision_planner.core.model import AdmittanceGains
from incision_planner.core.scene import builtin_scene, load_scene, share_clouds
from incision_planner.core.scene_checks import check_path_spacing
from incision_planner.core.validation import SceneInputError, check_frames
from incision_planner.ros.convert import (
    CloudArray,
    PathArray,
    SceneCache,
    array_to_cloud,
    array_to_pose_array,
    cloud_to_array,
    msgs_to_points,
    pose_array_to_array,
    scene_from_msgs,
)
from incision_planner.ros.messages import make_plan_scene, plan_scene_to_core

SCENE = Path("/work/shared/scenes/nephrectomy")
#: the paper's PD stiffness k1 = 1000, from which the spacing bounds below are derived by hand
GAINS = AdmittanceGains(k1=1000.0)
F32, F64, U8, U32 = PointField.FLOAT32, PointField.FLOAT64, PointField.UINT8, PointField.UINT32
HYP = settings(deadline=None, max_examples=150, suppress_health_check=[HealthCheck.too_slow])

# numpy type for each PointField datatype, written out here (not imported from the module under test)
NP_OF = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}


def raw_cloud(fields, data: bytes, *, width, height, point_step, row_step, big=False, frame="base"):
    """A PointCloud2 assembled field by field, without the module under test."""
    msg = PointCloud2(check_fields=False)
    msg.header = Header(frame_id=frame)
    msg.height, msg.width = height, width
    msg.fields = [
        PointField(check_fields=False, name=n, offset=o, datatype=d, count=c) for n, o, d, c in fields
    ]
    msg.is_bigendian = big
    msg.point_step, msg.row_step = point_step, row_step
    msg.data = data
    msg.is_dense = False
    return msg


def decode_independent(msg: PointCloud2) -> dict[str, np.ndarray]:
    """Test-side reader: a structured dtype per point over rows cut from the buffer; (N,) per field."""
    bo = ">" if msg.is_bigendian else "<"
    dt = np.dtype(
        {
            "names": [f.name for f in msg.fields],
            "formats": [bo + NP_OF[f.datatype] for f in msg.fields],
            "offsets": [f.offset for f in msg.fields],
            "itemsize": msg.point_step,
        }
    )
    raw = bytes(msg.data)
    assert len(raw) == msg.row_step * msg.height
    rows = [raw[r * msg.row_step : r * msg.row_step + msg.width * msg.point_step] for r in range(msg.height)]
    recs = np.frombuffer(b"".join(rows), dtype=dt)
    return {name: recs[name] for name in dt.names}


def quat_rows(rng: np.random.Generator, n: int) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


# --------------------------------------------------------------------------------------------------
# hand-built layouts (independent of array_to_cloud)
# --------------------------------------------------------------------------------------------------


def test_pcl_xyzi_layout_packed_with_struct():
    # PCL PointXYZI: x y z at 0 4 8, 4 bytes pad, intensity at 16, 12 bytes pad -> 32-byte points.
    pts = [(0.5, -1.25, 3.0), (1e-3, 2.0, -7.5), (100.0, 0.0, -0.0)]
    data = b"".join(struct.pack("<fff4xf12x", *p, 9.0) for p in pts)
    msg = raw_cloud(
        [("x", 0, F32, 1), ("y", 4, F32, 1), ("z", 8, F32, 1), ("intensity", 16, F32, 1)],
        data,
        width=3,
        height=1,
        point_step=32,
        row_step=96,
    )
    out = cloud_to_array(msg, "forbidden")
    expected = np.array([[struct.unpack("<f", struct.pack("<f", v))[0] for v in p] for p in pts])
    assert out.points.dtype == np.float64 and out.points.shape == (3, 3)
    np.testing.assert_array_equal(out.points, expected)
    assert out.points[1, 0] != 1e-3  # float32-rounded, not the decimal
    assert out.frame_id == "base" and out.dropped_nonfinite == 0


def test_big_endian_organised_float64_unaligned_with_row_padding_struct():
    # order z, rgb, x, y; float64 at unaligned offsets 12 and 20; 4 bytes of row padding
    grid = [[(1.5, -2.25, 1e-300), (3.0, 4.0, 5.0)], [(-6.0, 7.125, 8.0), (1e300, -0.1, 0.3)]]
    rows = []
    for row in grid:
        rows.append(b"".join(struct.pack(">dIdd", z, 0xFF00FF, x, y) for x, y, z in row) + b"\xab" * 4)
    msg = raw_cloud(
        [("z", 0, F64, 1), ("rgb", 8, U32, 1), ("x", 12, F64, 1), ("y", 20, F64, 1)],
        b"".join(rows),
        width=2,
        height=2,
        point_step=28,
        row_step=60,
        big=True,
    )
    out = cloud_to_array(msg, "tumour")
    np.testing.assert_array_equal(out.points, np.array([p for row in grid for p in row]))


def test_mixed_datatypes_structured_dtype():
    # x float64, y float32, z float64, extra uint8 between them, 3 bytes point padding, little-endian
    dt = np.dtype(
        {
            "names": ["y", "flag", "x", "z"],
            "formats": ["<f4", "u1", "<f8", "<f8"],
            "offsets": [0, 4, 5, 13],
            "itemsize": 24,
        }
    )
    rec = np.zeros(4, dtype=dt)
    rec["x"] = [1.0, 2.0, 3.0, 4.0]
    rec["y"] = [0.1, 0.2, 0.3, 0.4]
    rec["z"] = [-1.0, -2.0, -3.0, -4.0]
    rec["flag"] = 7
    msg = raw_cloud(
        [("x", 5, F64, 1), ("y", 0, F32, 1), ("z", 13, F64, 1), ("flag", 4, U8, 1)],
        rec.tobytes(),
        width=4,
        height=1,
        point_step=24,
        row_step=96,
    )
    out = cloud_to_array(msg)
    expected = np.column_stack(
        [[1.0, 2.0, 3.0, 4.0], np.float32([0.1, 0.2, 0.3, 0.4]), [-1.0, -2.0, -3.0, -4.0]]
    )
    np.testing.assert_array_equal(out.points, expected)


@st.composite
def hand_layouts(draw):
    """A random layout and its bytes built with a numpy structured dtype, plus the expected points."""
    height = draw(st.integers(1, 4))
    width = draw(st.integers(0, 6))
    n = width * height
    extras = draw(st.lists(st.sampled_from(["intensity", "rgb", "ring", "t"]), unique=True, max_size=3))
    names = draw(st.permutations(["x", "y", "z", *extras]))
    fmt = {
        n_: draw(st.sampled_from(["f4", "f8"]))
        if n_ in "xyz"
        else draw(st.sampled_from(list(NP_OF.values())))
        for n_ in names
    }
    big = draw(st.booleans())
    bo = ">" if big else "<"
    offsets, off = [], 0
    for n_ in names:
        off += draw(st.integers(0, 3))  # gaps between fields, unaligned on purpose
        offsets.append(off)
        off += np.dtype(fmt[n_]).itemsize
    point_step = off + draw(st.integers(0, 5))
    row_pad = draw(st.integers(0, 9))
    dt = np.dtype(
        {
            "names": names,
            "formats": [bo + fmt[n_] for n_ in names],
            "offsets": offsets,
            "itemsize": point_step,
        }
    )
    rec = np.zeros(n, dtype=dt)
    elems = st.floats(-1e30, 1e30, allow_nan=False)
    expected = np.zeros((n, 3))
    for k, axis in enumerate("xyz"):
        vals = np.array(draw(st.lists(elems, min_size=n, max_size=n)), dtype=np.float64)
        rec[axis] = vals
        expected[:, k] = vals if fmt[axis] == "f8" else vals.astype(np.float32)
    for e in extras:
        rec[e] = draw(st.integers(0, 100))
    rows = rec.reshape(height, width)
    data = b"".join(r.tobytes() + bytes(draw(st.binary(min_size=row_pad, max_size=row_pad))) for r in rows)
    fields = [
        (n_, o, {v: k for k, v in NP_OF.items()}[fmt[n_]], 1) for n_, o in zip(names, offsets, strict=True)
    ]
    fields = draw(st.permutations(fields))  # the field list need not be in offset order
    msg = raw_cloud(
        fields,
        data,
        width=width,
        height=height,
        point_step=point_step,
        row_step=width * point_step + row_pad,
        big=big,
    )
    return msg, expected


@HYP
@given(hand_layouts())
def test_random_hand_built_layouts_read_exactly(case):
    msg, expected = case
    out = cloud_to_array(msg)
    np.testing.assert_array_equal(out.points, expected)
    assert out.dropped_nonfinite == 0


# --------------------------------------------------------------------------------------------------
# array_to_cloud <-> cloud_to_array round trips over random layouts
# --------------------------------------------------------------------------------------------------


@st.composite
def layouts(draw):
    height = draw(st.integers(1, 4))
    width = draw(st.sampled_from([0, 1, 2, 3, 7]))
    n = width * height
    dtype = draw(st.sampled_from([np.float32, np.float64]))
    bound = 3e38 if dtype is np.float32 else 1e308
    pts = draw(hnp.arrays(np.float64, (n, 3), elements=st.floats(-bound, bound, allow_nan=False)))
    extra_kinds = {
        "intensity": np.float32,
        "rgb": np.uint32,
        "ring": np.uint16,
        "label": np.int8,
        "t": np.float64,
    }
    extra_names = draw(st.lists(st.sampled_from(sorted(extra_kinds)), unique=True, max_size=3))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    extras = {
        e: (rng.integers(0, 100, n) if extra_kinds[e] is not np.float32 else rng.random(n)).astype(
            extra_kinds[e]
        )
        for e in extra_names
    }
    order = draw(st.permutations(["x", "y", "z", *extra_names]))
    kw = dict(
        dtype=dtype,
        extra_fields=extras,
        field_order=order,
        big_endian=draw(st.booleans()),
        height=height,
        row_padding=draw(st.integers(0, 9)),
        point_padding=draw(st.integers(0, 5)),
    )
    return pts, extras, kw


@HYP
@given(layouts(), st.randoms())
def test_round_trip_random_layouts(case, rnd):
    pts, extras, kw = case
    msg = array_to_cloud(pts, "base", **kw)
    n = pts.shape[0]
    assert (msg.height, msg.width) == (kw["height"], n // kw["height"])
    assert msg.row_step == msg.width * msg.point_step + kw["row_padding"]
    assert msg.is_bigendian == kw["big_endian"]
    assert [f.name for f in msg.fields] == list(kw["field_order"])
    expected = pts if kw["dtype"] is np.float64 else pts.astype(np.float32).astype(np.float64)
    # the bytes say what they should, read by the test's own decoder
    dec = decode_independent(msg)
    np.testing.assert_array_equal(np.column_stack([dec[a] for a in "xyz"]).reshape(n, 3), expected)
    for e, vals in extras.items():
        np.testing.assert_array_equal(dec[e], vals)
    # the field list order carries no meaning: shuffle it
    fields = list(msg.fields)
    rnd.shuffle(fields)
    msg.fields = fields
    out = cloud_to_array(msg, "forbidden")
    assert out.points.dtype == np.float64 and out.points.shape == (n, 3)
    np.testing.assert_array_equal(out.points, expected)
    assert out.frame_id == "base" and out.dropped_nonfinite == 0


@pytest.mark.parametrize("n", [0, 1])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_edge_sizes(n, dtype):
    pts = np.arange(3 * n, dtype=np.float64).reshape(n, 3) + 0.25
    msg = array_to_cloud(pts, "base", dtype=dtype)
    assert (msg.width, msg.height, len(msg.data)) == (n, 1, 12 * n if dtype is np.float32 else 24 * n)
    out = cloud_to_array(msg)
    assert out.points.shape == (n, 3)
    np.testing.assert_array_equal(out.points, pts)


def test_default_layout_is_packed_float32_little_endian():
    msg = array_to_cloud([[1.0, 2.0, 3.0]], "base", Time(sec=5, nanosec=7))
    assert [(f.name, f.offset, f.datatype, f.count) for f in msg.fields] == [
        ("x", 0, F32, 1),
        ("y", 4, F32, 1),
        ("z", 8, F32, 1),
    ]
    assert (msg.point_step, msg.row_step, msg.height, msg.is_bigendian, msg.is_dense) == (
        12,
        12,
        1,
        False,
        True,
    )
    assert bytes(msg.data) == struct.pack("<fff", 1.0, 2.0, 3.0)
    assert (msg.header.frame_id, msg.header.stamp.sec, msg.header.stamp.nanosec) == ("base", 5, 7)


def test_scene_clouds_round_trip_float64():
    for name in ("forbidden_liver_cloud", "tumour_cloud", "kidney_cloud"):
        pts = np.load(SCENE / f"{name}.npy")
        out = cloud_to_array(array_to_cloud(pts, "base", dtype=np.float64))
        np.testing.assert_array_equal(out.points, pts)


# --------------------------------------------------------------------------------------------------
# non-finite points
# --------------------------------------------------------------------------------------------------


def test_nonfinite_points_dropped_and_counted():
    pts = np.array(
        [
            [0.0, 0.0, 0.0],
            [np.nan, 1.0, 1.0],
            [2.0, np.inf, 2.0],
            [3.0, 3.0, 3.0],
            [4.0, 4.0, -np.inf],
            [5, 5, 5],
        ]
    )
    msg = array_to_cloud(pts, "base")
    assert msg.is_dense is False
    out = cloud_to_array(msg, "forbidden")
    assert out.dropped_nonfinite == 3
    np.testing.assert_array_equal(out.points, [[0, 0, 0], [3, 3, 3], [5, 5, 5]])


def test_organised_depth_camera_with_nan_holes():
    # 48 x 64 depth image, pinhole back-projection, NaN where there is no return (all of x y z),
    # plus a few points with only z missing; written by hand as 16-byte big-endian XYZ + pad points.
    h, w = 48, 64
    v, u = np.mgrid[0:h, 0:w]
    z = 0.5 + 0.001 * u + 0.002 * v
    x, y = (u - w / 2) * z / 60.0, (v - h / 2) * z / 60.0
    pts = np.stack([x, y, z], axis=-1).astype(np.float32).astype(np.float64)
    holes = (u - 20) ** 2 + (v - 30) ** 2 < 36  # a round hole
    pts[holes] = np.nan
    pts[0, 0, 2] = np.nan
    pts[47, 63, 2] = np.nan
    keep = ~holes
    keep[0, 0] = keep[47, 63] = False
    data = b"".join(struct.pack(">fff4x", *p) for p in pts.reshape(-1, 3))
    msg = raw_cloud(
        [("x", 0, F32, 1), ("y", 4, F32, 1), ("z", 8, F32, 1)],
        data,
        width=w,
        height=h,
        point_step=16,
        row_step=16 * w,
        big=True,
        frame="camera_depth_optical_frame",
    )
    out = cloud_to_array(msg, "forbidden")
    assert out.dropped_nonfinite == int(holes.sum()) + 2
    np.testing.assert_array_equal(out.points, pts[keep])  # row-major order kept
    assert np.isfinite(out.points).all()
    assert out.frame_id == "camera_depth_optical_frame"


@pytest.mark.filterwarnings("error")
@pytest.mark.parametrize("big", [False, True])
def test_signalling_and_payload_nans_dropped_silently(big):
    bo = ">" if big else "<"
    words = [0x7F800001, 0xFFBFFFFF, 0x7FC00000, 0x3F800000, 0x7F800000]  # sNaN, -NaN, qNaN, 1.0, +inf
    data = b"".join(struct.pack(bo + "3I", w, 0x3F800000, 0x3F800000) for w in words)
    fields = [("x", 0, F32, 1), ("y", 4, F32, 1), ("z", 8, F32, 1)]
    msg = raw_cloud(fields, data, width=5, height=1, point_step=12, row_step=60, big=big)
    out = cloud_to_array(msg)
    assert out.dropped_nonfinite == 4
    np.testing.assert_array_equal(out.points, [[1.0, 1.0, 1.0]])


def test_all_nonfinite_gives_empty_cloud():
    out = cloud_to_array(array_to_cloud(np.full((5, 3), np.nan), "base"))
    assert out.points.shape == (0, 3) and out.dropped_nonfinite == 5


# --------------------------------------------------------------------------------------------------
# invalid clouds
# --------------------------------------------------------------------------------------------------

XYZ_FIELDS = [("x", 0, F32, 1), ("y", 4, F32, 1), ("z", 8, F32, 1)]
GOOD_DATA = struct.pack("<6f", 1, 2, 3, 4, 5, 6)


def _cloud(fields=XYZ_FIELDS, data=GOOD_DATA, width=2, height=1, point_step=12, row_step=24):
    return raw_cloud(fields, data, width=width, height=height, point_step=point_step, row_step=row_step)


@pytest.mark.parametrize(
    ("msg", "field", "words"),
    [
        (
            _cloud(fields=[("x", 0, F32, 1), ("y", 4, F32, 1), ("intensity", 8, F32, 1)]),
            "forbidden.fields",
            ["no 'z'", "have: x, y, intensity"],
        ),
        (_cloud(fields=[]), "forbidden.fields", ["no 'x'"]),
        (
            _cloud(fields=[("x", 0, U8, 1), ("y", 4, F32, 1), ("z", 8, F32, 1)]),
            "forbidden.fields[0] ('x').datatype",
            ["UINT8", "FLOAT32"],
        ),
        (
            _cloud(fields=[("x", 0, F32, 1), ("y", 4, PointField.INT32, 1), ("z", 8, F32, 1)]),
            "('y').datatype",
            ["INT32", "FLOAT64"],
        ),
        (_cloud(fields=[("x", 0, F32, 1), ("y", 4, F32, 1), ("z", 8, 42, 1)]), "('z').datatype", ["unknown"]),
        (
            _cloud(fields=[("x", 0, F32, 3), ("y", 4, F32, 1), ("z", 8, F32, 1)]),
            "('x').count",
            ["expected 1"],
        ),
        (_cloud(fields=[*XYZ_FIELDS, ("x", 0, F32, 1)]), "forbidden.fields", ["2 fields named 'x'"]),
        (
            _cloud(point_step=10, row_step=20, data=GOOD_DATA[:20]),
            "forbidden.point_step",
            ["offset + size", "'z'"],
        ),
        (
            _cloud(fields=[("x", 0, F32, 1), ("y", 4, F32, 1), ("z", 8, F64, 1)]),
            "forbidden.point_step",
            ["12 < offset + size of 'z' (8 + 8 = 16)"],
        ),
        (_cloud(row_step=20, data=GOOD_DATA[:20]), "forbidden.row_step", ["width * point_step"]),
        (_cloud(data=GOOD_DATA[:-1]), "forbidden.data", ["length 23", "24"]),
        (_cloud(data=GOOD_DATA + b"\0"), "forbidden.data", ["length 25"]),
        (_cloud(height=2), "forbidden.data", ["row_step * height"]),
        (_cloud(width=-1), "forbidden.width", ["negative"]),
        (
            _cloud(fields=[("x", -4, F32, 1), ("y", 4, F32, 1), ("z", 8, F32, 1)]),
            "('x').offset",
            ["negative"],
        ),
        (
            _cloud(fields=[("x", 0.5, F32, 1), ("y", 4, F32, 1), ("z", 8, F32, 1)]),
            "('x').offset",
            ["not an integer"],
        ),
    ],
)
def test_invalid_clouds_name_field_and_reason(msg, field, words):
    with pytest.raises(SceneInputError) as err:
        cloud_to_array(msg, "forbidden")
    text = str(err.value)
    assert field in text, text
    assert err.value.field in text and err.value.reason in text
    for w in words:
        assert w in text, text


def test_error_prefix_is_the_topic():
    with pytest.raises(SceneInputError, match=r"^tumour\.data: length"):
        cloud_to_array(_cloud(data=b""), "tumour")


@pytest.mark.parametrize("garbage", [None, 42, "cloud", PoseArray(), object()])
def test_not_a_cloud(garbage):
    with pytest.raises(SceneInputError, match="forbidden"):
        cloud_to_array(garbage, "forbidden")


def test_empty_forbidden_cloud_is_valid():
    out = cloud_to_array(array_to_cloud(np.zeros((0, 3)), "base"), "forbidden")
    assert isinstance(out, CloudArray) and len(out) == 0 and out.points.shape == (0, 3)
    out = cloud_to_array(
        PointCloud2(
            fields=[PointField(name=a, offset=4 * i, datatype=F32, count=1) for i, a in enumerate("xyz")]
        ),
        "forbidden",
    )
    assert len(out) == 0  # width = height = 0, no data
    assert len(cloud_to_array(PointCloud2(), "forbidden")) == 0  # a default message: nothing at all
    with pytest.raises(SceneInputError, match=r"forbidden\.data: length 3"):
        cloud_to_array(_cloud(width=0, data=b"abc"), "forbidden")  # no points but stray bytes


# --------------------------------------------------------------------------------------------------
# garbage never crashes
# --------------------------------------------------------------------------------------------------

weird = st.one_of(st.none(), st.floats(allow_nan=True), st.text(max_size=3), st.booleans(), st.just([1, 2]))
small_int = st.integers(-3, 70)


ATTRS = [
    "offset",
    "datatype",
    "count",
    "height",
    "width",
    "point_step",
    "row_step",
    "data",
    "is_bigendian",
    "frame_id",
]


@st.composite
def garbage_clouds(draw):
    """Random PointCloud2 messages: random fields (names, datatypes, offsets, counts), random
    point_step / row_step / width / height and random bytes; about half are self-consistent enough
    to be read (random bytes in x/y/z, so NaN/Inf payloads too)."""
    plausible = draw(st.booleans())
    spoilt = draw(st.sets(st.sampled_from(ATTRS), max_size=2)) if draw(st.booleans()) else set()

    def _sometimes_weird(draw, strategy, attr):
        return draw(st.one_of(small_int, weird) if attr in spoilt else strategy)

    if plausible:
        names = ["x", "y", "z", *draw(st.lists(st.sampled_from(["intensity", "rgb", "x", ""]), max_size=2))]
        names = draw(st.permutations(names))
        field = [
            (
                n,
                _sometimes_weird(draw, st.integers(0, 24), "offset"),
                _sometimes_weird(draw, st.sampled_from([F32, F64]), "datatype"),
                _sometimes_weird(draw, st.just(1), "count"),
            )
            for n in names
        ]
    else:
        field = draw(
            st.lists(
                st.tuples(
                    st.one_of(
                        st.sampled_from(["x", "y", "z", "intensity", "rgb", "", "X"]),
                        st.text(max_size=4),
                        weird,
                    ),
                    st.one_of(st.integers(0, 40), small_int, st.integers(0, 2**32 - 1), weird),
                    st.one_of(st.sampled_from([F32, F64]), st.integers(-1, 12), st.integers(0, 255), weird),
                    st.one_of(st.just(1), small_int, weird),
                ),
                max_size=6,
            )
        )
    msg = PointCloud2(check_fields=False)
    msg.fields = [
        PointField(check_fields=False, name=n, offset=o, datatype=d, count=c) for n, o, d, c in field
    ]
    if plausible:
        msg.height = _sometimes_weird(draw, st.integers(0, 5), "height")
        msg.width = _sometimes_weird(draw, st.integers(0, 9), "width")
        ends = [o + 8 for _, o, _, _ in field if isinstance(o, int) and not isinstance(o, bool)]
        fit = max([*ends, 0]) + draw(st.integers(0, 4))  # room for every field, as float64
        msg.point_step = _sometimes_weird(draw, st.one_of(st.just(fit), st.integers(0, 40)), "point_step")
    else:
        msg.height = draw(st.one_of(st.integers(0, 5), small_int, st.integers(0, 2**32 - 1), weird))
        msg.width = draw(st.one_of(st.integers(0, 9), small_int, st.integers(0, 2**32 - 1), weird))
        msg.point_step = draw(st.one_of(st.integers(0, 48), small_int, weird))
    h, w, ps = msg.height, msg.width, msg.point_step
    consistent = "row_step" not in spoilt if plausible else draw(st.booleans())
    if consistent and all(isinstance(v, int) and not isinstance(v, bool) and 0 <= v < 64 for v in (h, w, ps)):
        msg.row_step = w * ps + draw(st.integers(0, 4))
        size = msg.row_step * h + (draw(st.sampled_from([-1, 1, 5])) if "data" in spoilt else 0)
        msg.data = draw(st.binary(min_size=max(size, 0), max_size=max(size, 0)))
    else:
        msg.row_step = draw(st.one_of(st.integers(0, 400), small_int, weird))
        msg.data = draw(st.binary(max_size=600))
    msg.is_bigendian = (
        _sometimes_weird(draw, st.booleans(), "is_bigendian")
        if plausible
        else draw(st.one_of(st.booleans(), weird))
    )
    if draw(st.booleans()):
        msg.header = Header(check_fields=False)
        msg.header.frame_id = _sometimes_weird(draw, st.text(max_size=5), "frame_id")
    return msg


@pytest.mark.filterwarnings("error")  # no RuntimeWarning either (e.g. from casting NaN payloads)
@settings(deadline=None, max_examples=600, suppress_health_check=[HealthCheck.too_slow])
@given(garbage_clouds())
def test_garbage_clouds_give_cloud_or_scene_input_error(msg):
    try:
        out = cloud_to_array(msg, "forbidden")
    except SceneInputError as err:
        assert str(err).startswith("forbidden")
        return
    assert out.points.dtype == np.float64 and out.points.ndim == 2 and out.points.shape[1] == 3
    assert np.isfinite(out.points).all()
    assert len(out) + out.dropped_nonfinite == msg.width * msg.height


@settings(deadline=None, max_examples=300)
@given(
    st.lists(
        st.one_of(
            st.tuples(*[st.floats(allow_nan=True, allow_infinity=True)] * 7),
            st.tuples(*[st.one_of(st.floats(-2, 2), weird)] * 7),
            st.sampled_from([None, 3, "pose"]),
        ),
        max_size=6,
    )
)
def test_garbage_pose_arrays_give_path_or_scene_input_error(rows):
    msg = PoseArray(check_fields=False)
    poses = []
    for r in rows:
        if not isinstance(r, tuple):
            poses.append(r)
            continue
        pos, ori = Point(check_fields=False), Quaternion(check_fields=False)
        pos.x, pos.y, pos.z = r[:3]
        ori.x, ori.y, ori.z, ori.w = r[3:]
        poses.append(Pose(check_fields=False, position=pos, orientation=ori))
    msg.poses = poses
    try:
        out = pose_array_to_array(msg)
    except SceneInputError as err:
        assert str(err).startswith("path")
        return
    assert out.poses.shape == (len(rows), 7) and np.isfinite(out.poses).all()
    np.testing.assert_allclose(np.linalg.norm(out.quaternions, axis=1), 1.0, atol=1e-12)


# --------------------------------------------------------------------------------------------------
# PoseArray
# --------------------------------------------------------------------------------------------------


def _pose_msg(rows, frame="base"):
    msg = PoseArray(header=Header(frame_id=frame))
    out = []
    for x, y, z, qx, qy, qz, qw in rows:
        p = Pose()
        p.position.x, p.position.y, p.position.z = float(x), float(y), float(z)
        p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = (
            float(qx),
            float(qy),
            float(qz),
            float(qw),
        )
        out.append(p)
    msg.poses = out
    return msg


def test_empty_and_single_pose_rejected():
    with pytest.raises(SceneInputError, match=r"^path\.poses: empty"):
        pose_array_to_array(_pose_msg([]))
    with pytest.raises(SceneInputError, match=r"^path\.poses: only 1 pose, .*at least 2"):
        pose_array_to_array(_pose_msg([(0, 0, 0, 0, 0, 0, 1)]))
    assert len(pose_array_to_array(_pose_msg([(0, 0, 0, 0, 0, 0, 1)]), min_poses=1)) == 1


def test_zero_quaternion_rejected_naming_index():
    rows = [
        (0, 0, 0, 0, 0, 0, 1),
        (0.001, 0, 0, 0, 0, 0, 1),
        (0.002, 0, 0, 0, 0, 0, 0),
        (0.003, 0, 0, 0, 0, 0, 1),
    ]
    with pytest.raises(SceneInputError) as err:
        pose_array_to_array(_pose_msg(rows))
    assert err.value.field == "path.poses[2].orientation"
    assert "zero quaternion" in str(err.value)


def test_non_unit_quaternions_normalised_and_counted():
    rows = [
        (0, 0, 0, 0, 0, 0, 2.0),  # -> (0, 0, 0, 1)
        (1, 0, 0, 1, 1, 1, 1),  # -> 0.5 each
        (2, 0, 0, 0, 0.6, 0, 0.8),  # unit already
        (3, 0, 0, 0, 0.6 * (1 + 1e-8), 0, 0.8 * (1 + 1e-8)),  # within 1e-6: not counted
    ]
    out = pose_array_to_array(_pose_msg(rows))
    assert isinstance(out, PathArray) and out.normalized == 2
    np.testing.assert_allclose(
        out.quaternions, [[0, 0, 0, 1], [0.5, 0.5, 0.5, 0.5], [0, 0.6, 0, 0.8], [0, 0.6, 0, 0.8]], atol=1e-15
    )
    np.testing.assert_array_equal(out.positions, [[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]])


def test_sign_flips_made_continuous():
    q = np.array([0.1, 0.2, 0.3, 0.9])
    q /= np.linalg.norm(q)
    signs = [1, -1, -1, 1, -1]
    rows = [(i, 0, 0, *(s * q)) for i, s in enumerate(signs)]
    out = pose_array_to_array(_pose_msg(rows))
    np.testing.assert_allclose(out.quaternions, np.tile(q, (5, 1)), atol=1e-15)  # first keeps its sign
    assert out.normalized == 0


@HYP
@given(st.integers(2, 40), st.integers(0, 2**32 - 1))
def test_sign_continuity_random(n, seed):
    rng = np.random.default_rng(seed)
    base = quat_rows(rng, 1)[0]
    # a smooth-ish sequence of rotations with random sign flips
    q = base + 0.2 * np.cumsum(rng.normal(size=(n, 4)), axis=0)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    flips = rng.choice([-1.0, 1.0], size=n)
    poses = np.column_stack([rng.normal(size=(n, 3)), q * flips[:, None]])
    out = pose_array_to_array(array_to_pose_array(poses, "base"))
    assert (np.einsum("ij,ij->i", out.quaternions[1:], out.quaternions[:-1]) >= 0).all()
    # each output quaternion is +-its input, the first unchanged
    same = np.isclose(out.quaternions, poses[:, 3:], atol=1e-14).all(axis=1)
    opposite = np.isclose(out.quaternions, -poses[:, 3:], atol=1e-14).all(axis=1)
    assert (same | opposite).all() and same[0]


@HYP
@given(st.integers(2, 30), st.integers(0, 2**32 - 1), st.sampled_from(["base", "", "world"]))
def test_pose_array_round_trip(n, seed, frame):
    rng = np.random.default_rng(seed)
    q = quat_rows(rng, n)
    # make it sign-continuous by hand so the round trip is the identity
    for i in range(1, n):
        if q[i] @ q[i - 1] < 0:
            q[i] = -q[i]
    poses = np.column_stack([rng.uniform(-2, 2, size=(n, 3)), q])
    msg = array_to_pose_array(poses, frame, Time(sec=3))
    assert len(msg.poses) == n and msg.header.frame_id == frame and msg.header.stamp.sec == 3
    assert msg.poses[-1].orientation.w == poses[-1, 6]
    out = pose_array_to_array(msg)
    assert out.frame_id == frame and out.normalized == 0
    np.testing.assert_array_equal(out.positions, poses[:, :3])
    # normalised: the norm of 4 squares has a relative rounding error <= 3u (u = eps/2: 4 products and sums
    # halved by the sqrt, plus the sqrt's own), the division adds u: |q_i| <= 1 is off by at most 4u = 2 eps.
    np.testing.assert_allclose(out.quaternions, q, rtol=0, atol=2 * np.finfo(np.float64).eps)


@pytest.mark.parametrize(
    ("row", "field"),
    [
        ((0, np.nan, 0, 0, 0, 0, 1), "path.poses[1].position.y"),
        ((0, 0, 0, 0, 0, np.inf, 1), "path.poses[1].orientation.z"),
        ((0, 0, 0, 0, 0, 0, -np.inf), "path.poses[1].orientation.w"),
    ],
)
def test_non_finite_pose_rejected(row, field):
    with pytest.raises(SceneInputError) as err:
        pose_array_to_array(_pose_msg([(0, 0, 0, 0, 0, 0, 1), row, (0, 0, 0, 0, 0, 0, 1)]))
    assert err.value.field == field and "non-finite" in err.value.reason


def test_scene_path_reads_and_its_two_sign_flips_are_fixed():
    poses = np.load(SCENE / "path_poses.npy")
    out = pose_array_to_array(array_to_pose_array(poses, "base"))
    assert len(out) == 361 and out.normalized == 0
    np.testing.assert_array_equal(out.positions, poses[:, :3])
    # the file's quaternions change sign twice (at 110 -> 111 and 333 -> 334); both ways are valid
    file_dots = np.einsum("ij,ij->i", poses[1:, 3:], poses[:-1, 3:])
    assert list(np.flatnonzero(file_dots < 0)) == [110, 333]
    expected = poses[:, 3:].copy()
    expected[111:334] *= -1
    np.testing.assert_allclose(out.quaternions, expected, atol=1e-15)


# --------------------------------------------------------------------------------------------------
# path spacing
# --------------------------------------------------------------------------------------------------


def _line(n, step_m, step_rad=0.0):
    """n poses along x, step_m apart, rotating about z by step_rad per pose."""
    ang = step_rad * np.arange(n)
    return np.column_stack(
        [
            step_m * np.arange(n),
            np.zeros(n),
            np.zeros(n),
            np.zeros(n),
            np.zeros(n),
            np.sin(ang / 2),
            np.cos(ang / 2),
        ]
    )


def test_spacing_accepts_scene_path():
    poses = np.load(SCENE / "path_poses.npy")
    check_path_spacing(poses, 10.0, 0.002, GAINS)
    check_path_spacing(pose_array_to_array(array_to_pose_array(poses, "base")).poses, 10.0, 0.002, GAINS)


def test_spacing_rejects_a_10cm_jump_naming_the_index():
    poses = np.load(SCENE / "path_poses.npy").copy()
    poses[200:, 2] += 0.10
    with pytest.raises(SceneInputError) as err:
        check_path_spacing(poses, 10.0, 0.002, GAINS)
    assert err.value.field == "path.poses[200]"
    assert "path.poses[199]" in str(err.value) and "too far apart" in str(err.value)


def test_spacing_bound_values():
    # hand-derived from the docstring: 361 poses over 10 s, minimum jerk (peak 1.875), k1 = 1000:
    # peak index rate 1.875 * 360 / 10 = 67.5 poses/s; v_max = sqrt(1000) * 0.01 = 0.3162 m/s
    # -> gap <= 0.3162 / 67.5 = 4.685 mm  (tighter than the 1 cm resolution bound)
    bound = math.sqrt(1000.0) * 0.01 / (1.875 * 360 / 10.0)
    assert bound == pytest.approx(0.004685, abs=1e-6)
    check_path_spacing(_line(361, 0.99 * bound), 10.0, 0.002, GAINS)
    with pytest.raises(SceneInputError, match=r"path\.poses\[1\]: .*PD law"):
        check_path_spacing(_line(361, 1.01 * bound), 10.0, 0.002, GAINS)
    # slow path: few poses over a long time -> the 1 cm resolution bound decides
    check_path_spacing(_line(11, 0.0099), 100.0, 0.002, GAINS)
    with pytest.raises(SceneInputError, match=r"path\.poses\[1\]: .*resolution"):
        check_path_spacing(_line(11, 0.0101), 100.0, 0.002, GAINS)
    # rotation: 0.2 rad per pose at low rate passes, 0.25 rad fails
    check_path_spacing(_line(11, 0.0, 0.199), 100.0, 0.002, GAINS)
    with pytest.raises(SceneInputError, match=r"path\.poses\[1\]: .* rad"):
        check_path_spacing(_line(11, 0.0, 0.25), 100.0, 0.002, GAINS)


def test_spacing_rotation_is_sign_agnostic():
    poses = _line(11, 0.001, 0.05)
    poses[5, 3:] *= -1  # same rotation
    check_path_spacing(poses, 10.0, 0.002, GAINS)


def test_spacing_rejects_bad_timing():
    with pytest.raises(SceneInputError, match="duration_s"):
        check_path_spacing(_line(3, 0.001), 0.0, 0.002, GAINS)
    with pytest.raises(SceneInputError, match=r"path\.dt"):
        check_path_spacing(_line(3, 0.001), 10.0, -1.0, GAINS)


# --------------------------------------------------------------------------------------------------
# frames
# --------------------------------------------------------------------------------------------------


def test_frames_agree():
    assert check_frames({"forbidden": "base", "tumour": "base", "path": "base"}) == "base"
    assert check_frames({"forbidden": "base", "tumour": "", "path": "base"}) == "base"  # unset ignored
    assert check_frames({"forbidden": "", "path": ""}, expected="base") == "base"
    assert check_frames({"forbidden": "", "path": ""}) == ""


def test_frames_mismatch_names_both():
    with pytest.raises(SceneInputError) as err:
        check_frames({"forbidden": "base", "tumour": "camera", "path": "base"})
    assert str(err.value) == "tumour.header.frame_id: 'camera' differs from forbidden.header.frame_id 'base'"
    with pytest.raises(
        SceneInputError, match=r"^path\.header\.frame_id: 'world' differs from the expected .*'base'"
    ):
        check_frames({"forbidden": "base", "path": "world"}, expected="base")


# --------------------------------------------------------------------------------------------------
# points
# --------------------------------------------------------------------------------------------------


def test_points_round_trip_and_validation():
    pts = np.array([[-0.29, -0.0844, 0.76], [1e-9, 2.0, -3.5]])
    msgs = [Point(x=x, y=y, z=z) for x, y, z in pts.tolist()]
    assert all(isinstance(m, Point) for m in msgs) and (msgs[1].x, msgs[1].z) == (1e-9, -3.5)
    np.testing.assert_array_equal(msgs_to_points(msgs), pts)
    assert msgs_to_points([]).shape == (0, 3)
    with pytest.raises(SceneInputError) as err:
        msgs_to_points([Point(), Point(y=float("nan"))], "candidates")
    assert err.value.field == "candidates[1].y" and "non-finite" in err.value.reason
    with pytest.raises(SceneInputError, match=r"candidates\[0\]: not a Point"):
        msgs_to_points([3], "candidates")


# --------------------------------------------------------------------------------------------------
# the whole scene
# --------------------------------------------------------------------------------------------------


#: the planner's defaults: a 10 s path, dt = 2 ms, k1 = 1000 (the scene file's)
BASE = load_scene(SCENE)


def _scene_msgs(frame_t="base"):
    forbidden = np.load(SCENE / "forbidden_liver_cloud.npy")
    tumour = np.load(SCENE / "tumour_cloud.npy")
    path = np.load(SCENE / "path_poses.npy")
    return (
        array_to_cloud(forbidden, "base"),
        array_to_cloud(tumour, frame_t),
        array_to_pose_array(path, "base"),
    )


def test_scene_from_msgs_builtin_scene():
    f, t, p = _scene_msgs()
    received = scene_from_msgs(BASE, f, t, p, expected_frame="base")
    scene = received.scene
    assert scene.frame_id == "base" and received.notes == () and scene.tumour_radius > 0
    assert (len(scene.forbidden), len(scene.tumour_cloud), len(scene.path_poses)) == (4005, 400, 361)


def test_scene_without_tumour_and_with_empty_forbidden():
    _, _, p = _scene_msgs()
    empty = array_to_cloud(np.zeros((0, 3)), "base")
    received = scene_from_msgs(BASE, empty, None, p)
    assert received.scene.tumour_radius == 0.0 and len(received.scene.tumour_cloud) == 0
    assert any("F_delta disabled" in n for n in received.notes)
    assert any("F_f = 0" in n for n in received.notes)


def test_scene_notes_dropped_points_and_rejects_frame_mismatch():
    pts = np.load(SCENE / "forbidden_liver_cloud.npy").copy()
    pts[[3, 7], 1] = np.nan
    _, t, p = _scene_msgs()
    received = scene_from_msgs(BASE, array_to_cloud(pts, "base"), t, p)
    assert received.dropped_points == 2 and any("dropped 2" in n for n in received.notes)
    f, t, p = _scene_msgs(frame_t="camera")
    with pytest.raises(SceneInputError, match=r"^tumour\.header\.frame_id: 'camera'"):
        scene_from_msgs(BASE, f, t, p)


# --------------------------------------------------------------------------------------------------
# speed
# --------------------------------------------------------------------------------------------------


def test_one_million_points_is_fast():
    pts = np.random.default_rng(1).normal(size=(1_000_000, 3))
    t0 = time.perf_counter()
    msg = array_to_cloud(pts, "base")
    t1 = time.perf_counter()
    out = cloud_to_array(msg)
    t2 = time.perf_counter()
    np.testing.assert_array_equal(out.points, pts.astype(np.float32))
    assert t1 - t0 < 1.0 and t2 - t1 < 1.0, (t1 - t0, t2 - t1)  # ~20 ms and ~10 ms here; generous for CI


def test_a_study_draw_travels_in_its_rollout_job_bit_for_bit() -> None:
    """The perturbation a worker applies is the one the study drew (RolloutJob's appended fields)."""
    from incision_planner.core.studies.uncertainty import PerturbationModel
    from incision_planner.ros.messages import job_perturbation, make_job, set_job_perturbation

    scene = load_scene(Path(__file__).resolve().parent.parent
                       / "ros_ws/src/incision_planner/incision_planner/core/data/nephrectomy")
    draws = PerturbationModel.clinical(draws=2, rot_sigma_deg=1.0, trans_sigma_mm=2.0, forbidden_shift_sigma_mm=0.5,
                                       tumour_shift_sigma_mm=0.5, seed=4).sample(scene)
    job = make_job("plan_x", 3, "/worker", 0, 7, (1, 2), np.array([0.1, 0.2, 0.3]))
    assert job_perturbation(job) is None  # an ordinary job: the plan scene as it is
    set_job_perturbation(job, 1, draws[1])
    assert job.draw == 1 and job_perturbation(job) == draws[1]


def test_a_base_travels_in_its_rollout_job_and_a_request_names_its_bad_study_field() -> None:
    """A base study's job carries its base pose (RolloutJob's appended fields); a PlanIncision request's study
    fields (SI: rad, m) become the offline CLI's model, or a ValueError naming the request field."""
    import math

    from incision_msgs_py.msg import BasePose as BasePoseMsg
    from incision_msgs_py.srv import PlanIncision

    from incision_planner.core.studies.bases import BasePose
    from incision_planner.core.studies.uncertainty import PerturbationModel
    from incision_planner.ros.messages import base_pose_to_msg, job_base, make_job, set_job_base, study_from_request

    job = make_job("plan_x", 3, "/worker", 0, 7, (1, 2), np.array([0.1, 0.2, 0.3]))
    assert job_base(job) is None
    base = BasePose(origin=(0.25, -0.5, 0.125), yaw=0.375)  # exact in binary: the message holds it bit for bit
    assert job_base(set_job_base(job, base)) == base
    request = PlanIncision.Request()
    assert not study_from_request(request).asked  # today's call: no study
    request.uncertainty_draws, request.reg_rot_sigma_rad, request.reg_trans_sigma_m = 8, math.radians(1.0), 2e-3
    request.tumour_shift_sigma_m, request.study_seed, request.study_candidates = 0.5e-3, 3, 4
    request.weight_sensitivity = True
    request.bases = [BasePoseMsg(), base_pose_to_msg(BasePose(origin=(0.1, 0.0, 0.0), yaw=math.pi / 2))]
    spec = study_from_request(request)
    assert spec.model == PerturbationModel(draws=8, rot_sigma_rad=math.radians(1.0), trans_sigma_m=2e-3,
                                           tumour_shift_sigma_m=0.5e-3, seed=3)  # centre None: the tumour centre
    # the CLI's deg and mm give the same model, bit for bit
    assert spec.model == PerturbationModel.clinical(draws=8, rot_sigma_deg=1.0, trans_sigma_mm=2.0,
                                                    tumour_shift_sigma_mm=0.5, seed=3)
    assert spec.limit == 4 and spec.factor_range == (0.1, 10.0)
    assert spec.bases == (BasePose(), BasePose(origin=(0.1, 0.0, 0.0), yaw=math.pi / 2))
    request.reg_centre_given = True
    request.reg_centre.x = 0.5
    assert study_from_request(request).model.centre == (0.5, 0.0, 0.0)
    for name, value, message in (("reg_trans_sigma_m", math.nan, r"^request\.reg_trans_sigma_m: must be finite"),
                                 ("reg_rot_sigma_rad", -0.1, r"^request\.reg_rot_sigma_rad: must be finite and >= 0"),
                                 ("weight_factor_low", 2.0, r"^request\.weight_factor_low/high: need 0 < low"),
                                 ("bases", [BasePoseMsg(), BasePoseMsg(yaw=math.inf)],
                                  r"^request\.bases\[1\]: base\.yaw: must be finite")):
        bad = PlanIncision.Request(uncertainty_draws=2, weight_sensitivity=True)
        setattr(bad, name, value)
        with pytest.raises(ValueError, match=message):
            study_from_request(bad)


def test_defect8_an_unchanged_scene_is_one_copy_for_every_plan():
    """Issue 13 defect 8: the plans of an unchanged scene share its clouds, in the planner (the same scene
    messages are converted once) and in a worker (an equal cloud of the next plan scene is the one it holds)."""
    scene = builtin_scene()
    msgs = (array_to_cloud(scene.forbidden, scene.frame_id, dtype=np.float64),
            array_to_cloud(scene.tumour_cloud, scene.frame_id, dtype=np.float64),
            array_to_pose_array(scene.path_poses, scene.frame_id), None)
    conversions = []

    def convert(inputs):
        conversions.append(inputs)
        return scene_from_msgs(scene, *inputs)

    cache = SceneCache()
    first = cache.get(msgs, lambda: convert(msgs))
    second = cache.get(msgs, lambda: convert(msgs))
    assert len(conversions) == 1 and second.scene.forbidden is first.scene.forbidden
    # a new message (published again, equal): converted again, and it shares the clouds it has in common
    again = (array_to_cloud(scene.forbidden, scene.frame_id, dtype=np.float64), *msgs[1:])
    third = cache.get(again, lambda: convert(again))
    assert len(conversions) == 2 and third.scene.forbidden is not first.scene.forbidden
    shared = share_clouds(third.scene, first.scene)
    assert shared.forbidden is first.scene.forbidden and shared.tumour_cloud is first.scene.tumour_cloud
    # a conversion that raises leaves nothing cached
    with pytest.raises(ValueError, match="boom"):
        cache.get(msgs, lambda: (_ for _ in ()).throw(ValueError("boom")))
    assert cache.get(msgs, lambda: convert(msgs)).scene.forbidden is not first.scene.forbidden

    # a worker: two plans' scenes of the same geometry hold one forbidden cloud; a changed one is its own
    def plan_scene(plan_id, forbidden):
        return plan_scene_to_core(make_plan_scene(plan_id, scene.frame_id, forbidden, scene.tumour_center,
                                                  scene.tumour_radius, scene.path_poses, scene.duration,
                                                  scene.settings, scene.weights, False, 4))[0]

    a, b = plan_scene("a", scene.forbidden), plan_scene("b", scene.forbidden)
    assert b.forbidden is not a.forbidden and share_clouds(b, a).forbidden is a.forbidden
    moved = plan_scene("c", scene.forbidden + [0.0, 0.0, 1e-3])
    kept = share_clouds(moved, a)
    assert kept.forbidden is not a.forbidden
    np.testing.assert_array_equal(kept.forbidden, scene.forbidden + [0.0, 0.0, 1e-3])


def test_plan_client_sends_the_clinical_flags_in_si() -> None:
    """plan_client keeps the CLI's deg / mm flags and --bases text and sends rad, m and BasePose messages: the
    request's study is the offline CLI's model, bit for bit (hand-picked values against math.radians)."""
    import argparse
    import math

    from incision_msgs_py.srv import PlanIncision

    from incision_planner.apps.plan import add_study_arguments, perturbation_model
    from incision_planner.apps.plan_client import set_study_request
    from incision_planner.ros.messages import study_from_request

    parser = argparse.ArgumentParser()
    add_study_arguments(parser)
    args = parser.parse_args(["--uncertainty", "4", "--reg-rot-deg", "3", "--reg-trans-mm", "4.5",
                              "--forbidden-shift-mm", "0.9", "--tumour-shift-mm", "1.3", "--study-seed", "2",
                              "--bases", "0:0.2:3,-0.1:0.1:2,0.0,90"])
    request = PlanIncision.Request()
    set_study_request(request, args)
    assert request.reg_rot_sigma_rad == math.radians(3.0) == pytest.approx(0.05235987755982988, rel=1e-15)
    assert (request.reg_trans_sigma_m, request.forbidden_shift_sigma_m, request.tumour_shift_sigma_m) == \
        pytest.approx((0.0045, 0.0009, 0.0013), rel=1e-15)
    assert [(b.origin.x, b.origin.y, b.origin.z) for b in request.bases] == [
        (x, y, 0.0) for x in (0.0, 0.1, 0.2) for y in (-0.1, 0.1)]
    assert all(b.yaw == pytest.approx(math.pi / 2, rel=1e-15) for b in request.bases)
    assert study_from_request(request).model == perturbation_model(args)


def test_the_typed_study_fields_are_the_plan_json_sections() -> None:
    """set_typed_studies: plan.json's study sections into RobustScore / WeightInterval / BaseScore (null: NaN,
    or -1 for an id); no study: empty, best base -1."""
    import math

    from incision_msgs_py.msg import PlanResult

    from incision_planner.core.studies.bases import BasePose
    from incision_planner.core.studies.weights import WeightInterval
    from incision_planner.ros.messages import set_typed_studies

    result = PlanResult()
    set_typed_studies(result, {})
    assert not result.robust_scores and not result.weight_intervals and not result.base_scores
    assert (result.best_base_index, result.best_base_candidate_id) == (-1, -1)
    base = BasePose(origin=(0.25, -0.5, 0.0), yaw=0.375)
    studies = {
        "uncertainty": {"candidates": [{"candidate_id": 3, "draws": 4, "p_feasible": 0.75, "F_mean": 1.5,
                                        "F_p90": 2.0, "F_worst": 2.5, "worst_min_distance_m": None,
                                        "F_nominal": 1.25}]},
        "weight_sensitivity": [WeightInterval("w_x", 10.0, (0.1, 10.0), 0.5, 2.0, None, 7).to_json()],
        "bases": {"best": {"base_index": 0, "base": base.to_json(), "candidate_id": 1, "F": 1.0},
                  "unreachable_bases": [], "bases": [{"base": base.to_json(), "unreachable": False,
                                                      "optimal_candidate_id": 1, "F": [None, 1.0],
                                                      "reason": ["ik_failed", "feasible"]}]},
    }
    set_typed_studies(result, studies)
    (r,) = result.robust_scores
    assert (r.candidate_id, r.draws, r.p_feasible, r.f_mean, r.f_p90, r.f_worst, r.f_nominal) == (
        3, 4, 0.75, 1.5, 2.0, 2.5, 1.25) and math.isnan(r.worst_min_distance_m)
    (w,) = result.weight_intervals
    assert (w.weight, w.value, w.factor_range_low, w.factor_range_high, w.low_factor, w.high_factor,
            w.low_runner_up, w.high_runner_up) == ("w_x", 10.0, 0.1, 10.0, 0.5, 2.0, -1, 7)
    (b,) = result.base_scores
    assert (b.base.origin.x, b.base.origin.y, b.base.yaw, b.optimal_candidate_id, list(b.reason)) == (
        0.25, -0.5, 0.375, 1, ["ik_failed", "feasible"])
    assert math.isnan(b.f[0]) and b.f[1] == 1.0
    assert (result.best_base_index, result.best_base_candidate_id) == (0, 1)


def test_a_quaternion_whose_norm_is_beyond_the_float_range_normalises() -> None:
    """Components of 1.27e308: |q| = 1.27e308 * sqrt(2) overflows, yet the unit quaternion is (0, 0, 1, 1) / sqrt(2)
    (found by the property test above)."""
    huge = 1.2711610061536462e308
    msg = array_to_pose_array(np.array([[0, 0, 0, 0, 0, 0, 1.0], [0, 0, 0, 0, 0, huge, huge]]), "base")
    out = pose_array_to_array(msg)
    np.testing.assert_allclose(out.quaternions[1], [0.0, 0.0, math.sqrt(0.5), math.sqrt(0.5)], rtol=1e-15)
