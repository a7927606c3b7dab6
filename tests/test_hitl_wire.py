"""The bridge's wire format is ROS 2's: every message type's CDR bytes equal rosbags' serialiser.

rosbags carries the message definitions of each ROS 2 distro (a typestore) and its own CDR
serialiser, written independently of Cyclone DDS. For ROS 2 Humble and Jazzy, each type's
`.serialize()` (what `DataWriter.write` puts on the wire, 4-byte encapsulation header included)
must equal `serialize_cdr` of the same message built from that distro's typestore, with values
that exercise alignment (odd-length strings before 8-byte fields, non-zero covariances, a
MarkerArray of several cylinders). The DDS type names and topic names are checked too.
"""

# no `from __future__ import annotations`: Cyclone DDS resolves a struct's annotations at runtime
import dataclasses
import math

import numpy as np
import pytest

pytest.importorskip("cyclonedds")
rosbags_typesys = pytest.importorskip("rosbags.typesys")

from socnav_mj.hitl import messages as M  # noqa: E402
from socnav_mj.hitl.link import Cylinder, Odometry, Status, VelocityCommand  # noqa: E402

STORES = {"humble": rosbags_typesys.Stores.ROS2_HUMBLE, "jazzy": rosbags_typesys.Stores.ROS2_JAZZY}


@pytest.fixture(scope="module", params=sorted(STORES))
def store(request):
    return request.param, rosbags_typesys.get_typestore(STORES[request.param])


def to_rosbags(ts, msg):
    """Our IdlStruct -> the rosbags message of the same ROS type, field by field by rosbags' list.

    The field names and order come from rosbags' definitions, so a field we lack or misname fails
    here; what we have in a different order or type fails the byte comparison.
    """
    ros_type = M.ROS_TYPES[type(msg)]
    _, fields = ts.fielddefs[ros_type]
    ours = [f.name for f in dataclasses.fields(msg)]
    assert ours == [name for name, _ in fields], (ros_type, ours)
    values = {}
    for name, (kind, detail) in fields:
        value = getattr(msg, name)
        kind = int(kind)
        if kind == 2:  # a nested message
            values[name] = to_rosbags(ts, value)
        elif kind in (3, 4) and int(detail[0][0]) == 2:  # array / sequence of messages
            values[name] = [to_rosbags(ts, v) for v in value]
        elif kind in (3, 4):  # array / sequence of a base type: rosbags wants numpy
            base = detail[0][1][0]
            values[name] = np.asarray(value, dtype={"float64": np.float64, "uint8": np.uint8,
                                                    "float32": np.float32}[base])
        else:
            values[name] = value
    return ts.types[ros_type](**values)


def cov(seed: float) -> list[float]:
    return [seed + 0.5 * i - 0.01 * i * i for i in range(36)]


