"""The multimodality probe's state edits and side criterion (experiments/multimodality{,_probe}.py)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"
sys.path.insert(0, str(EXPERIMENTS))

probe = pytest.importorskip("multimodality_probe")
from multimodality import mode_stats  # noqa: E402


def real_like_state(rng: np.random.Generator) -> dict[str, np.ndarray]:
    robot = np.array([6.0, 0.4, np.arctan2(0.4, 6.0), 0.7, -0.3], np.float32)
    peds = rng.normal(size=(5, 4)).astype(np.float32)
    return {"robot": robot, "pedestrians": peds, "mask": np.ones(5, np.float32)}


def test_mirror_is_an_involution_that_swaps_left_and_right() -> None:
    obs = real_like_state(np.random.default_rng(0))
    m = probe.mirror(obs)
    np.testing.assert_array_equal(m["robot"][[1, 2, 4]], -obs["robot"][[1, 2, 4]])
    np.testing.assert_array_equal(m["robot"][[0, 3]], obs["robot"][[0, 3]])
    np.testing.assert_array_equal(m["pedestrians"][:, [1, 3]], -obs["pedestrians"][:, [1, 3]])
    back = probe.mirror(m)
    for k in obs:
        np.testing.assert_array_equal(back[k], obs[k])


def test_made_head_on_keeps_the_crowd_and_puts_one_pedestrian_dead_ahead() -> None:
    obs = real_like_state(np.random.default_rng(1))
    out = probe.made_head_on(obs, ped=2)
    assert out["robot"][4] == 0.0 and out["pedestrians"][2, 1] == 0.0 and out["pedestrians"][2, 3] == 0.0
    # every other pedestrian's absolute velocity (relative + robot) is what it was
    absolute = obs["pedestrians"][:, 2:] + obs["robot"][3:5]
    absolute_new = out["pedestrians"][:, 2:] + out["robot"][3:5]
    others = [0, 1, 3, 4]
    np.testing.assert_allclose(absolute_new[others], absolute[others], atol=1e-6)
    np.testing.assert_array_equal(out["pedestrians"][:, :2][others], obs["pedestrians"][:, :2][others])
    assert obs["robot"][4] == np.float32(-0.3)  # the input is not modified


def test_robot_frame_sides_and_two_modes() -> None:
    rng = np.random.default_rng(2)
    forward = rng.uniform(-1, 1, 256)
    # robot frame: +y is the robot's left
    left_only = np.stack([forward, rng.normal(0.7, 0.05, 256)], 1)
    stats = mode_stats(left_only, probe.ROBOT_FRAME_YAW)
    assert stats["left_share"] == 1.0 and not stats["two_modes"] and probe.side(stats) == "L"
    both = np.stack([forward, np.where(np.arange(256) < 100, -0.7, 0.7) + rng.normal(0, 0.05, 256)], 1)
    stats = mode_stats(both, probe.ROBOT_FRAME_YAW)
    assert stats["two_modes"] and stats["right_share"] == pytest.approx(100 / 256)
    close = np.stack([forward, np.where(np.arange(256) < 100, -0.3, 0.3) + rng.normal(0, 0.1, 256)], 1)
    assert mode_stats(close, probe.ROBOT_FRAME_YAW)["two_modes"]


@pytest.mark.parametrize("draw", [lambda r: r.normal(0, 0.5, 256), lambda r: r.uniform(-1, 1, 256),
                                  lambda r: r.normal(0.2, 0.6, 256).clip(-1, 1)])  # fmt: skip
def test_one_broad_hump_over_both_sides_is_not_two_modes(draw) -> None:
    """Both sides hold >= 10 % of these samples, but their density has no valley (the criterion's job)."""
    rng = np.random.default_rng(3)
    a = np.stack([rng.uniform(-1, 1, 256), draw(rng)], 1)
    stats = mode_stats(a, probe.ROBOT_FRAME_YAW)
    assert min(stats["left_share"], stats["right_share"]) >= 0.1
    assert not stats["two_modes"] and stats["gap_ratio"] > 0.5


def test_head_on_state_is_its_own_mirror_image() -> None:
    obs = probe.head_on_state(2.0, 0.5)
    m = probe.mirror(obs)
    for k in obs:
        np.testing.assert_array_equal(np.abs(m[k]), np.abs(obs[k]))
        np.testing.assert_array_equal(m[k] + 0.0, obs[k] + 0.0)  # -0.0 == 0.0: symmetric up to the sign of zero


def test_goal_frame_rotation_and_oncoming_selection() -> None:
    """distill_multimodality: the goal lies on +x after the rotation, and only oncoming rows are picked."""
    dm = pytest.importorskip("distill_multimodality")
    goal = np.array([[3.0, 4.0], [-2.0, 0.5]])
    heading = np.arctan2(goal[:, 1], goal[:, 0])
    np.testing.assert_allclose(dm.rotate(goal, heading), np.c_[np.hypot(*goal.T), np.zeros(2)], atol=1e-12)
    # two rows, goal 5 m away along (3, 4); row 0 has a pedestrian 2 m ahead walking at the robot,
    # row 1 the same pedestrian walking away
    u = goal[0] / 5.0
    robot = np.tile(np.r_[goal[0], heading[0], 0.0, 0.0], (2, 1)).astype(np.float32)
    ped_pos = 2.0 * u
    peds = np.array([[[*ped_pos, *(-1.2 * u)]], [[*ped_pos, *(1.2 * u)]]], np.float32)
    obs = {"robot": robot, "pedestrians": peds, "mask": np.ones((2, 1), np.float32)}
    np.testing.assert_array_equal(dm.oncoming_rows(obs), [0])


def test_undecided_selection_keeps_only_states_without_a_sidestep() -> None:
    """--max-lateral-speed: the first oncoming state per episode with the robot not yet moving sideways."""
    from multimodality import find_states, oncoming, to_world

    from socnav_mj.policies.base import DEFAULT_BASE, load_base_policy

    if not DEFAULT_BASE.is_file():
        pytest.skip("no shipped base")
    base = load_base_policy(DEFAULT_BASE)
    first = {s["seed"]: s for s in find_states(base, "Corridor5", "holonomic", 6, 30)}
    undecided = find_states(base, "Corridor5", "holonomic", 2, 30, max_lateral_speed=0.15)
    assert len(undecided) == 2  # rare for this base: 2 of the first 30 episodes
    for st in undecided:
        assert abs(to_world(st["obs"]["robot"][3:5], st["yaw"])[0]) < 0.15
        assert oncoming(st["obs"], st["yaw"]) == st["ped"]
        if st["seed"] in first:  # the same episode (same noise stream), so never earlier than the plain pick
            assert st["step"] >= first[st["seed"]]["step"]
    sidestepping = [s for s in first.values() if abs(to_world(s["obs"]["robot"][3:5], s["yaw"])[0]) >= 0.15]
    assert sidestepping, "the plain selection is mostly already sidestepping, so the filter must change it"
    assert find_states(base, "Corridor5", "holonomic", 3, 4, max_lateral_speed=0.0) == []
