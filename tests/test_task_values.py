"""Every task value is typed and range-checked at load, with the file, the key and the range.

Each bad value here used to load (and then stalled the robot, let it drive through pedestrians
or broke mid-episode); the overrides of `gymnasium.make` and `suite.load` go through the same
checks.
"""

from __future__ import annotations

import math
import re

import gymnasium
import pytest

from socnav_mj import suite
from socnav_mj._paths import TASKS_DIR
from socnav_mj.suite.config import TaskConfigError, load_config

# (task file, TOML line to replace, its replacement, expected "<key>...<allowed>" in the error)
BAD_TOML = [
    ("circle15", "max_speed = 1.0", "max_speed = inf", r"\[robot\] max_speed = inf: must be a finite number > 0"),
    ("circle15", "max_speed = 1.0", "max_speed = nan", r"\[robot\] max_speed = nan: must be a finite number > 0"),
    ("circle15", "max_speed = 1.0", 'max_speed = "1.0"', r"\[robot\] max_speed = '1.0': must be a finite number > 0"),
    ("circle15", "\nradius = 0.3 ", "\nradius = 0.0 ", r"\[robot\] radius = 0.0: must be a finite number > 0"),
    ("circle15", "\nradius = 0.3 ", "\nradius = -0.3 ", r"\[robot\] radius = -0.3: must be a finite number > 0"),
    ("circle15", 'name = "mecanum"', "name = 5", r"\[robot\] name = 5: must be one of"),
    ("circle15", 'name = "mecanum"', 'name = "mecanum"\ndynamics = "heavy_paylod"',
     r"\[robot\] dynamics = 'heavy_paylod': unknown dynamics profile 'heavy_paylod'"),
    ("circle15", "collision_penalty = -0.25", 'collision_penalty = "-0.25"',
     r"\[reward\] collision_penalty = '-0.25': must be a finite number <= 0"),
    ("circle15", "collision_penalty = -0.25", "collision_penalty = 0.25",
     r"\[reward\] collision_penalty = 0.25: must be a finite number <= 0"),
    ("circle15", "success_reward = 1.0", "success_reward = true",
     r"\[reward\] success_reward = True: must be a finite number >= 0"),
    ("circle15", "discomfort_distance = 0.2", "discomfort_distance = -0.2",
     r"\[reward\] discomfort_distance = -0.2: must be a finite number >= 0"),
    ("circle15", "convention_penalty = -0.25", "convention_penalty = inf",
     r"\[reward\] convention_penalty = inf: must be a finite number <= 0"),
    ("corridor5_area", "area_half_width = 2.5 ", "area_half_width = 0 ",
     r"\[reward\] area_half_width = 0: must be a finite number > 0"),
    ("circle15", "radius = 4.0 ", "radius = -4.0 ", r"\[scenario\] radius = -4.0: must be a finite number > 0"),
    ("circle15", "radius = 4.0 ", 'radius = "4.0" ', r"\[scenario\] radius = '4.0': must be a finite number > 0"),
    ("circle15", "noise = 0.5 ", "noise = -0.5 ", r"\[scenario\] noise = -0.5: must be a finite number >= 0"),
    ("square30", "width = 10.0 ", "width = 0.0 ", r"\[scenario\] width = 0.0: must be a finite number > 0"),
    ("corridor5", "half_length = 7.0", "half_length = -7.0",
     r"\[scenario.flow\] half_length = -7.0: must be a finite number > 0"),
    ("corridor5", "lateral_spread = 0.25", 'lateral_spread = "0.25"',
     r"\[scenario.flow\] lateral_spread = '0.25': must be a finite number >= 0"),
    ("corridor5", "lateral_spread = 0.25", "lateral_spread = 0.25\nspeed = 1.0",
     r"unknown key\(s\) \['speed'\] in \[scenario.flow\]"),
    ("corridor5", "[scenario.flow]", "[scenario.flow]\nentry_attempts = 0",
     r"\[scenario.flow\] entry_attempts = 0: must be an integer >= 1"),
    ("circle15", "control_dt = 0.25 ", 'control_dt = "0.25" ',
     r"\[time\] control_dt = '0.25': must be a finite number > 0"),
    ("circle15", "time_limit = 30.0 ", "time_limit = inf ", r"\[time\] time_limit = inf: must be a finite number > 0"),
    ("circle15", 'name = "Circle15"', 'name = "Circle 15"', r"name = 'Circle 15': must be a string matching"),
    ("circle15", "version = 1 ", "version = -1 ", r"version = -1: must be an integer >= 0"),
    ("circle15", "robot_visible = false", 'robot_visible = "false"',
     r"\[crowd\] robot_visible = 'false': must be true or false"),
    ("circle15", "num_pedestrians = 15", "num_pedestrians = 15.5",
     r"\[scenario\] num_pedestrians = 15.5: must be an integer >= 0"),
    ("circle15", "pedestrian_radius = 0.3", "pedestrian_radius = 0.0",
     r"\[crowd\] pedestrian_radius = 0.0: must be a finite number > 0"),
]


