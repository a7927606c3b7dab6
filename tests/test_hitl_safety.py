"""Fault injection on the HITL env: every fault stops the base within one control period, the
robot comes to rest, the stop is recorded, and no finished data is lost. In process (the
stand-in on a simulated clock) and once over DDS against the stand-in process."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from socnav_mj.hitl.env import HitlEnv
from socnav_mj.hitl.link import VelocityCommand
from socnav_mj.hitl.safety import HitlFault, SignalLatch
from socnav_mj.hitl.settings import load_settings
from socnav_mj.hitl.sim import InProcessLink, SimulatedBase
from socnav_mj.pipeline.run_folder import StopSignals

ROOT = Path(__file__).resolve().parents[1]
SETTINGS = load_settings()
PERIOD = 0.25
STALE = SETTINGS.safety.stale_periods * PERIOD
SIDEWAYS = np.array([0.0, 1.0])  # full speed to the robot's left: out of the pedestrians' line


class HookedLink(InProcessLink):
    """An in-process link that runs `hook(link)` once, the first time its clock passes `at`."""

    def __init__(self, at: float, hook) -> None:
        super().__init__(SimulatedBase())
        self.at, self.hook = at, hook

    def wait_until(self, t: float, timeout_wall: float = 5.0) -> bool:
        ok = super().wait_until(t, timeout_wall)
        if self.hook is not None and self.now() >= self.at:
            hook, self.hook = self.hook, None
            hook(self)
        return ok


def run_until_end(env: HitlEnv, action=SIDEWAYS, steps: int = 40):
    for _ in range(steps):
        out = env.step(action)
        if out[2] or out[3]:
            return out
    raise AssertionError("the episode did not end")


def drive(env: HitlEnv, steps: int) -> None:
    for _ in range(steps):
        _, _, terminated, truncated, info = env.step(SIDEWAYS)
        assert not (terminated or truncated), f"the episode ended early: {info}"


def stop_sent_at(link: InProcessLink, after: float) -> float:
    """Link time of the first zero command at or after `after`."""
    return min(t for t, c in link.sent if t >= after - 1e-9 and (c.vx, c.vy, c.wz) == (0, 0, 0))


@pytest.fixture
def latch():
    """A signal latch of the test's own, given back afterwards (signals are process-wide)."""
    own = SignalLatch()
    yield own
    own.uninstall()


def injected(at: float, hook, tmp_path: Path, signals: SignalLatch) -> HitlEnv:
    env = HitlEnv("Corridor5KeepLeft", link=HookedLink(at, hook), log_dir=tmp_path,
                  signals=signals)
    env.reset(seed=0)  # the base starts at the start pose: the episode begins at t = 0
    return env


def fault_record(tmp_path: Path) -> dict:
    lines = (tmp_path / "faults.jsonl").read_text().splitlines()
    assert len(lines) == 1
    return json.loads(lines[0])


@pytest.mark.parametrize("how", ["pause", "delay"])
def test_stale_odometry_stops_the_base_within_a_control_period(how: str, tmp_path: Path,
                                                             latch: SignalLatch) -> None:
    def inject(link: InProcessLink) -> None:
        if how == "pause":
            link.base.odometry_paused = True  # localisation stalls
        else:
            link.base.extra_latency = 3 * PERIOD  # every new sample now arrives 0.75 s late

    env = injected(1.0, inject, tmp_path, latch)
    obs, reward, terminated, truncated, info = run_until_end(env)
    assert terminated and info["fault"] == "stale_odometry" and not info["is_success"]
    event = env.safety.events[-1]
    last_stamp = 1.0 - 0.02  # the newest sample stamped before the fault (or delivered on time)
    assert event.t_detect - last_stamp <= STALE + SETTINGS.safety.check_interval + 0.03
    assert event.t_detect - 1.0 < PERIOD + STALE  # noticed within the stale limit + one period
    assert stop_sent_at(env.link, event.t_detect) - event.t_detect < PERIOD  # commanded at once
    assert env.link.base.speed() < 0.02  # and the robot (true state) came to rest
    assert env.safety.latched
    with pytest.raises(RuntimeError, match="only a new episode"):
        env.safety.send(VelocityCommand(0.3, 0.0))
    record = fault_record(tmp_path)
    assert record["reason"] == "stale_odometry" and record["episode"] == 0
    with pytest.raises(RuntimeError, match="episode is over"):
        env.step(SIDEWAYS)


