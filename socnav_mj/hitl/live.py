"""A live view of a HITL run in Foxglove, without ROS: the virtual crowd, the robot and the status.

`hitl adapt --live [HOST:]PORT` serves a Foxglove WebSocket (the `foxglove-sdk` package, in the
`hitl` extra) next to the run; open Foxglove (app or browser) -> "Open connection" ->
`ws://127.0.0.1:8765` and add a 3D panel (fixed frame `odom`) and a Raw Messages panel. Topics:

| topic | schema | what |
|---|---|---|
| `/socnav/scene` | `foxglove.SceneUpdate` (protobuf) | one entity `crowd`: a cylinder per pedestrian (green), the goal (red disc) and the robot (blue), in the odom frame, and a text above the robot (episode, state, step) |
| `/socnav/status` | JSON (`Status`'s fields) | the learner's state: idle, reset, episode, stopped, fault, with the fault's detail |

What the view shows is what the bridge publishes on `/socnav/markers` and `/socnav/status` for
RViz2: `LiveLink` wraps the run's link and mirrors its `show` and `report` calls, so a lab
without a ROS 2 install watches the same thing. The server listens on loopback unless given
another host; it only sends (nothing a client sends reaches the robot). Logging never blocks:
the SDK queues messages per client and drops the oldest when a client falls behind.
"""

from __future__ import annotations

import json
from dataclasses import asdict
from typing import Any

from socnav_mj.hitl.link import BaseLink, Cylinder, Odometry, Status, VelocityCommand, split_seconds

SCENE_TOPIC = "/socnav/scene"
STATUS_TOPIC = "/socnav/status"
STATUS_SCHEMA_NAME = "socnav_mj.Status"
DEFAULT_HOST, DEFAULT_PORT = "127.0.0.1", 8765
_STATUS_SCHEMA = {
    "type": "object",
    "properties": {"stamp": {"type": "number"}, "state": {"type": "string"},
                   "episode": {"type": "integer"}, "detail": {"type": "string"},
                   "extra": {"type": "object"}},
}  # fmt: skip


def parse_address(text: str) -> tuple[str, int]:
    """`[HOST:]PORT` -> (host, port); the host defaults to loopback. ValueError names the problem."""
    host, sep, port = str(text).rpartition(":")
    host = host if sep else DEFAULT_HOST
    try:
        number = int(port)
    except ValueError:
        raise ValueError(f"live view address {text!r}: expected [HOST:]PORT, e.g. 8765 or "
                         f"127.0.0.1:8765") from None
    if not 0 <= number <= 65535:
        raise ValueError(f"live view address {text!r}: port {number} is not in 0..65535")
    if not host:
        raise ValueError(f"live view address {text!r}: empty host")
    return host, number


def _import_foxglove():
    try:
        import foxglove
        from foxglove import channels, messages
    except ImportError as exc:
        raise ImportError("the live view needs the Foxglove SDK: pip install 'socnav_mj[hitl]' "
                          "(foxglove-sdk)") from exc
    return foxglove, channels, messages


class LiveView:
    """A Foxglove WebSocket server with the scene and status channels (see the module docstring).

    Args:
        host, port: where to listen (port 0: any free port, see `port`).
        frame_id: the frame of the scene (the odometry's frame, as the markers).
    """

    def __init__(self, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT,
                 frame_id: str = "odom") -> None:
        foxglove, channels, messages = _import_foxglove()
        self._m = messages
        self.frame_id = frame_id
        self._context = foxglove.Context()
        try:
            self._server = foxglove.start_server(name="socnav_mj HITL", host=host, port=port,
                                                 context=self._context)
        except Exception as exc:  # the SDK raises its own error type for a bind failure
            raise OSError(f"live view: cannot listen on {host}:{port} ({exc})") from exc
        self.host = host
        self._scene = channels.SceneUpdateChannel(SCENE_TOPIC, context=self._context)
        schema = foxglove.Schema(name=STATUS_SCHEMA_NAME, encoding="jsonschema",
                                 data=json.dumps(_STATUS_SCHEMA).encode())
        self._status = foxglove.Channel(STATUS_TOPIC, schema=schema, message_encoding="json",
                                        context=self._context)
        self._last_status: Status | None = None
        self._closed = False

    @property
    def port(self) -> int:
        return int(self._server.port)

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def _timestamp(self, t: float):
        sec, nsec = split_seconds(t)
        return self._m.Timestamp(sec=sec, nsec=nsec)

    def show(self, stamp: float, cylinders: list[Cylinder]) -> None:
        """The crowd, the goal and the robot as one scene entity (replacing the previous one)."""
        m = self._m
        prims, texts = [], []
        for c in cylinders:
            prims.append(m.CylinderPrimitive(
                pose=m.Pose(position=m.Vector3(x=c.x, y=c.y, z=0.5 * c.height),
                            orientation=m.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)),
                size=m.Vector3(x=2 * c.radius, y=2 * c.radius, z=c.height),
                bottom_scale=1.0, top_scale=1.0,
                color=m.Color(r=c.rgba[0], g=c.rgba[1], b=c.rgba[2], a=c.rgba[3])))
        robot = cylinders[-1] if cylinders else None
        if robot is not None and self._last_status is not None:
            s = self._last_status
            label = f"episode {s.episode} · {s.state}"
            if "step" in s.extra:
                label += f" · step {int(s.extra['step'])}"
            texts.append(m.TextPrimitive(
                pose=m.Pose(position=m.Vector3(x=robot.x, y=robot.y, z=robot.height + 0.4),
                            orientation=m.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)),
                billboard=True, font_size=14.0, scale_invariant=True,
                color=m.Color(r=1.0, g=1.0, b=1.0, a=1.0), text=label))
        entity = m.SceneEntity(timestamp=self._timestamp(stamp), frame_id=self.frame_id,
                               id="crowd", cylinders=prims, texts=texts)
        self._scene.log(m.SceneUpdate(entities=[entity]))

    def report(self, status: Status) -> None:
        self._last_status = status
        self._status.log(json.dumps(asdict(status)).encode())

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._server.stop()

    def __enter__(self) -> LiveView:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class LiveLink(BaseLink):
    """A link that also shows its markers and status in a `LiveView`; everything else is the
    wrapped link's (its extra methods too, e.g. the in-process link's state snapshots)."""

    def __init__(self, link: BaseLink, view: LiveView) -> None:
        self.inner, self.view = link, view

    def now(self) -> float:
        return self.inner.now()

    def send(self, cmd: VelocityCommand) -> None:
        self.inner.send(cmd)

    def latest(self) -> Odometry | None:
        return self.inner.latest()

    def wait_until(self, t: float, timeout_wall: float = 5.0) -> bool:
        return self.inner.wait_until(t, timeout_wall)

    def show(self, cylinders: list[Cylinder]) -> None:
        self.inner.show(cylinders)
        self.view.show(self.inner.now(), cylinders)

    def report(self, status: Status) -> None:
        self.inner.report(status)
        self.view.report(status)

    def alive(self) -> bool:
        return self.inner.alive()

    def close(self) -> None:
        self.inner.close()  # the base is stopped first; the view only goes dark

    def __getattr__(self, name: str) -> Any:
        if name in ("inner", "view"):  # not set yet (unpickling, a failed __init__)
            raise AttributeError(name)
        return getattr(self.inner, name)


__all__ = ["LiveLink", "LiveView", "parse_address", "SCENE_TOPIC", "STATUS_TOPIC"]
