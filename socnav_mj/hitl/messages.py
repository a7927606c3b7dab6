"""ROS 2 messages as Cyclone DDS types, so the bridge speaks to a ROS 2 graph without ROS installed.

Each class is an `IdlStruct` whose DDS type name is the one `rmw_cyclonedds_cpp` gives the ROS type
(`geometry_msgs/msg/Twist` -> `geometry_msgs::msg::dds_::Twist_`), with the fields in `.msg` order
and the same IDL types, so `.serialize()` gives the CDR bytes (XCDR1, little-endian, 4-byte
encapsulation header) a ROS 2 node puts on the wire. tests/test_hitl_wire.py checks every type
byte for byte against rosbags' serialiser for ROS 2 Humble and Jazzy, whose field lists for
these types are identical (Jazzy only adds the constant `Marker.ARROW_STRIP`); Foxy's and
Galactic's `Marker` lack the texture and mesh fields and do not match.

The conversion helpers map the link's values (`socnav_mj.hitl.link`) to and from these messages;
the link's clock in seconds maps to `builtin_interfaces/Time` through integer nanoseconds.
"""

# no `from __future__ import annotations`: Cyclone DDS resolves the field annotations at runtime
import json
import math
import struct
import sys
from dataclasses import dataclass, field

try:
    from cyclonedds.idl import IdlStruct
    from cyclonedds.idl import types as t
except ImportError as exc:  # pragma: no cover - exercised only without the extra
    raise ImportError(
        "socnav_mj.hitl.messages needs Cyclone DDS: pip install 'socnav_mj[hitl]'") from exc

from socnav_mj.hitl.link import Cylinder, Odometry, Status, VelocityCommand, split_seconds

#: the ROS 2 distributions whose message definitions these types were checked against
DISTROS = ("humble", "jazzy")


def check_distro(distro: str) -> str:
    """`distro` lower-cased if it is one whose definitions these types match, else ValueError."""
    name = str(distro).lower()
    if name not in DISTROS:
        raise ValueError(f"ROS 2 distro {distro!r} is not supported: the message layouts were "
                         f"checked for {', '.join(DISTROS)}")
    return name


def _zeros36() -> list[float]:
    return [0.0] * 36


# --- direct CDR for the messages on the hot path (odometry, clock, the crowd's markers) ---------
#: the encapsulation header of plain CDR (XCDR1), little-endian: what ROS 2 nodes write on x86 and ARM
_CDR_LE = b"\x00\x01\x00\x00"
_TIME = struct.Struct("<iI")
_U32 = struct.Struct("<I")
_DOUBLES = struct.Struct("<85d")  # pose 3 + 4, covariance 36, twist 3 + 3, covariance 36


def _fast(buffer, endianness, use_version_2) -> bool:
    """Whether a serialize call asks for what the direct codecs write (XCDR1, little-endian, fresh)."""
    return (buffer is None and not use_version_2
            and (endianness is None or endianness.name == "Little") and sys.byteorder == "little")


def _serialize(msg, write, buffer, endianness, use_version_2) -> bytes:
    """`write(msg)`, the direct bytes, where a serialize call asks for what it writes; else, or
    when a value is out of range or mistyped, Cyclone's generic codec (which raises its own error)."""
    if _fast(buffer, endianness, use_version_2):
        try:
            return write(msg)
        except (struct.error, TypeError, AttributeError, ValueError):
            pass
    return msg.__idl__.serialize(msg, buffer=buffer, endianness=endianness,
                                 use_version_2=use_version_2)