def samples() -> dict[str, object]:
    """One non-trivial message of every type the bridge defines."""
    stamp = M.time_msg(1234.567891234)
    header = M.Header_(stamp, "odm")  # 3 characters + NUL: the next field starts unaligned
    twist = M.Twist_(M.Vector3_(0.31, -0.27, 1e-3), M.Vector3_(-1e-4, 2e-5, 0.7))
    pose = M.Pose_(M.Point_(1.5, -2.25, 0.01), M.Quaternion_(0.01, -0.02, 0.3, 0.95))
    odom = M.Odometry_(header, "base_link_x", M.PoseWithCovariance_(pose, cov(0.1)),
                       M.TwistWithCovariance_(twist, cov(-3.0)))
    cylinders = [Cylinder(0.5 * i - 1.0, 2.0 - 0.3 * i, 0.3 + 0.01 * i, 1.7,
                          (0.1 * i, 0.8, 0.2, 0.9)) for i in range(4)]
    array = M.marker_array(cylinders, "odom", 12.5, ns="peds")  # "peds" + NUL: 5 bytes
    rich = M.Marker_(header=M.Header_(stamp, "a"), ns="xyzzy", id=7, type=M.MARKER_CYLINDER,
                     lifetime=M.Duration_(1, 500), frame_locked=True,
                     points=[M.Point_(1, 2, 3), M.Point_(-1, 0.5, 0)],
                     colors=[M.ColorRGBA_(0.1, 0.2, 0.3, 0.4)], texture_resource="tex",
                     texture=M.CompressedImage_(M.Header_(stamp, "cam"), "png", [1, 2, 3]),
                     uv_coordinates=[M.UVCoordinate_(0.25, 0.75)], text="hello",
                     mesh_resource="m", mesh_file=M.MeshFile_("f.stl", [9, 8, 7, 6, 5]),
                     mesh_use_embedded_materials=True)
    array.markers.append(rich)
    return {
        "Time_": stamp, "Duration_": M.Duration_(-2, 999_999_999), "Header_": header,
        "ColorRGBA_": M.ColorRGBA_(0.1, 0.8, 0.1, 0.9), "String_": M.String_("{\"a\": 1}"),
        "Clock_": M.Clock_(M.time_msg(98.76)), "Vector3_": twist.linear, "Point_": pose.position,
        "Quaternion_": pose.orientation, "Pose_": pose, "Twist_": twist,
        "PoseWithCovariance_": odom.pose, "TwistWithCovariance_": odom.twist, "Odometry_": odom,
        "CompressedImage_": rich.texture, "UVCoordinate_": rich.uv_coordinates[0],
        "MeshFile_": rich.mesh_file, "Marker_": rich, "MarkerArray_": array,
    }  # fmt: skip


def test_every_type_has_a_sample():
    assert {cls.__name__ for cls in M.ROS_TYPES} == set(samples())


@pytest.mark.parametrize("name", sorted(samples()))
def test_cdr_bytes_equal_rosbags(store, name):
    distro, ts = store
    msg = samples()[name]
    ours = msg.serialize()
    theirs = bytes(ts.serialize_cdr(to_rosbags(ts, msg), M.ROS_TYPES[type(msg)]))
    assert ours[:4] == b"\x00\x01\x00\x00"  # XCDR1, little-endian: what rmw_cyclonedds_cpp writes
    assert ours == theirs, f"{name} on {distro}: {ours.hex()} != {theirs.hex()}"
    # both directions: we read rosbags' bytes (float32 fields come back rounded, so compare the
    # re-serialised bytes), rosbags reads ours
    decoded = type(msg).deserialize(theirs)
    assert decoded.serialize() == theirs
    if "ColorRGBA" not in str(msg) and "UVCoordinate" not in str(msg):
        assert decoded == msg
    back = ts.deserialize_cdr(ours, M.ROS_TYPES[type(msg)])
    assert bytes(ts.serialize_cdr(back, M.ROS_TYPES[type(msg)])) == ours


@pytest.mark.parametrize("frame", ["", "o", "od", "odm", "odom", "odom_", "map/odom", "ödom"])
def test_direct_odometry_and_clock_codecs_equal_the_generic_one(frame):
    """Odometry_ and Clock_ pack their CDR directly (the 50 / 100 Hz hot path); every string length
    mod 8 (so every padding before the doubles), UTF-8, both directions, against Cyclone's own
    generic codec; the fallbacks (big-endian, XCDR2, malformed bytes) go to the generic one."""
    from cyclonedds.idl._support import Endianness

    for child in ("", "b", "base_link", "base_link_x"):
        odom = samples()["Odometry_"]
        odom.header.frame_id, odom.child_frame_id = frame, child
        direct, generic = odom.serialize(), odom.__idl__.serialize(odom)
        assert direct == generic, (frame, child)
        assert M.Odometry_.deserialize(direct) == odom.__idl__.deserialize(generic) == odom
    big = odom.serialize(endianness=Endianness.Big)
    assert big[:4] == b"\x00\x00\x00\x00" and M.Odometry_.deserialize(big) == odom
    v2 = odom.serialize(use_version_2=True)
    assert v2 != direct and M.Odometry_.deserialize(v2) == odom
    with pytest.raises(Exception):  # noqa: B017 - truncated: the generic codec's own error
        M.Odometry_.deserialize(direct[:40])
    clock = M.Clock_(M.time_msg(98.76))
    assert clock.serialize() == clock.__idl__.serialize(clock)
    assert M.Clock_.deserialize(clock.serialize()) == clock
    assert M.Clock_.deserialize(clock.serialize(endianness=Endianness.Big)) == clock
    with pytest.raises(Exception):  # noqa: B017 - out of the int32 range: the generic error
        M.Clock_(M.Time_(sec=2**31)).serialize()


