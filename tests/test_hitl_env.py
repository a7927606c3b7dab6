"""The HITL task env on the in-process stand-in: spaces, the scaled scenario, episodes, reset."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from socnav_mj.crowd.scenarios import generate, min_spacing
from socnav_mj.gym import SocNavEnv
from socnav_mj.hitl.env import (
    GOAL_RGBA,
    PEDESTRIAN_RGBA,
    ROBOT_RGBA,
    HitlEnv,
    hitl_task_config,
)
from socnav_mj.hitl.safety import HitlFault
from socnav_mj.hitl.settings import load_settings
from socnav_mj.hitl.sim import BaseConfig, InProcessLink, SimulatedBase
from socnav_mj.suite.config import load_config

SETTINGS = load_settings()


def keep_left_waypoints(env: HitlEnv) -> np.ndarray:
    """A scripted policy: sidestep to x = -1.3 m, walk up the left side, then cut to the goal."""
    p = env.task.robot_state.position
    if p[1] < 2.2:
        target = np.array([-1.3, min(p[1] + 1.5, 2.4)]) if abs(p[0] + 1.3) < 0.3 or p[1] > -2.8 \
            else np.array([-1.3, -2.9])
    else:
        target = np.array([0.0, 3.0])
    d = (target - p) / max(float(np.linalg.norm(target - p)), 0.5)
    return np.array([d[1], -d[0]])  # task frame -> robot frame (heading +y)


@pytest.fixture(scope="module")
def env() -> HitlEnv:
    e = HitlEnv("Corridor5KeepLeft")
    yield e
    e.close()


@pytest.mark.parametrize("task", ["Corridor5KeepLeft", "Corridor5KeepRight"])
def test_spaces_and_info_keys_are_the_simulated_tasks(task: str) -> None:
    hitl, sim = HitlEnv(task), SocNavEnv(task)
    assert hitl.observation_space == sim.observation_space
    assert hitl.action_space == sim.action_space
    obs, info = hitl.reset(seed=0)
    sim_obs, sim_info = sim.reset(seed=0)
    assert set(sim_info) <= set(info) and {"left_area", "fault", "odom_age"} <= set(info)
    assert hitl.observation_space.contains(obs)
    _, _, _, _, info = hitl.step(np.zeros(2, np.float32))
    assert set(sim.step(np.zeros(2, np.float32))[4]) <= set(info)
    hitl.close()


def test_the_scenario_is_the_seeded_layout_scaled_into_the_area(env: HitlEnv) -> None:
    s = SETTINGS.area.scale
    env.reset(seed=7)
    sc = env.task.scenario
    # the simulated task's generator on the same seed, with the radii / scale, then x scale
    sim = load_config("Corridor5KeepLeft")
    expect = generate("corridor", np.random.RandomState(7), 5, ped_radius=0.3 / s,
                      robot_radius=0.3 / s, discomfort_dist=0.2 / s,
                      flow={**sim.scenario["flow"], "min_gap": min_spacing(0.3, 0.3, 0.2) / s})
    assert np.allclose(sc.ped_starts, expect.ped_starts * s)
    assert np.allclose(sc.robot_start, [0.0, -3.0]) and np.allclose(sc.robot_goal, [0.0, 3.0])
    assert np.all(np.abs(sc.ped_starts[:, 0]) <= 0.25 * s + 1e-9)
    spacing = np.linalg.norm(sc.ped_starts[:, None] - sc.ped_starts[None], axis=2)
    assert spacing[np.triu_indices(5, 1)].min() >= min_spacing(0.3, 0.3, 0.2) - 1e-9
    assert env.task.flow.half_length == pytest.approx(7.0 * s)  # re-entries at the scaled ends
    assert env.task.max_speed == 0.5 and env.config.time_limit == 45.0 != sim.time_limit
    # the virtual crowd walks at the robot's speed (baselines/hitl.toml [crowd]); simulation's at 1 m/s
    assert sim.pedestrian_speed == 1.0 and env.task.crowd.v_pref == 0.5


def test_virtual_pedestrians_walk_at_the_configured_speed() -> None:
    """[crowd] pedestrian_speed reaches the crowd: nobody walks faster, and the free ones walk at it."""
    speeds = {}
    for v in (0.5, 0.8):
        st = load_settings()
        st = dataclasses.replace(st, crowd=dataclasses.replace(st.crowd, pedestrian_speed=v))
        e = HitlEnv("Corridor5KeepLeft", settings=st)
        try:
            e.reset(seed=3)
            seen = []
            for _ in range(8):
                e.step(np.zeros(2, dtype=np.float32))
                seen.append(np.linalg.norm(e.task.crowd.velocities, axis=1))
            speeds[v] = np.concatenate(seen)
        finally:
            e.close()
    for v, s in speeds.items():
        assert s.max() <= v + 1e-6 and s.max() >= 0.9 * v, (v, s.max())


def test_a_scripted_policy_reaches_the_goal_and_markers_follow(env: HitlEnv) -> None:
    obs, info = env.reset(seed=0)
    done, steps, ret = False, 0, 0.0
    while not done:
        obs, reward, terminated, truncated, info = env.step(keep_left_waypoints(env))
        done, steps, ret = terminated or truncated, steps + 1, ret + reward
        if steps == 1:
            markers = env.link.markers
            assert [m.rgba for m in markers] == [PEDESTRIAN_RGBA] * 5 + [GOAL_RGBA, ROBOT_RGBA]
            odom = env.link.latest()
            assert (markers[-1].x, markers[-1].y) == (odom.x, odom.y)  # the robot where odom says
    assert info["is_success"] and not info["collision"] and not info["left_area"]
    assert info["fault"] is None
    # eq. (1) on the last step: +1, unless a pedestrian was within the discomfort distance
    penalty = env.config.reward.convention_penalty * info["convention_violation"]
    assert reward - penalty == 1.0 or info["min_clearance"] < env.config.reward.discomfort_distance
    assert info["nav_time"] == pytest.approx(0.25 * steps)
    # the base was told to stop at the end, and the link clock ran one period per step
    assert env.link.sent[-1][1].vx == 0.0 and env.link.sent[-1][1].vy == 0.0


def test_reset_drives_the_robot_back_without_teleporting(env: HitlEnv) -> None:
    env.reset(seed=2)
    for _ in range(8):  # drive away from the start, sideways, out of the pedestrians' way
        _, _, terminated, truncated, _ = env.step(np.array([0.0, 1.0]))
        if terminated or truncated:
            break
    base = env.link.base
    away = base.true_state()
    t0 = env.link.now()
    start_odom = env.frame.to_odom(0.0, -3.0)
    dist = math.hypot(away.x - start_odom[0], away.y - start_odom[1])
    assert dist > 0.5
    env.reset(seed=3)
    truth = base.true_state()
    rs = SETTINGS.reset
    assert math.hypot(truth.x - start_odom[0], truth.y - start_odom[1]) < rs.position_tolerance + 0.02
    assert abs(truth.yaw - env.frame.yaw_to_odom(math.pi / 2)) < rs.yaw_tolerance + 0.02
    assert base.speed() < 0.05
    assert env.link.now() - t0 >= dist / SETTINGS.robot.max_speed  # driven, at most at 0.5 m/s
    assert env.last_reset["link_s"] == pytest.approx(env.link.now() - t0, abs=0.05)


def test_reset_is_reproducible_from_the_seed() -> None:
    def first_steps() -> list[np.ndarray]:
        e = HitlEnv("Corridor5KeepLeft")
        obs, _ = e.reset(seed=11)
        out = [obs["pedestrians"]]
        for _ in range(3):
            obs = e.step(np.array([1.0, 0.0]))[0]
            out.append(np.concatenate([obs["robot"][None, :4], obs["pedestrians"]]))
        return out

    for a, b in zip(first_steps(), first_steps(), strict=True):
        assert np.array_equal(a, b)


def test_the_task_frame_makes_the_odom_placement_invisible() -> None:
    """The same episode with the base switched on at another odom pose looks the same."""
    def run(start: tuple[float, float, float]) -> np.ndarray:
        settings = dataclasses.replace(SETTINGS, area=dataclasses.replace(SETTINGS.area,
                                                                          start_pose=start))
        base = SimulatedBase(BaseConfig(pose_noise=0.0, jitter=0.0, start=start))
        e = HitlEnv("Corridor5KeepRight", link=InProcessLink(base), settings=settings)
        obs, _ = e.reset(seed=0)
        rows = []
        for _ in range(6):
            obs, _, terminated, truncated, _ = e.step(np.array([0.3, 1.0]))
            rows.append(np.concatenate([obs["robot"], obs["pedestrians"].ravel()]))
            assert not (terminated or truncated)
        return np.array(rows)

    assert np.allclose(run((0.0, 0.0, 0.0)), run((2.0, -1.0, 1.0)), atol=2e-3)


def test_a_drive_back_that_cannot_finish_in_time_fails_clearly() -> None:
    settings = dataclasses.replace(SETTINGS, reset=dataclasses.replace(SETTINGS.reset, timeout=1.0))
    e = HitlEnv("Corridor5KeepLeft", settings=settings)
    e.reset(seed=0)  # the base starts at the start pose: nothing to drive
    for _ in range(6):
        e.step(np.array([1.0, 0.0]))
    with pytest.raises(HitlFault, match="could not drive the robot back") as err:
        e.reset(seed=1)
    assert err.value.reason == "reset_failed" and e.safety.latched
    assert e.link.base.speed() < 0.05  # and it was stopped


def test_a_scale_that_does_not_fit_the_area_is_refused() -> None:
    settings = dataclasses.replace(SETTINGS, area=dataclasses.replace(SETTINGS.area, scale=1.2))
    with pytest.raises(ValueError, match="does not fit"):
        HitlEnv("Corridor5KeepLeft", settings=settings)
    cfg = hitl_task_config("Corridor5KeepLeft", SETTINGS)
    assert cfg.max_speed == 0.5 and cfg.extras["hitl"]["scale"] == SETTINGS.area.scale


def test_an_episode_is_recorded_and_a_void_one_keeps_its_recording(tmp_path) -> None:
    pytest.importorskip("mcap")
    from socnav_mj.hitl.recording import read_episode, read_metadata

    e = HitlEnv("Corridor5KeepLeft", log_dir=tmp_path, role="train", record=True)
    e.reset(seed=0)
    for _ in range(4):
        e.step(np.array([0.0, 1.0]))
    e.step(np.array([math.nan, 0.0]))  # a fault: the file is kept under a name that says so
    path = tmp_path / "recordings" / "train_00000_fault_bad_command.mcap"
    topics = read_episode(path)
    assert read_metadata(path)["socnav"]["seed"] == "0"
    commands = [c for _, c in topics["/cmd_vel"]]
    assert len(commands) > 4 and (commands[-1].vx, commands[-1].vy) == (0.0, 0.0)  # the stops too
    # the odometry the learner saw: the newest sample at each 20 ms check
    assert len(topics["/odom"]) >= 0.8 * 4 * 0.25 * SETTINGS.standin.odom_rate
    assert len(topics["/socnav/markers"]) == 5  # the start and each step
    assert topics["/socnav/status"][-1][1].state == "fault"


def test_render_draws_the_task_top_down_with_its_floor(tmp_path) -> None:
    """render_mode "rgb_array": frames of the requested size that follow the episode, the top
    camera spanning the floor and the corridor's scaled ends; no render mode, no frame; a wrong
    one is refused."""
    import mujoco

    env = HitlEnv("Corridor5KeepLeft", render_mode="rgb_array", render_size=(96, 64))
    try:
        env.reset(seed=2003)
        first = env.render()
        for _ in range(3):
            env.step(np.array([0.8, 0.0]))
        later = env.render()
        assert first.shape == later.shape == (64, 96, 3) and first.dtype == np.uint8
        assert not np.array_equal(first, later)  # the robot and the crowd moved
        model = env.physics.model.ptr
        top = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "top")
        ends = env.config.scenario["flow"]["half_length"]
        assert model.cam_fovy[top] == pytest.approx(max(SETTINGS.area.length, 2 * ends) + 1.0)
    finally:
        env.close()
    plain = HitlEnv("Corridor5KeepLeft")
    try:
        assert plain.render() is None
    finally:
        plain.close()
    with pytest.raises(ValueError, match="render_mode"):
        HitlEnv("Corridor5KeepLeft", render_mode="human")


def test_the_overview_figure_writes_its_video_and_still(tmp_path) -> None:
    """experiments/hitl_overview.py (Fig. hitl_simulation): one episode, two panels per frame."""
    import importlib.util
    import json
    from pathlib import Path

    import imageio.v2 as imageio

    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location("hitl_overview", root / "experiments" / "hitl_overview.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.main(["--seed", "2001", "--size", "48", "--out", str(tmp_path)]) == 0
    result = json.loads((tmp_path / "overview.json").read_text())
    assert result["frames"] >= 2
    still = imageio.imread(tmp_path / "overview.png")
    assert still.shape == (48, 96, 3)  # the task view and the rover's, side by side
    assert len(imageio.mimread(tmp_path / "overview.mp4")) == result["frames"]
