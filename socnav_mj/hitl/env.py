"""The HITL task: the simulated task's crowd and rules around a real (or stand-in) base.

`HitlEnv` is a gymnasium env with exactly `SocNavEnv`'s observation and action spaces and info
keys, so the shipped base policy and every adaptation method run on it unchanged. What differs is
where the robot lives: its state comes from the base's odometry over a `BaseLink`, and each
step is one control period (0.25 s) on the link's clock.

## The task

The same `SocialNavigation` hooks as the simulated task (`HitlTask` subclasses it): the crowd
(`Crowd`, the task's pedestrian model), the corridor re-entries, the swept collision test,
success, the convention and the reward of eq. (1) (`socnav_mj.rewards`), the observation and the
time limit. The robot is a `LinkRobot`: commands go to the link, state comes from odometry.

The scenario is generated from the episode seed exactly as the simulated task does
(`RandomState(seed)`), in the simulated task's coordinates, and every position is then scaled by
`[area] scale` (3/4) into the `width` x `length` area (6 m x 9 m, paper Sec. VI): the robot's
route becomes 6 m (start (0, -3), goal (0, +3) in the task frame), the corridor 10.5 m with its
pedestrians at |x| <= 0.19 m. Radii, the discomfort distance, the passing zone of the conventions,
pedestrian speeds and the robot's speed limit are physical and stay as they are; the generator is
given the radii divided by the scale, so that after scaling the pedestrians start CrowdNav's
spacing apart (0.8 m) as in simulation. The task frame sits in the base's odom frame through
`[area] start_pose` (`TaskFrame`): by default the base's power-on pose is the start, facing the
goal. Why 3/4: docs/hitl.md.

## One step (link clock)

1. The action (the same [-1, 1]^2 fraction of the maximum speed, here 0.5 m/s) becomes a
   body-frame command, plus a heading hold wz = `heading_gain` x heading error; the crowd steps.
2. The safety layer checks the command; it is sent.
3. The env waits for the next tick (t0 + k x 0.25 s) in slices of `check_interval`, running the
   safety checks at each (`socnav_mj.hitl.safety`).
4. At the tick, the newest odometry (with its stamp) is the robot's state; the task's
   `after_step` computes clearance, success, convention and reward.

The first tick is the first command: between `reset` and the first `step` the robot stands at
the start and the crowd is frozen, so a policy's start-up time costs nothing. A command that
goes out more than `max_command_delay` periods after its tick is a fault (`overrun`).

Markers (pedestrians green, the robot blue, the goal red) go out through `link.show`, the status
through `link.report`, and with a recorder every command, odometry sample, marker set and status
is written to the episode's MCAP file.

## Reset and episode end

`reset(seed)` draws the episode's scenario, then drives the robot back to its start pose and
heading over the link (proportional controller, pedestrians hidden; `[reset]` settings) and
raises `HitlFault` ("reset_failed") if it is not there within `[reset] timeout`. Termination:
collision, success, or leaving the area (`info["left_area"]`, the base is stopped); truncation:
the task's time limit. Every episode end commands zero velocity. A fault (stale odometry, link
down, a NaN action, a signal) stops the base, is recorded (`faults.jsonl`) and either ends the
episode with `info["fault"]` set (`on_fault="terminate"`) or raises `HitlFault`
(`on_fault="raise"`, what `socnav-mj hitl adapt` uses so that a void episode is never counted).

`close()` stops the base; it closes the link only if the env made it (`owns_link`), so the
training and the paired-base env of an adaptation run share one link.
"""

from __future__ import annotations

import contextlib
import copy
import csv
import dataclasses
import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium
import mujoco
import numpy as np
from gymnasium import spaces

from socnav_mj.crowd.scenarios import ROBOT_START, ROBOT_YAW, CorridorFlow, Scenario, generate
from socnav_mj.hitl.area import Area, TaskFrame, wrap
from socnav_mj.hitl.link import BaseLink, Cylinder, Odometry, Status, VelocityCommand
from socnav_mj.hitl.safety import SIGNALS, HitlFault, SafetyMonitor, SignalLatch, StopEvent
from socnav_mj.hitl.settings import HitlSettings, load_settings
from socnav_mj.robots.base import Robot, RobotState
from socnav_mj.suite.config import TaskConfig, load_config, validate
from socnav_mj.suite.socnav import SocialNavigation, action_array, build_physics

