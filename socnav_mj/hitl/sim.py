"""The stand-in base: the MuJoCo mecanum rover behind a real base's interface, and an in-process link.

`SimulatedBase` is what a ROS 2 base looks like from the outside, played by the task's own rover
(`assets/mecanum.xml`, the `hitl_base` dynamics profile by default: 0.5 m/s, 0.05 s actuator
delay, smaller motors), stepped at its physics timestep (5 ms) with nothing rendered:

- a *firmware loop* at `firmware_rate` (50 Hz) takes the newest body-frame `VelocityCommand`,
  clips it to the base's limits and runs the rover's controller (`MecanumRover.apply_command`:
  heading hold while wz = 0, yaw-rate following otherwise, inverse kinematics, motor limits);
- a *watchdog*: with no command for `watchdog` seconds (0.5 s) the wheels are commanded to zero,
  as real bases do when cmd_vel stops arriving; the next command re-arms the heading hold at the
  heading the robot then has;
- *odometry* at `odom_rate` (50 Hz): the pose with Gaussian noise (`pose_noise`, in m and rad),
  the body-frame twist, stamped with the time it refers to, and delivered `latency` +- `jitter`
  (uniform) later, in order (a delay line). Noise and jitter draw from one seeded generator.

A reset is never a teleport: the base starts at its configured pose and is moved only by
commands (between episodes the learner's side drives it back, `socnav_mj.hitl.env`).

`InProcessLink` is a `BaseLink` to such a base stepped in the same process on a simulated clock:
`wait_until(t)` advances the physics to t, so it is deterministic and as fast as the CPU allows
(tests, users without DDS). Its fault hooks (`kill`, the base's `pause_odometry` and
`extra_latency`) play a base process dying, a localisation stall and a slow network.
`socnav_mj.hitl.standin` runs the same `SimulatedBase` in its own process, in real time or
time-scaled, behind DDS.
"""

from __future__ import annotations

import collections
import io
import json
import math
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from socnav_mj.hitl.link import BaseLink, Cylinder, LinkError, Odometry, Status, VelocityCommand
from socnav_mj.robots import make_robot
from socnav_mj.robots.mecanum import WHEELS
from socnav_mj.suite.socnav import build_physics

_BADQACC = int(mujoco.mjtWarning.mjWARN_BADQACC)
_STATE_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION  # qpos, qvel, act, ctrl, the delay history, time
#: a sample is delivered when the clock is within this of its delivery time (float round-off)
_EPS = 1e-9


