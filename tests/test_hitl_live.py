"""The Foxglove live view: a real WebSocket client connects, subscribes and decodes what it shows.

The client speaks the Foxglove WebSocket protocol itself (`websockets`): it reads the server's
advertisement, subscribes to both channels, and decodes the scene with the protobuf descriptor the
server advertised (google.protobuf), so what is checked is what the Foxglove app would draw.
"""

from __future__ import annotations

import base64
import json
import socket
import struct
import time

import numpy as np
import pytest

pytest.importorskip("foxglove")
ws_client = pytest.importorskip("websockets.sync.client")
descriptor_pb2 = pytest.importorskip("google.protobuf.descriptor_pb2")
from google.protobuf import descriptor_pool, message_factory  # noqa: E402

from socnav_mj.hitl import live  # noqa: E402
from socnav_mj.hitl.env import ROBOT_RGBA, HitlEnv  # noqa: E402
from socnav_mj.hitl.link import Cylinder, Status  # noqa: E402
from socnav_mj.hitl.sim import BaseConfig, InProcessLink, SimulatedBase  # noqa: E402

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]  # the SDK's, the older servers'


class Client:
    """A minimal Foxglove WebSocket client: advertisement, subscriptions, decoded messages."""

    def __init__(self, url: str) -> None:
        self.ws = ws_client.connect(url, subprotocols=SUBPROTOCOLS, open_timeout=5)
        self.channels: dict[str, dict] = {}
        deadline = time.monotonic() + 5
        while len(self.channels) < 2 and time.monotonic() < deadline:
            msg = json.loads(self.ws.recv(timeout=5))
            if msg["op"] == "advertise":
                self.channels.update({c["topic"]: c for c in msg["channels"]})
        self.sub = {1: live.SCENE_TOPIC, 2: live.STATUS_TOPIC}
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": i, "channelId": self.channels[t]["id"]} for i, t in self.sub.items()]}))
        scene = self.channels[live.SCENE_TOPIC]
        files = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(scene["schema"]))
        pool = descriptor_pool.DescriptorPool()
        for f in files.file:
            pool.Add(f)
        self.SceneUpdate = message_factory.GetMessageClass(
            pool.FindMessageTypeByName(scene["schemaName"]))
        time.sleep(0.3)  # the subscription reaches the server before anything is logged

    def messages(self, count: int, timeout: float = 5.0) -> list[tuple[str, object]]:
        out = []
        deadline = time.monotonic() + timeout
        while len(out) < count and time.monotonic() < deadline:
            data = self.ws.recv(timeout=max(0.01, deadline - time.monotonic()))
            if isinstance(data, str) or data[0] != 1:  # JSON ops, time: not message data
                continue
            sub, _log_time = struct.unpack_from("<IQ", data, 1)
            payload = data[13:]
            topic = self.sub[sub]
            out.append((topic, self.SceneUpdate.FromString(payload) if topic == live.SCENE_TOPIC
                        else json.loads(payload)))
        return out

    def close(self) -> None:
        self.ws.close()


@pytest.mark.parametrize("text, address", [("8765", ("127.0.0.1", 8765)),
                                           ("0.0.0.0:9000", ("0.0.0.0", 9000)),
                                           ("localhost:0", ("localhost", 0))])
def test_addresses(text, address):
    assert live.parse_address(text) == address


@pytest.mark.parametrize("text, words", [("x", "expected [HOST:]PORT"), ("h:70000", "0..65535"),
                                         (":8765", "empty host")])
def test_bad_addresses_are_named(text, words):
    with pytest.raises(ValueError, match=words.replace("[", r"\[").replace("]", r"\]")):
        live.parse_address(text)


def test_a_client_sees_the_scene_and_the_status():
    with live.LiveView(port=0) as view:
        assert view.url.startswith("ws://127.0.0.1:") and view.port > 0
        client = Client(view.url)
        try:
            assert client.channels[live.SCENE_TOPIC]["schemaName"] == "foxglove.SceneUpdate"
            assert client.channels[live.STATUS_TOPIC]["schemaName"] == live.STATUS_SCHEMA_NAME
            assert client.channels[live.STATUS_TOPIC]["encoding"] == "json"
            status = Status(12.25, "episode", 3, "", {"step": 4.0, "nav_time": 1.0})
            cylinders = [Cylinder(1.25, 2.5, 0.3), Cylinder(-0.5, 1.0, 0.3),
                         Cylinder(0.0, -3.0, 0.3, height=0.5, rgba=ROBOT_RGBA)]
            view.report(status)
            view.show(12.25, cylinders)
            got = dict(client.messages(2))
        finally:
            client.close()
    assert got[live.STATUS_TOPIC] == {"stamp": 12.25, "state": "episode", "episode": 3,
                                      "detail": "", "extra": {"step": 4.0, "nav_time": 1.0}}
    (entity,) = got[live.SCENE_TOPIC].entities
    assert (entity.frame_id, entity.id) == ("odom", "crowd")
    assert (entity.timestamp.seconds, entity.timestamp.nanos) == (12, 250_000_000)  # google.protobuf.Timestamp
    assert [(c.pose.position.x, c.pose.position.y, c.size.x, c.size.z) for c in entity.cylinders] == [
        (1.25, 2.5, 0.6, 1.7), (-0.5, 1.0, 0.6, 1.7), (0.0, -3.0, 0.6, 0.5)]
    robot = entity.cylinders[-1]
    assert robot.pose.position.z == 0.25  # standing on the floor
    assert np.allclose([robot.color.r, robot.color.g, robot.color.b, robot.color.a], ROBOT_RGBA)
    (text,) = entity.texts
    assert text.text == "episode 3 · episode · step 4"
    assert (text.pose.position.x, text.pose.position.y) == (0.0, -3.0)


def test_a_port_in_use_is_a_clear_error():
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        with pytest.raises(OSError, match=f"live view: cannot listen on 127.0.0.1:{port}"):
            live.LiveView(port=port)


def test_a_hitl_episode_is_shown_live_through_the_link(tmp_path):
    """`LiveLink` around the in-process stand-in: the env's markers reach the client while the
    episode runs (the robot's cylinder where the odometry puts it), the wrapped link's extras
    (state snapshots) still work, and closing the link stops the base but leaves the view up."""
    inner = InProcessLink(SimulatedBase(BaseConfig()))
    with live.LiveView(port=0) as view:
        link = live.LiveLink(inner, view)
        env = HitlEnv("Corridor5KeepLeft", link=link)
        client = Client(view.url)
        try:
            env.reset(seed=2003)
            for _ in range(4):
                env.step(np.array([0.6, 0.0]))
            odom = link.latest()
            got = client.messages(12)
        finally:
            client.close()
            env.close()
        scenes = [m for topic, m in got if topic == live.SCENE_TOPIC]
        states = [m["state"] for topic, m in got if topic == live.STATUS_TOPIC]
        assert "episode" in states and len(scenes) >= 4
        last = scenes[-1].entities[0]
        assert len(last.cylinders) == env.config.num_pedestrians + 2  # crowd, goal, robot
        robot = last.cylinders[-1]
        assert abs(robot.pose.position.x - odom.x) < 0.05 and abs(robot.pose.position.y - odom.y) < 0.05
        link.save_state(tmp_path / "base.npz")  # the in-process link's own method, through the wrapper
        assert (tmp_path / "base.npz").is_file()
        link.close()
        assert not inner.alive()
