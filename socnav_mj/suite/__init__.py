"""dm_control suite-style access to the socnav_mj tasks.

    env = socnav_mj.suite.load("Circle15", robot="holonomic")
    timestep = env.reset()

`ALL_TASKS` lists the task names found at import in `tasks/*.toml` and the `SOCNAV_MJ_TASKS`
folders; `add_task_folder` (or `socnav_mj.register_tasks`, which also registers gymnasium ids)
adds a folder of one's own later. Names are matched case-insensitively, dm_control style
(`load("circle15")`), and gymnasium ids are accepted too (`load("Circle15-v0")`).
"""

from __future__ import annotations

from typing import Any

from socnav_mj.suite.config import (
    OVERRIDES,
    TaskConfig,
    TaskConfigError,
    add_task_folder,
    load_config,
    resolve_task,
    task_files,
)
from socnav_mj.suite.socnav import (
    Physics,
    SocialNavigation,
    build_physics,
    make_environment,
    make_task,
    mirror_action,
    mirror_observation,
)

ALL_TASKS: tuple[str, ...] = tuple(task_files())


def load(name: str, random=None, environment_kwargs: dict | None = None, **overrides: Any):
    """Load a task as a dm_control `control.Environment`.

    Args:
        name: a task name from `ALL_TASKS` in any case ("Circle15", "circle15"), its gymnasium
            id ("Circle15-v0", "socnav_mj/Circle15-v0") or a path to a task TOML.
        random: seed or `np.random.RandomState` for the task (dm_control convention).
        environment_kwargs: extra `control.Environment` arguments.
        **overrides: robot, dynamics, crowd, num_pedestrians, robot_visible, max_speed.
    """
    config = load_config(name, **overrides)
    return make_environment(config, random=random, environment_kwargs=environment_kwargs)


__all__ = [
    "ALL_TASKS",
    "OVERRIDES",
    "Physics",
    "SocialNavigation",
    "TaskConfig",
    "TaskConfigError",
    "add_task_folder",
    "build_physics",
    "load",
    "load_config",
    "make_environment",
    "make_task",
    "mirror_action",
    "mirror_observation",
    "resolve_task",
]
