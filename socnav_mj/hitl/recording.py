"""Every HITL episode in one MCAP file that Foxglove, RViz2 (via `ros2 bag play`) and rosbags open.

Written with the `mcap` package's writer in MCAP's `ros2` profile, as rosbag2's MCAP storage
plugin writes it: message encoding `cdr`, schemas in `ros2msg` text (the distro's definitions,
from rosbags' typestore, dependencies after `====` separators), channel metadata
`offered_qos_profiles` in the distro's rosbag2 format, and a `rosbag2` metadata record naming
`ROS_DISTRO`. The payloads are exactly the bytes the DDS bridge puts on the wire
(`socnav_mj.hitl.messages`, checked against ROS 2's layout in tests/test_hitl_wire.py). Times are
on the link clock, in integer nanoseconds (log time = publish time = the message's own stamp).

The file is written to `<path>.tmp` and renamed on `close()`, so a run that is killed leaves at
most a `.tmp` file and never a truncated file under the final name. `read_episode` decodes a
file with `mcap-ros2-support` from the schemas stored in it (not from our types), back into the
link's values.
"""

from __future__ import annotations

import functools
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from socnav_mj.hitl import messages as msgs
from socnav_mj.hitl.link import Cylinder, Odometry, Status, VelocityCommand

#: what an episode file holds: key -> (ROS topic, ROS type, QoS (reliable, depth, transient-local))
TOPICS: dict[str, tuple[str, str, tuple[bool, int, bool]]] = {
    "command": ("/cmd_vel", "geometry_msgs/msg/Twist", (True, 1, False)),
    "odometry": ("/odom", "nav_msgs/msg/Odometry", (False, 5, False)),
    "markers": ("/socnav/markers", "visualization_msgs/msg/MarkerArray", (True, 1, False)),
    "status": ("/socnav/status", "std_msgs/msg/String", (True, 1, True)),
}


@functools.cache
def _typestore(distro: str):
    try:
        from rosbags.typesys import Stores, get_typestore
    except ImportError as exc:  # pragma: no cover - exercised only without the extra
        raise ImportError("socnav_mj.hitl.recording needs rosbags: pip install 'socnav_mj[hitl]'"
                          ) from exc
    return get_typestore({"humble": Stores.ROS2_HUMBLE, "jazzy": Stores.ROS2_JAZZY}[distro])


def message_definition(ros_type: str, distro: str) -> str:
    """The `ros2msg` schema text of a type (with its dependencies) as rosbag2 stores it."""
    return _typestore(msgs.check_distro(distro)).generate_msgdef(ros_type, ros_version=2)[0]


def offered_qos_yaml(reliable: bool, depth: int, transient_local: bool, distro: str) -> str:
    """One offered QoS profile in the YAML rosbag2 keeps in a channel's `offered_qos_profiles`.

    Humble's rosbag2 writes the rmw enums as integers (metadata version <= 8), Jazzy's as names
    (version 9); durations 0 mean "the rmw default" (infinite) in both.
    """
    if msgs.check_distro(distro) == "humble":
        values = {"history": 1, "reliability": 1 if reliable else 2,
                  "durability": 1 if transient_local else 2, "liveliness": 1}
    else:
        values = {"history": "keep_last", "reliability": "reliable" if reliable else "best_effort",
                  "durability": "transient_local" if transient_local else "volatile",
                  "liveliness": "automatic"}
    zero = "{sec: 0, nsec: 0}"
    return (f"- history: {values['history']}\n  depth: {depth}\n"
            f"  reliability: {values['reliability']}\n  durability: {values['durability']}\n"
            f"  deadline: {zero}\n  lifespan: {zero}\n  liveliness: {values['liveliness']}\n"
            f"  liveliness_lease_duration: {zero}\n  avoid_ros_namespace_conventions: false")


