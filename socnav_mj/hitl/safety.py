"""The safety layer between the learner and a base: when to stop it, how, and the record of it.

`SafetyMonitor.check` runs at every check interval inside each control period (20 ms on the link
clock by default, so a fault is acted on well within one 0.25 s period) and names the first of
the conditions below (the env checks commands and their timing itself):

| reason           | condition                                                               | kind    |
|------------------|-------------------------------------------------------------------------|---------|
| `signal`         | the process got SIGINT or SIGTERM                                       | fault   |
| `link_down`      | `link.alive()` is False, a send raised, or the link clock stalled       | fault   |
| `stale_odometry` | the newest odometry is older than `stale_periods` control periods       | fault   |
| `bad_command`    | a command (or the action it came from) is NaN/inf or out of range       | fault   |
| `overrun`        | a command went out more than `max_command_delay` periods after its tick | fault   |
| `reset_failed`   | the drive-back did not reach the start pose in time                     | fault   |
| `exception`      | an error, SystemExit or KeyboardInterrupt left a step (zero is sent)    | fault   |
| `left_area`      | the robot's disc is no longer inside the allowed area                   | outcome |

`stop(reason)` commands zero velocity at once, keeps commanding it, and waits (bounded) for an
odometry sample that shows the robot at rest; the `StopEvent` records the reason, the link times
of detection, of the stop command and of standstill, so the *time to stop* of every stop is known
(or None when the base could not be observed: the link was down or odometry stale; the base's own
watchdog then stops it). After a stop the monitor is latched: it refuses any non-zero command
until `rearm()`, which only a fresh episode (`HitlEnv.reset`) calls, so a stopped base never
restarts mid-episode.

A *fault* is a failure of the set-up, not of the policy: the episode is void, and `HitlEnv`
either ends it with `info["fault"]` set or raises `HitlFault` (what `socnav-mj hitl adapt` asks
for: the run stops with every finished episode checkpointed, and `--resume` reruns the void one).
Leaving the area is an *outcome* the policy caused: the episode ends (terminated, a failure in
the success rate) and the run goes on.
"""

from __future__ import annotations

import math
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from types import FrameType
from typing import Any

from socnav_mj.hitl.area import Area, TaskFrame
from socnav_mj.hitl.link import BaseLink, LinkError, Odometry, VelocityCommand

FAULTS = ("signal", "link_down", "stale_odometry", "bad_command", "overrun", "reset_failed",
          "exception")
OUTCOMES = ("left_area",)
#: slack on the speed limits before a command counts as out of range (float round-off)
_RANGE_SLACK = 1e-6


@dataclass
class StopEvent:
    """One stop of the base: why, and when (link clock) it was detected, commanded and reached."""

    reason: str
    detail: str
    t_detect: float
    t_command: float | None  # None: the stop could not be sent (link down)
    t_still: float | None = None  # stamp of the first odometry at rest after the stop
    speed_at_detect: float | None = None  # m/s, from the newest odometry
    wall_time: float = field(default_factory=time.time)
    episode: int | None = None
    role: str | None = None

    @property
    def fault(self) -> bool:
        return self.reason in FAULTS

    @property
    def time_to_command(self) -> float | None:
        return None if self.t_command is None else self.t_command - self.t_detect

    @property
    def time_to_stop(self) -> float | None:
        return None if self.t_still is None else max(0.0, self.t_still - self.t_detect)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self) | {"fault": self.fault, "time_to_command": self.time_to_command,
                               "time_to_stop": self.time_to_stop}


class HitlFault(RuntimeError):
    """The set-up failed during an episode; the base has been stopped (see `event`)."""

    def __init__(self, event: StopEvent, message: str | None = None) -> None:
        self.event = event
        self.reason = event.reason
        stop = (f"stopped in {event.time_to_stop:.2f} s" if event.time_to_stop is not None
                else "stop commanded" if event.t_command is not None
                else "stop could not be sent (the base's watchdog stops it)")
        super().__init__(message or f"HITL fault {event.reason}: {event.detail} ({stop})")


