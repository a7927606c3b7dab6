"""The link over ROS 2's wire protocol: Cyclone DDS with ROS 2 topic names, type names and QoS.

A ROS 2 node running `rmw_cyclonedds_cpp` on the same domain id sees these endpoints as ROS topics:
a ROS name `cmd_vel` is the DDS topic `rt/cmd_vel`, a ROS type `geometry_msgs/msg/Twist` the DDS type
`geometry_msgs::msg::dds_::Twist_` (`socnav_mj.hitl.messages`). No ROS install is needed on the
learner's side. `DdsLink` is the learner's end (`BaseLink`); `DdsBaseEndpoint` is the base's end
for the stand-in process (a real base runs ROS 2 instead and needs nothing from here).

QoS of each topic (a lab matches these with its own nodes; docs/hitl_bridge.md):

| ROS topic (default) | type | writer | reliability | history | durability |
|---|---|---|---|---|---|
| `cmd_vel` | geometry_msgs/msg/Twist | learner | reliable | keep-last 1 | volatile |
| `odom` | nav_msgs/msg/Odometry | base | best-effort | keep-last 5 | volatile |
| `clock` | rosgraph_msgs/msg/Clock | base (stand-in) | best-effort | keep-last 1 | volatile |
| `socnav/markers` | visualization_msgs/msg/MarkerArray | learner | reliable | keep-last 1 | volatile |
| `socnav/status` | std_msgs/msg/String (JSON) | learner | reliable | keep-last 1 | transient-local |

Liveliness is automatic, deadline and lifespan infinite (ROS's defaults); writers use XCDR1, the
representation rmw_cyclonedds_cpp writes, readers accept XCDR1 and XCDR2. A best-effort reader
matches a reliable writer too, so a base publishing `odom` reliable (rclcpp's default) works.

The Cyclone configuration is built here and handed to `cyclonedds.domain.Domain` (the caller's
`CYCLONEDDS_URI` is neither read nor changed): loopback only by default (`network_interface="lo"`;
a name or an address opts in to a network, None lets Cyclone pick) and a short participant lease
(`lease_duration_s`, 1 s) so that a killed peer drops out of the match within about that time and
`alive()` turns False; a real base's lease is set by its own configuration (10 s unless set).
`peers` adds unicast discovery for networks that drop multicast (many Wi-Fi set-ups).
"""

from __future__ import annotations

import ipaddress
import math
import re
import threading
import time
from dataclasses import dataclass, fields

try:
    from cyclonedds.core import (
        DDSException,
        Entity,
        InstanceState,
        ReadCondition,
        SampleState,
        ViewState,
        WaitSet,
    )
    from cyclonedds.domain import Domain, DomainParticipant
    from cyclonedds.internal import InvalidSample
    from cyclonedds.pub import DataWriter
    from cyclonedds.qos import Policy, Qos
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic
    from cyclonedds.util import duration
except ImportError as exc:  # pragma: no cover - exercised only without the extra
    raise ImportError(
        "socnav_mj.hitl.dds needs Cyclone DDS: pip install 'socnav_mj[hitl]'") from exc

from socnav_mj.hitl import messages as msgs
from socnav_mj.hitl.link import BaseLink, Cylinder, LinkError, Odometry, Status, VelocityCommand

#: a ROS 2 topic name without substitutions: tokens of [A-Za-z0-9_] not starting with a digit,
#: separated by single "/", optionally absolute; no "__" (the rules of rcl's name validation)
_ROS_NAME = re.compile(r"/?[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*")
_FRAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_./-]*")
_IFACE = re.compile(r"[A-Za-z0-9_.:%-]{1,64}")
MAX_DOMAIN_ID = 232  # the largest id whose RTPS ports (7400 + 250 * id + ...) fit in 16 bits


def dds_topic(ros_name: str) -> str:
    """The DDS topic of a ROS topic: `rt/` + the name without its leading `/`."""
    return "rt/" + ros_name.lstrip("/")


