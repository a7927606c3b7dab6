"""Task versions as gymnasium keeps them: v1 (CrowdNav-exact ORCA crowd) is every task's default,
v0 (navground's ORCA crowd) stays registered and reproduces its episodes bit for bit, because
the committed results and the shipped base policies were measured on it."""

from __future__ import annotations

import hashlib
import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import socnav_mj
from socnav_mj import suite
from socnav_mj._paths import TASKS_DIR
from socnav_mj.suite import config
from socnav_mj.suite.config import TaskConfigError, load_config, task_files, task_versions

#: sha256 of the observations and rewards of `_episodes_hash` as measured on the v0 crowd
#: before the v1 crowd existed (navground's ORCA; batched layouts)
V0_HASHES = {
    ("Circle15", False): "bd189d0b34d40d18f129ed073f3c041ed9dd433b425021ac8040d4cb0af5ce67",
    ("Square30", False): "ff260e41066294629f66a0cc7be02f847a304e1c5688ec4dde60022eb8e3583d",
    ("Corridor5", False): "f26be36735e367cfb51180739b2aa3e4c56dd6a7771591bc87593e1fe40a1a83",
    ("Circle15", True): "59f459298c21799a413ee1216972f25cd416dea31a076794ad5c9196e8d97bc2",
}


def _episodes_hash(env_id: str, robot_visible: bool, seeds=(0, 1), steps: int = 40) -> str:
    """Two seeded episodes of random actions: every observation array and reward, hashed."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # gymnasium: v0 is out of date
        env = gymnasium.make(env_id, robot="holonomic", robot_visible=robot_visible)
    digest = hashlib.sha256()
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        rng = np.random.default_rng(seed)
        for _ in range(steps):
            for key in ("robot", "pedestrians", "mask"):
                digest.update(np.ascontiguousarray(obs[key]).tobytes())
            obs, reward, terminated, truncated, _ = env.step(
                rng.uniform(-1, 1, 2).astype(np.float32))
            digest.update(np.float64(reward).tobytes())
            if terminated or truncated:
                break
    env.close()
    return digest.hexdigest()


@pytest.mark.parametrize(("task", "visible"), sorted(V0_HASHES))
def test_v0_reproduces_its_episodes_bit_for_bit_and_v1_differs(task, visible):
    assert _episodes_hash(f"socnav_mj/{task}-v0", visible) == V0_HASHES[task, visible]
    assert _episodes_hash(f"socnav_mj/{task}-v1", visible) != V0_HASHES[task, visible]


def test_every_task_has_v0_and_v1_and_v1_is_the_default():
    socnav_mj.register_all()
    from socnav_mj._paths import TASKS_DIR

    # the built-in tasks (other tests register folders of their own, at version 0)
    builtin = [name for name, path in task_files().items() if path.parent == TASKS_DIR]
    assert len(builtin) == 6
    for name in builtin:
        assert task_versions(name) == [0, 1]
        for version in (0, 1):
            assert f"socnav_mj/{name}-v{version}" in gymnasium.registry
        v0, v1, default = load_config(f"{name}-v0"), load_config(f"{name}-v1"), load_config(name)
        assert (v0.version, v1.version, default.version) == (0, 1, 1)
        assert v0.crowd["model"] == "orca_navground"
        assert v1.crowd["model"] == default.crowd["model"] == "orca"
    env = suite.load("Circle15", robot="holonomic", random=0)
    assert env.task.config.version == 1 and env.task.crowd.model == "orca"


def test_an_override_still_wins_over_the_versions_table():
    assert load_config("Circle15-v0", crowd="hrvo").crowd["model"] == "hrvo"
    assert load_config("Circle15-v1", crowd="orca_navground").version == 1


@pytest.mark.parametrize("version", [0, 1])
def test_both_versions_pass_gymnasiums_check_env(version):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = gymnasium.make(f"socnav_mj/Circle15-v{version}", robot="holonomic")
        check_env(env.unwrapped, skip_render_check=True)
    assert env.unwrapped.config.version == version
    env.close()


def _versioned_task(folder, versions: str, version: int = 1):
    text = (TASKS_DIR / "circle15.toml").read_text()
    top, rest = text.split("[versions]", 1)
    rest = rest.split("\n[scenario]", 1)[1]
    top = top.replace('name = "Circle15"', 'name = "UserVersions"').replace(
        "version = 1 ", f"version = {version} ")
    (folder / "user_versions.toml").write_text(f"{top}[versions]\n{versions}\n\n[scenario]{rest}")


@pytest.mark.parametrize(("versions", "message"), [
    ('v1 = { crowd = { model = "hrvo" } }', r"\[versions\] v1: must be v<N> with N below"),
    ('zero = { crowd = { model = "hrvo" } }', r"\[versions\] zero: must be v<N>"),
    ("v0 = {}", r"\[versions\] v0 must be a non-empty table"),
    ('v0 = { colour = "red" }', r"colour"),
])
def test_a_bad_versions_table_is_refused(tmp_path, versions, message):
    _versioned_task(tmp_path, versions)
    with pytest.raises(TaskConfigError, match=message):
        load_config(tmp_path / "user_versions.toml")


def test_a_bad_value_in_an_older_version_is_refused_by_the_schema(tmp_path, monkeypatch):
    _versioned_task(tmp_path, 'v0 = { crowd = { model = "boids" } }')
    monkeypatch.setattr(config, "_EXTRA_FOLDERS", [])  # the folder joins this test only
    config.add_task_folder(tmp_path)
    with pytest.raises(TaskConfigError, match=r"unknown crowd model 'boids'"):
        load_config("UserVersions-v0")
    assert load_config("UserVersions-v1").crowd["model"] == "orca"
    with pytest.raises(TaskConfigError, match=r"is at version 1 \(registered: "
                       r"socnav_mj/UserVersions-v0, socnav_mj/UserVersions-v1\)"):
        load_config("UserVersions-v3")
