"""The social-navigation Task and Physics, in dm_control's suite style.

One `SocialNavigation` task serves every scenario, robot and convention: the scenario, crowd
model, robot and reward terms come from the task's TOML (`tasks/`), and the robot is a
swappable part (`socnav_mj.robots`). One control step (dt = 0.25 s):

1. `before_step`: check the action, scale it to a velocity command (clipped to the maximum
   speed), hand it to the robot (holonomic servos or mecanum IK), and advance the crowd by dt
   (the pedestrians move during the same step as the robot).
2. `physics.step(n_substeps)`: MuJoCo integrates the robot.
3. `after_step`: swept robot-pedestrian clearance over the step (CrowdNav's test, see
   `rewards.swept_clearance`), corridor re-entries, mocap poses for rendering, success,
   collision, convention and reward (eq. 1).

The per-pedestrian parts of steps 3 and of `observe` run as two compiled calls
(`socnav_mj.suite._step_jit`) that round exactly as the numpy definitions in `rewards`, so no
step loops over pedestrians in Python.

Pedestrians are mocap cylinders with no contacts: collision is geometric, as in CrowdNav, so a
collision ends the episode rather than pushing the robot.
"""

from __future__ import annotations

import collections
import math

import mujoco
import numpy as np
from dm_control import mujoco as dm_mujoco
from dm_control.mujoco import wrapper as dm_wrapper
from dm_control.rl import control
from dm_control.suite import base
from dm_env import specs

from socnav_mj.crowd.pedestrians import Crowd
from socnav_mj.crowd.scenarios import CorridorFlow, Scenario, generate, min_spacing
from socnav_mj.rewards import convention_violated, navigation_reward
from socnav_mj.robots import Robot, make_robot
from socnav_mj.suite.config import TaskConfig

#: distinct pedestrian colours (tab10 without the robot's blue and the goal's red), for plots and videos
PEDESTRIAN_COLORS = np.array(
    [
        [0.17, 0.63, 0.17],
        [1.00, 0.50, 0.05],
        [0.58, 0.40, 0.74],
        [0.55, 0.34, 0.29],
        [0.89, 0.47, 0.76],
        [0.50, 0.50, 0.50],
        [0.74, 0.74, 0.13],
        [0.09, 0.75, 0.81],
    ]
)


# Reflection across the robot's x axis (left <-> right): sign of each observation/action component.
# Robot (goal x, goal y, goal heading, velocity x, velocity y), pedestrian (dx, dy, dvx, dvy), action
# (vx, vy), all in the robot frame. In Square30 and Circle15 a scene and its mirror image are equally
# likely (random positions, no walls; ORCA itself has no side rule) and earn the same reward, so a mirrored
# successful (observation, action) pair is as good a demonstration as the original; the corridor
# conventions (keep left/right, designated area) are what break the symmetry there.
ROBOT_MIRROR_SIGNS = (1.0, -1.0, -1.0, 1.0, -1.0)
PEDESTRIAN_MIRROR_SIGNS = (1.0, -1.0, 1.0, -1.0)
ACTION_MIRROR_SIGNS = (1.0, -1.0)


def _flip(x, signs):
    """x * signs on the last axis, for numpy arrays and torch tensors alike (dtype kept)."""
    if isinstance(x, np.ndarray):
        return x * np.asarray(signs, dtype=x.dtype)
    return x * x.new_tensor(signs)  # a tensor's own constructor: same dtype and device, no torch import


def mirror_observation(obs):
    """The robot-frame observation of the scene reflected across the robot's heading (left <-> right).

    Works on single observations and batches, numpy or torch; the mask is unchanged.
    """
    return {"robot": _flip(obs["robot"], ROBOT_MIRROR_SIGNS),
            "pedestrians": _flip(obs["pedestrians"], PEDESTRIAN_MIRROR_SIGNS),
            "mask": obs["mask"].copy() if isinstance(obs["mask"], np.ndarray) else obs["mask"].clone()}  # fmt: skip


def mirror_action(action):
    """A robot-frame velocity command reflected across the robot's heading (lateral part negated)."""
    return _flip(action, ACTION_MIRROR_SIGNS)