class EpisodeRecorder:
    """Records one episode: commands, odometry, markers and status on the link clock.

    `metadata` (str -> str, e.g. task, seed, method, episode) goes into a `socnav` metadata
    record. An existing file under `path` is refused unless `overwrite`.
    """

    def __init__(self, path: str | os.PathLike, distro: str = "humble",
                 metadata: Mapping[str, str] | None = None, frame_id: str = "odom",
                 child_frame_id: str = "base_link", overwrite: bool = False) -> None:
        from mcap.writer import CompressionType, Writer

        self.path = Path(path)
        self.distro = msgs.check_distro(distro)
        self.frame_id, self.child_frame_id = frame_id, child_frame_id
        meta = {str(k): str(v) for k, v in (metadata or {}).items()}
        if self.path.suffix != ".mcap":
            raise ValueError(f"an episode recording is an .mcap file, got {self.path}")
        if self.path.exists() and not overwrite:
            raise FileExistsError(f"{self.path} exists (pass overwrite=True to replace it)")
        if not self.path.parent.is_dir():
            raise FileNotFoundError(f"no folder {self.path.parent} for the recording")
        self.tmp_path = self.path.with_name(self.path.name + ".tmp")
        self._file = open(self.tmp_path, "wb")  # noqa: SIM115 - closed in close()
        self._writer = Writer(self._file, compression=CompressionType.ZSTD)
        self._writer.start(profile="ros2", library="socnav_mj.hitl.recording")
        self._writer.add_metadata("rosbag2", {"ROS_DISTRO": self.distro})
        if meta:
            self._writer.add_metadata("socnav", meta)
        self._channels: dict[str, int] = {}
        for key, (topic, ros_type, qos) in TOPICS.items():
            schema = self._writer.register_schema(
                name=ros_type, encoding="ros2msg",
                data=message_definition(ros_type, self.distro).encode())
            self._channels[key] = self._writer.register_channel(
                topic=topic, message_encoding="cdr", schema_id=schema,
                metadata={"offered_qos_profiles": offered_qos_yaml(*qos, self.distro)})
        self._sequence = 0
        self.counts = dict.fromkeys(TOPICS, 0)
        self._closed = False

    def _write(self, key: str, t: float, message: Any) -> None:
        if self._closed:
            raise ValueError(f"the recorder of {self.path} is closed")
        if not math.isfinite(float(t)):
            raise ValueError(f"{key} time must be finite, got {t!r}")
        ns = msgs.nanoseconds(t)
        if ns < 0:
            raise ValueError(f"{key} time must be >= 0 s on the link clock, got {t!r}")
        self._sequence += 1
        self._writer.add_message(channel_id=self._channels[key], log_time=ns, publish_time=ns,
                                 data=message.serialize(), sequence=self._sequence)
        self.counts[key] += 1

    def command(self, t: float, cmd: VelocityCommand) -> None:
        """A command sent at link time `t`."""
        self._write("command", t, msgs.twist_from_command(cmd))

    def odometry(self, odom: Odometry) -> None:
        """Odometry, logged at its own stamp."""
        self._write("odometry", odom.stamp,
                    msgs.odometry_msg(odom, self.frame_id, self.child_frame_id))

    def markers(self, t: float, cylinders: list[Cylinder]) -> None:
        """The markers shown at link time `t`."""
        self._write("markers", t, msgs.marker_array(cylinders, self.frame_id, t, ns="socnav"))

    def status(self, status: Status) -> None:
        """A status report, logged at its stamp."""
        self._write("status", status.stamp, msgs.status_msg(status))

    def close(self) -> None:
        """Finish the file (summary and index) and move it under its final name; idempotent."""
        if self._closed:
            return
        self._closed = True
        self._writer.finish()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        os.replace(self.tmp_path, self.path)

    def abort(self) -> None:
        """Drop the recording: remove the `.tmp` file, leave nothing under the final name."""
        if self._closed:
            return
        self._closed = True
        self._file.close()
        self.tmp_path.unlink(missing_ok=True)

    def __enter__(self) -> EpisodeRecorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()  # an episode cut short by an exception is still a complete, readable file


def _value(key: str, m: Any) -> Any:
    """A message decoded by mcap-ros2-support -> the link's value of it."""
    if key == "command":
        return VelocityCommand(m.linear.x, m.linear.y, m.angular.z)
    if key == "odometry":
        p, q, tw = m.pose.pose.position, m.pose.pose.orientation, m.twist.twist
        yaw = msgs.yaw_from_quaternion(msgs.Quaternion_(q.x, q.y, q.z, q.w))
        return Odometry(stamp=m.header.stamp.sec + m.header.stamp.nanosec * 1e-9, x=p.x, y=p.y,
                        yaw=yaw, vx=tw.linear.x, vy=tw.linear.y, wz=tw.angular.z)
    if key == "markers":
        return [Cylinder(x=c.pose.position.x, y=c.pose.position.y, radius=0.5 * c.scale.x,
                         height=c.scale.z, rgba=(c.color.r, c.color.g, c.color.b, c.color.a))
                for c in m.markers if c.type == msgs.MARKER_CYLINDER and c.action == msgs.MARKER_ADD]
    return msgs.status_from_msg(msgs.String_(m.data))


def read_episode(path: str | os.PathLike, raw: bool = False) -> dict[str, list]:
    """ROS topic -> [(t [s], value)] in log-time order, decoded from the file's own schemas.

    Values are the link's (VelocityCommand, Odometry, list[Cylinder], Status); with `raw`, the
    messages as mcap-ros2-support decodes them.
    """
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    keys = {topic: key for key, (topic, _, _) in TOPICS.items()}
    out: dict[str, list] = {topic: [] for topic in keys}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
            if channel.topic not in keys:
                raise ValueError(f"{path}: unexpected topic {channel.topic!r}")
            value = decoded if raw else _value(keys[channel.topic], decoded)
            out[channel.topic].append((message.log_time * 1e-9, value))
    return out


def read_metadata(path: str | os.PathLike) -> dict[str, dict[str, str]]:
    """The file's metadata records by name (`socnav`: the recorder's metadata, `rosbag2`)."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return {r.name: dict(r.metadata) for r in make_reader(f).iter_metadata()}
