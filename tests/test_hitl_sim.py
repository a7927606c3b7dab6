"""The stand-in base (`SimulatedBase`) and the in-process link: dynamics, watchdog, odometry, faults."""

from __future__ import annotations

import math

import numpy as np
import pytest

from socnav_mj.hitl.link import LinkError, VelocityCommand
from socnav_mj.hitl.sim import BaseConfig, InProcessLink, SimulatedBase


@pytest.fixture(scope="module")
def driven() -> tuple[InProcessLink, list]:
    """A base driven at 0.4 m/s forward for 2 s (commands every 0.25 s), odometry collected."""
    link = InProcessLink(SimulatedBase(BaseConfig(seed=3)))
    seen = []
    for k in range(8):
        link.send(VelocityCommand(0.4, 0.0))
        for j in range(1, 6):  # read odometry every 50 ms
            link.wait_until(0.25 * k + 0.05 * j)
            seen.append((link.now(), link.latest()))
    return link, seen


def test_commands_move_the_rover_at_the_base_speed_and_heading(driven) -> None:
    link, _ = driven
    truth = link.base.true_state()
    assert truth.vx == pytest.approx(0.4, abs=0.03)  # the rover follows within a few %
    assert abs(truth.y) < 0.05 and abs(truth.yaw) < 0.03  # heading held, no drift sideways
    assert 0.6 < truth.x < 0.8  # 2 s at 0.4 m/s, less the start-up lag


def test_a_command_is_clipped_to_the_base_speed_limit() -> None:
    base = SimulatedBase(BaseConfig(pose_noise=0.0, jitter=0.0))
    for k in range(12):
        base.command(VelocityCommand(3.0, 0.0))
        base.advance_to(0.25 * (k + 1))
    assert base.max_speed == 0.5
    assert base.true_state().vx == pytest.approx(0.5, abs=0.02)


def test_odometry_rate_latency_jitter_and_stamps(driven) -> None:
    link, seen = driven
    cfg = link.base.config
    stamps = sorted({odom.stamp for _, odom in seen if odom is not None})
    periods = np.diff(stamps)
    # read every 50 ms, samples every 20 ms: the newest stamps step by whole odometry periods
    assert np.allclose(periods / (1.0 / cfg.odom_rate), np.round(periods / 0.02), atol=1e-6)
    ages = [now - odom.stamp for now, odom in seen if odom is not None]
    # an age is the latency (+- jitter) plus the time since the newest sample was delivered
    assert min(ages) >= cfg.latency - cfg.jitter - 1e-9
    assert max(ages) <= cfg.latency + cfg.jitter + 1.0 / cfg.odom_rate + 1e-9
    assert link.base.stats["odometry_samples"] == pytest.approx(2.0 * cfg.odom_rate, abs=2)


def test_pose_noise_is_seeded_and_has_its_size() -> None:
    def poses(seed: int, noise: float) -> np.ndarray:
        base = SimulatedBase(BaseConfig(seed=seed, pose_noise=noise))
        base.advance_to(2.0)
        return np.array([[o.x, o.y, o.yaw] for o in base.deliver()])

    a, b, c = poses(1, 0.01), poses(1, 0.01), poses(2, 0.01)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    quiet = poses(1, 0.0)
    n = min(len(a), len(quiet))
    assert np.std(a[:n] - quiet[:n]) == pytest.approx(0.01, rel=0.3)  # the robot is at rest


def test_watchdog_zeroes_the_wheels_after_half_a_second_without_commands() -> None:
    link = InProcessLink(SimulatedBase(BaseConfig(seed=0)))
    for k in range(8):
        link.send(VelocityCommand(0.5, 0.0))
        link.wait_until(0.25 * (k + 1))
    t_last = 1.75  # the last command was sent at 1.75 s
    base = link.base
    link.wait_until(t_last + 0.48)
    assert not base.watchdog_tripped and np.any(base.wheel_targets() != 0.0)
    assert base.speed() > 0.45  # still driving on the last command
    link.wait_until(t_last + 0.52)  # the firmware tick after 0.5 s
    assert base.watchdog_tripped and np.all(base.wheel_targets() == 0.0)
    assert base.stats["watchdog_trips"] == 1
    link.wait_until(t_last + 1.5)
    assert base.speed() < 0.02  # and the rover has stopped
    link.send(VelocityCommand(0.2, 0.0))  # the next command re-arms it
    link.wait_until(t_last + 2.0)
    assert not base.watchdog_tripped and base.speed() > 0.1


def test_a_non_finite_command_is_refused_and_stops_the_wheels() -> None:
    link = InProcessLink(SimulatedBase())
    link.send(VelocityCommand(0.5, 0.0))
    link.wait_until(1.0)
    link.send(VelocityCommand(math.nan, 0.0))
    link.wait_until(2.0)
    assert link.base.stats["rejected_commands"] == 1
    assert link.base.speed() < 0.02


def test_the_link_clock_is_monotonic_and_wait_until_reaches_the_time() -> None:
    link = InProcessLink(SimulatedBase())
    times = []
    for t in (0.013, 0.25, 0.25, 0.1, 1.0):
        assert link.wait_until(t)
        assert link.now() >= t - 1e-9
        times.append(link.now())
    assert times == sorted(times)
    assert link.latest() is not None


def test_a_killed_link_is_down_but_the_base_keeps_running() -> None:
    link = InProcessLink(SimulatedBase())
    link.send(VelocityCommand(0.5, 0.0))
    link.wait_until(1.0)
    link.kill()
    assert not link.alive()
    with pytest.raises(LinkError, match="killed"):
        link.send(VelocityCommand.stop())
    assert not link.wait_until(2.0)  # no clock from a dead base
    link.base.advance_to(2.5)  # the base itself runs on: its watchdog stops it
    assert link.base.watchdog_tripped and link.base.speed() < 0.02


def test_saved_state_continues_exactly(tmp_path) -> None:
    def drive(link: InProcessLink, t0: float) -> list:
        out = []
        for k in range(6):
            link.send(VelocityCommand(0.3, 0.2 * (-1) ** k, 0.1))
            link.wait_until(t0 + 0.25 * (k + 1))
            out.append(link.latest())
        return out

    link = InProcessLink(SimulatedBase(BaseConfig(seed=5)))
    drive(link, 0.0)
    link.save_state(tmp_path / "s.npz")
    after = drive(link, 1.5)
    other = InProcessLink(SimulatedBase(BaseConfig(seed=5)))
    other.load_state(tmp_path / "s.npz")
    assert drive(other, 1.5) == after
    with pytest.raises(ValueError, match="another stand-in config"):
        InProcessLink(SimulatedBase(BaseConfig(seed=6))).load_state(tmp_path / "s.npz")


def test_bad_config_values_are_refused() -> None:
    with pytest.raises(ValueError, match="jitter"):
        BaseConfig(latency=0.01, jitter=0.02)
    with pytest.raises(ValueError, match="odom_rate"):
        BaseConfig(odom_rate=-1.0)
    with pytest.raises(ValueError, match="whole number of physics steps"):
        SimulatedBase(BaseConfig(odom_rate=30.0))