def test_a_dead_link_is_a_fault_and_the_base_watchdog_stops_the_robot(tmp_path: Path,
                                                                     latch: SignalLatch) -> None:
    env = injected(1.0, lambda link: link.kill(), tmp_path, latch)
    _, _, terminated, _, info = run_until_end(env)
    assert terminated and info["fault"] == "link_down"
    event = env.safety.events[-1]
    assert event.t_command is None and event.time_to_stop is None  # nothing could be sent
    base = env.link.base
    assert base.speed() > 0.3  # still driving on the last command it got ...
    t_last = max(t for t, _ in env.link.sent)
    base.advance_to(t_last + SETTINGS.standin.watchdog + 0.05)
    assert base.watchdog_tripped and np.all(base.wheel_targets() == 0.0)  # ... until its watchdog
    base.advance_to(t_last + 1.5)
    assert base.speed() < 0.02
    assert fault_record(tmp_path)["reason"] == "link_down"


def test_a_nan_action_stops_the_base_at_once(tmp_path: Path, latch: SignalLatch) -> None:
    env = injected(99.0, None, tmp_path, latch)
    for _ in range(4):
        env.step(SIDEWAYS)
    moving = env.link.base.speed()
    t = env.link.now()
    _, reward, terminated, _, info = env.step(np.array([math.nan, 0.5]))
    assert moving > 0.4 and terminated and info["fault"] == "bad_command" and reward == 0.0
    assert stop_sent_at(env.link, t) == pytest.approx(t)  # no NaN went out: zero did, at once
    assert all(c.is_finite() for _, c in env.link.sent)
    event = env.safety.events[-1]
    assert event.time_to_stop is not None and event.time_to_stop < 1.0
    assert env.link.base.speed() < 0.02


def test_a_learner_that_misses_a_control_period_is_an_overrun(tmp_path: Path,
                                                               latch: SignalLatch) -> None:
    env = injected(99.0, None, tmp_path, latch)
    drive(env, 3)
    sent = len(env.link.sent)
    env.link.base.advance_to(env.link.now() + 0.3)  # the learner stalls: the base runs on
    _, _, terminated, _, info = env.step(SIDEWAYS)
    assert terminated and info["fault"] == "overrun"
    late = list(env.link.sent)[sent:]
    assert late and all((c.vx, c.vy) == (0.0, 0.0) for _, c in late)  # the late command never left
    assert env.link.base.speed() < 0.02


def test_leaving_the_area_ends_the_episode_and_stops_the_base(tmp_path: Path,
                                                             latch: SignalLatch) -> None:
    env = injected(99.0, None, tmp_path, latch)
    _, _, terminated, truncated, info = run_until_end(env, steps=40)
    assert terminated and not truncated and info["left_area"] and info["fault"] is None
    assert not info["is_success"] and not info["collision"]  # an outcome, not a fault
    event = env.safety.events[-1]
    assert event.reason == "left_area" and not event.fault
    # it left through the left side (task -x): x + radius > 3 m when noticed
    x = env.task.robot_state.position[0]
    assert x < -(SETTINGS.area.width / 2 - env.config.radius) + 0.05
    assert event.time_to_stop is not None and event.time_to_stop < 1.0
    assert env.link.base.speed() < 0.02
    assert not (tmp_path / "faults.jsonl").exists()
    env.reset(seed=1)  # a fresh episode re-arms the base (and drives it back in)
    assert not env.safety.latched and env.area.contains(*env.task.robot_state.position, 0.3)