@dataclass(frozen=True)
class BaseConfig:
    """How the stand-in base behaves (values and sources: baselines/hitl.toml [standin])."""

    dynamics: str = "hitl_base"
    firmware_rate: float = 50.0  # Hz
    odom_rate: float = 50.0  # Hz
    latency: float = 0.02  # s
    jitter: float = 0.005  # s
    pose_noise: float = 0.005  # m and rad (std)
    watchdog: float = 0.5  # s
    max_yaw_rate: float = 1.5  # rad/s, the base's own limit on wz (the rover's controller clip)
    seed: int = 0
    start: tuple[float, float, float] = (0.0, 0.0, 0.0)  # pose in the odom frame at power-on

    def __post_init__(self) -> None:
        for name in ("firmware_rate", "odom_rate", "watchdog", "max_yaw_rate"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"BaseConfig.{name} must be a finite number > 0, got {value!r}")
        for name in ("latency", "jitter", "pose_noise"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"BaseConfig.{name} must be a finite number >= 0, got {value!r}")
        if self.jitter > self.latency:
            raise ValueError(f"BaseConfig.jitter ({self.jitter} s) must not exceed latency "
                             f"({self.latency} s): a sample cannot arrive before its stamp")

    @classmethod
    def from_settings(cls, standin: Any, seed: int = 0,
                      start: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> BaseConfig:
        """From `HitlSettings.standin` (the [standin] table)."""
        return cls(dynamics=standin.dynamics, firmware_rate=standin.firmware_rate,
                   odom_rate=standin.odom_rate, latency=standin.latency, jitter=standin.jitter,
                   pose_noise=standin.pose_noise, watchdog=standin.watchdog, seed=seed,
                   start=tuple(start))


def _whole_steps(period: float, dt: float, what: str) -> int:
    n = int(round(period / dt))
    if n < 1 or abs(n * dt - period) > 1e-9:
        raise ValueError(f"{what}: its period {period} s is not a whole number of physics steps "
                         f"({dt} s)")
    return n


def _atomic_write(path: Path, data: bytes) -> None:
    """`data` to `path` through a temporary file in the same folder (a kill leaves no half file)."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


class SimulatedBase:
    """The rover as a base: commands in, odometry out, its own watchdog (see the module doc)."""

    def __init__(self, config: BaseConfig | None = None) -> None:
        self.config = config = config or BaseConfig()
        self.rover = make_robot("mecanum", config.dynamics)
        self.physics = build_physics(self.rover, 0)
        self.physics.legacy_step = False
        self._model, self._data = self.physics.model.ptr, self.physics.data.ptr
        self.dt = float(self.physics.model.opt.timestep)
        self._fw_steps = _whole_steps(1.0 / config.firmware_rate, self.dt, "firmware_rate")
        self._odom_steps = _whole_steps(1.0 / config.odom_rate, self.dt, "odom_rate")
        self.max_speed = float(self.rover.dynamics.get("max_speed", math.inf))
        model = self.physics.model
        self._wheel_act = np.array([model.name2id(w, "actuator") for w in WHEELS])
        x, y, yaw = config.start
        with self.physics.reset_context():
            self.rover.reset(self.physics, np.array([x, y], dtype=float), float(yaw))
        self._state_size = mujoco.mj_stateSize(self._model, _STATE_SPEC)
        self._step = 0
        self._rng = np.random.default_rng(config.seed)
        self._cmd = VelocityCommand.stop()
        self._cmd_time = -math.inf  # no command yet: the watchdog holds the wheels at zero
        self._tripped = True
        self._queue: collections.deque[tuple[float, Odometry]] = collections.deque()
        self._last_delivery = -math.inf
        self._badqacc = self._data.warning[_BADQACC].number
        #: fault hooks: no odometry is produced while paused; extra delay on every sample [s]
        self.odometry_paused = False
        self.extra_latency = 0.0
        self.stats = {"commands": 0, "rejected_commands": 0, "watchdog_trips": 0,
                      "odometry_samples": 0}

    # -- clock and commands -------------------------------------------------------------------
    @property
    def time(self) -> float:
        """Simulated seconds since power-on (a whole number of physics steps)."""
        return self._step * self.dt

    @property
    def watchdog_tripped(self) -> bool:
        """Whether the watchdog holds the wheels at zero right now."""
        return self._tripped

    def command(self, cmd: VelocityCommand) -> None:
        """A cmd_vel arrives now: a non-finite one is refused (the wheels stop), the rest clipped."""
        self.stats["commands"] += 1
        if not cmd.is_finite():
            self.stats["rejected_commands"] += 1
            cmd = VelocityCommand.stop()
        speed = math.hypot(cmd.vx, cmd.vy)
        scale = self.max_speed / speed if speed > self.max_speed else 1.0
        wz = min(max(cmd.wz, -self.config.max_yaw_rate), self.config.max_yaw_rate)
        self._cmd = VelocityCommand(cmd.vx * scale, cmd.vy * scale, wz)
        self._cmd_time = self.time

    # -- stepping -----------------------------------------------------------------------------
    def advance_to(self, t: float) -> None:
        """Step the physics until the clock reaches `t` (firmware and odometry on their ticks)."""
        target = math.ceil(t / self.dt - 1e-6)
        fw, od = self._fw_steps, self._odom_steps
        while self._step < target:
            k = self._step
            if k % fw == 0:
                self._firmware()
            if k % od == 0:
                self._sample()
            n = min(target - k, fw - k % fw, od - k % od)
            mujoco.mj_step(self._model, self._data, n)
            self._step += n
            if self._data.warning[_BADQACC].number != self._badqacc:
                self._badqacc = self._data.warning[_BADQACC].number
                raise RuntimeError(f"stand-in base: MuJoCo physics diverged at t={self.time:.3f} s")

    def _firmware(self) -> None:
        if self.time - self._cmd_time > self.config.watchdog + _EPS:
            if not self._tripped:
                self.stats["watchdog_trips"] += 1
                self._tripped = True
            self._data.ctrl[self._wheel_act] = 0.0
            return
        if self._tripped:  # a fresh start holds the heading the robot has now
            self._tripped = False
            self.rover._heading = float(self.rover.state(self.physics).yaw)
        cmd = self._cmd
        self.rover.apply_command(self.physics, np.array((cmd.vx, cmd.vy)), yaw_rate=cmd.wz)

    def _sample(self) -> None:
        if self.odometry_paused:
            return
        cfg = self.config
        state = self.rover.state(self.physics)
        vx, vy, wz = self.rover.body_velocity(self.physics)
        nx = ny = nyaw = 0.0
        if cfg.pose_noise > 0:
            nx, ny, nyaw = self._rng.normal(0.0, cfg.pose_noise, 3)
        jitter = self._rng.uniform(-cfg.jitter, cfg.jitter) if cfg.jitter > 0 else 0.0
        stamp = self.time
        odom = Odometry(stamp=stamp, x=float(state.position[0] + nx),
                        y=float(state.position[1] + ny), yaw=float(_wrap(state.yaw + nyaw)),
                        vx=float(vx), vy=float(vy), wz=float(wz))
        delivery = max(stamp + cfg.latency + self.extra_latency + jitter, self._last_delivery)
        self._last_delivery = delivery
        self._queue.append((delivery, odom))
        self.stats["odometry_samples"] += 1

    def deliver(self) -> list[Odometry]:
        """The samples whose delivery time has come, oldest first (each is handed out once)."""
        out = []
        now = self.time + _EPS
        while self._queue and self._queue[0][0] <= now:
            out.append(self._queue.popleft()[1])
        return out

    def true_state(self) -> Odometry:
        """The exact state now (no noise, no delay): for tests and fault measurements."""
        state = self.rover.state(self.physics)
        vx, vy, wz = self.rover.body_velocity(self.physics)
        return Odometry(self.time, float(state.position[0]), float(state.position[1]),
                        float(state.yaw), float(vx), float(vy), float(wz))

    def speed(self) -> float:
        """The true planar speed [m/s]."""
        return float(np.hypot(*self.rover.state(self.physics).velocity))

    def wheel_targets(self) -> np.ndarray:
        """The wheel-speed targets the firmware is commanding now [rad/s]."""
        return np.asarray(self._data.ctrl[self._wheel_act]).copy()

    # -- snapshot (exact resume of in-process runs) -------------------------------------------
    def get_state(self) -> dict[str, Any]:
        """Everything that decides the future: MuJoCo state, command, watchdog, delay line, RNG."""
        mj = np.empty(self._state_size)
        mujoco.mj_getState(self._model, self._data, mj, _STATE_SPEC)
        return {
            "mj": mj, "step": self._step, "cmd": asdict(self._cmd), "cmd_time": self._cmd_time,
            "tripped": self._tripped, "heading": float(self.rover._heading),
            "rng": self._rng.bit_generator.state,
            "queue": [(d, asdict(o)) for d, o in self._queue],
            "last_delivery": self._last_delivery, "stats": dict(self.stats),
            "badqacc": int(self._badqacc), "config": asdict(self.config),
        }

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore `get_state()` (of a base with the same config)."""
        if json.loads(json.dumps(state["config"])) != json.loads(json.dumps(asdict(self.config))):
            raise ValueError("the saved base state was made with another stand-in config: "
                             f"{state['config']} vs {asdict(self.config)}")
        mujoco.mj_setState(self._model, self._data, np.asarray(state["mj"], dtype=float),
                           _STATE_SPEC)
        mujoco.mj_forward(self._model, self._data)
        self._step = int(state["step"])
        self._cmd = VelocityCommand(**state["cmd"])
        self._cmd_time = float(state["cmd_time"])
        self._tripped = bool(state["tripped"])
        self.rover._heading = float(state["heading"])
        self._rng.bit_generator.state = state["rng"]
        self._queue = collections.deque((float(d), Odometry(**o)) for d, o in state["queue"])
        self._last_delivery = float(state["last_delivery"])
        self.stats = dict(state["stats"])
        self._badqacc = int(state["badqacc"])


class InProcessLink(BaseLink):
    """A `BaseLink` to a `SimulatedBase` stepped in this process on its simulated clock.

    Deterministic: the same commands at the same link times give the same odometry. `show` and
    `report` keep the last markers and a bounded history of status records for inspection.
    """

    def __init__(self, base: SimulatedBase | None = None) -> None:
        self.base = base if base is not None else SimulatedBase()
        self._latest: Odometry | None = None
        self._closed = False
        self._killed = False
        self.markers: list[Cylinder] = []
        self.statuses: collections.deque[Status] = collections.deque(maxlen=256)
        self.sent: collections.deque[tuple[float, VelocityCommand]] = collections.deque(maxlen=4096)

    def now(self) -> float:
        return self.base.time

    def send(self, cmd: VelocityCommand) -> None:
        if not self.alive():
            raise LinkError("in-process link is down" + (" (killed)" if self._killed else
                                                         " (closed)"))
        self.base.command(cmd)
        self.sent.append((self.base.time, cmd))

    def latest(self) -> Odometry | None:
        if self.alive():
            for odom in self.base.deliver():
                self._latest = odom
        return self._latest

    def wait_until(self, t: float, timeout_wall: float = 5.0) -> bool:
        if not self.alive():
            return False  # the clock comes from the base: none while the link is down
        if t > self.base.time:
            self.base.advance_to(t)
        return True

    def show(self, cylinders: list[Cylinder]) -> None:
        self.markers = list(cylinders)

    def report(self, status: Status) -> None:
        self.statuses.append(status)

    def alive(self) -> bool:
        return not (self._closed or self._killed)

    def close(self) -> None:
        if self.alive():
            self.base.command(VelocityCommand.stop())
        self._closed = True

    # -- fault injection and snapshots ----------------------------------------------------------
    def kill(self) -> None:
        """The base process dies for the learner: no clock, no odometry, sends raise. The base
        itself can still be stepped (`base.advance_to`): its watchdog stops the wheels."""
        self._killed = True

    def save_state(self, path: str | Path) -> None:
        """Write the base's state and the last delivered odometry to `path` (atomically)."""
        state = self.base.get_state()
        meta = {k: v for k, v in state.items() if k != "mj"}
        meta["latest"] = asdict(self._latest) if self._latest is not None else None
        buf = io.BytesIO()
        np.savez(buf, mj=state["mj"], meta=np.frombuffer(json.dumps(meta).encode(), np.uint8))
        _atomic_write(Path(path), buf.getvalue())

    def load_state(self, path: str | Path) -> None:
        """Restore a `save_state` file (the base continues exactly where it was saved)."""
        with np.load(Path(path)) as data:
            meta = json.loads(bytes(data["meta"]).decode())
            mj = data["mj"].copy()
        latest = meta.pop("latest")
        meta["queue"] = [tuple(q) for q in meta["queue"]]
        self.base.set_state({**meta, "mj": mj})
        self._latest = Odometry(**latest) if latest is not None else None
