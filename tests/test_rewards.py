"""Eq. (1) branch by branch, and each convention on scripted robots that pass on each side."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest

from socnav_mj.rewards import (
    RewardConfig,
    convention_violated,
    navigation_reward,
    swept_clearance,
)

CFG = RewardConfig()


@pytest.mark.parametrize(
    "clearance, goal_distance, expected",
    [
        (-0.01, 5.0, -0.25),  # collision
        (-0.01, 0.0, -0.25),  # collision beats reaching the goal
        (0.1, 5.0, (0.1 - 0.2) * 0.125),  # discomfort
        (0.0, 5.0, -0.2 * 0.125),  # touching is discomfort, not collision (d < 0 collides)
        (0.1, 0.1, (0.1 - 0.2) * 0.125),  # eq. (1) order: discomfort before the goal
        (0.5, 0.3, 1.0),  # goal within the robot radius (inclusive)
        (0.5, 0.31, 0.0),  # just outside: nothing
        (np.inf, 3.0, 0.0),  # no pedestrians
    ],
)
def test_navigation_reward_branches(clearance, goal_distance, expected):
    assert navigation_reward(CFG, clearance, goal_distance, radius=0.3) == pytest.approx(expected)


def test_swept_clearance_catches_a_crossing_between_samples():
    # The pedestrian jumps from one side of the robot to the other within one step: its start
    # and end are both 1 m away, but it passes through the robot on the way.
    clearance = swept_clearance(
        np.zeros(2), np.zeros(2), np.array([[-1.0, 0.0]]), np.array([[1.0, 0.0]]), 0.6
    )
    assert clearance[0] == pytest.approx(-0.6)
    # Parallel motion at 1 m keeps 1 m - 0.6 m clearance.
    clearance = swept_clearance(
        np.array([0.0, 0.0]), np.array([0.0, 0.25]), np.array([[1.0, 0.0]]), np.array([[1.0, 0.25]]), 0.6
    )
    assert clearance[0] == pytest.approx(0.4)


def test_area_convention():
    cfg = RewardConfig(convention="area")
    none = np.zeros((0, 2))
    assert not convention_violated(cfg, np.array([2.5, 0.0]), none)
    assert convention_violated(cfg, np.array([2.51, 0.0]), none)
    assert convention_violated(cfg, np.array([-2.6, 3.0]), none)


@pytest.mark.parametrize("convention", ["keep_left", "keep_right"])
def test_keep_side_geometry(convention):
    cfg = RewardConfig(convention=convention)
    ped = np.array([[0.0, 0.0]])
    robot_right_of_ped = np.array([0.8, 0.2])  # +x is right, seen from above
    robot_left_of_ped = np.array([-0.8, -0.2])
    far_ahead = np.array([-0.8, 1.5])  # not alongside: nobody is being passed
    wide = np.array([-2.5, 0.0])  # more than 2 m aside: not passing either
    right_ok = convention == "keep_right"
    assert convention_violated(cfg, robot_right_of_ped, ped) is (not right_ok)
    assert convention_violated(cfg, robot_left_of_ped, ped) is right_ok
    assert not convention_violated(cfg, far_ahead, ped)
    assert not convention_violated(cfg, wide, ped)
    # Directly behind or in front at the same x counts as failing to keep to the side.
    assert convention_violated(cfg, np.array([0.0, 0.5]), ped)


def _scripted_corridor_run(task: str, side: float) -> tuple[int, dict]:
    """One oncoming pedestrian on the centre line; the robot sidesteps to x = 1.2 * side,
    walks up past it, and returns to the centre line once clear of it."""
    env = gymnasium.make(task, robot="holonomic", num_pedestrians=1).unwrapped
    env.reset(seed=0)
    env.task.crowd.reset(np.array([[0.0, 4.0]]), np.array([[0.0, -7.0]]))
    env.task._directions = np.array([-1.0])
    violations = 0
    info = {}
    for _ in range(200):
        pos = env.task.robot_state.position
        ped = env.task.crowd.positions[0]
        passed = pos[1] > ped[1] + 1.5
        target_x = 0.0 if passed else side * 1.2
        world = np.array([target_x - pos[0], 0.0]) if abs(target_x - pos[0]) > 0.05 else None
        if world is None:
            world = env.task.scenario.robot_goal - pos
            world[0] = target_x - pos[0]
        yaw = env.task.robot_state.yaw
        c, s = np.cos(yaw), np.sin(yaw)
        body = np.array([c * world[0] + s * world[1], -s * world[0] + c * world[1]])
        action = body / max(np.linalg.norm(body), 1e-9)
        _, _, term, trunc, info = env.step(action.astype(np.float32))
        violations += int(info["convention_violation"])
        if term or trunc:
            break
    return violations, info


@pytest.mark.parametrize(
    "task, good_side",
    [("socnav_mj/Corridor5KeepRight-v0", +1.0), ("socnav_mj/Corridor5KeepLeft-v0", -1.0)],
)
def test_keep_side_on_scripted_passes(task, good_side):
    # One oncoming pedestrian on the centre line; the robot passes it on either side.
    good_violations, good_info = _scripted_corridor_run(task, good_side)
    bad_violations, bad_info = _scripted_corridor_run(task, -good_side)
    assert good_info["is_success"] and bad_info["is_success"]
    assert good_violations == 0
    assert bad_violations >= 2  # every step alongside the pedestrian on the wrong side


def test_area_on_scripted_runs():
    inside, info_in = _scripted_corridor_run("socnav_mj/Corridor5Area-v0", +1.0)  # x = 1.2
    assert info_in["is_success"] and inside == 0
    env = gymnasium.make("socnav_mj/Corridor5Area-v0", robot="holonomic", num_pedestrians=0).unwrapped
    env.reset(seed=0)
    rewards, xs = [], []
    while env.task.robot_state.position[0] < 3.0:
        _, r, *_ = env.step(np.array([0.0, -1.0], dtype=np.float32))  # robot -y = world +x
        rewards.append(r)
        xs.append(env.task.robot_state.position[0])
    # -0.25 exactly on the steps that end beyond |x| = 2.5 m, nothing before.
    expected = [-0.25 if x > 2.5 else 0.0 for x in xs]
    assert rewards == pytest.approx(expected) and rewards[-1] == pytest.approx(-0.25)


def test_rewards_end_to_end_collision_and_success():
    env = gymnasium.make("socnav_mj/Circle15-v0", robot="holonomic").unwrapped
    env.reset(seed=1000)
    total, term = 0.0, False
    while not term:
        _, r, term, trunc, info = env.step(np.array([1.0, 0.0], dtype=np.float32))
        if trunc:
            break
    assert info["collision"] and r == pytest.approx(-0.25) and info["min_clearance"] < 0
    env = gymnasium.make("socnav_mj/Circle15-v0", robot="holonomic", num_pedestrians=0).unwrapped
    env.reset(seed=0)
    for _ in range(40):
        _, r, term, trunc, info = env.step(np.array([1.0, 0.0], dtype=np.float32))
        total += r
        if term:
            break
    assert info["is_success"] and r == 1.0 and total == 1.0
    assert info["nav_time"] == pytest.approx(8.0, abs=0.25)


def _random_steps(rng, n, trials):
    """Random robot and pedestrian moves of one step, some of them exactly at rest or aligned."""
    for t in range(trials):
        rs, re = rng.normal(0, 2, 2), rng.normal(0, 2, 2)
        ps = rng.normal(0, 2, (n, 2))
        pe = ps + rng.normal(0, 0.3, (n, 2))
        if t % 5 == 0:
            pe[: n // 2] = ps[: n // 2]  # pedestrians at rest
            re = rs.copy()
        if t % 7 == 0:
            pe[-1] = ps[-1] + (re - rs)  # moving with the robot: zero relative displacement
        yield rs, re, ps, pe


@pytest.mark.parametrize("n", [1, 5, 30])
def test_compiled_step_geometry_equals_the_numpy_definitions(n):
    """The task's compiled step (`_step_jit.step_geometry`) gives bit for bit the minimum of
    `swept_clearance`, `convention_violated` for either side and the corridor arrivals, and
    writes the pedestrians' mocap rows and nothing else."""
    from socnav_mj.suite._step_jit import CONVENTION_CODES, step_geometry

    rng = np.random.default_rng(n)
    seen = set()
    for rs, re, ps, pe in _random_steps(rng, n, 300):
        goals = pe + rng.normal(0, 0.6, (n, 2))
        want = float(swept_clearance(rs, re, ps, pe, 0.6).min())
        for convention in ("keep_left", "keep_right", "none"):
            cfg = RewardConfig(convention=convention)
            arrived = np.zeros(n, dtype=bool)
            mocap, rows = np.zeros((n + 2, 3)), np.arange(1, n + 1)
            got, violated, count = step_geometry(
                ps, pe, rs, re, 0.6, CONVENTION_CODES[convention], cfg.passing_longitudinal,
                cfg.passing_lateral, goals, 0.5, arrived, mocap, rows)
            assert np.float64(got).view(np.int64) == np.float64(want).view(np.int64)
            np.testing.assert_array_equal(mocap[1:-1, :2], pe)  # the pedestrians' poses
            assert not mocap[[0, -1]].any() and not mocap[:, 2].any()
            assert violated == convention_violated(cfg, re, pe)
            np.testing.assert_array_equal(arrived, np.linalg.norm(goals - pe, axis=1) <= 0.5)
            assert count == arrived.sum()
            seen.add((convention, violated))
    assert {("keep_left", True), ("keep_left", False), ("keep_right", True)} <= seen