@pytest.mark.parametrize("task, old, new, message", BAD_TOML, ids=[b[2].strip().split("\n")[-1] for b in BAD_TOML])
def test_bad_toml_value_is_refused_at_load(tmp_path, task, old, new, message):
    text = (TASKS_DIR / f"{task}.toml").read_text()
    assert old in text, old
    path = tmp_path / "bad_task.toml"
    path.write_text(text.replace(old, new, 1))
    with pytest.raises(TaskConfigError, match=re.escape(str(path)) + r": .*" + message):
        load_config(path)


def test_description_must_be_a_string(tmp_path):
    text = (TASKS_DIR / "circle15.toml").read_text()
    path = tmp_path / "bad_task.toml"
    path.write_text(re.sub(r'description = ".*"', "description = 5", text))
    with pytest.raises(TaskConfigError, match=r"bad_task\.toml: description = 5: must be a string"):
        load_config(path)


BAD_OVERRIDES = [
    ({"max_speed": math.inf}, r"override max_speed \(\[robot\] max_speed\) = inf: must be a finite number > 0"),
    ({"max_speed": math.nan}, r"override max_speed \(\[robot\] max_speed\) = nan: must be a finite number > 0"),
    ({"max_speed": "1.0"}, r"override max_speed \(\[robot\] max_speed\) = '1.0': must be a finite number"),
    ({"robot": 5}, r"override robot \(\[robot\] name\) = 5: must be one of"),
    ({"dynamics": "heavy_paylod"},
     r"override dynamics \(\[robot\] dynamics\) = 'heavy_paylod': unknown dynamics profile"),
    ({"robot_visible": "yes"}, r"override robot_visible \(\[crowd\] robot_visible\) = 'yes': must be true or false"),
    ({"num_pedestrians": 2.0}, r"override num_pedestrians \(\[scenario\] num_pedestrians\) = 2.0: must be an integer >= 0"),
    ({"pedestrian_speed": 0.0},
     r"override pedestrian_speed \(\[crowd\] pedestrian_speed\) = 0.0: must be a finite number > 0"),
]


@pytest.mark.parametrize("overrides, message", BAD_OVERRIDES, ids=[str(o) for o, _ in BAD_OVERRIDES])
@pytest.mark.parametrize("entry", ["gymnasium.make", "suite.load"])
def test_bad_override_is_refused_before_anything_runs(entry, overrides, message):
    full = r"circle15\.toml: " + message
    with pytest.raises(TaskConfigError, match=full):
        if entry == "gymnasium.make":
            gymnasium.make("socnav_mj/Circle15-v0", **overrides)
        else:
            suite.load("Circle15", **overrides)


def test_a_section_that_is_not_a_table_is_refused():
    from socnav_mj.suite.config import parse_config

    raw = {"name": "X", "scenario": 5, "crowd": {}, "robot": {}, "reward": {}, "time": {}}
    with pytest.raises(TaskConfigError, match=r"x\.toml: scenario must be a \[scenario\] table"):
        parse_config(raw, "x.toml")


def test_good_values_still_load_with_their_types():
    cfg = load_config("Circle15", max_speed=1, num_pedestrians=3, robot_visible=True)
    assert cfg.max_speed == 1.0 and isinstance(cfg.max_speed, float)
    assert cfg.num_pedestrians == 3 and cfg.crowd["robot_visible"] is True
    assert cfg.pedestrian_radius == 0.3 and cfg.radius == 0.3 and cfg.version == 1  # newest
    assert cfg.pedestrian_speed == 1.0 and load_config("Circle15", pedestrian_speed=0.5).pedestrian_speed == 0.5