def test_sigterm_under_a_python_handler_stops_the_base_within_a_period(tmp_path: Path,
                                                                       latch: SignalLatch) -> None:
    """As under `hitl adapt`, whose loop handles SIGTERM itself: the latch sees it, the env stops."""
    with StopSignals() as stop:
        env = injected(1.0, lambda link: os.kill(os.getpid(), signal.SIGTERM), tmp_path, latch)
        _, _, terminated, _, info = run_until_end(env)
        assert stop.signum == signal.SIGTERM  # the previous handler still ran
    assert terminated and info["fault"] == "signal"
    event = env.safety.events[-1]
    assert event.t_detect - 1.0 <= SETTINGS.safety.check_interval + 1e-6
    assert env.link.base.speed() < 0.02
    with pytest.raises(HitlFault, match="not restarting"):  # no new episode while it is pending
        env.reset(seed=1)


def test_sigint_with_the_default_handler_still_stops_the_base(tmp_path: Path,
                                                              latch: SignalLatch) -> None:
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        env = injected(1.0, lambda link: os.kill(os.getpid(), signal.SIGINT), tmp_path, latch)
        with pytest.raises(KeyboardInterrupt):
            run_until_end(env)
    finally:
        signal.signal(signal.SIGINT, previous)
    t, cmd = env.link.sent[-1]
    assert (cmd.vx, cmd.vy) == (0.0, 0.0) and t - 1.0 < PERIOD
    assert fault_record(tmp_path)["reason"] == "signal"
    env.link.base.advance_to(t + 1.5)
    assert env.link.base.speed() < 0.02


def test_on_fault_raise_raises_with_the_stop_event(tmp_path: Path, latch: SignalLatch) -> None:
    env = HitlEnv("Corridor5KeepLeft", link=HookedLink(1.0, lambda link: link.kill()),
                  on_fault="raise", log_dir=tmp_path, role="train", signals=latch)
    env.reset(seed=5)
    with pytest.raises(HitlFault, match=r"episode 0 \(train, seed 5\).*link_down") as err:
        run_until_end(env)
    assert err.value.event.reason == "link_down" and err.value.event.role == "train"
    rows = (tmp_path / "link_timing.csv").read_text().splitlines()
    assert len(rows) == 2 and ",link_down," in rows[1]


# -- over DDS, against the stand-in process -----------------------------------------------------

@pytest.fixture
def standin():
    pytest.importorskip("cyclonedds")
    domain = 60 + os.getpid() % 100
    cmd = [sys.executable, "-m", "socnav_mj.cli", "hitl", "standin", "--time-scale", "3",
           "--domain-id", str(domain), "--json"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=dict(os.environ, OMP_NUM_THREADS="1"))
    yield proc, domain
    if proc.poll() is None:
        proc.kill()
    proc.communicate(timeout=30)


def test_stand_in_process_faults_pause_and_kill(standin, tmp_path: Path,
                                                latch: SignalLatch) -> None:
    from socnav_mj.hitl.dds import DdsConfig, DdsLink

    proc, domain = standin
    link = DdsLink(DdsConfig(domain_id=domain))
    try:
        link.wait_for_base(timeout_wall=60)
        # a loaded machine may stall the learner for a while: overruns are not tested here
        settings = dataclasses.replace(SETTINGS, safety=dataclasses.replace(
            SETTINGS.safety, max_command_delay=8.0))
        env = HitlEnv("Corridor5KeepLeft", link=link, settings=settings, log_dir=tmp_path,
                      signals=latch)
        env.reset(seed=0)
        drive(env, 3)
        proc.send_signal(signal.SIGUSR1)  # the stand-in stops publishing odometry
        _, _, terminated, _, info = run_until_end(env)
        assert terminated and info["fault"] == "stale_odometry"
        event = env.safety.events[-1]
        assert event.t_command is not None and event.time_to_command < PERIOD
        proc.send_signal(signal.SIGUSR1)  # odometry back: a new episode may start
        env.reset(seed=0)
        drive(env, 3)
        proc.kill()  # the base process dies
        t0 = time.monotonic()
        _, _, terminated, _, info = run_until_end(env)
        assert terminated and info["fault"] == "link_down"
        assert time.monotonic() - t0 < 30.0  # noticed by the link's checks, not by a test timeout
    finally:
        link.close()
    records = [json.loads(line) for line in (tmp_path / "faults.jsonl").read_text().splitlines()]
    assert [r["reason"] for r in records] == ["stale_odometry", "link_down"]
