"""One task registry: a task is one TOML file, found by name (any case), gymnasium id or path."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import socnav_mj
from socnav_mj import suite
from socnav_mj._paths import TASKS_DIR
from socnav_mj.gym import TASK_IDS
from socnav_mj.suite.config import TaskConfigError, load_config, task_files


def _user_task(folder: Path, name: str, extra_top: str = "", num_pedestrians: int = 4) -> Path:
    """A small circle-crossing task written as one TOML file."""
    path = folder / f"{name.lower()}.toml"
    path.write_text(textwrap.dedent(f"""\
        name = "{name}"
        description = "A user's task: circle crossing with {num_pedestrians} pedestrians."
        {extra_top}

        [scenario]
        kind = "circle"
        num_pedestrians = {num_pedestrians}
        radius = 3.0
        noise = 0.5

        [crowd]
        model = "orca"

        [robot]
        name = "holonomic"
        radius = 0.3
        max_speed = 1.0

        [reward]
        convention = "none"

        [time]
        control_dt = 0.25
        time_limit = 20.0
        """))
    return path


def test_builtin_ids_come_from_the_toml_files():
    names = {load_config(p).name for p in TASKS_DIR.glob("*.toml")}
    assert set(TASK_IDS.values()) == names == set(suite.ALL_TASKS)
    for env_id in ("socnav_mj/Circle15-v0", "socnav_mj/Square30-v0", "socnav_mj/Corridor5-v0",
                   "socnav_mj/Corridor5Area-v0", "socnav_mj/Corridor5KeepLeft-v0",
                   "socnav_mj/Corridor5KeepRight-v0"):
        assert env_id in TASK_IDS and env_id in gymnasium.registry


def test_a_user_task_is_one_toml(tmp_path):
    _user_task(tmp_path, "UserCircle4")
    ids = socnav_mj.register_tasks(tmp_path)
    assert ids == ["socnav_mj/UserCircle4-v0"]
    assert TASK_IDS["socnav_mj/UserCircle4-v0"] == "UserCircle4"
    spec = gymnasium.spec("socnav_mj/UserCircle4-v0")
    assert spec.max_episode_steps == 80  # 20 s at 0.25 s
    env = gymnasium.make("socnav_mj/UserCircle4-v0")
    check_env(env.unwrapped, skip_render_check=True)
    assert env.unwrapped.config.name == "UserCircle4"
    assert env.observation_space["pedestrians"].shape == (4, 4)
    env.close()
    dm_env = suite.load("usercircle4", random=0)  # by name once the folder is registered
    assert dm_env.reset().observation["pedestrians"].shape == (4, 4)
    assert socnav_mj.register_tasks(tmp_path) == ids  # idempotent


def test_version_key_sets_the_id(tmp_path):
    _user_task(tmp_path, "UserVersioned", extra_top="version = 2")
    assert socnav_mj.register_tasks(tmp_path) == ["socnav_mj/UserVersioned-v2"]
    assert load_config("UserVersioned-v2").version == 2
    with pytest.raises(TaskConfigError, match=r"UserVersioned is at version 2"):
        load_config("UserVersioned-v0")


def test_a_user_task_may_not_shadow_a_builtin(tmp_path):
    _user_task(tmp_path, "circle15")  # differs from Circle15 only in case
    with pytest.raises(TaskConfigError, match=r"task name 'circle15' is already taken"):
        socnav_mj.register_tasks(tmp_path)
    assert "circle15" not in task_files()


def test_env_var_registers_a_folder_at_import(tmp_path):
    _user_task(tmp_path, "EnvVarTask", num_pedestrians=2)
    code = (
        "import gymnasium, socnav_mj; env = gymnasium.make('socnav_mj/EnvVarTask-v0'); "
        "obs, _ = env.reset(seed=0); print(obs['pedestrians'].shape)"
    )
    env = dict(os.environ, SOCNAV_MJ_TASKS=str(tmp_path))
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=300, cwd=tmp_path, env=env, check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.strip() == "(2, 4)"


@pytest.mark.parametrize("name", ["Circle15", "circle15", "CIRCLE15", "Circle15-v0",
                                  "socnav_mj/Circle15-v0", "circle15-v0"])
def test_names_in_any_case_and_gymnasium_ids(name):
    assert load_config(name).name == "Circle15"


def test_suite_load_by_lower_case_name_matches_the_canonical_name():
    a = suite.load("corridor5keepright", robot="holonomic", random=3).reset().observation
    b = suite.load("Corridor5KeepRight", robot="holonomic", random=3).reset().observation
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])


@pytest.mark.parametrize("name", ["circle16", "socnav_mj/Circle15-v2", "Circle", "nope.toml"])
def test_unknown_name_lists_the_known_tasks(name):
    with pytest.raises(TaskConfigError, match=r"unknown task|does not exist") as info:
        suite.load(name)
    if not name.endswith(".toml"):
        assert "Circle15" in str(info.value)
