"""Bad input gets a clear error that names the problem."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest

from socnav_mj.crowd.scenarios import InfeasibleScenarioError
from socnav_mj.suite.config import TaskConfigError, load_config


@pytest.fixture
def env():
    env = gymnasium.make("socnav_mj/Circle15-v0", robot="holonomic").unwrapped
    env.reset(seed=0)
    return env


def test_nan_action(env):
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan, 0.0]))


def test_wrong_shape_action(env):
    with pytest.raises(ValueError, match=r"shape \(2,\)"):
        env.step(np.zeros(3))


def test_non_numeric_action(env):
    with pytest.raises(ValueError, match="numeric"):
        env.step("forward")


def test_step_after_episode_end(env):
    env.reset(seed=0)
    done = False
    while not done:
        _, _, term, trunc, _ = env.step(np.array([1.0, 0.0]))
        done = term or trunc
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(2))


def test_unknown_task():
    with pytest.raises(TaskConfigError, match="unknown task 'Circle99'"):
        load_config("Circle99")
    with pytest.raises(gymnasium.error.Error):
        gymnasium.make("socnav_mj/Circle99-v0")


def test_unknown_override_and_values():
    with pytest.raises(TaskConfigError, match="unknown override"):
        load_config("Circle15", robot_colour="red")
    with pytest.raises(TaskConfigError, match="crowd model 'boids'"):
        load_config("Circle15", crowd="boids")
    with pytest.raises(TaskConfigError, match="max_speed"):
        load_config("Circle15", max_speed=-1)
    with pytest.raises(ValueError, match="unknown robot 'tank'"):
        gymnasium.make("socnav_mj/Circle15-v0", robot="tank")


def test_broken_toml(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text('name = "Broken"\n[scenario\nkind = "circle"\n')
    with pytest.raises(TaskConfigError, match=r"broken\.toml: broken TOML"):
        load_config(path)


def test_unknown_key_in_toml(tmp_path):
    from socnav_mj._paths import TASKS_DIR

    text = (TASKS_DIR / "circle15.toml").read_text().replace("noise = 0.5", "noize = 0.5")
    path = tmp_path / "typo.toml"
    path.write_text(text)
    with pytest.raises(TaskConfigError, match=r"unknown key\(s\) \['noize'\] in \[scenario\]"):
        load_config(path)


def test_infeasible_scenario_is_an_error_not_a_hang():
    env = gymnasium.make("socnav_mj/Circle15-v0", robot="holonomic", num_pedestrians=40).unwrapped
    with pytest.raises(InfeasibleScenarioError, match="40 pedestrians is infeasible"):
        env.reset(seed=0)


def test_bad_method_hyperparameters_name_the_key_the_value_and_the_range():
    from socnav_mj.algos.dsrl import DSRLConfig
    from socnav_mj.algos.sac import SACConfig

    with pytest.raises(ValueError, match=r"noise_bound = -1\.0 is not allowed: must be > 0"):
        DSRLConfig.from_toml(noise_bound=-1)
    with pytest.raises(ValueError, match=r"batch_size = 0 is not allowed: must be >= 1"):
        SACConfig.from_toml(batch_size=0)
    with pytest.raises(ValueError, match=r"unknown dsrl preset 'wide'"):
        DSRLConfig.from_toml(preset="wide")
