"""An episode recorded to MCAP reads back in two independent readers with the right topics,
schemas, counts, times and values, and a killed recorder leaves nothing under the final name.

Readers: `mcap` + `mcap-ros2-support` (decodes from the schema text stored in the file, through
`read_episode`) and rosbags' AnyReader (its own MCAP parser and the distro's typestore).
"""

from __future__ import annotations

import math
import subprocess
import sys
import textwrap

import pytest

pytest.importorskip("cyclonedds")
pytest.importorskip("mcap_ros2")
pytest.importorskip("rosbags")

from socnav_mj.hitl.link import Cylinder, Odometry, Status, VelocityCommand  # noqa: E402
from socnav_mj.hitl.recording import (  # noqa: E402
    TOPICS,
    EpisodeRecorder,
    read_episode,
    read_metadata,
)

N = 12  # control steps of the recorded episode


def record(path, distro="humble"):
    """A short fake episode at 4 Hz on the link clock, starting at t = 100 s."""
    with EpisodeRecorder(path, distro=distro, metadata={"task": "Corridor5KeepLeft-v0",
                                                       "seed": 7}) as rec:
        rec.status(Status(stamp=100.0, state="reset", episode=3))
        for k in range(N):
            t = 100.0 + 0.25 * k
            rec.odometry(Odometry(stamp=t - 0.01, x=0.1 * k, y=-0.05 * k, yaw=0.02 * k,
                                  vx=0.3, vy=-0.1 * (k % 3), wz=0.01 * k))
            rec.command(t, VelocityCommand(0.5 - 0.01 * k, 0.02 * k, 0.0))
            rec.markers(t, [Cylinder(1.0 + 0.1 * k, 2.0, 0.3),
                            Cylinder(-1.0, 0.5 * k, 0.25, 1.7, (0.1, 0.2, 0.9, 0.8))])
        rec.status(Status(stamp=100.0 + 0.25 * N, state="stopped", episode=3,
                          detail="goal", extra={"return": 1.5}))
        counts = dict(rec.counts)
    assert counts == {"command": N, "odometry": N, "markers": N, "status": 2}
    return path


@pytest.mark.parametrize("distro", ["humble", "jazzy"])
def test_read_back_with_mcap_ros2(tmp_path, distro):
    path = record(tmp_path / "ep.mcap", distro)
    assert path.exists() and not (tmp_path / "ep.mcap.tmp").exists()
    ep = read_episode(path)
    assert set(ep) == {"/cmd_vel", "/odom", "/socnav/markers", "/socnav/status"}
    assert [len(ep[t]) for t in ("/cmd_vel", "/odom", "/socnav/markers", "/socnav/status")] == [
        N, N, N, 2]
    for k, (t, cmd) in enumerate(ep["/cmd_vel"]):
        assert t == pytest.approx(100.0 + 0.25 * k, abs=1e-9)
        assert cmd == VelocityCommand(0.5 - 0.01 * k, 0.02 * k, 0.0)
    for k, (t, odom) in enumerate(ep["/odom"]):
        assert t == pytest.approx(odom.stamp, abs=1e-9)
        assert odom.stamp == pytest.approx(100.0 + 0.25 * k - 0.01, abs=1e-9)
        assert (odom.x, odom.vy) == pytest.approx((0.1 * k, -0.1 * (k % 3)))
        assert odom.yaw == pytest.approx(0.02 * k, abs=1e-12)
    t, peds = ep["/socnav/markers"][-1]
    assert len(peds) == 2 and peds[0].x == pytest.approx(1.0 + 0.1 * (N - 1))
    assert peds[1].radius == pytest.approx(0.25) and peds[1].rgba[2] == pytest.approx(0.9)
    (_, first), (t_last, last) = ep["/socnav/status"]
    assert (first.state, last.state, last.detail, last.extra) == (
        "reset", "stopped", "goal", {"return": 1.5})
    assert t_last == pytest.approx(100.0 + 0.25 * N)
    meta = read_metadata(path)
    assert meta["socnav"] == {"task": "Corridor5KeepLeft-v0", "seed": "7"}
    assert meta["rosbag2"] == {"ROS_DISTRO": distro}


def test_file_follows_the_ros2_profile(tmp_path):
    from mcap.reader import make_reader

    path = record(tmp_path / "ep.mcap", "jazzy")
    with open(path, "rb") as f:
        reader = make_reader(f)
        header, summary = reader.get_header(), reader.get_summary()
    assert header.profile == "ros2"
    schemas = {s.id: s for s in summary.schemas.values()}
    by_topic = {c.topic: c for c in summary.channels.values()}
    for topic, ros_type, _ in TOPICS.values():
        channel = by_topic[topic]
        schema = schemas[channel.schema_id]
        assert (channel.message_encoding, schema.encoding, schema.name) == (
            "cdr", "ros2msg", ros_type)
        assert "history: keep_last" in channel.metadata["offered_qos_profiles"]
    assert "durability: transient_local" in by_topic["/socnav/status"].metadata[
        "offered_qos_profiles"]
    assert "reliability: best_effort" in by_topic["/odom"].metadata["offered_qos_profiles"]
    assert b"MSG: geometry_msgs/Pose" in schemas[by_topic["/odom"].schema_id].data
    stats = summary.statistics
    assert stats.message_count == 3 * N + 2
    assert stats.message_start_time == round((100.0 - 0.01) * 1e9)
    assert stats.message_end_time == round((100.0 + 0.25 * N) * 1e9)