#: comparisons of link times allow this much float round-off [s]
EPS = 1e-6
PEDESTRIAN_RGBA = (0.1, 0.8, 0.1, 0.9)
ROBOT_RGBA = (0.1, 0.3, 0.9, 0.9)
GOAL_RGBA = (0.95, 0.25, 0.2, 0.6)
#: speed [m/s] the robot must reach for the first command's response latency
RESPONSE_SPEED = 0.05

TIMING_COLUMNS = [
    "episode", "role", "seed", "steps", "fault", "left_area", "reset_link_s", "reset_wall_s",
    "episode_link_s", "episode_wall_s", "period_wall_mean", "period_wall_max",
    "tick_late_max", "cmd_latency_mean", "cmd_latency_max", "odom_age_mean", "odom_age_max",
    "response_latency", "stops",
]


def hitl_task_config(task: str | TaskConfig, settings: HitlSettings) -> TaskConfig:
    """The simulated task's config as the HITL task runs it (scaled corridor, the base's speed).

    The corridor's flow (half length, lateral spread) is scaled, so re-entries happen at the
    scaled ends; the speed limit is the base's; the time limit is the task's unless the settings
    give one. The HITL geometry is recorded in `extras["hitl"]`.
    """
    sim = load_config(task) if not isinstance(task, TaskConfig) else task
    s = settings.area.scale
    scenario = copy.deepcopy(sim.scenario)
    if scenario["kind"] == "corridor":
        flow = dict(scenario.get("flow", {}))
        flow["half_length"] = flow.get("half_length", CorridorFlow.half_length) * s
        flow["lateral_spread"] = flow.get("lateral_spread", CorridorFlow.lateral_spread) * s
        scenario["flow"] = flow
    time_limit = settings.experiment.time_limit or sim.time_limit
    cfg = dataclasses.replace(
        sim, scenario=scenario, crowd=dict(sim.crowd), robot="mecanum", dynamics=None,
        max_speed=min(sim.max_speed, settings.robot.max_speed), time_limit=time_limit,
        pedestrian_speed=settings.crowd.pedestrian_speed or sim.pedestrian_speed,
        extras={**sim.extras, "hitl": {"scale": s, "area": [settings.area.width, settings.area.length],
                                       "start_pose": list(settings.area.start_pose)}},
    )
    validate(cfg)
    return cfg


@dataclass
class LinkRobot(Robot):
    """The robot as the task sees it on HITL: commands are kept for the link, state is set from
    odometry. Its MuJoCo model (the holonomic disc's scene) is a shadow for the task's mocap
    bodies and renderers; it is never stepped."""

    name: str = "link"
    scene_file: str = "scene_holonomic.xml"

    def bind(self, physics) -> None:
        super().bind(physics)
        self.command = np.zeros(2)
        self.start = (np.zeros(2), 0.0)
        self._state = RobotState(np.zeros(2), 0.0, np.zeros(2))

    def reset(self, physics, position: np.ndarray, yaw: float) -> None:
        """Record the start pose (the env drives the base there); no teleport."""
        super().reset(physics, position, yaw)
        self.start = (np.array(position, dtype=float), float(yaw))
        self._state = RobotState(np.array(position, dtype=float), float(yaw), np.zeros(2))
        self.command = np.zeros(2)

    def apply_command(self, physics, command: np.ndarray) -> None:
        self.command = np.array(command, dtype=float)

    def state(self, physics) -> RobotState:
        return RobotState(self._state.position.copy(), self._state.yaw, self._state.velocity.copy())

    def set_state(self, state: RobotState, physics) -> None:
        """The robot's state from odometry; also poses the shadow model (renderers)."""
        self._state = state
        qpos = self._qpos
        qpos[self._qx], qpos[self._qy], qpos[self._qyaw] = *state.position, state.yaw


