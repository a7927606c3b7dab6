"""The link between the learner's side and a mobile base: what crosses it, and the one interface.

A base (the MuJoCo stand-in, or a real ROS 2 base) takes body-frame velocity commands and reports
odometry; the learner's side also shows the virtual pedestrians (markers) and its own status. Every
time is on the *link's clock* (`BaseLink.now`): the base's clock, which a time-scaled stand-in runs
faster than the wall clock and shares through the link (ROS 2's `/clock`), so the 0.25 s control
period and every timeout are measured in the base's time, never in wall time.

Implementations: `socnav_mj.hitl.dds.DdsLink` (Cyclone DDS, ROS 2 topic and type names) and
`socnav_mj.hitl.sim.InProcessLink` (the same simulated base, stepped in process, no middleware).
"""

from __future__ import annotations

import abc
import math
from dataclasses import dataclass, field


def split_seconds(t: float) -> tuple[int, int]:
    """Seconds -> (whole seconds, nanoseconds in [0, 1e9)), nanoseconds rounded: how ROS's
    builtin_interfaces/Time and Foxglove's Timestamp carry a time."""
    sec, nanosec = divmod(round(float(t) * 1_000_000_000), 1_000_000_000)
    return int(sec), int(nanosec)


class LinkError(RuntimeError):
    """The link to the base is down or was never up (no peer, closed, the base process died)."""


@dataclass(frozen=True)
class VelocityCommand:
    """A body-frame velocity command, as `geometry_msgs/msg/Twist` carries it (x forward, y left)."""

    vx: float  # m/s
    vy: float  # m/s
    wz: float = 0.0  # rad/s

    def is_finite(self) -> bool:
        return all(math.isfinite(v) for v in (self.vx, self.vy, self.wz))

    @staticmethod
    def stop() -> VelocityCommand:
        return VelocityCommand(0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Odometry:
    """The base's state in its odom frame, as `nav_msgs/msg/Odometry` carries it.

    `stamp` is the link-clock time [s] the state refers to (not the time it arrived); velocities are
    in the body frame as in ROS (`twist` of nav_msgs/Odometry is in `child_frame_id`).
    """

    stamp: float  # s, link clock
    x: float  # m, odom frame
    y: float
    yaw: float  # rad
    vx: float  # m/s, body frame
    vy: float
    wz: float  # rad/s


@dataclass(frozen=True)
class Cylinder:
    """One marker for RViz2/Foxglove: a pedestrian (green) or the robot (blue), in the odom frame."""

    x: float
    y: float
    radius: float
    height: float = 1.7
    rgba: tuple[float, float, float, float] = (0.1, 0.8, 0.1, 0.9)


@dataclass(frozen=True)
class Status:
    """What the learner's side reports about itself (a small JSON-able record on the status topic)."""

    stamp: float  # s, link clock
    state: str  # "idle" | "reset" | "episode" | "stopped" | "fault"
    episode: int = -1
    detail: str = ""
    extra: dict[str, float] = field(default_factory=dict)


class BaseLink(abc.ABC):
    """The learner's end of a link to one base.

    Contract (what `socnav_mj.hitl.env` relies on, and each implementation is tested for):
    - `now()` is the link clock in seconds; it never goes backwards.
    - `send(cmd)` publishes a command at once; it raises `LinkError` when the link is down.
    - `latest()` is the newest odometry received (or None before the first); `wait_until(t)` blocks
      until `now() >= t` or `timeout_wall` wall seconds pass (returns whether the time was reached).
    - `show(cylinders)` and `report(status)` publish markers and status; they never block.
    - `alive()` is False once the peer is known to be gone (process died, link closed).
    - `close()` commands a stop first, then releases everything; it is idempotent.
    """

    @abc.abstractmethod
    def now(self) -> float: ...

    @abc.abstractmethod
    def send(self, cmd: VelocityCommand) -> None: ...

    @abc.abstractmethod
    def latest(self) -> Odometry | None: ...

    @abc.abstractmethod
    def wait_until(self, t: float, timeout_wall: float = 5.0) -> bool: ...

    def show(self, cylinders: list[Cylinder]) -> None:  # noqa: B027 - optional
        """Publish the markers of the virtual crowd and the robot (a no-op where nobody looks)."""

    def report(self, status: Status) -> None:  # noqa: B027 - optional
        """Publish the learner's status (a no-op where nobody looks)."""

    @abc.abstractmethod
    def alive(self) -> bool: ...

    @abc.abstractmethod
    def close(self) -> None: ...

    def __enter__(self) -> BaseLink:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