class Physics(dm_mujoco.Physics):
    """MuJoCo physics of one scene: a robot, `num_pedestrians` mocap cylinders and a goal."""

    def goal_position(self) -> np.ndarray:
        return self.named.data.mocap_pos["goal"][:2].copy()


def build_physics(robot: Robot, num_pedestrians: int, pedestrian_radius: float | None = None) -> Physics:
    """Compile the robot's scene with `num_pedestrians` named mocap pedestrians.

    The cylinders are drawn at `pedestrian_radius` (default: the asset's 0.3 m), so a video shows
    the radius the collision check uses.
    """
    spec = mujoco.MjSpec.from_file(str(robot.scene_path))
    robot.configure_spec(spec)
    default = spec.find_default("pedestrian")
    for i in range(num_pedestrians):
        body = spec.worldbody.add_body(name=f"pedestrian_{i}", mocap=True)
        rgba = [*PEDESTRIAN_COLORS[i % len(PEDESTRIAN_COLORS)], 1.0]
        geom = body.add_geom(default, name=f"pedestrian_{i}", rgba=rgba)
        if pedestrian_radius is not None:
            geom.size[0] = pedestrian_radius
    model = spec.compile()
    physics = Physics.from_model(dm_wrapper.MjModel(model))
    robot.bind(physics)
    return physics


_FLOAT_DTYPES = (np.dtype(np.float32), np.dtype(np.float64))


def action_array(action) -> np.ndarray:
    """The action as a float64 array of shape (2,), or a ValueError naming what is wrong with it
    (finiteness is the caller's: the simulated task refuses NaN, the HITL task stops the base)."""
    try:
        a = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"action must be a numeric array of shape (2,), got {action!r}") from exc
    if a.shape != (2,):
        raise ValueError(f"action must have shape (2,), got shape {a.shape}")
    return a


def _check_action(action) -> tuple[float, float]:
    """The action as two finite floats, or a ValueError that says what is wrong with it."""
    if type(action) is np.ndarray and action.shape == (2,) and action.dtype in _FLOAT_DTYPES:
        ax, ay = action.tolist()  # the common case: exact, without a float64 copy
        if math.isfinite(ax) and math.isfinite(ay):
            return ax, ay
    a = action_array(action)
    ax, ay = float(a[0]), float(a[1])
    if not (math.isfinite(ax) and math.isfinite(ay)):
        raise ValueError(f"action must be finite, got {[ax, ay]} (NaN or inf)")
    return ax, ay