class HitlTask(SocialNavigation):
    """`SocialNavigation` whose scenario is drawn in simulation coordinates and scaled."""

    def __init__(self, config: TaskConfig, robot: Robot, scale: float,
                 sim_config: TaskConfig, random=None) -> None:
        super().__init__(config, robot, random=random)
        self.scale = scale
        params = {k: v for k, v in sim_config.scenario.items()
                  if k not in ("kind", "num_pedestrians", "flow")}
        # radii / scale: after scaling, starts keep the physical spacing rules of the simulation
        params.update(ped_radius=sim_config.pedestrian_radius / scale,
                      robot_radius=sim_config.radius / scale,
                      discomfort_dist=sim_config.reward.discomfort_distance / scale)
        if sim_config.scenario["kind"] == "corridor":
            params["flow"] = CorridorFlow(**{"min_gap": self.spacing / scale,
                                             **sim_config.scenario.get("flow", {})})
        self._generation = params

    def generate_scenario(self) -> Scenario:
        sc = generate(self.config.scenario["kind"], self.random, self.num_pedestrians,
                      **self._generation)
        s = self.scale
        return Scenario(sc.kind, sc.ped_starts * s, sc.ped_goals * s, sc.robot_start * s,
                        sc.robot_goal * s, sc.robot_yaw)


class _EpisodeTiming:
    """The timing of one episode: control periods (wall), lateness, latencies (link clock)."""

    def __init__(self) -> None:
        self.period_wall: list[float] = []
        self.tick_late: list[float] = []
        self.cmd_latency: list[float] = []
        self.odom_age: list[float] = []
        self.response_latency: float | None = None
        self.first_cmd: tuple[float, float] | None = None  # (link time, commanded speed)
        self.reset_link = self.reset_wall = 0.0
        self.start_link: float | None = None
        self.start_wall: float | None = None
        self.last_wall = 0.0

    def row(self, **fields: Any) -> dict[str, Any]:
        def stat(values: list[float], fn) -> float | str:
            return round(float(fn(values)), 6) if values else ""

        return {
            **fields,
            "reset_link_s": round(self.reset_link, 6), "reset_wall_s": round(self.reset_wall, 6),
            "period_wall_mean": stat(self.period_wall, np.mean),
            "period_wall_max": stat(self.period_wall, np.max),
            "tick_late_max": stat(self.tick_late, np.max),
            "cmd_latency_mean": stat(self.cmd_latency, np.mean),
            "cmd_latency_max": stat(self.cmd_latency, np.max),
            "odom_age_mean": stat(self.odom_age, np.mean),
            "odom_age_max": stat(self.odom_age, np.max),
            "response_latency": "" if self.response_latency is None
            else round(self.response_latency, 6),
        }