class _CdrWriter:
    """Plain CDR (XCDR1, little-endian) into a byte list: each primitive aligned to its own size
    (at most 8) from the start of the body, after the 4-byte encapsulation header."""

    def __init__(self) -> None:
        self.parts = [_CDR_LE]
        self.n = 0  # body offset

    def _put(self, raw: bytes, align: int) -> None:
        pad = -self.n % align
        if pad:
            self.parts.append(b"\x00" * pad)
        self.parts.append(raw)
        self.n += pad + len(raw)

    def u32(self, v: int) -> None:
        self._put(_U32.pack(v), 4)

    def pack(self, st: struct.Struct, align: int, *values) -> None:
        self._put(st.pack(*values), align)

    def string(self, text: str) -> None:
        raw = text.encode("utf-8")
        self._put(_U32.pack(len(raw) + 1) + raw + b"\x00", 4)

    def octets(self, data) -> None:  # sequence<uint8>
        self._put(_U32.pack(len(data)) + bytes(data), 4)

    def boolean(self, v: bool) -> None:
        self._put(b"\x01" if v else b"\x00", 1)

    def bytes(self) -> bytes:
        return b"".join(self.parts)


_I3 = struct.Struct("<iii")
_D3, _D4 = struct.Struct("<3d"), struct.Struct("<4d")
_F2, _F4 = struct.Struct("<2f"), struct.Struct("<4f")


def _clock_bytes(msg) -> bytes:
    return _CDR_LE + _TIME.pack(msg.clock.sec, msg.clock.nanosec)


def _odometry_bytes(msg) -> bytes:
    """Two strings, then 85 doubles on an 8-byte boundary."""
    out = _CdrWriter()
    _write_header(out, msg.header)
    out.string(msg.child_frame_id)
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    v, w = msg.twist.twist.linear, msg.twist.twist.angular
    pose_cov, twist_cov = msg.pose.covariance, msg.twist.covariance
    if len(pose_cov) != 36 or len(twist_cov) != 36:
        raise ValueError("covariance arrays hold 36 values")
    out.pack(_DOUBLES, 8, p.x, p.y, p.z, q.x, q.y, q.z, q.w, *pose_cov,
             v.x, v.y, v.z, w.x, w.y, w.z, *twist_cov)
    return out.bytes()


def _marker_array_bytes(msg) -> bytes:
    out = _CdrWriter()
    out.u32(len(msg.markers))
    for m in msg.markers:
        _write_marker(out, m)
    return out.bytes()


def _write_header(out: _CdrWriter, h) -> None:
    out.pack(_TIME, 4, h.stamp.sec, h.stamp.nanosec)
    out.string(h.frame_id)


def _write_marker(out: _CdrWriter, m) -> None:
    """visualization_msgs/Marker, field by field in the .msg order of `Marker_`."""
    _write_header(out, m.header)
    out.string(m.ns)
    out.pack(_I3, 4, m.id, m.type, m.action)
    p, q = m.pose.position, m.pose.orientation
    out.pack(_D3, 8, p.x, p.y, p.z)
    out.pack(_D4, 8, q.x, q.y, q.z, q.w)
    out.pack(_D3, 8, m.scale.x, m.scale.y, m.scale.z)
    out.pack(_F4, 4, m.color.r, m.color.g, m.color.b, m.color.a)
    out.pack(_TIME, 4, m.lifetime.sec, m.lifetime.nanosec)
    out.boolean(m.frame_locked)
    out.u32(len(m.points))
    for pt in m.points:
        out.pack(_D3, 8, pt.x, pt.y, pt.z)
    out.u32(len(m.colors))
    for c in m.colors:
        out.pack(_F4, 4, c.r, c.g, c.b, c.a)
    out.string(m.texture_resource)
    _write_header(out, m.texture.header)
    out.string(m.texture.format)
    out.octets(m.texture.data)
    out.u32(len(m.uv_coordinates))
    for uv in m.uv_coordinates:
        out.pack(_F2, 4, uv.u, uv.v)
    out.string(m.text)
    out.string(m.mesh_resource)
    out.string(m.mesh_file.filename)
    out.octets(m.mesh_file.data)
    out.boolean(m.mesh_use_embedded_materials)


def _read_cdr_string(data: bytes, offset: int) -> tuple[str, int]:
    """(text, body offset after it) of the CDR string at body `offset` (data includes the header)."""
    offset += -offset % 4
    (size,) = _U32.unpack_from(data, 4 + offset)
    start = 4 + offset + 4
    if size < 1 or start + size > len(data) or data[start + size - 1] != 0:
        raise ValueError("malformed CDR string")
    return data[start:start + size - 1].decode("utf-8"), offset + 4 + size