class SocialNavigation(base.Task):
    """Reach the goal 8 m away among pedestrians, under the task's social convention.

    `socnav_mj.suite.load(name, **overrides)` wraps it in a dm_control `control.Environment`;
    `socnav_mj.gym.SocNavEnv` documents the same task in full.

    - Observation (float32, robot frame, x along the heading): `robot` (5,) goal x, y [m], goal
      bearing [rad], velocity x, y [m/s]; `pedestrians` (slots, 4) relative position [m] and
      velocity [m/s] of each pedestrian; `mask` (slots,) 1 for a pedestrian row, 0 for padding.
    - Action: `BoundedArray` (2,) in [-1, 1], the robot-frame velocity command as a fraction
      of the maximum speed (clipped to that speed's disc).
    - Reward: eq. (1) of the paper (collision -0.25, discomfort within 0.2 m, +1 at the goal)
      plus the convention penalty on each violating step; see `socnav_mj.rewards`.
    - Start: robot at rest at (0, -4) facing its goal (0, +4); pedestrians from the scenario
      generator, seeded by the task's `random`.
    - End: a collision or success ends the episode with discount 0; the time limit (30 s)
      ends it with discount 1 (a truncation).
    - Version history: v1, CrowdNav-exact ORCA pedestrians; v0, initial version (navground's
      ORCA pedestrians; see `socnav_mj.gym.SocNavEnv`).
    """

    def __init__(self, config: TaskConfig, robot: Robot, random=None) -> None:
        super().__init__(random=random)
        self.config = config
        self.robot = robot
        self.num_pedestrians = config.num_pedestrians
        self.num_slots = max(self.num_pedestrians, 1)  # observation rows (>= 1, masked if empty)
        self.max_speed = min(config.max_speed, float(robot.dynamics.get("max_speed", math.inf)))
        self.control_dt = config.control_dt
        self.reward_config = config.reward
        crowd = config.crowd
        self.crowd = Crowd(
            model=crowd.get("model", "orca"),
            ped_radius=config.pedestrian_radius,
            v_pref=config.pedestrian_speed,
            robot_visible=bool(crowd.get("robot_visible", False)),
            robot_radius=config.radius,
        )
        # The task's radii and discomfort distance set every spacing rule: the generators'
        # rejection distance and the corridor re-entry gap (unless the task gives its own).
        radii = {
            "ped_radius": config.pedestrian_radius,
            "robot_radius": config.radius,
            "discomfort_dist": config.reward.discomfort_distance,
        }
        self.spacing = min_spacing(**radii)
        self.flow = (
            CorridorFlow(**{"min_gap": self.spacing, **config.scenario.get("flow", {})})
            if config.scenario["kind"] == "corridor"
            else None
        )
        self._scenario_params = {
            k: v for k, v in config.scenario.items() if k not in ("kind", "num_pedestrians", "flow")
        }
        self._scenario_params.update(radii)
        if self.flow is not None:
            self._scenario_params["flow"] = self.flow
        self.scenario: Scenario | None = None
        self._ped_ids: np.ndarray | None = None
        self._rotation = np.zeros((4, 4))
        self._ones = np.ones(self.num_slots, dtype=np.float32)
        # Fixed per task: the collision distance, the keep-side code and the corridor arrival
        # test of the compiled step geometry (numba; imported here, compiled once and cached).
        from socnav_mj.suite import _step_jit

        self._step_geometry = _step_jit.step_geometry
        self._observe_pedestrians = _step_jit.observe_pedestrians
        self._radii_sum = config.radius + self.crowd.ped_radius
        reward = config.reward
        self._convention_code = _step_jit.CONVENTION_CODES[reward.convention]
        self._passing = (reward.passing_longitudinal, reward.passing_lateral)
        self._arrive_tolerance = self.flow.arrive_tolerance if self.flow is not None else -1.0
        self._arrived = np.zeros(self.num_pedestrians, dtype=np.bool_)

    # -- dm_control Task API --------------------------------------------------------------
    def action_spec(self, physics) -> specs.BoundedArray:
        return specs.BoundedArray(
            (2,), np.float32, -1.0, 1.0, name="velocity_command (robot frame, x max_speed)"
        )

    def observation_spec(self, physics) -> collections.OrderedDict:
        return collections.OrderedDict(
            robot=specs.Array((5,), np.float32, name="robot"),
            pedestrians=specs.Array((self.num_slots, 4), np.float32, name="pedestrians"),
            mask=specs.BoundedArray((self.num_slots,), np.float32, 0.0, 1.0, name="mask"),
        )

    def generate_scenario(self) -> Scenario:
        """This episode's layout, drawn from the task's `random` (the HITL task scales it)."""
        return generate(
            self.config.scenario["kind"], self.random, self.num_pedestrians, **self._scenario_params
        )

    def initialize_episode(self, physics) -> None:
        cfg = self.config
        self.scenario = self.generate_scenario()
        sc = self.scenario
        self.robot.reset(physics, sc.robot_start, sc.robot_yaw)
        physics.named.data.mocap_pos["goal"][:2] = sc.robot_goal
        self.crowd.reset(sc.ped_starts, sc.ped_goals)
        if self._ped_ids is None:
            self._ped_ids = np.array(
                [physics.model.name2id(f"pedestrian_{i}", "body") for i in range(self.num_pedestrians)],
                dtype=int,
            )
            rows = physics.model.body_mocapid[self._ped_ids]
            # pedestrian bodies are added in order, so their mocap rows are one contiguous slice
            contiguous = len(rows) and np.array_equal(rows, np.arange(rows[0], rows[0] + len(rows)))
            self._mocap_rows = slice(int(rows[0]), int(rows[0]) + len(rows)) if contiguous else rows
            self._mocap_row_ids = np.asarray(rows, dtype=np.int64)  # for the compiled step
            self._mocap_pos = physics.data.mocap_pos
        self._directions = np.sign(sc.ped_goals[:, 1] - sc.ped_starts[:, 1])
        self._write_mocap(physics)
        self.robot_state = self.robot.state(physics)
        self.step_count = 0
        self.nav_time = 0.0
        self.success = False
        self.collision = False
        self.timeout = False
        self.violation = False
        self.min_clearance = float(
            np.min(np.linalg.norm(sc.ped_starts - sc.robot_start, axis=1), initial=np.inf)
            - (cfg.radius + self.crowd.ped_radius)
        )
        self.reward = 0.0

    def before_step(self, action, physics) -> None:
        ax, ay = _check_action(action)
        vmax = self.max_speed
        cx, cy = min(max(ax, -1.0), 1.0) * vmax, min(max(ay, -1.0), 1.0) * vmax
        speed = math.hypot(cx, cy)
        if speed > vmax:
            cx, cy = cx * vmax / speed, cy * vmax / speed
        command = np.array((cx, cy))
        self.command = command
        state = self.robot_state
        self._robot_start = state.position
        # Crowd.step binds new position arrays (a teleport writes in place, but only after the
        # clearance below has used these), so the start positions need no copy.
        self._ped_start = self.crowd.positions
        self.robot.apply_command(physics, command)
        self.crowd.step(self.control_dt, state.position, state.velocity)

    def after_step(self, physics) -> None:
        cfg = self.config
        state = self.robot_state = self.robot.state(physics)
        position = state.position
        crowd = self.crowd
        if self.num_pedestrians:
            longitudinal, lateral = self._passing
            clearance, violated, arrivals = self._step_geometry(  # also writes the mocap poses
                self._ped_start, crowd.positions, self._robot_start, position, self._radii_sum,
                self._convention_code, longitudinal, lateral, crowd.goals,
                self._arrive_tolerance, self._arrived, self._mocap_pos, self._mocap_row_ids)
            self.min_clearance = clearance
            if arrivals and self._corridor_reentries(self._arrived):
                violated = convention_violated(self.reward_config, position, crowd.positions)
                self._write_mocap(physics)
        else:
            self.min_clearance = math.inf
            violated = False
        if self._convention_code == 0:  # "none" or "area": no pedestrian involved
            violated = convention_violated(self.reward_config, position, crowd.positions)
        self.step_count += 1
        self.nav_time = self.step_count * self.control_dt
        (gx, gy), (px, py) = self.scenario.robot_goal.tolist(), position.tolist()
        goal_distance = math.hypot(gx - px, gy - py)  # Python floats: no numpy scalar math
        self.collision = self.min_clearance < 0.0
        self.success = (not self.collision) and goal_distance <= cfg.radius
        self.violation = violated
        self.reward = navigation_reward(
            self.reward_config, self.min_clearance, goal_distance, cfg.radius
        ) + (self.reward_config.convention_penalty if self.violation else 0.0)
        self.timeout = (
            not (self.collision or self.success) and self.step_count >= cfg.max_steps
        )

    def get_observation(self, physics) -> collections.OrderedDict:
        robot, peds, mask = self.observe(physics)
        return collections.OrderedDict(robot=robot, pedestrians=peds, mask=mask)

    def get_reward(self, physics) -> float:
        return self.reward

    def get_termination(self, physics):
        return 0.0 if (self.collision or self.success) else None

    # -- helpers --------------------------------------------------------------------------
    def observe(self, physics) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Robot state (5,), pedestrians (slots, 4) and mask (slots,), in the robot frame.

        Reads `robot_state` and the crowd's arrays as they are now, so an edited state is
        observed as edited.
        """
        state = self.robot_state
        c, s = math.cos(state.yaw), math.sin(state.yaw)
        (px, py), (vx, vy) = state.position.tolist(), state.velocity.tolist()
        goal_x, goal_y = self.scenario.robot_goal.tolist()
        gx, gy = goal_x - px, goal_y - py
        gx, gy = c * gx + s * gy, -s * gx + c * gy  # world -> robot frame
        robot = np.array(
            (gx, gy, math.atan2(gy, gx), c * vx + s * vy, -s * vx + c * vy), dtype=np.float32
        )
        if not self.num_pedestrians:
            return robot, np.zeros((1, 4), dtype=np.float32), np.zeros(1, dtype=np.float32)
        crowd = self.crowd
        if self.num_pedestrians > 1:
            peds = self._observe_pedestrians(crowd.positions, crowd.velocities, px, py, vx, vy,
                                             c, s)
            return robot, peds, self._ones.copy()
        # one row: numpy's matrix-vector product rounds unlike the compiled rows (module doc)
        rel = np.concatenate(  # (N, 4) pedestrian minus robot, world frame
            (crowd.positions - state.position, crowd.velocities - state.velocity), axis=1
        )
        rot = self._rotation  # block-diagonal world -> robot rotation acting on rows
        rot[0, 0] = rot[1, 1] = rot[2, 2] = rot[3, 3] = c
        rot[1, 0] = rot[3, 2] = s
        rot[0, 1] = rot[2, 3] = -s
        peds = (rel @ rot).astype(np.float32)
        return robot, peds, self._ones.copy()

    def info(self) -> dict:
        return {
            "is_success": self.success,
            "collision": self.collision,
            "timeout": self.timeout,
            "min_clearance": self.min_clearance,
            "convention_violation": self.violation,
            "nav_time": self.nav_time,
        }

    def _corridor_reentries(self, arrived: np.ndarray | None = None) -> bool:
        """Send pedestrians that reached their corridor end back to their start end.

        All arrivals of a step are handled together and their entry points are checked only
        against pedestrians still walking, the robot and the entries already placed: a walker
        waiting at one end is about to leave it, and counting it would deadlock two arrivals
        that wait for each other's spot at opposite ends. `arrived` is the arrival mask if the
        caller has it. Returns whether anyone was moved.
        """
        crowd, flow = self.crowd, self.flow
        if arrived is None:
            arrived = np.linalg.norm(crowd.goals - crowd.positions, axis=1) <= flow.arrive_tolerance
        if not arrived.any():
            return False
        from socnav_mj.crowd._crowd_jit import clear_of_kernel

        moved = False
        walking = crowd.positions[~arrived]
        entering = np.flatnonzero(arrived)
        # the blockers: pedestrians still walking, the robot, then each entry placed
        others = np.empty((len(walking) + 1 + len(entering), 2))
        m = len(walking) + 1
        others[: m - 1], others[m - 1] = walking, self.robot_state.position
        for i in entering:
            for _ in range(flow.entry_attempts):
                start, goal = flow.entry(self.random, self._directions[i])
                if clear_of_kernel(others[:m], start[0], start[1], flow.min_gap):
                    crowd.teleport(int(i), start, goal)
                    others[m] = start
                    m += 1
                    moved = True
                    break
        return moved

    def _write_mocap(self, physics) -> None:
        if self.num_pedestrians:
            self._mocap_pos[self._mocap_rows, 0:2] = self.crowd.positions


def make_task(config: TaskConfig, random=None) -> tuple[Physics, SocialNavigation]:
    """Build the robot, the physics and the task for a config."""
    robot = make_robot(config.robot, config.dynamics)
    robot.radius = config.radius
    physics = build_physics(robot, config.num_pedestrians, config.pedestrian_radius)
    # Pedestrian mocap poses are written between steps; with dm_control's legacy stepping they
    # would reach MuJoCo one substep late (and it costs an extra mj_step1/mj_step2 split).
    physics.legacy_step = False
    task = SocialNavigation(config, robot, random=random)
    return physics, task


def n_substeps(physics, control_dt: float) -> int:
    """Physics substeps per control step; the control step must be a whole number of them."""
    ratio = control_dt / physics.model.opt.timestep
    n = int(round(ratio))
    if abs(ratio - n) > 1e-6 or n < 1:
        raise ValueError(
            f"control_dt {control_dt} s is not a whole multiple of the physics timestep "
            f"{physics.model.opt.timestep} s"
        )
    return n


def make_environment(config: TaskConfig, random=None, environment_kwargs=None) -> control.Environment:
    """A dm_control `control.Environment` around the task (legacy_step off: mocap is current)."""
    physics, task = make_task(config, random=random)
    kwargs = dict(environment_kwargs or {})
    kwargs.setdefault("legacy_step", False)
    return control.Environment(
        physics,
        task,
        time_limit=config.time_limit,
        n_sub_steps=n_substeps(physics, config.control_dt),
        **kwargs,
    )