class HitlEnv(gymnasium.Env):
    """One socnav_mj task on a base over a link (see the module docstring).

    Args:
        task: a task name or id as for `SocNavEnv` (e.g. "Corridor5KeepLeft").
        link: the `BaseLink`; None builds an `InProcessLink` to a fresh stand-in base (then
            owned and closed by the env).
        settings: `HitlSettings` (default: `baselines/hitl.toml`).
        on_fault: "terminate" (end the episode with `info["fault"]`) or "raise" (`HitlFault`).
        log_dir: where `faults.jsonl`, `link_timing.csv` and recordings go (None: nowhere).
        role: a label for logs and recordings ("train", "base").
        episode_of: episode number of a reset seed (default: a counter from 0).
        record: write every episode to `<log_dir>/recordings/<role>_<episode>.mcap`.
        on_episode_end: called with (env, episode, info) after each episode's end (snapshots).
        owns_link: close the link on `close()`.
        signals: the SIGINT/SIGTERM latch the safety checks read (installed at each reset).
        render_mode: "rgb_array" for `render()`: the task as `SocNavEnv` draws it, top-down (the
            virtual crowd and the robot where odometry puts it, with trails), in the task frame.
        render_size: (width, height) of rendered frames in pixels.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(
        self,
        task: str = "Corridor5KeepLeft",
        link: BaseLink | None = None,
        settings: HitlSettings | None = None,
        *,
        on_fault: str = "terminate",
        log_dir: str | Path | None = None,
        role: str = "hitl",
        episode_of: Callable[[int | None], int] | None = None,
        record: bool = False,
        on_episode_end: Callable[[HitlEnv, int, dict], None] | None = None,
        owns_link: bool = False,
        signals: SignalLatch = SIGNALS,
        render_mode: str | None = None,
        render_size: tuple[int, int] = (480, 480),
    ) -> None:
        if on_fault not in ("terminate", "raise"):
            raise ValueError(f"on_fault must be 'terminate' or 'raise', got {on_fault!r}")
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode, self.render_size = render_mode, render_size
        self._renderer = None
        self.settings = settings = settings or load_settings()
        if link is None:
            from socnav_mj.hitl.sim import BaseConfig, InProcessLink, SimulatedBase

            link = InProcessLink(SimulatedBase(BaseConfig.from_settings(
                settings.standin, start=settings.area.start_pose)))
            owns_link = True
        self.link, self.owns_link = link, owns_link
        self.sim_config = load_config(task)
        self.config = config = hitl_task_config(self.sim_config, settings)
        scale = settings.area.scale
        self.robot = LinkRobot(radius=config.radius, dynamics={"max_speed": settings.robot.max_speed})
        self.physics = build_physics(self.robot, config.num_pedestrians, config.pedestrian_radius)
        self.task = HitlTask(config, self.robot, scale, self.sim_config)
        self.frame = TaskFrame.from_start(settings.area.start_pose,
                                          (float(ROBOT_START[0] * scale), float(ROBOT_START[1] * scale)),
                                          ROBOT_YAW)
        self.area = Area(settings.area.width, settings.area.length)
        for what, point in (("start", ROBOT_START), ("goal", -ROBOT_START)):
            x, y = point * scale
            if not self.area.contains(x, y, config.radius):
                raise ValueError(
                    f"[area] scale {scale}: the robot's {what} ({x:.2f}, {y:.2f}) m does not fit "
                    f"in the {self.area.width:g} m x {self.area.length:g} m area")
        self.control_dt = config.control_dt
        sf = settings.safety
        self.safety = SafetyMonitor(
            link, control_dt=self.control_dt, stale_periods=sf.stale_periods,
            check_interval=sf.check_interval, max_speed=settings.robot.max_speed,
            max_yaw_rate=settings.robot.max_yaw_rate, frame=self.frame, area=self.area,
            radius=config.radius, stop_speed=sf.stop_speed, stop_timeout=sf.stop_timeout,
            signals=signals)
        self.safety.on_send = self._on_send
        self.signals = signals
        self.on_fault = on_fault
        self.log_dir = Path(log_dir) if log_dir is not None else None
        self.role = role
        self._count = 0
        self._episode_of = episode_of or self._next_count
        self.record = record
        self.on_episode_end = on_episode_end
        slots = self.task.num_slots
        self.observation_space = spaces.Dict({
            "robot": spaces.Box(-np.inf, np.inf, (5,), np.float32),
            "pedestrians": spaces.Box(-np.inf, np.inf, (slots, 4), np.float32),
            "mask": spaces.Box(0.0, 1.0, (slots,), np.float32),
        })
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self._episode_over = True
        self._episode = -1
        self._seed: int | None = None
        self._recorder = None
        self._timing = _EpisodeTiming()
        self._tick = 0.0
        self._last_odom_stamp = -math.inf
        self._fault: StopEvent | None = None
        self._left_area = False
        self.last_reset: dict[str, float] = {}
        self._warm_up_crowd()

    def _warm_up_crowd(self) -> None:
        """One throwaway crowd step, so the crowd's compiled kernel is built now and not during
        the first control period of the first episode (seconds on a cold cache)."""
        n = self.config.num_pedestrians
        if not n:
            return
        starts = np.stack([np.arange(n, dtype=float), np.zeros(n)], axis=1)
        self.task.crowd.reset(starts, starts + np.array([0.0, 5.0]))
        self.task.crowd.step(self.control_dt, np.array([0.0, -3.0]), np.zeros(2))

    def _next_count(self, seed: int | None) -> int:
        self._count += 1
        return self._count - 1

    # -- observation and markers ----------------------------------------------------------------
    def _obs(self) -> dict[str, np.ndarray]:
        robot, peds, mask = self.task.observe(self.physics)
        return {"robot": robot, "pedestrians": peds, "mask": mask}

    def _info(self, odom: Odometry | None = None) -> dict[str, Any]:
        info = self.task.info()
        info["left_area"] = self._left_area
        info["fault"] = self._fault.reason if self._fault is not None else None
        info["odom_age"] = (self.link.now() - odom.stamp) if odom is not None else math.nan
        return info

    def _markers(self, odom: Odometry | None, pedestrians: bool = True) -> list[Cylinder]:
        out = []
        if pedestrians:
            r = self.task.crowd.ped_radius
            for x, y in self.task.crowd.positions:
                ox, oy = self.frame.to_odom(float(x), float(y))
                out.append(Cylinder(ox, oy, r, rgba=PEDESTRIAN_RGBA))
            gx, gy = self.frame.to_odom(*(float(v) for v in self.task.scenario.robot_goal))
            out.append(Cylinder(gx, gy, self.config.radius, height=0.01, rgba=GOAL_RGBA))
        if odom is not None:
            out.append(Cylinder(odom.x, odom.y, self.config.radius, height=0.5, rgba=ROBOT_RGBA))
        return out

    def _publish(self, state: str, odom: Odometry | None, pedestrians: bool = True,
                 detail: str = "") -> None:
        now = self.link.now()
        markers = self._markers(odom, pedestrians)
        status = Status(now, state, self._episode, detail,
                        {"step": float(getattr(self.task, "step_count", 0)),
                         "nav_time": float(getattr(self.task, "nav_time", 0.0))})
        with contextlib.suppress(Exception):  # markers and status never stop the robot
            self.link.show(markers)
            self.link.report(status)
        if self._recorder is not None:
            self._recorder.markers(now, markers)
            self._recorder.status(status)

    def _record_odometry(self, odom: Odometry | None) -> None:
        if odom is not None and odom.stamp > self._last_odom_stamp:
            self._last_odom_stamp = odom.stamp
            if self._recorder is not None:
                self._recorder.odometry(odom)

    def _send(self, cmd: VelocityCommand) -> None:
        self.safety.send(cmd)

    def _on_send(self, t: float, cmd: VelocityCommand) -> None:
        """Every command that went out (the safety layer's stops too) goes into the recording."""
        if self._recorder is not None:
            self._recorder.command(t, cmd)

    # -- gymnasium API ----------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if not self._episode_over:  # an episode left running: stop the base before anything
            self.safety.stop_now()
            self._close_recorder()
        self.signals.install()
        self._seed = seed
        if seed is not None:
            self.task._random = np.random.RandomState(seed)
        self._episode = int(self._episode_of(seed))
        self._fault, self._left_area = None, False
        self._timing = _EpisodeTiming()
        self.safety.rearm()  # raises HitlFault while a signal is pending
        with self.physics.reset_context():
            self.task.initialize_episode(self.physics)
        wall0, link0 = time.perf_counter(), self.link.now()
        try:
            self._drive_back()
        except HitlFault as fault:
            self._log_fault(fault.event)
            self._report_fault(fault.event)
            self._write_timing(fault=fault.reason)
            raise
        except BaseException as exc:
            reason = "signal" if self.signals.received is not None else "exception"
            event = self.safety.stop_now(reason, f"{type(exc).__name__}: {exc} (during the reset)")
            self._tag(event)
            self._log_fault(event)
            raise
        self._timing.reset_link = self.link.now() - link0
        self._timing.reset_wall = time.perf_counter() - wall0
        odom = self.link.latest()
        self.robot.set_state(self.frame.robot_state(odom), self.physics)
        self.task.robot_state = self.robot.state(self.physics)
        if self._renderer is not None:
            self._renderer.reset()
        self._tick = self.link.now()
        self._timing.start_link = self._tick
        self._timing.start_wall = self._timing.last_wall = time.perf_counter()
        self.last_reset = {"link_s": self._timing.reset_link, "wall_s": self._timing.reset_wall}
        self._open_recorder()
        self._record_odometry(odom)
        self._episode_over = False
        self._publish("episode", odom)
        return self._obs(), self._info(odom)

    def step(self, action):
        if self._episode_over:
            raise RuntimeError("the episode is over (terminated or truncated): call reset() first")
        try:
            return self._step(action)
        except HitlFault:
            raise
        except BaseException as exc:  # any error, KeyboardInterrupt, SystemExit: stop the base
            reason = "signal" if self.signals.received is not None else "exception"
            event = self.safety.stop_now(reason, f"{type(exc).__name__}: {exc}")
            self._tag(event)
            self._fault = event
            self._episode_over = True
            self._log_fault(event)
            self._write_timing(fault=reason)
            self._close_recorder(fault=reason)
            raise

    def _step(self, action):
        task, link, timing = self.task, self.link, self._timing
        a = action_array(action)
        if not np.all(np.isfinite(a)):
            return self._on_fault("bad_command", f"action {a.tolist()} is not finite (NaN or inf)")
        if task.step_count == 0:
            # the episode's clock starts with its first command: until then the robot is at rest
            # and the crowd frozen, so the reset's observation holds however long the policy took
            self._tick = timing.start_link = link.now()
            timing.last_wall = time.perf_counter()
        task.before_step(a, self.physics)  # clip and scale to the base's speed, step the crowd
        yaw_err = wrap(self.robot.start[1] - task.robot_state.yaw)
        rs = self.settings.robot
        wz = float(np.clip(rs.heading_gain * yaw_err, -rs.max_yaw_rate, rs.max_yaw_rate))
        cmd = VelocityCommand(float(self.robot.command[0]), float(self.robot.command[1]), wz)
        reason = self.safety.command_fault(cmd)
        if reason is not None:
            return self._on_fault("bad_command", reason)
        late = link.now() - self._tick
        if late > self.settings.safety.max_command_delay * self.control_dt:
            return self._on_fault("overrun", (
                f"the command for the tick at {self._tick:.3f} s was ready {late:.3f} s late: the "
                f"learner missed a control period (time scale too high, or a stall); not sent"))
        try:
            self._send(cmd)
        except Exception as exc:  # LinkError, or a link that refuses the command
            return self._on_fault("link_down", f"sending the command failed: {exc}")
        t_sent = link.now()
        timing.cmd_latency.append(t_sent - self._tick)
        if timing.first_cmd is None:
            timing.first_cmd = (t_sent, math.hypot(cmd.vx, cmd.vy))
        next_tick = self._tick + self.control_dt
        stopped = None
        while link.now() < next_tick - EPS:
            target = min(next_tick, link.now() + self.safety.check_interval)
            if not link.wait_until(target, timeout_wall=self.safety.clock_timeout_wall):
                return self._on_fault(
                    "link_down", f"the link clock stalled for {self.safety.clock_timeout_wall:.2f} "
                                 f"s of wall time at {link.now():.3f} s")
            found = self.safety.check(link.now())
            odom = link.latest()
            self._record_odometry(odom)
            self._response(odom)
            if found is None:
                continue
            if found[0] == "left_area":
                stopped = self.safety.stop(*found)
                self._tag(stopped)
                break
            return self._on_fault(*found)
        now = link.now()
        timing.tick_late.append(max(0.0, now - next_tick))
        wall = time.perf_counter()
        timing.period_wall.append(wall - timing.last_wall)
        timing.last_wall = wall
        self._tick = next_tick
        odom = link.latest()
        self._record_odometry(odom)
        timing.odom_age.append(now - odom.stamp)
        self.robot.set_state(self.frame.robot_state(odom), self.physics)
        task.after_step(self.physics)
        position = task.robot_state.position
        if stopped is None and not self.area.contains(*position, self.config.radius):
            stopped = self.safety.stop("left_area", f"robot at task ({position[0]:.2f}, "
                                                    f"{position[1]:.2f}) m left the area")
            self._tag(stopped)
        self._left_area = stopped is not None
        terminated = bool(task.collision or task.success or self._left_area)
        truncated = bool(task.timeout) and not terminated
        info = self._info(odom)
        if terminated or truncated:
            self._end_episode(info)
        state = "episode" if not self._episode_over else "stopped" if self._left_area else "idle"
        self._publish(state, odom)
        if self._renderer is not None:
            self._renderer.record()
        return self._obs(), float(task.reward), terminated, truncated, info

    def _response(self, odom: Odometry | None) -> None:
        """The first command's response latency: from sending it to seeing the robot move."""
        timing = self._timing
        if timing.response_latency is not None or timing.first_cmd is None or odom is None:
            return
        t_cmd, speed = timing.first_cmd
        if speed >= 2 * RESPONSE_SPEED and odom.stamp >= t_cmd and \
                math.hypot(odom.vx, odom.vy) >= RESPONSE_SPEED:
            timing.response_latency = self.link.now() - t_cmd

    def _tag(self, event: StopEvent) -> None:
        event.episode, event.role = self._episode, self.role

    def _end_episode(self, info: dict[str, Any]) -> None:
        self._episode_over = True
        with contextlib.suppress(Exception):
            if self.link.alive():
                self.safety.send(VelocityCommand.stop())  # every episode ends with the base stopped
        self.safety.latched = True
        self._write_timing(fault=info.get("fault") or "")
        self._close_recorder(fault=info.get("fault"))
        if self.on_episode_end is not None:
            self.on_episode_end(self, self._episode, info)

    def _on_fault(self, reason: str, detail: str):
        event = self.safety.stop(reason, detail)
        self._tag(event)
        self._fault = event
        self._log_fault(event)
        self._report_fault(event)
        info = self._info(self.link.latest() if self.link.alive() else None)
        info.update(is_success=False, collision=False, timeout=False)
        self._episode_over = True
        self._write_timing(fault=reason)
        self._close_recorder(fault=reason)
        if self.on_fault == "raise":
            raise HitlFault(event, f"HITL fault in episode {self._episode} ({self.role}, seed "
                                   f"{self._seed}) at step {self.task.step_count}: {reason}: "
                                   f"{detail}")
        return self._obs(), 0.0, True, False, info

    def _report_fault(self, event: StopEvent) -> None:
        """The fault on the status topic (an operator's RViz2/Foxglove shows why it stopped)."""
        with contextlib.suppress(Exception):
            if self.link.alive():
                self.link.report(Status(self.link.now(), "fault", self._episode,
                                        f"{event.reason}: {event.detail}"))

    # -- the drive-back ---------------------------------------------------------------------------
    def _drive_back(self) -> None:
        """Drive the robot to the start pose and heading (task frame) and stop it there."""
        rs, rob = self.settings.reset, self.settings.robot
        link, safety = self.link, self.safety
        (sx, sy), syaw = self.robot.start
        t_begin = link.now()
        deadline = t_begin + rs.timeout
        next_t = t_begin
        detail = ""
        self._publish("reset", link.latest(), pedestrians=False)
        while True:
            found = safety.check(link.now(), area=False)  # the drive-back may start outside
            if found is not None:
                event = safety.stop(*found)
                self._tag(event)
                raise HitlFault(event, f"HITL fault while driving back to the start of episode "
                                       f"{self._episode}: {found[0]}: {found[1]}")
            odom = link.latest()
            if odom is not None and link.now() >= next_t - EPS:
                state = self.frame.robot_state(odom)
                ex, ey = sx - state.position[0], sy - state.position[1]
                dist = math.hypot(ex, ey)
                yaw_err = wrap(syaw - state.yaw)
                speed = float(np.hypot(*state.velocity))
                detail = (f"{dist:.3f} m and {yaw_err:+.3f} rad from the start pose, moving at "
                          f"{speed:.3f} m/s")
                if dist <= rs.position_tolerance and abs(yaw_err) <= rs.yaw_tolerance and \
                        speed <= rs.speed_tolerance:
                    safety.send(VelocityCommand.stop())
                    return
                if link.now() > deadline:
                    event = safety.stop("reset_failed", detail)
                    self._tag(event)
                    raise HitlFault(event, f"could not drive the robot back to the start of "
                                           f"episode {self._episode} within {rs.timeout:g} s: "
                                           f"still {detail}")
                vx, vy = rs.gain * ex, rs.gain * ey
                v = math.hypot(vx, vy)
                if v > rob.max_speed:
                    vx, vy = vx * rob.max_speed / v, vy * rob.max_speed / v
                c, s = math.cos(state.yaw), math.sin(state.yaw)
                wz = float(np.clip(rs.gain * yaw_err, -rob.max_yaw_rate, rob.max_yaw_rate))
                try:
                    safety.send(VelocityCommand(c * vx + s * vy, -s * vx + c * vy, wz))
                except Exception as exc:  # noqa: BLE001 - a link that refuses: a fault
                    event = safety.stop("link_down", f"sending failed: {exc}")
                    self._tag(event)
                    raise HitlFault(event) from exc
                self._publish("reset", odom, pedestrians=False, detail=detail)
                next_t += rs.period
            target = min(next_t, link.now() + safety.check_interval)
            if not link.wait_until(max(target, link.now()), timeout_wall=safety.clock_timeout_wall):
                event = safety.stop("link_down", "the link clock stalled during the drive-back")
                self._tag(event)
                raise HitlFault(event)
            if odom is None and link.now() >= next_t - EPS:
                next_t = link.now() + rs.period

    # -- logs -------------------------------------------------------------------------------------
    def _log_fault(self, event: StopEvent) -> None:
        if self.log_dir is None:
            return
        self.log_dir.mkdir(parents=True, exist_ok=True)
        record = event.to_dict() | {"seed": self._seed, "step": int(getattr(self.task, "step_count", 0))}
        with open(self.log_dir / "faults.jsonl", "a") as f:
            f.write(json.dumps(record) + "\n")

    def _write_timing(self, fault: str = "") -> None:
        if self.log_dir is None:
            return
        self.log_dir.mkdir(parents=True, exist_ok=True)
        path = self.log_dir / "link_timing.csv"
        t = self._timing
        now = self.link.now()
        row = t.row(episode=self._episode, role=self.role, seed=self._seed,
                    steps=int(getattr(self.task, "step_count", 0)), fault=fault or "",
                    left_area=int(self._left_area),
                    episode_link_s="" if t.start_link is None else round(now - t.start_link, 6),
                    episode_wall_s="" if t.start_wall is None
                    else round(time.perf_counter() - t.start_wall, 6), stops=len([e for e in self.safety.events
                                        if e.episode == self._episode and e.role == self.role]))
        new = not path.exists()
        with open(path, "a", newline="") as f:
            writer = csv.DictWriter(f, TIMING_COLUMNS)
            if new:
                writer.writeheader()
            writer.writerow(row)

    def _open_recorder(self) -> None:
        if not self.record:
            return
        if self.log_dir is None:
            raise ValueError("record=True needs a log_dir for the recordings")
        from socnav_mj.hitl.recording import EpisodeRecorder

        folder = self.log_dir / "recordings"
        folder.mkdir(parents=True, exist_ok=True)
        meta = {"task": self.config.name, "role": self.role, "episode": self._episode,
                "seed": self._seed, "scale": self.settings.area.scale}
        self._recorder = EpisodeRecorder(folder / f"{self.role}_{self._episode:05d}.mcap",
                                         metadata=meta, overwrite=True)

    def _close_recorder(self, fault: str | None = None) -> None:
        rec, self._recorder = self._recorder, None
        if rec is None:
            return
        with contextlib.suppress(Exception):
            if fault:
                rec.status(Status(self.link.now(), "fault", self._episode, fault))
            rec.close()
            if fault:  # a void episode keeps its recording, under a name that says so
                rec.path.replace(rec.path.with_name(rec.path.stem + f"_fault_{fault}.mcap"))

    def render(self):
        """A top-down frame of the task (render_mode "rgb_array"; None otherwise)."""
        if self.render_mode != "rgb_array":
            return None
        if self._renderer is None:
            from socnav_mj.eval.video import TopDownRenderer

            a = self.settings.area  # the floor, and a corridor's pedestrians turning round past it
            ends = self.config.scenario.get("flow", {}).get("half_length", 0.0)
            span = max(a.length, 2.0 * ends) + 1.0
            self._renderer = TopDownRenderer(self, *self.render_size, floor=(a.width, a.length),
                                             view_height=span)
        mujoco.mj_kinematics(self.physics.model.ptr, self.physics.data.ptr)  # the shadow is never stepped
        return self._renderer.render()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        if not self._episode_over:
            self._close_recorder()
        self.safety.stop_now()
        self._episode_over = True
        if self.owns_link:
            self.link.close()
        super().close()
