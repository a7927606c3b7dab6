"""HITL settings files: laid over the shipped one, every value type- and range-checked, and a bad
one named by its file, table and key with what is allowed."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from socnav_mj.hitl.settings import HitlSettingsError, from_dict, load_settings


def _load(tmp_path: Path, text: str):
    path = tmp_path / "mine.toml"
    path.write_text(text)
    return load_settings(path)


def test_a_file_overrides_only_its_keys_and_values_take_the_field_type(tmp_path: Path) -> None:
    shipped = load_settings()
    st = _load(tmp_path, "[area]\nscale = 1\nstart_pose = [1, 2, 3]\n[experiment]\ntime_limit = 3\n")
    assert st.area.scale == 1.0 and isinstance(st.area.scale, float)
    assert st.area.start_pose == (1.0, 2.0, 3.0) and isinstance(st.area.start_pose, tuple)
    assert st.experiment.time_limit == 3.0 and isinstance(st.experiment.time_limit, float)
    assert st.area.width == shipped.area.width and st.robot == shipped.robot
    assert from_dict(st.to_dict()) == st  # what a run folder records reads back the same


@pytest.mark.parametrize(("text", "message"), [
    ("[area]\nscale = -1", r"\[area\] scale = -1.0 is not allowed: must be > 0"),
    ("[area]\nscale = 'x'", r"\[area\] scale = 'x': expected float, got str"),
    ("[area]\nscale = true", r"\[area\] scale = True: expected float"),
    ("[safety]\nstop_speed = nan", r"\[safety\] stop_speed = nan is not allowed: must be finite"),
    ("[area]\nstart_pose = [0, 0]", r"\[area\] start_pose = \[0, 0\]: expected tuple\[float, float, float\]"),
    ("[crowd]\npedestrian_speed = 0.0", r"\[crowd\] pedestrian_speed = 0.0 is not allowed: must be > 0"),
    ("[robot]\nheading_gain = -0.1", r"\[robot\] heading_gain = -0.1 is not allowed: must be >= 0"),
    ("[experiment]\nepisodes = 0", r"\[experiment\] episodes = 0 is not allowed: must be >= 1"),
    ("[experiment]\nepisodes = 2.0", r"\[experiment\] episodes = 2.0: expected int"),
    ("[experiment]\nupdate_schedule = 'often'", r"\[experiment\] update_schedule = 'often' is not allowed: must be one of"),
    ("[experiment]\ntasks = [1]", r"\[experiment\] tasks = \[1\]: expected tuple\[str, \.\.\.\]"),
    ("[area]\nwidthh = 1", r"unknown key\(s\) \['widthh'\] in \[area\]"),
    ("[bogus]\nx = 1", r"unknown table\(s\) \['bogus'\]"),
    ("area = 3", r"\[area\] must be a table"),
])
def test_a_bad_value_names_the_file_and_the_key(tmp_path: Path, text: str, message: str) -> None:
    with pytest.raises(HitlSettingsError, match=r"mine\.toml: " + message):
        _load(tmp_path, text + "\n")


def test_edge_values_that_are_allowed(tmp_path: Path) -> None:
    st = _load(tmp_path, "[robot]\nheading_gain = 0\n[standin]\njitter = 0.0\n[experiment]\nepisodes = 1\n")
    assert (st.robot.heading_gain, st.standin.jitter, st.experiment.episodes) == (0.0, 0.0, 1)
    assert load_settings().crowd.pedestrian_speed is not None
    assert dataclasses.replace(load_settings().crowd, pedestrian_speed=None).pedestrian_speed is None


def test_settings_built_in_code_are_checked_too() -> None:
    with pytest.raises(ValueError, match="scale = -2.0 is not allowed"):
        dataclasses.replace(load_settings().area, scale=-2)