def test_direct_marker_array_codec_equals_the_generic_one():
    """MarkerArray_ writes its CDR directly (every control period): the crowd's arrays of each size,
    and markers with every optional field filled at lengths that move every later alignment."""
    from cyclonedds.idl._support import Endianness

    rng = np.random.default_rng(0)
    for n in (0, 1, 6, 16):
        cylinders = [Cylinder(*rng.normal(size=2), 0.3, 1.7) for _ in range(n)]
        for clear in (True, False):
            msg = M.marker_array(cylinders, "odom"[: n % 5], 3.25 * n, ns="p" * n, clear=clear)
            assert msg.serialize() == msg.__idl__.serialize(msg), (n, clear)
    rich = samples()["MarkerArray_"]
    for k in range(1, 9):  # strings and sequences of k elements: every padding in turn
        m = rich.markers[-1]
        m.ns, m.text, m.texture.format = "n" * k, "t" * (k + 1), "f" * (k + 2)
        m.points = [M.Point_(*rng.normal(size=3)) for _ in range(k % 3)]
        m.colors = [M.ColorRGBA_(0.5, 0.25, 0.125, 1.0)] * (k % 2)
        m.texture.data, m.mesh_file.data = list(range(k)), list(range(k, 0, -1))
        m.uv_coordinates = [M.UVCoordinate_(0.5, 0.25)] * (k % 4)
        m.frame_locked = m.mesh_use_embedded_materials = bool(k % 2)
        assert rich.serialize() == rich.__idl__.serialize(rich), k
    big = rich.serialize(endianness=Endianness.Big)  # not the direct codec's: the generic one
    assert big[:4] == b"\x00\x00\x00\x00"  # float32 colours come back rounded: compare bytes
    assert M.MarkerArray_.deserialize(big).serialize(endianness=Endianness.Big) == big


def test_a_wrong_layout_is_caught(store):
    """The comparison can fail: the same Odometry with `child_frame_id` moved is other bytes."""
    _, ts = store
    odom = samples()["Odometry_"]

    @dataclasses.dataclass
    class Swapped(M.IdlStruct, typename="nav_msgs::msg::dds_::Odometry_"):
        header: M.Header_
        pose: M.PoseWithCovariance_
        child_frame_id: str
        twist: M.TwistWithCovariance_

    swapped = Swapped(odom.header, odom.pose, odom.child_frame_id, odom.twist).serialize()
    assert swapped != bytes(ts.serialize_cdr(to_rosbags(ts, odom), "nav_msgs/msg/Odometry"))


def test_type_names_follow_rmw_cyclonedds():
    for cls, ros_type in M.ROS_TYPES.items():
        assert cls.__idl_typename__ == M.dds_type_name(ros_type), cls
        assert ros_type.rsplit("/", 1)[1] + "_" == cls.__name__
    assert M.dds_type_name("geometry_msgs/msg/Twist") == "geometry_msgs::msg::dds_::Twist_"
    with pytest.raises(ValueError, match="pkg/msg/Name"):
        M.dds_type_name("Twist")


def test_marker_field_lists_are_the_same_in_both_distros():
    """Why one set of types serves both: Humble and Jazzy agree on every field of every type."""
    humble, jazzy = (rosbags_typesys.get_typestore(STORES[d]) for d in ("humble", "jazzy"))
    for ros_type in M.ROS_TYPES.values():
        assert humble.fielddefs[ros_type][1] == jazzy.fielddefs[ros_type][1], ros_type
    assert M.check_distro("Jazzy") == "jazzy"
    with pytest.raises(ValueError, match="foxy.*humble, jazzy"):
        M.check_distro("foxy")


