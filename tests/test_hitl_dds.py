"""The DDS link between two real processes on loopback, and what it refuses.

A base process (`DdsBaseEndpoint`) echoes each command into odometry and publishes a clock that
runs at twice the wall rate; the learner (`DdsLink`) waits for it, runs on its clock, sends
commands and times each echo. Killing the base (SIGKILL: no goodbye on the wire) must turn
`alive()` False within the participant lease: measured 1.0 s here with the 1 s lease; the test
allows 4 s. Domain ids come from the pid so parallel runs do not meet.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

pytest.importorskip("cyclonedds")

from socnav_mj.hitl import messages as msgs  # noqa: E402
from socnav_mj.hitl.dds import QOS, DdsBaseEndpoint, DdsConfig, DdsLink  # noqa: E402
from socnav_mj.hitl.dds import _Participant as Participant  # noqa: E402
from socnav_mj.hitl.link import Cylinder, LinkError, Odometry, Status, VelocityCommand  # noqa: E402

SCALE = 2.0  # the base's clock runs this much faster than the wall clock

BASE = textwrap.dedent("""
    import sys, time
    from socnav_mj.hitl.dds import DdsBaseEndpoint, DdsConfig
    from socnav_mj.hitl.link import Odometry, VelocityCommand
    ep = DdsBaseEndpoint(DdsConfig(domain_id=int(sys.argv[1])))
    t0, last = time.monotonic(), VelocityCommand.stop()
    while time.monotonic() - t0 < 40:  # never outlives a test that forgot it
        cmd = ep.wait_command(0.005)
        t = float(sys.argv[2]) * (time.monotonic() - t0)
        ep.publish_clock(t)
        if cmd is not None or ep.commands_received == 0:  # echo; before any command, beacon
            last = cmd or last
            ep.publish_odometry(Odometry(t, 1.0, -2.0, 0.5, last.vx, last.vy, last.wz))
    """)


def domain(offset: int = 0) -> int:
    return 150 + (os.getpid() * 3 + offset) % 80


@pytest.fixture
def base_process():
    d = domain()
    proc = subprocess.Popen([sys.executable, "-c", BASE, str(d), str(SCALE)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        yield d, proc
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.communicate(timeout=10)


def test_link_and_base_in_two_processes(base_process):
    d, proc = base_process
    link = DdsLink(DdsConfig(domain_id=d))
    try:
        link.wait_for_base(timeout_wall=20.0)  # the base's interpreter starts meanwhile (~4 s)
        assert link.alive() and proc.poll() is None
        first = link.latest()
        assert (first.x, first.y, first.yaw) == pytest.approx((1.0, -2.0, 0.5))

        # the link runs on the base's clock, not the wall clock
        t0, w0 = link.now(), time.monotonic()
        assert link.wait_until(t0 + 1.0, timeout_wall=5.0)
        rate = (link.now() - t0) / (time.monotonic() - w0)
        assert 1.5 < rate < 2.5, rate
        assert not link.wait_until(link.now() + 100.0, timeout_wall=0.2)  # times out, no hang

        # every command comes back as odometry; time each round trip
        rtt = []
        for k in range(60):
            cmd = VelocityCommand(0.001 * (k + 1), -0.002 * k, 0.01)
            sent = time.perf_counter()
            link.send(cmd)
            odom = link.latest()
            while odom is None or (odom.vx, odom.vy, odom.wz) != (cmd.vx, cmd.vy, cmd.wz):
                odom = link.wait_for_odometry(timeout_wall=2.0)
                assert odom is not None, f"command {k} never came back"
            rtt.append(time.perf_counter() - sent)
            assert odom.stamp <= link.now() + 0.05
        assert link.commands_sent == 60
        assert len(rtt) == 60  # every command echoed (latency is measured by benchmarks/, not here)
        link.show([Cylinder(0.0, 1.0, 0.3)])
        link.report(Status(stamp=link.now(), state="episode", episode=0))

        # SIGKILL: nothing said goodbye; the base's lease runs out
        os.kill(proc.pid, signal.SIGKILL)
        killed = time.monotonic()
        while link.alive() and time.monotonic() - killed < 10.0:
            time.sleep(0.02)
        gone_after = time.monotonic() - killed
        assert not link.alive()
        assert gone_after < 4.0, gone_after
        with pytest.raises(LinkError, match="no base reads rt/cmd_vel"):
            link.send(VelocityCommand(0.1, 0.0))
    finally:
        link.close()
    link.close()  # idempotent
    assert not link.alive()
    with pytest.raises(LinkError, match="closed"):
        link.send(VelocityCommand.stop())


def test_in_process_peers_markers_status_and_close():
    """Markers and the transient-local status reach a reader; close() stops the base first."""
    cfg = DdsConfig(domain_id=domain(1), use_sim_time=False)
    base = DdsBaseEndpoint(cfg)
    link = DdsLink(cfg)
    viewer = Participant(cfg)
    try:
        with pytest.raises(LinkError, match="no odometry on rt/odom") as err:
            link.wait_for_base(timeout_wall=0.3)
        assert "rt/clock" not in str(err.value)  # use_sim_time=False: no clock needed
        odom = Odometry(1.0, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0)
        base.publish_odometry(odom)
        link.wait_for_base(timeout_wall=5.0)
        assert link.latest() == odom and link.alive() and base.learner_connected()
        assert abs(link.now() - time.time()) < 1.0  # wall clock without sim time

        link.report(Status(stamp=2.0, state="reset", episode=4, extra={"x": 1.0}))
        markers, markers_ws = viewer.reader("markers", cfg.markers_topic, msgs.MarkerArray_)
        status, status_ws = viewer.reader("status", cfg.status_topic, msgs.String_)
        got = []
        deadline = time.monotonic() + 5.0
        while not got and time.monotonic() < deadline:  # the status was written before we joined
            status_ws.wait(50_000_000)
            got = status.take(N=4)
        assert [msgs.status_from_msg(s).episode for s in got] == [4]
        time.sleep(0.2)  # let the markers writer match the new reader
        link.show([Cylinder(1.0, 2.0, 0.3), Cylinder(3.0, 4.0, 0.25)])
        arrays = []
        deadline = time.monotonic() + 5.0
        while not arrays and time.monotonic() < deadline:
            markers_ws.wait(50_000_000)
            arrays = markers.take(N=4)
        assert [len(msgs.cylinders_from_markers(a)) for a in arrays] == [2]

        link.send(VelocityCommand(0.3, 0.1, 0.0))
        assert base.wait_command(2.0) == VelocityCommand(0.3, 0.1, 0.0)
        link.close()  # commands a stop before leaving
        assert base.wait_command(2.0) == VelocityCommand.stop()
        deadline = time.monotonic() + 5.0
        while base.learner_connected() and time.monotonic() < deadline:
            time.sleep(0.02)
        assert not base.learner_connected()
    finally:
        link.close()
        viewer.close()
        base.close()


def test_wait_for_base_names_what_is_missing():
    link = DdsLink(DdsConfig(domain_id=domain(2)))
    try:
        assert not link.alive() and link.latest() is None and link.now() == 0.0
        with pytest.raises(LinkError) as err:
            link.wait_for_base(timeout_wall=0.3)
        text = str(err.value)
        for part in ("no base on DDS domain", "no reader matched rt/cmd_vel",
                     "no odometry on rt/odom", "no clock on rt/clock"):
            assert part in text, text
        with pytest.raises(LinkError, match="no base reads rt/cmd_vel"):
            link.send(VelocityCommand(0.1, 0.0))
        with pytest.raises(ValueError, match="not finite"):
            link.send(VelocityCommand(float("nan"), 0.0))
    finally:
        link.close()


def test_one_process_cannot_open_a_domain_twice_with_different_settings():
    d = domain(3)
    link = DdsLink(DdsConfig(domain_id=d))
    try:
        with pytest.raises(LinkError, match="already open in this process"):
            DdsLink(DdsConfig(domain_id=d, lease_duration_s=5.0))
        DdsLink(DdsConfig(domain_id=d, cmd_vel_topic="other/cmd_vel")).close()  # same settings
    finally:
        link.close()


def test_a_missing_network_interface_is_a_clear_error():
    with pytest.raises(LinkError, match="network interface 'nosuchif0'"):
        DdsLink(DdsConfig(domain_id=domain(4), network_interface="nosuchif0"))


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"domain_id": 233}, "domain_id must be an integer in 0..232"),
    ({"domain_id": -1}, "domain_id"),
    ({"domain_id": True}, "domain_id"),
    ({"domain_id": "7"}, "domain_id"),
    ({"cmd_vel_topic": ""}, "cmd_vel_topic must be a ROS topic name"),
    ({"odom_topic": "odom/"}, "odom_topic"),
    ({"odom_topic": "1odom"}, "odom_topic"),
    ({"markers_topic": "a//b"}, "markers_topic"),
    ({"status_topic": "with space"}, "status_topic"),
    ({"clock_topic": "my__clock"}, "clock_topic"),
    ({"odom_topic": "/cmd_vel"}, "are the same topic"),
    ({"odom_frame": "/odom"}, "odom_frame must be a tf2 frame id"),
    ({"base_frame": ""}, "base_frame"),
    ({"base_frame": "odom"}, "must differ"),
    ({"network_interface": ""}, "network_interface"),
    ({"network_interface": 'lo"/><x'}, "network_interface"),
    ({"use_sim_time": 1}, "use_sim_time must be a bool"),
    ({"lease_duration_s": 0.05}, "lease_duration_s must be in 0.2..300"),
    ({"lease_duration_s": float("nan")}, "lease_duration_s"),
    ({"peers": "10.0.0.2"}, "peers must be a tuple"),
    ({"peers": ("ok", "<bad>")}, "peers"),
])  # fmt: skip
def test_bad_config_values(kwargs, match):
    with pytest.raises(ValueError, match=match):
        DdsConfig(**kwargs)


def test_cyclone_configuration():
    xml = DdsConfig(domain_id=5).cyclone_xml()
    assert '<Domain Id="5">' in xml and '<NetworkInterface name="lo"/>' in xml
    assert "<LeaseDuration>1000ms</LeaseDuration>" in xml
    assert 'address="192.168.1.20"' in DdsConfig(network_interface="192.168.1.20").cyclone_xml()
    assert "NetworkInterface" not in DdsConfig(network_interface=None).cyclone_xml()
    assert "Peers" not in xml
    peers = DdsConfig(peers=("127.0.0.1", "robot.local")).cyclone_xml()
    assert '<Peer address="127.0.0.1"/><Peer address="robot.local"/>' in peers
    assert "<ParticipantIndex>auto</ParticipantIndex>" in peers
    before = os.environ.get("CYCLONEDDS_URI")
    DdsLink(DdsConfig(domain_id=domain(5))).close()
    assert os.environ.get("CYCLONEDDS_URI") == before
    assert QOS["status"] == (True, 1, True) and QOS["odom"] == (False, 5, False)


def test_without_cyclonedds_the_error_names_the_extra(tmp_path):
    """The link interface imports without Cyclone DDS; the bridge says what to install."""
    code = textwrap.dedent("""
        import sys

        class Block:
            def find_spec(self, name, path=None, target=None):
                if name.split(".")[0] == "cyclonedds":
                    raise ModuleNotFoundError(f"No module named {name!r} (blocked)", name=name)

        sys.meta_path.insert(0, Block())
        import socnav_mj.hitl
        from socnav_mj.hitl.link import BaseLink, VelocityCommand
        assert "cyclonedds" not in sys.modules
        import socnav_mj.hitl.dds
        """)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120, cwd=tmp_path, check=False)
    assert proc.returncode != 0
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("ImportError") and "pip install 'socnav_mj[hitl]'" in last, proc.stderr