class SignalLatch:
    """Records SIGINT/SIGTERM for the safety checks, then hands the signal on.

    Installed over whatever handles the signals at the time (`install` is idempotent and
    re-chains over a handler installed since, e.g. the adapt loop's `StopSignals`). The previous
    handler still runs: a Python handler as usual (adapt's records the stop, the default SIGINT
    raises KeyboardInterrupt); where SIGTERM had the default action, SystemExit is raised instead
    of dying on the spot, so the `finally` blocks that stop the base run. Only the main thread
    can install handlers; elsewhere `install` returns False and signals act as before.
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.received: int | None = None
        self._previous: dict[int, Any] = {}

    def install(self) -> bool:
        if threading.current_thread() is not threading.main_thread():
            return False
        for sig in self.SIGNALS:
            current = signal.getsignal(sig)
            if current == self._handle:
                continue
            self._previous[sig] = current
            signal.signal(sig, self._handle)
        return True

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        self.received = signum
        previous = self._previous.get(signum)
        if callable(previous):
            previous(signum, frame)
        elif previous == signal.SIG_DFL:
            raise SystemExit(128 + signum)

    def uninstall(self) -> None:
        """Give the signals back to the handlers found at `install` (where still ours)."""
        if threading.current_thread() is not threading.main_thread():
            return
        for sig, previous in self._previous.items():
            if signal.getsignal(sig) == self._handle:
                signal.signal(sig, previous)
        self._previous.clear()

    def clear(self) -> None:
        """Forget a received signal (an operator's explicit go-ahead; a new process starts clear)."""
        self.received = None


#: the process's latch (signals are process-wide)
SIGNALS = SignalLatch()


class SafetyMonitor:
    """The checks, the stop and its record, for one env on one link (see the module doc)."""

    def __init__(
        self,
        link: BaseLink,
        *,
        control_dt: float,
        stale_periods: float,
        check_interval: float,
        max_speed: float,
        max_yaw_rate: float,
        frame: TaskFrame,
        area: Area,
        radius: float,
        stop_speed: float = 0.02,
        stop_timeout: float = 3.0,
        signals: SignalLatch = SIGNALS,
    ) -> None:
        self.link = link
        self.control_dt = control_dt
        self.stale_after = stale_periods * control_dt
        self.check_interval = check_interval
        self.max_speed = max_speed
        self.max_yaw_rate = max_yaw_rate
        self.frame, self.area, self.radius = frame, area, radius
        self.stop_speed, self.stop_timeout = stop_speed, stop_timeout
        self.signals = signals
        #: a wait for the link clock gives up after this many wall seconds (a stalled clock)
        self.clock_timeout_wall = stale_periods * control_dt
        self.latched = False
        self.events: list[StopEvent] = []
        self._armed_at = -math.inf
        #: called with (link time, command) after every command that went out (recordings)
        self.on_send: Callable[[float, VelocityCommand], None] | None = None

    # -- arming ---------------------------------------------------------------------------------
    def rearm(self) -> None:
        """Allow motion again (a fresh episode only); refused while a signal is pending."""
        if self.signals.received is not None:
            event = self.stop("signal", f"signal {self.signals.received} received; not restarting")
            raise HitlFault(event)
        self.latched = False
        self._armed_at = self.link.now() if self.link.alive() else -math.inf

    # -- checks ---------------------------------------------------------------------------------
    def command_fault(self, cmd: VelocityCommand) -> str | None:
        """Why `cmd` must not be sent (None: it may)."""
        if not cmd.is_finite():
            return f"command {cmd} is not finite"
        speed = math.hypot(cmd.vx, cmd.vy)
        if speed > self.max_speed + _RANGE_SLACK:
            return f"command speed {speed:.3f} m/s exceeds the base's {self.max_speed} m/s"
        if abs(cmd.wz) > self.max_yaw_rate + _RANGE_SLACK:
            return f"command yaw rate {cmd.wz:.3f} rad/s exceeds {self.max_yaw_rate} rad/s"
        return None

    def check(self, now: float, area: bool = True) -> tuple[str, str] | None:
        """The first stop reason that holds now, as (reason, detail), or None."""
        if self.signals.received is not None:
            return "signal", f"signal {self.signals.received} received"
        if not self.link.alive():
            return "link_down", "the link reports the base gone"
        odom = self.link.latest()
        # right after arming, fresh odometry gets the same time to arrive as a stale limit
        grace = now - self._armed_at <= self.stale_after
        if odom is None:
            if not grace:
                return "stale_odometry", f"no odometry within {now - self._armed_at:.2f} s"
            return None
        age = now - odom.stamp
        if age > self.stale_after and not grace:
            return "stale_odometry", (f"newest odometry is {age:.3f} s old (limit "
                                      f"{self.stale_after:.3f} s = {self.stale_after / self.control_dt:g} "
                                      "control periods)")
        if area:
            x, y = self.frame.to_task(odom.x, odom.y)
            if not self.area.contains(x, y, self.radius):
                return "left_area", (f"robot at task ({x:.2f}, {y:.2f}) m is outside the "
                                     f"{self.area.width:g} m x {self.area.length:g} m area")
        return None

    # -- commanding -----------------------------------------------------------------------------
    def send(self, cmd: VelocityCommand) -> None:
        """Send `cmd`; raises LinkError when the link is down, RuntimeError when latched."""
        moving = cmd.vx != 0.0 or cmd.vy != 0.0 or cmd.wz != 0.0
        if self.latched and moving:
            raise RuntimeError("the base was stopped by the safety layer; only a new episode "
                               "(reset) may move it again")
        self._send(cmd)

    def _send(self, cmd: VelocityCommand) -> None:
        self.link.send(cmd)
        if self.on_send is not None:
            self.on_send(self.link.now(), cmd)

    def stop(self, reason: str, detail: str) -> StopEvent:
        """Command zero velocity now, latch, and wait (bounded) to see the robot at rest."""
        self.latched = True
        link = self.link
        alive = link.alive()
        t_detect = link.now()
        odom = link.latest() if alive else None
        speed = math.hypot(odom.vx, odom.vy) if odom is not None else None
        t_command = None
        try:
            self._send(VelocityCommand.stop())
            t_command = link.now()
        except LinkError:
            pass
        event = StopEvent(reason, detail, t_detect, t_command, speed_at_detect=speed)
        self.events.append(event)
        if t_command is None:
            return event
        deadline = t_command + self.stop_timeout
        while link.now() < deadline:
            if not link.wait_until(min(deadline, link.now() + self.check_interval),
                                   timeout_wall=self.clock_timeout_wall):
                break
            try:
                self._send(VelocityCommand.stop())  # keep commanding zero, never one message only
            except LinkError:
                break
            odom = link.latest()
            if odom is not None and odom.stamp >= t_command and self._at_rest(odom):
                event.t_still = odom.stamp
                break
        return event

    def stop_now(self, reason: str | None = None, detail: str = "") -> StopEvent | None:
        """Zero command at once, without waiting (an exception on its way out, close); never
        raises. With a `reason` the stop is recorded (and returned)."""
        self.latched = True
        t_command = None
        try:
            t_detect = self.link.now()
            if self.link.alive():
                self._send(VelocityCommand.stop())
                t_command = self.link.now()
        except Exception:  # noqa: BLE001 - a stop on the way out must not mask the cause
            t_detect = math.nan
        if reason is None:
            return None
        event = StopEvent(reason, detail, t_detect, t_command)
        self.events.append(event)
        return event

    def _at_rest(self, odom: Odometry) -> bool:
        return math.hypot(odom.vx, odom.vy) < self.stop_speed and abs(odom.wz) < 5 * self.stop_speed