@pytest.mark.parametrize("distro", ["humble", "jazzy"])
def test_read_back_with_rosbags(tmp_path, distro):
    """rosbags parses the file with its own MCAP reader and CDR deserialiser, and the QoS too."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    path = record(tmp_path / "ep.mcap", distro)
    store = {"humble": Stores.ROS2_HUMBLE, "jazzy": Stores.ROS2_JAZZY}[distro]
    with AnyReader([path], default_typestore=get_typestore(store)) as reader:
        conns = {c.topic: c for c in reader.connections}
        assert {c: conns[c].msgtype for c in conns} == {t: ty for t, ty, _ in TOPICS.values()}
        status_qos = conns["/socnav/status"].ext.offered_qos_profiles[0]
        assert (status_qos.reliability.name, status_qos.durability.name, status_qos.depth) == (
            "RELIABLE", "TRANSIENT_LOCAL", 1)
        assert conns["/odom"].ext.offered_qos_profiles[0].reliability.name == "BEST_EFFORT"
        odom = [(ts, reader.deserialize(raw, c.msgtype))
                for c, ts, raw in reader.messages(connections=[conns["/odom"]])]
        markers = [reader.deserialize(raw, c.msgtype)
                   for c, _, raw in reader.messages(connections=[conns["/socnav/markers"]])]
    assert len(odom) == N and len(markers) == N
    ts, msg = odom[3]
    assert ts == msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
    assert (msg.header.frame_id, msg.child_frame_id) == ("odom", "base_link")
    assert msg.pose.pose.position.x == pytest.approx(0.3)
    assert 2 * math.atan2(msg.pose.pose.orientation.z, msg.pose.pose.orientation.w) == (
        pytest.approx(0.06))
    first = markers[0].markers
    assert [m.action for m in first] == [3, 0, 0] and first[2].scale.x == pytest.approx(0.5)


def test_recorder_refuses_bad_use(tmp_path):
    path = record(tmp_path / "ep.mcap")
    with pytest.raises(FileExistsError, match="overwrite=True"):
        EpisodeRecorder(path)
    with pytest.raises(ValueError, match=r"\.mcap file"):
        EpisodeRecorder(tmp_path / "ep.bag")
    with pytest.raises(ValueError, match="not supported"):
        EpisodeRecorder(tmp_path / "x.mcap", distro="foxy")
    rec = EpisodeRecorder(tmp_path / "y.mcap")
    with pytest.raises(ValueError, match="finite"):
        rec.command(math.nan, VelocityCommand.stop())
    with pytest.raises(ValueError, match=">= 0"):
        rec.command(-1.0, VelocityCommand.stop())
    rec.close()
    rec.close()  # idempotent
    with pytest.raises(ValueError, match="closed"):
        rec.command(1.0, VelocityCommand.stop())
    assert read_episode(tmp_path / "y.mcap")["/cmd_vel"] == []
    rec = EpisodeRecorder(tmp_path / "z.mcap")
    rec.abort()
    assert not (tmp_path / "z.mcap").exists() and not (tmp_path / "z.mcap.tmp").exists()


def test_an_exception_still_leaves_a_complete_file(tmp_path):
    path = tmp_path / "cut.mcap"
    with pytest.raises(RuntimeError), EpisodeRecorder(path) as rec:
        rec.command(1.0, VelocityCommand(0.1, 0.0))
        raise RuntimeError("fault mid-episode")
    assert [c for _, c in read_episode(path)["/cmd_vel"]] == [VelocityCommand(0.1, 0.0)]


def test_a_killed_recorder_leaves_no_file_under_the_final_name(tmp_path):
    path = tmp_path / "killed.mcap"
    code = textwrap.dedent(f"""
        import os, signal
        from socnav_mj.hitl.link import VelocityCommand
        from socnav_mj.hitl.recording import EpisodeRecorder
        rec = EpisodeRecorder({str(path)!r})
        for k in range(2000):
            rec.command(0.25 * k, VelocityCommand(0.1, 0.0))
        os.kill(os.getpid(), signal.SIGKILL)
        """)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120, check=False)
    assert proc.returncode == -9, proc.stderr[-2000:]
    assert not path.exists()
    assert (tmp_path / "killed.mcap.tmp").exists()  # the partial file, under its own name
    # a fresh recorder of the same episode starts over the stale .tmp and finishes normally
    record(path)
    assert len(read_episode(path)["/cmd_vel"]) == N