@dataclass(frozen=True)
class DdsConfig:
    """Where the bridge talks: domain, ROS topic names, frames, network and clock."""

    domain_id: int = 0  # ROS_DOMAIN_ID of the base's nodes
    cmd_vel_topic: str = "cmd_vel"  # ROS names; the DDS topic is "rt/" + name
    odom_topic: str = "odom"
    markers_topic: str = "socnav/markers"
    status_topic: str = "socnav/status"
    clock_topic: str = "clock"
    odom_frame: str = "odom"  # header.frame_id of odometry and markers
    base_frame: str = "base_link"  # child_frame_id of odometry (its twist is in this frame)
    network_interface: str | None = "lo"  # loopback only; a name or address opts in to a network
    use_sim_time: bool = True  # link clock from the base's /clock; False: the wall clock
    lease_duration_s: float = 1.0  # participant lease: how soon a killed peer is declared gone
    peers: tuple[str, ...] = ()  # unicast discovery addresses, for networks without multicast

    def __post_init__(self) -> None:
        if isinstance(self.domain_id, bool) or not isinstance(self.domain_id, int) or not (
                0 <= self.domain_id <= MAX_DOMAIN_ID):
            raise ValueError(f"DdsConfig.domain_id must be an integer in 0..{MAX_DOMAIN_ID} "
                             f"(ROS_DOMAIN_ID), got {self.domain_id!r}")
        names = {}
        for f in fields(self):
            if f.name.endswith("_topic"):
                value = getattr(self, f.name)
                if not isinstance(value, str) or not _ROS_NAME.fullmatch(value) or "__" in value:
                    raise ValueError(
                        f"DdsConfig.{f.name} must be a ROS topic name (letters, digits, '_' and "
                        f"single '/', no token starting with a digit, no '__'), got {value!r}")
                if value.lstrip("/") in names:
                    raise ValueError(f"DdsConfig.{f.name} and DdsConfig.{names[value.lstrip('/')]} "
                                     f"are the same topic {value!r}")
                names[value.lstrip("/")] = f.name
        for name in ("odom_frame", "base_frame"):
            value = getattr(self, name)
            if not isinstance(value, str) or not _FRAME.fullmatch(value):
                raise ValueError(f"DdsConfig.{name} must be a tf2 frame id (non-empty, no "
                                 f"leading '/', no spaces), got {value!r}")
        if self.odom_frame == self.base_frame:
            raise ValueError(f"DdsConfig.odom_frame and base_frame must differ, both are "
                             f"{self.odom_frame!r}")
        iface = self.network_interface
        if iface is not None and (not isinstance(iface, str) or not _IFACE.fullmatch(iface)):
            raise ValueError(f"DdsConfig.network_interface must be None (Cyclone picks), an "
                             f"interface name such as 'eth0' or an IP address, got {iface!r}")
        if not isinstance(self.use_sim_time, bool):
            raise ValueError(f"DdsConfig.use_sim_time must be a bool, got {self.use_sim_time!r}")
        if not isinstance(self.peers, tuple) or not all(
                isinstance(p, str) and _IFACE.fullmatch(p) for p in self.peers):
            raise ValueError(f"DdsConfig.peers must be a tuple of host names or IP addresses, got "
                             f"{self.peers!r}")
        lease = self.lease_duration_s
        if isinstance(lease, bool) or not isinstance(lease, int | float) or not (
                math.isfinite(lease) and 0.2 <= lease <= 300.0):
            raise ValueError(f"DdsConfig.lease_duration_s must be in 0.2..300 s, got {lease!r}")

    def cyclone_xml(self) -> str:
        """The Cyclone DDS configuration of this domain (interface and lease), as XML."""
        iface = self.network_interface
        if iface is None:
            interfaces = ""
        else:
            try:
                ipaddress.ip_address(iface.split("%")[0])
                attr = "address"
            except ValueError:
                attr = "name"
            interfaces = f'<Interfaces><NetworkInterface {attr}="{iface}"/></Interfaces>'
        lease_ms = round(self.lease_duration_s * 1000)
        spdp_ms = max(50, lease_ms // 4)  # announce a few times per lease, so it never lapses
        peers = ""
        if self.peers:  # unicast discovery reaches the well-known ports of participant indices
            peers = ("<Peers>" + "".join(f'<Peer address="{p}"/>' for p in self.peers)
                     + "</Peers><ParticipantIndex>auto</ParticipantIndex>")
        return (f'<CycloneDDS><Domain Id="{self.domain_id}"><General>{interfaces}</General>'
                f"<Discovery>{peers}<LeaseDuration>{lease_ms}ms</LeaseDuration>"
                f"<SPDPInterval>{spdp_ms}ms</SPDPInterval></Discovery></Domain></CycloneDDS>")


# --- QoS ---------------------------------------------------------------------------------------

_WRITER_REPR = Policy.DataRepresentation(use_cdrv0_representation=True)
_READER_REPR = Policy.DataRepresentation(use_cdrv0_representation=True,
                                         use_xcdrv2_representation=True)


def _qos(reliable: bool, depth: int, transient_local: bool = False, writer: bool = True) -> Qos:
    return Qos(
        Policy.Reliability.Reliable(max_blocking_time=duration(milliseconds=100)) if reliable
        else Policy.Reliability.BestEffort,
        Policy.History.KeepLast(depth),
        Policy.Durability.TransientLocal if transient_local else Policy.Durability.Volatile,
        _WRITER_REPR if writer else _READER_REPR)


#: (reliable, depth, transient_local) of each topic, the table in the module docstring
QOS = {"cmd_vel": (True, 1, False), "odom": (False, 5, False), "clock": (False, 1, False),
       "markers": (True, 1, False), "status": (True, 1, True)}


# --- one Domain per domain id and process, shared by every endpoint in it ----------------------

_DOMAINS: dict[int, list] = {}  # domain id -> [xml, Domain, users]
_DOMAINS_LOCK = threading.Lock()


def _acquire_domain(config: DdsConfig) -> None:
    xml = config.cyclone_xml()
    with _DOMAINS_LOCK:
        entry = _DOMAINS.get(config.domain_id)
        if entry is not None:
            if entry[0] != xml:
                raise LinkError(
                    f"DDS domain {config.domain_id} is already open in this process with another "
                    f"network interface or lease; close its links first")
            entry[2] += 1
            return
        try:
            domain = Domain(config.domain_id, xml)
        except DDSException as exc:
            raise LinkError(
                f"Cyclone DDS could not start domain {config.domain_id} on network interface "
                f"{config.network_interface!r} (does it exist? `ip -br addr`; or is the domain "
                f"already created in this process outside socnav_mj.hitl?): {exc}") from exc
        _DOMAINS[config.domain_id] = [xml, domain, 1]


def _release_domain(domain_id: int) -> None:
    with _DOMAINS_LOCK:
        entry = _DOMAINS.get(domain_id)
        if entry is None:
            return
        entry[2] -= 1
        if entry[2] <= 0:
            del _DOMAINS[domain_id]
            _delete(entry[1])


def _delete(entity: Entity) -> None:
    """Delete a DDS entity now (cyclonedds deletes on garbage collection; __del__ is idempotent)."""
    entity.__del__()


def _fresh(reader: DataReader, n: int = 64) -> list:
    """Take every sample waiting in `reader`, without the disposal/unregistration notices."""
    out = []
    while True:
        batch = reader.take(N=n)
        out += [s for s in batch if not isinstance(s, InvalidSample)]
        if len(batch) < n:
            return out


class _Participant:
    """A participant on the configured domain with its topics, readers, writers and wait-sets."""

    def __init__(self, config: DdsConfig) -> None:
        self.config = config
        self._entities: list[Entity] = []
        _acquire_domain(config)
        try:
            self.dp = DomainParticipant(config.domain_id)
        except DDSException as exc:
            _release_domain(config.domain_id)
            raise LinkError(f"could not create a DDS participant on domain "
                            f"{config.domain_id}: {exc}") from exc
        self._topics: dict[str, Topic] = {}

    def _topic(self, key: str, ros_name: str, data_type: type) -> Topic:
        if key not in self._topics:
            self._topics[key] = self._keep(Topic(self.dp, dds_topic(ros_name), data_type))
        return self._topics[key]

    def _keep(self, entity):
        self._entities.append(entity)
        return entity

    def writer(self, key: str, ros_name: str, data_type: type) -> DataWriter:
        reliable, depth, transient = QOS[key]
        return self._keep(DataWriter(self.dp, self._topic(key, ros_name, data_type),
                                     qos=_qos(reliable, depth, transient, writer=True)))

    def reader(self, key: str, ros_name: str, data_type: type) -> tuple[DataReader, WaitSet]:
        reliable, depth, transient = QOS[key]
        reader = self._keep(DataReader(self.dp, self._topic(key, ros_name, data_type),
                                       qos=_qos(reliable, depth, transient, writer=False)))
        cond = self._keep(ReadCondition(reader, SampleState.Any | ViewState.Any | InstanceState.Any))
        ws = self._keep(WaitSet(self.dp))
        ws.attach(cond)
        return reader, ws

    def close(self) -> None:
        for entity in reversed(self._entities):
            _delete(entity)
        self._entities.clear()
        _delete(self.dp)
        _release_domain(self.config.domain_id)


def _wait(ws: WaitSet, timeout_s: float) -> None:
    ws.wait(duration(seconds=max(0.0, timeout_s)))


def _incompatible(entity: DataWriter | DataReader) -> str:
    if isinstance(entity, DataWriter):
        status = entity.get_offered_incompatible_qos_status()
    else:
        status = entity.get_requested_incompatible_qos_status()
    if status.total_count:
        return f" ({status.total_count} peer(s) with incompatible QoS, policy id {status.last_policy_id})"
    return ""


class DdsLink(BaseLink):
    """The learner's end: commands out, odometry and the base's clock in, markers and status out.

    The link clock (`now()`) is the newest `/clock` received with `use_sim_time` (0.0 before the
    first, as in ROS), else the wall clock (`time.time()`, held monotonic). Samples are taken from
    the readers on each call, so no thread runs behind the caller's back.
    """

    def __init__(self, config: DdsConfig = DdsConfig()) -> None:
        if not isinstance(config, DdsConfig):
            raise TypeError(f"DdsLink needs a DdsConfig, got {type(config).__name__}")
        self.config = config
        self._lock = threading.RLock()
        self._closed = False
        self._p = _Participant(config)
        try:
            self._cmd = self._p.writer("cmd_vel", config.cmd_vel_topic, msgs.Twist_)
            self._markers = self._p.writer("markers", config.markers_topic, msgs.MarkerArray_)
            self._status = self._p.writer("status", config.status_topic, msgs.String_)
            self._odom, self._odom_ws = self._p.reader("odom", config.odom_topic, msgs.Odometry_)
            self._clock_r, self._clock_ws = self._p.reader("clock", config.clock_topic, msgs.Clock_)
        except Exception:
            self._p.close()
            raise
        self._clock = 0.0
        self._wall = 0.0
        self._latest: Odometry | None = None
        self.odometry_received = 0
        self.clock_received = 0
        self.commands_sent = 0

    # --- receiving ---

    def _drain(self) -> None:
        for sample in _fresh(self._odom):
            self._latest = msgs.odometry_from_msg(sample)
            self.odometry_received += 1
        for sample in _fresh(self._clock_r):
            self._clock = max(self._clock, msgs.seconds(sample.clock))
            self.clock_received += 1

    def now(self) -> float:
        with self._lock:
            if self.config.use_sim_time:
                if not self._closed:
                    self._drain()
                return self._clock
            self._wall = max(self._wall, time.time())
            return self._wall

    def latest(self) -> Odometry | None:
        with self._lock:
            if not self._closed:
                self._drain()
            return self._latest

    def wait_for_odometry(self, timeout_wall: float = 1.0) -> Odometry | None:
        """Block until odometry comes in that no earlier call has taken; the newest, or None.

        Samples that arrived after the previous call on this link (`latest`, `now`, ...) count
        as new, so `send`, `latest`, `wait_for_odometry` loses no reply to a race.
        """
        deadline = time.monotonic() + float(timeout_wall)
        with self._lock:
            self._check_open()
            seen = self.odometry_received
            while True:
                self._drain()
                if self.odometry_received > seen:
                    return self._latest
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                _wait(self._odom_ws, min(remaining, 0.05))

    def wait_until(self, t: float, timeout_wall: float = 5.0) -> bool:
        t = float(t)
        if math.isnan(t):
            raise ValueError("wait_until: t is NaN")
        deadline = time.monotonic() + float(timeout_wall)
        while True:
            now = self.now()
            if now >= t:
                return True
            remaining = deadline - time.monotonic()
            if remaining <= 0 or self._closed:
                return False
            if self.config.use_sim_time:
                _wait(self._clock_ws, min(remaining, 0.05))
            else:
                time.sleep(min(remaining, t - now))

    # --- the peer ---

    def _matched(self) -> tuple[bool, bool]:
        return (len(self._cmd.get_matched_subscriptions()) > 0,
                len(self._odom.get_matched_publications()) > 0)

    def alive(self) -> bool:
        """Whether a base is matched: a reader of cmd_vel and a writer of odom (False before)."""
        with self._lock:
            return not self._closed and all(self._matched())

    def wait_for_base(self, timeout_wall: float = 10.0) -> None:
        """Block until a base reads cmd_vel and its first odometry (and clock) arrived."""
        deadline = time.monotonic() + float(timeout_wall)
        with self._lock:
            self._check_open()
            while True:
                self._drain()
                cmd_ok, odom_ok = self._matched()
                missing = []
                if not cmd_ok:
                    missing.append(f"no reader matched {dds_topic(self.config.cmd_vel_topic)}"
                                   + _incompatible(self._cmd))
                if self._latest is None:
                    missing.append(f"no odometry on {dds_topic(self.config.odom_topic)}"
                                   + ("" if odom_ok else " (no writer matched)")
                                   + _incompatible(self._odom))
                if self.config.use_sim_time and self.clock_received == 0:
                    missing.append(f"no clock on {dds_topic(self.config.clock_topic)} "
                                   f"(use_sim_time=True; a real base without /clock needs "
                                   f"use_sim_time=False)")
                if not missing:
                    return
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise LinkError(
                        f"no base on DDS domain {self.config.domain_id} (interface "
                        f"{self.config.network_interface!r}) after {timeout_wall:g} s: "
                        + "; ".join(missing))
                _wait(self._odom_ws if self._latest is None else self._clock_ws,
                      min(remaining, 0.05))

    # --- sending ---

    def _check_open(self) -> None:
        if self._closed:
            raise LinkError("the DDS link is closed")

    def send(self, cmd: VelocityCommand) -> None:
        if not cmd.is_finite():
            raise ValueError(f"velocity command is not finite: {cmd}")
        with self._lock:
            self._check_open()
            if not self._matched()[0]:
                raise LinkError(f"no base reads {dds_topic(self.config.cmd_vel_topic)} on DDS "
                                f"domain {self.config.domain_id} (gone, or never came up)")
            self._cmd.write(msgs.twist_from_command(cmd))
            self.commands_sent += 1

    def show(self, cylinders: list[Cylinder]) -> None:
        """Publish the cylinders as a MarkerArray in the odom frame (a no-op once closed)."""
        msg = msgs.marker_array(cylinders, self.config.odom_frame, self.now(), ns="socnav")
        with self._lock:
            if not self._closed:
                self._markers.write(msg)

    def report(self, status: Status) -> None:
        """Publish the status as JSON, kept for late joiners (a no-op once closed)."""
        msg = msgs.status_msg(status)
        with self._lock:
            if not self._closed:
                self._status.write(msg)

    def close(self) -> None:
        """Command a stop (acknowledged within 0.5 s where a base is there), then leave the domain."""
        with self._lock:
            if self._closed:
                return
            try:
                if self._matched()[0]:
                    self._cmd.write(msgs.twist_from_command(VelocityCommand.stop()))
                    self._cmd.wait_for_acks(duration(milliseconds=500))
            except DDSException:
                pass  # the peer or the domain went away meanwhile: nothing left to stop
            finally:
                self._closed = True
                self._p.close()


class DdsBaseEndpoint:
    """The base's end (the stand-in process): commands in, odometry and `/clock` out."""

    def __init__(self, config: DdsConfig = DdsConfig()) -> None:
        if not isinstance(config, DdsConfig):
            raise TypeError(f"DdsBaseEndpoint needs a DdsConfig, got {type(config).__name__}")
        self.config = config
        self._closed = False
        self._p = _Participant(config)
        try:
            self._cmd, self._cmd_ws = self._p.reader("cmd_vel", config.cmd_vel_topic, msgs.Twist_)
            self._odom = self._p.writer("odom", config.odom_topic, msgs.Odometry_)
            self._clock = self._p.writer("clock", config.clock_topic, msgs.Clock_)
        except Exception:
            self._p.close()
            raise
        self.commands_received = 0

    def _check_open(self) -> None:
        if self._closed:
            raise LinkError("the DDS base endpoint is closed")

    def poll_command(self) -> VelocityCommand | None:
        """The newest command received since the last poll (None if none); never blocks.

        A command is passed on as received; non-finite values are the caller's to refuse.
        """
        self._check_open()
        samples = _fresh(self._cmd)
        self.commands_received += len(samples)
        return msgs.command_from_twist(samples[-1]) if samples else None

    def wait_command(self, timeout_wall: float = 1.0) -> VelocityCommand | None:
        """Block until a command arrives (the newest), or None after `timeout_wall` s."""
        deadline = time.monotonic() + float(timeout_wall)
        while True:
            cmd = self.poll_command()
            remaining = deadline - time.monotonic()
            if cmd is not None or remaining <= 0:
                return cmd
            _wait(self._cmd_ws, min(remaining, 0.05))

    def learner_connected(self) -> bool:
        """Whether a learner's cmd_vel writer is matched (False once it is gone)."""
        return not self._closed and len(self._cmd.get_matched_publications()) > 0

    def publish_odometry(self, odom: Odometry) -> None:
        self._check_open()
        self._odom.write(msgs.odometry_msg(odom, self.config.odom_frame, self.config.base_frame))

    def publish_clock(self, t: float) -> None:
        self._check_open()
        self._clock.write(msgs.Clock_(msgs.time_msg(t)))

    def close(self) -> None:
        """Leave the domain (idempotent)."""
        if not self._closed:
            self._closed = True
            self._p.close()

    def __enter__(self) -> DdsBaseEndpoint:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
