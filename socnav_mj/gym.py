"""Gymnasium interface: `gymnasium.make("socnav_mj/Circle15-v1", robot="holonomic")`.

The env drives the same `SocialNavigation` task and `Physics` as `socnav_mj.suite.load`, but
calls the task hooks directly instead of going through dm_control's `control.Environment`, which
keeps the per-step overhead small. Termination is collision or success; truncation is the
task's time limit (handled here, so the last step's `info["timeout"]` is set).

Every task TOML has the id `socnav_mj/<name>-v<version>` (`version` in the TOML, default 0), and
each older version its `[versions]` table lists stays registered (`socnav_mj/Circle15-v0`).
`import socnav_mj` registers the built-in tasks and those in the `SOCNAV_MJ_TASKS` folders;
`register_tasks(folder)` registers a folder of one's own.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium
import mujoco
import numpy as np
from gymnasium import spaces

from socnav_mj._paths import TASKS_DIR
from socnav_mj.suite.config import (
    add_task_folder,
    load_config,
    task_entries,
    task_folders,
    task_versions,
)
from socnav_mj.suite.config import env_id as task_env_id
from socnav_mj.suite.socnav import make_task, n_substeps

_BADQACC = int(mujoco.mjtWarning.mjWARN_BADQACC)

#: gymnasium id -> task name, for every registered task (filled by `register_tasks`)
TASK_IDS: dict[str, str] = {}


class SocNavEnv(gymnasium.Env):
    """One socnav_mj task as a gymnasium env with a Dict observation.

    ## Description

    A robot crosses a crowd to a goal 8 m away: it starts at (0, -4) and must reach (0, +4)
    (world frame, metres) among pedestrians that walk to goals of their own. The scenario
    (CrowdNav's circle or square crossing, or a two-way corridor), the crowd model (CrowdNav-exact
    ORCA; navground's ORCA, social force or HRVO), the robot and the reward's social convention all come from the
    task's TOML file (`tasks/`). The robot is a MuJoCo model: the ideal holonomic disc
    ("holonomic", CrowdNav's robot) or a wheel-level mecanum rover ("mecanum") whose motion comes
    out of wheel-floor contact. Pedestrians are kinematic and never push the robot; collision is
    geometric, as in CrowdNav. One step is `control_dt` = 0.25 s of simulated time.

    ## Observation space

    A `Dict` of float32 arrays, everything in the robot frame (x along the robot's heading,
    y to its left; at reset the heading points at the goal, world +y):

    | key           | shape      | content                                                    |
    |---------------|------------|------------------------------------------------------------|
    | `robot`       | (5,)       | goal x, goal y [m]; goal bearing atan2(y, x) [rad];        |
    |               |            | robot velocity x, y [m/s]                                  |
    | `pedestrians` | (slots, 4) | per pedestrian: position minus the robot's x, y [m];       |
    |               |            | velocity minus the robot's x, y [m/s]                      |
    | `mask`        | (slots,)   | 1 for a pedestrian row, 0 for padding                      |

    `slots` is the task's `num_pedestrians` (at least 1: a task without pedestrians has one
    all-zero row with mask 0). Rows keep their pedestrian for the whole episode.

    ## Action space

    `Box(-1, 1, (2,), float32)`: a velocity command (vx, vy) in the robot frame, as a fraction of
    the maximum speed (`max_speed`, lowered by a dynamics profile that caps it): each component
    is clipped to [-1, 1], scaled by the maximum speed and the vector is then shortened to at
    most that speed. (1, 0) drives straight at the goal at full speed at reset; the heading is
    held, the robot never turns. The holonomic robot's velocity servos follow the command
    within the step; the mecanum rover turns it into wheel speeds (inverse kinematics, motor
    limits), so its achieved velocity lags and slips. A NaN, infinite or wrongly shaped action
    raises ValueError.

    ## Rewards

    Eq. (1) of the paper, with d_h the minimum robot-pedestrian clearance over the step (swept,
    CrowdNav's test) and d_g the distance to the goal after the step:

    - collision, d_h < 0: `collision_penalty` (-0.25);
    - discomfort, d_h < `discomfort_distance` (0.2 m): (d_h - 0.2) x `discomfort_factor` (0.125);
    - success, d_g <= the robot radius (0.3 m): `success_reward` (+1);
    - otherwise 0;

    plus `convention_penalty` (-0.25) on every step that breaks the task's convention: leaving
    the designated area |x| <= 2.5 m ("area"), or passing a pedestrian on the wrong side
    ("keep_right", "keep_left"; see `socnav_mj.rewards`). The values come from the task's
    `[reward]` table.

    ## Starting state

    The robot at (0, -4), at rest, facing its goal (0, +4). Pedestrians at rest at the
    scenario's random starts: on a 4 m circle with antipodal goals (Circle), in a 10 m square
    crossing to the opposite half (Square), or spread along a 14 m corridor centre line walking
    both ways and re-entering at their start end (Corridor); starts keep CrowdNav's spacing of
    the two radii plus the discomfort distance. `reset(seed=s)` reproduces an episode exactly.

    ## Episode end

    - Termination: a collision (d_h < 0) or success (goal reached without a collision).
    - Truncation: the time limit (`time_limit`, 30 s = 120 steps) without either; the step's
      `info["timeout"]` is set, and the registered id also carries `max_episode_steps`.

    `info` holds `is_success`, `collision`, `timeout`, `min_clearance` [m],
    `convention_violation` and `nav_time` [s]. Stepping after the end raises RuntimeError.

    ## Arguments

    `gymnasium.make("socnav_mj/Circle15-v1", **kwargs)` or `SocNavEnv(task, ...)`:

    - `task`: a task name in any case ("Circle15", "circle15": the newest version), its
      gymnasium id ("Circle15-v0": that version) or a TOML path.
    - `render_mode`: None or "rgb_array" (a top-down frame with trails, `TopDownRenderer`).
    - `render_size`: (width, height) of rendered frames in pixels, default (480, 480).
    - `robot`: "holonomic" or "mecanum" (default: the task's).
    - `dynamics`: a dynamics profile, or several joined by "+" ("heavy_payload+low_friction").
    - `crowd`: the pedestrian model, "orca" (CrowdNav-exact), "orca_navground", "social_force"
      or "hrvo".
    - `num_pedestrians`: how many pedestrians (an integer >= 0).
    - `robot_visible`: whether pedestrians see and avoid the robot (CrowdNav: false).
    - `max_speed`: the robot's maximum speed [m/s], finite and > 0.
    - `pedestrian_speed`: the pedestrians' preferred speed [m/s] (CrowdNav's v_pref; default 1),
      finite and > 0; the HITL task sets it to the robot's (`baselines/hitl.toml` [crowd]).

    Every value is checked when the env is made; a bad one raises `TaskConfigError`.

    ## Version history

    - v1: pedestrians move as CrowdNav's ORCA humans do (`crowd = "orca"`: python-rvo2's
      synchronous ORCA solve, max speed v_pref, preferred velocity min(1, distance) m/s towards
      the goal, `socnav_mj.crowd.orca`). Close pedestrian pairs (< 0.6 m) fall from 11-34 % of
      steps to CrowdNav's 0.7-4.8 %. Scenarios, robot, reward and spaces are unchanged.
    - v0: initial version; pedestrians use navground's ORCA behaviour (`crowd =
      "orca_navground"`), which crowds far more than CrowdNav. Every committed result in
      `results/` and the shipped base policies were measured on v0; it stays registered and
      reproduces those episodes bit for bit.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(
        self,
        task: str = "Circle15",
        render_mode: str | None = None,
        render_size: tuple[int, int] = (480, 480),
        **overrides: Any,
    ) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.config = load_config(task, **overrides)
        self.physics, self.task = make_task(self.config)
        self._n_substeps = n_substeps(self.physics, self.config.control_dt)
        self._model_ptr = self.physics.model.ptr
        self._data_ptr = self.physics.data.ptr
        # the bad-qacc counter as a live view into MjData (indexing `warning` anew costs ~1 us)
        self._badqacc_stat = self._data_ptr.warning[_BADQACC]
        self._badqacc = 0
        self.render_mode = render_mode
        self.render_size = render_size
        self.metadata = dict(self.metadata, render_fps=round(1.0 / self.config.control_dt))
        slots = self.task.num_slots
        self.observation_space = spaces.Dict(
            {
                "robot": spaces.Box(-np.inf, np.inf, (5,), np.float32),
                "pedestrians": spaces.Box(-np.inf, np.inf, (slots, 4), np.float32),
                "mask": spaces.Box(0.0, 1.0, (slots,), np.float32),
            }
        )
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self._episode_over = True
        self._renderer = None

    def _obs(self) -> dict[str, np.ndarray]:
        robot, peds, mask = self.task.observe(self.physics)
        return {"robot": robot, "pedestrians": peds, "mask": mask}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self.task._random = np.random.RandomState(seed)
        with self.physics.reset_context():
            self.task.initialize_episode(self.physics)
        self._badqacc = self._badqacc_stat.number
        self._episode_over = False
        if self._renderer is not None:
            self._renderer.reset()
        return self._obs(), self.task.info()

    def step(self, action):
        if self._episode_over:
            raise RuntimeError("the episode is over (terminated or truncated): call reset() first")
        task, physics = self.task, self.physics
        task.before_step(action, physics)
        # mj_step directly (dm_control's Physics.step adds a context manager per call); the
        # divergence check it would do is the bad-qacc warning counter below.
        mujoco.mj_step(self._model_ptr, self._data_ptr, self._n_substeps)
        if self._badqacc_stat.number != self._badqacc:
            self._badqacc = self._badqacc_stat.number
            raise RuntimeError(
                f"MuJoCo physics diverged (bad qacc) at t={self._data_ptr.time:.3f} s in "
                f"{self.config.name} with robot {self.config.robot!r}"
            )
        task.after_step(physics)
        terminated = task.collision or task.success
        truncated = task.timeout
        self._episode_over = terminated or truncated
        if self._renderer is not None:
            self._renderer.record()
        return self._obs(), task.reward, terminated, truncated, task.info()

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        if self._renderer is None:
            from socnav_mj.eval.video import TopDownRenderer

            self._renderer = TopDownRenderer(self, *self.render_size)
        return self._renderer.render()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        super().close()


def make_env(task: str = "Circle15", **kwargs: Any) -> SocNavEnv:
    return SocNavEnv(task=task, **kwargs)


def register_tasks(folder: str | Path | None = None) -> list[str]:
    """Register a gymnasium id for every task TOML (idempotent); return the ids registered.

    Without `folder`: the built-in tasks and the `SOCNAV_MJ_TASKS` folders. With one: that
    folder joins the task registry first, so its tasks also load by name through
    `socnav_mj.suite.load` and `load_config`.
    """
    if folder is not None:
        add_task_folder(folder)
        wanted = {Path(folder).expanduser().resolve()}
    else:
        wanted = set(task_folders())
    builtin = TASKS_DIR.resolve()
    ids = []
    for name, (path, _) in task_entries().items():
        if path.resolve().parent not in wanted:
            continue
        for version in task_versions(name):  # the older versions of [versions], then the newest
            env_id = task_env_id(name, version)
            ids.append(env_id)
            TASK_IDS[env_id] = name
            if env_id in gymnasium.registry:
                continue
            config = load_config(env_id, robot="holonomic")
            # Built-in tasks and older versions are made by id; a user's newest version by
            # path, so the id also works in a process that has not added the folder (a
            # spawned vector-env worker).
            newest = version == task_versions(name)[-1]
            user = path.resolve().parent != builtin
            task = str(path.resolve()) if user and newest else env_id
            gymnasium.register(
                id=env_id,
                entry_point="socnav_mj.gym:SocNavEnv",
                kwargs={"task": task},
                max_episode_steps=config.max_steps,
            )
    return ids


def register_all() -> None:
    """Register the built-in tasks and the `SOCNAV_MJ_TASKS` folders (idempotent)."""
    register_tasks()