def _odometry_from_bytes(cls, data: bytes):
    sec, nanosec = _TIME.unpack_from(data, 4)
    frame, end = _read_cdr_string(data, 8)
    child, end = _read_cdr_string(data, end)
    d = _DOUBLES.unpack_from(data, 4 + end + (-end % 8))
    return cls(header=Header_(Time_(sec, nanosec), frame), child_frame_id=child,
               pose=PoseWithCovariance_(Pose_(Point_(*d[0:3]), Quaternion_(*d[3:7])), list(d[7:43])),
               twist=TwistWithCovariance_(Twist_(Vector3_(*d[43:46]), Vector3_(*d[46:49])),
                                          list(d[49:85])))


# --- builtin_interfaces, std_msgs --------------------------------------------------------------


@dataclass
class Time_(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: t.int32 = 0
    nanosec: t.uint32 = 0


@dataclass
class Duration_(IdlStruct, typename="builtin_interfaces::msg::dds_::Duration_"):
    sec: t.int32 = 0
    nanosec: t.uint32 = 0


@dataclass
class Header_(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time_ = field(default_factory=Time_)
    frame_id: str = ""


@dataclass
class ColorRGBA_(IdlStruct, typename="std_msgs::msg::dds_::ColorRGBA_"):
    r: t.float32 = 0.0
    g: t.float32 = 0.0
    b: t.float32 = 0.0
    a: t.float32 = 0.0


@dataclass
class String_(IdlStruct, typename="std_msgs::msg::dds_::String_"):
    data: str = ""


@dataclass
class Clock_(IdlStruct, typename="rosgraph_msgs::msg::dds_::Clock_"):
    clock: Time_ = field(default_factory=Time_)

    # the stand-in publishes 100 of these per link second: a fixed 12-byte layout, packed directly
    def serialize(self, buffer=None, endianness=None, use_version_2=None) -> bytes:
        return _serialize(self, _clock_bytes, buffer, endianness, use_version_2)

    @classmethod
    def deserialize(cls, data, has_header=True, use_version_2=None):
        if has_header and use_version_2 is None and bytes(data[:4]) == _CDR_LE and len(data) >= 12:
            sec, nanosec = _TIME.unpack_from(data, 4)
            return cls(Time_(sec, nanosec))
        return super().deserialize(data, has_header=has_header, use_version_2=use_version_2)


# --- geometry_msgs, nav_msgs -------------------------------------------------------------------


@dataclass
class Vector3_(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
    x: t.float64 = 0.0
    y: t.float64 = 0.0
    z: t.float64 = 0.0


@dataclass
class Point_(IdlStruct, typename="geometry_msgs::msg::dds_::Point_"):
    x: t.float64 = 0.0
    y: t.float64 = 0.0
    z: t.float64 = 0.0


@dataclass
class Quaternion_(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    x: t.float64 = 0.0
    y: t.float64 = 0.0
    z: t.float64 = 0.0
    w: t.float64 = 1.0


@dataclass
class Pose_(IdlStruct, typename="geometry_msgs::msg::dds_::Pose_"):
    position: Point_ = field(default_factory=Point_)
    orientation: Quaternion_ = field(default_factory=Quaternion_)


@dataclass
class Twist_(IdlStruct, typename="geometry_msgs::msg::dds_::Twist_"):
    linear: Vector3_ = field(default_factory=Vector3_)
    angular: Vector3_ = field(default_factory=Vector3_)


@dataclass
class PoseWithCovariance_(IdlStruct, typename="geometry_msgs::msg::dds_::PoseWithCovariance_"):
    pose: Pose_ = field(default_factory=Pose_)
    covariance: t.array[t.float64, 36] = field(default_factory=_zeros36)


@dataclass
class TwistWithCovariance_(IdlStruct, typename="geometry_msgs::msg::dds_::TwistWithCovariance_"):
    twist: Twist_ = field(default_factory=Twist_)
    covariance: t.array[t.float64, 36] = field(default_factory=_zeros36)


@dataclass
class Odometry_(IdlStruct, typename="nav_msgs::msg::dds_::Odometry_"):
    header: Header_ = field(default_factory=Header_)
    child_frame_id: str = ""
    pose: PoseWithCovariance_ = field(default_factory=PoseWithCovariance_)
    twist: TwistWithCovariance_ = field(default_factory=TwistWithCovariance_)

    # 50 per link second each way (the stand-in writes, the learner reads): Cyclone's generic
    # Python codec takes ~50 us a message each way, the direct codecs a few
    # (benchmarks/bench_hitl_codec.py); tests/test_hitl_wire.py compares the bytes.
    def serialize(self, buffer=None, endianness=None, use_version_2=None) -> bytes:
        return _serialize(self, _odometry_bytes, buffer, endianness, use_version_2)

    @classmethod
    def deserialize(cls, data, has_header=True, use_version_2=None):
        if has_header and use_version_2 is None and bytes(data[:4]) == _CDR_LE:
            try:
                return _odometry_from_bytes(cls, bytes(data))
            except (struct.error, UnicodeDecodeError, ValueError):
                pass  # truncated or malformed: the generic path raises its own error
        return super().deserialize(data, has_header=has_header, use_version_2=use_version_2)


# --- sensor_msgs and visualization_msgs (Marker's nested types) --------------------------------


@dataclass
class CompressedImage_(IdlStruct, typename="sensor_msgs::msg::dds_::CompressedImage_"):
    header: Header_ = field(default_factory=Header_)
    format: str = ""
    data: t.sequence[t.uint8] = field(default_factory=list)


@dataclass
class UVCoordinate_(IdlStruct, typename="visualization_msgs::msg::dds_::UVCoordinate_"):
    u: t.float32 = 0.0
    v: t.float32 = 0.0


@dataclass
class MeshFile_(IdlStruct, typename="visualization_msgs::msg::dds_::MeshFile_"):
    filename: str = ""
    data: t.sequence[t.uint8] = field(default_factory=list)


@dataclass
class Marker_(IdlStruct, typename="visualization_msgs::msg::dds_::Marker_"):
    """visualization_msgs/msg/Marker as in Humble and Jazzy (the same 19 fields in both)."""

    header: Header_ = field(default_factory=Header_)
    ns: str = ""
    id: t.int32 = 0
    type: t.int32 = 0
    action: t.int32 = 0
    pose: Pose_ = field(default_factory=Pose_)
    scale: Vector3_ = field(default_factory=Vector3_)
    color: ColorRGBA_ = field(default_factory=ColorRGBA_)
    lifetime: Duration_ = field(default_factory=Duration_)
    frame_locked: bool = False
    points: t.sequence[Point_] = field(default_factory=list)
    colors: t.sequence[ColorRGBA_] = field(default_factory=list)
    texture_resource: str = ""
    texture: CompressedImage_ = field(default_factory=CompressedImage_)
    uv_coordinates: t.sequence[UVCoordinate_] = field(default_factory=list)
    text: str = ""
    mesh_resource: str = ""
    mesh_file: MeshFile_ = field(default_factory=MeshFile_)
    mesh_use_embedded_materials: bool = False


@dataclass
class MarkerArray_(IdlStruct, typename="visualization_msgs::msg::dds_::MarkerArray_"):
    markers: t.sequence[Marker_] = field(default_factory=list)

    # sent every control period, between the tick and the next command: the generic codec takes
    # ~0.76 ms for the crowd's markers, the direct one ~0.1 ms (benchmarks/bench_hitl_codec.py)
    def serialize(self, buffer=None, endianness=None, use_version_2=None) -> bytes:
        return _serialize(self, _marker_array_bytes, buffer, endianness, use_version_2)


#: Marker constants used here (the same values in Humble and Jazzy)
MARKER_CYLINDER = 3
MARKER_ADD = 0
MARKER_DELETEALL = 3

#: the ROS type name (as in a .msg path and an MCAP schema) of each DDS type
ROS_TYPES: dict[type, str] = {
    Time_: "builtin_interfaces/msg/Time", Duration_: "builtin_interfaces/msg/Duration",
    Header_: "std_msgs/msg/Header", ColorRGBA_: "std_msgs/msg/ColorRGBA",
    String_: "std_msgs/msg/String", Clock_: "rosgraph_msgs/msg/Clock",
    Vector3_: "geometry_msgs/msg/Vector3", Point_: "geometry_msgs/msg/Point",
    Quaternion_: "geometry_msgs/msg/Quaternion", Pose_: "geometry_msgs/msg/Pose",
    Twist_: "geometry_msgs/msg/Twist", PoseWithCovariance_: "geometry_msgs/msg/PoseWithCovariance",
    TwistWithCovariance_: "geometry_msgs/msg/TwistWithCovariance",
    Odometry_: "nav_msgs/msg/Odometry", CompressedImage_: "sensor_msgs/msg/CompressedImage",
    UVCoordinate_: "visualization_msgs/msg/UVCoordinate",
    MeshFile_: "visualization_msgs/msg/MeshFile", Marker_: "visualization_msgs/msg/Marker",
    MarkerArray_: "visualization_msgs/msg/MarkerArray",
}  # fmt: skip


def dds_type_name(ros_type: str) -> str:
    """`pkg/msg/Name` -> `pkg::msg::dds_::Name_`, the name rmw_cyclonedds_cpp gives a ROS type."""
    parts = ros_type.split("/")
    if len(parts) != 3 or not all(parts):
        raise ValueError(f"not a ROS type name (pkg/msg/Name): {ros_type!r}")
    pkg, kind, name = parts
    return f"{pkg}::{kind}::dds_::{name}_"


# --- conversions -------------------------------------------------------------------------------

_NS = 1_000_000_000


def time_msg(t_s: float) -> Time_:
    """Seconds on the link clock -> builtin_interfaces/Time (nanoseconds rounded, `nanosec` < 1e9)."""
    t_s = float(t_s)
    if not math.isfinite(t_s):
        raise ValueError(f"time must be finite, got {t_s!r}")
    sec, nanosec = split_seconds(t_s)
    if not -(2**31) <= sec < 2**31:
        raise ValueError(f"time {t_s!r} s does not fit builtin_interfaces/Time (int32 seconds)")
    return Time_(sec=int(sec), nanosec=int(nanosec))


def seconds(stamp: Time_) -> float:
    """builtin_interfaces/Time -> seconds."""
    return stamp.sec + stamp.nanosec * 1e-9


def nanoseconds(t_s: float) -> int:
    """Seconds -> integer nanoseconds exactly as `time_msg` rounds them (MCAP log times)."""
    stamp = time_msg(t_s)
    return stamp.sec * _NS + stamp.nanosec


def twist_from_command(cmd: VelocityCommand) -> Twist_:
    """A body-frame command -> geometry_msgs/Twist (linear x forward, y left; angular z)."""
    return Twist_(linear=Vector3_(float(cmd.vx), float(cmd.vy), 0.0),
                  angular=Vector3_(0.0, 0.0, float(cmd.wz)))


def command_from_twist(msg: Twist_) -> VelocityCommand:
    """geometry_msgs/Twist -> a body-frame command (the planar part; z, roll and pitch ignored)."""
    return VelocityCommand(float(msg.linear.x), float(msg.linear.y), float(msg.angular.z))


def _covariance(values: list[float] | None, what: str) -> list[float]:
    if values is None:
        return _zeros36()
    out = [float(v) for v in values]
    if len(out) != 36:
        raise ValueError(f"{what} covariance needs 36 values (6x6 row-major), got {len(out)}")
    return out


def odometry_msg(odom: Odometry, frame_id: str, child_frame_id: str,
                 pose_covariance: list[float] | None = None,
                 twist_covariance: list[float] | None = None) -> Odometry_:
    """The link's odometry -> nav_msgs/Odometry (pose in `frame_id`, twist in `child_frame_id`)."""
    half = 0.5 * float(odom.yaw)
    pose = Pose_(Point_(float(odom.x), float(odom.y), 0.0),
                 Quaternion_(0.0, 0.0, math.sin(half), math.cos(half)))
    twist = Twist_(Vector3_(float(odom.vx), float(odom.vy), 0.0), Vector3_(0.0, 0.0, float(odom.wz)))
    return Odometry_(header=Header_(time_msg(odom.stamp), frame_id), child_frame_id=child_frame_id,
                     pose=PoseWithCovariance_(pose, _covariance(pose_covariance, "pose")),
                     twist=TwistWithCovariance_(twist, _covariance(twist_covariance, "twist")))


def yaw_from_quaternion(q: Quaternion_) -> float:
    """The rotation about z of a quaternion (the planar heading; any roll and pitch are dropped)."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def odometry_from_msg(msg: Odometry_) -> Odometry:
    """nav_msgs/Odometry -> the link's planar odometry (stamp from the header)."""
    p, tw = msg.pose.pose, msg.twist.twist
    return Odometry(stamp=seconds(msg.header.stamp), x=float(p.position.x), y=float(p.position.y),
                    yaw=yaw_from_quaternion(p.orientation), vx=float(tw.linear.x),
                    vy=float(tw.linear.y), wz=float(tw.angular.z))


def marker_array(cylinders: list[Cylinder], frame_id: str, stamp: float, ns: str = "socnav",
                 clear: bool = True) -> MarkerArray_:
    """Cylinders -> a MarkerArray of CYLINDER markers (ids 0..n-1, standing on z = 0).

    With `clear`, a DELETEALL marker of namespace `ns` comes first, so markers left over from a
    longer crowd disappear (RViz2 and Foxglove apply an array's markers in order).
    """
    header = Header_(time_msg(stamp), frame_id)
    markers = [Marker_(header=header, ns=ns, id=0, action=MARKER_DELETEALL)] if clear else []
    for i, c in enumerate(cylinders):
        if not (c.radius > 0 and c.height > 0):
            raise ValueError(f"cylinder {i}: radius and height must be > 0, got {c.radius}, {c.height}")
        r, g, b, a = (float(v) for v in c.rgba)
        markers.append(Marker_(
            header=header, ns=ns, id=i, type=MARKER_CYLINDER, action=MARKER_ADD,
            pose=Pose_(Point_(float(c.x), float(c.y), 0.5 * float(c.height)), Quaternion_()),
            scale=Vector3_(2.0 * float(c.radius), 2.0 * float(c.radius), float(c.height)),
            color=ColorRGBA_(r, g, b, a)))
    return MarkerArray_(markers=markers)


def cylinders_from_markers(msg: MarkerArray_) -> list[Cylinder]:
    """The CYLINDER markers added by a MarkerArray, back as cylinders (for replay and tests)."""
    out = []
    for m in msg.markers:
        if m.type == MARKER_CYLINDER and m.action == MARKER_ADD:
            c = m.color
            out.append(Cylinder(x=m.pose.position.x, y=m.pose.position.y, radius=0.5 * m.scale.x,
                                height=m.scale.z, rgba=(c.r, c.g, c.b, c.a)))
    return out


def status_msg(status: Status) -> String_:
    """The learner's status -> std_msgs/String holding one JSON object (non-finite extras as null)."""
    extra = {str(k): (float(v) if math.isfinite(float(v)) else None) for k, v in status.extra.items()}
    return String_(data=json.dumps({"stamp": float(status.stamp), "state": str(status.state),
                                    "episode": int(status.episode), "detail": str(status.detail),
                                    "extra": extra}, allow_nan=False, sort_keys=True))


def status_from_msg(msg: String_) -> Status:
    """std_msgs/String written by `status_msg` -> Status (null extras come back as NaN)."""
    try:
        d = json.loads(msg.data)
        return Status(stamp=float(d["stamp"]), state=str(d["state"]), episode=int(d["episode"]),
                      detail=str(d["detail"]),
                      extra={k: (math.nan if v is None else float(v)) for k, v in d["extra"].items()})
    except (ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"status message is not a status JSON object: {msg.data[:200]!r}") from exc