def test_dds_topic_names():
    dds = pytest.importorskip("socnav_mj.hitl.dds")
    cfg = dds.DdsConfig(cmd_vel_topic="/robot1/cmd_vel")
    assert dds.dds_topic("/cmd_vel") == dds.dds_topic("cmd_vel") == "rt/cmd_vel"
    assert dds.dds_topic(cfg.cmd_vel_topic) == "rt/robot1/cmd_vel"
    assert [dds.dds_topic(n) for n in (cfg.odom_topic, cfg.markers_topic, cfg.status_topic,
                                       cfg.clock_topic)] == [
        "rt/odom", "rt/socnav/markers", "rt/socnav/status", "rt/clock"]


# --- conversions -------------------------------------------------------------------------------


@pytest.mark.parametrize("t", [0.0, 1e-9, 0.999999999, 1.5, 12345.25, 1.7e9 + 0.123, -0.25])
def test_time_round_trip(t):
    stamp = M.time_msg(t)
    assert 0 <= stamp.nanosec < 1_000_000_000
    assert math.isclose(M.seconds(stamp), t, abs_tol=1e-6 if t > 1e6 else 1e-9)
    assert M.nanoseconds(t) == stamp.sec * 1_000_000_000 + stamp.nanosec


def test_time_rejects_what_ros_cannot_carry():
    for bad in (math.nan, math.inf, 2.0**31):
        with pytest.raises(ValueError, match="time"):
            M.time_msg(bad)


def test_command_and_odometry_round_trip():
    cmd = VelocityCommand(0.4, -0.2, 0.3)
    assert M.command_from_twist(M.twist_from_command(cmd)) == cmd
    for yaw in (0.0, 0.5, -2.9, math.pi - 1e-6):
        odom = Odometry(stamp=3.25, x=1.0, y=-2.0, yaw=yaw, vx=0.3, vy=-0.1, wz=0.2)
        msg = M.odometry_msg(odom, "odom", "base_link")
        assert (msg.header.frame_id, msg.child_frame_id) == ("odom", "base_link")
        back = M.odometry_from_msg(msg)
        assert math.isclose(back.yaw, yaw, abs_tol=1e-9)
        assert dataclasses.replace(back, yaw=yaw) == odom
    with pytest.raises(ValueError, match="36 values"):
        M.odometry_msg(odom, "odom", "base_link", pose_covariance=[0.0] * 6)


def test_marker_array_layout():
    cylinders = [Cylinder(1.0, 2.0, 0.3), Cylinder(-1.0, 0.5, 0.25, 1.2, (0.1, 0.2, 0.9, 1.0))]
    msg = M.marker_array(cylinders, "odom", 2.5, ns="crowd")
    assert [m.action for m in msg.markers] == [M.MARKER_DELETEALL, M.MARKER_ADD, M.MARKER_ADD]
    robot = msg.markers[2]
    assert (robot.ns, robot.id, robot.type, robot.header.frame_id) == ("crowd", 1, 3, "odom")
    assert (robot.scale.x, robot.scale.z, robot.pose.position.z) == (0.5, 1.2, 0.6)
    back = M.cylinders_from_markers(msg)
    assert [(c.x, c.y, c.radius, c.height) for c in back] == [
        (c.x, c.y, c.radius, c.height) for c in cylinders]
    assert np.allclose(back[1].rgba, cylinders[1].rgba)  # float32 on the wire
    assert len(M.marker_array(cylinders, "odom", 0.0, clear=False).markers) == 2
    with pytest.raises(ValueError, match="cylinder 0: radius"):
        M.marker_array([Cylinder(0, 0, 0.0)], "odom", 0.0)


def test_status_json_round_trip():
    status = Status(stamp=4.5, state="episode", episode=3, detail="ok",
                    extra={"return": -1.25, "bad": math.nan})
    back = M.status_from_msg(M.status_msg(status))
    assert (back.stamp, back.state, back.episode, back.detail) == (4.5, "episode", 3, "ok")
    assert back.extra["return"] == -1.25 and math.isnan(back.extra["bad"])
    with pytest.raises(ValueError, match="status JSON"):
        M.status_from_msg(M.String_("not json"))
