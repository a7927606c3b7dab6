"""Pedestrians: CrowdNav-exact ORCA ("orca", the tasks' crowd from v1) and navground's models
("orca_navground", the v0 crowd; "social_force"; "hrvo"), their settings and behaviour."""

from __future__ import annotations

from pathlib import Path

import gymnasium
import numpy as np
import pytest

from socnav_mj.crowd.orca import crowd_statistics, deviation_statistics
from socnav_mj.crowd.pedestrians import Crowd
from socnav_mj.suite import load_config, make_task


def test_orca_settings_are_crowdnavs():
    crowd = Crowd(model="orca_navground")
    crowd.reset(np.array([[0.0, 0.0]]), np.array([[5.0, 0.0]]))
    b = crowd._agents[0].behavior
    assert b.radius == pytest.approx(0.3)
    assert b.safety_margin == pytest.approx(0.01)  # CrowdNav's +0.01 rvo2 radius
    assert b.optimal_speed == pytest.approx(1.0)
    assert b.horizon == pytest.approx(5.0)  # neighbour range 2 x horizon = 10 m
    assert b.time_horizon == pytest.approx(5.0)
    assert b.get("max_neighbors") == 10


@pytest.mark.parametrize("model", ["orca", "orca_navground"])
def test_preferred_velocity_slows_within_one_metre(model):
    crowd = Crowd(model=model)
    crowd.reset(np.array([[0.0, 0.0]]), np.array([[3.0, 0.0]]))
    speeds = []
    for _ in range(16):
        crowd.step(0.25)
        speeds.append(np.linalg.norm(crowd.velocities[0]))
    # Full preferred speed for the first 2 m (8 steps), then CrowdNav's |v_pref| = min(1, d):
    # the distance shrinks by (1 - dt) = 0.75 per step instead of the walker stopping dead.
    np.testing.assert_allclose(speeds[:8], 1.0, atol=1e-3)
    np.testing.assert_allclose(speeds[8:], 0.75 ** np.arange(8), atol=0.015)
    assert np.linalg.norm(crowd.positions[0] - [3.0, 0.0]) == pytest.approx(0.75**8, abs=0.01)


@pytest.mark.parametrize("model", ["orca", "orca_navground"])
def test_head_on_pedestrians_avoid_each_other(model):
    crowd = Crowd(model=model)
    # Slightly off-axis: a perfectly symmetric head-on pair deadlocks in ORCA (CrowdNav left its
    # symmetry-breaking perturbation commented out, and so do we).
    crowd.reset(np.array([[-3.0, 0.05], [3.0, -0.05]]), np.array([[3.0, 0.05], [-3.0, -0.05]]))
    gaps = []
    for _ in range(30):
        crowd.step(0.25)
        gaps.append(np.linalg.norm(crowd.positions[0] - crowd.positions[1]))
    assert min(gaps) > 0.6  # never overlap (radii 0.3 + 0.3)
    assert np.linalg.norm(crowd.positions[0] - [3.0, 0.05]) < 0.5


def _min_robot_distance(robot_visible: bool, model: str) -> float:
    """A pedestrian walks at a robot that stands still on its path."""
    crowd = Crowd(model=model, robot_visible=robot_visible)
    crowd.reset(np.array([[0.0, -3.0]]), np.array([[0.0, 3.0]]))
    robot = np.array([0.0, 0.0])
    dists = []
    for _ in range(30):
        crowd.step(0.25, robot, np.zeros(2))
        dists.append(np.linalg.norm(crowd.positions[0] - robot))
    return min(dists)


@pytest.mark.parametrize("model", ["orca", "orca_navground"])
def test_robot_invisible_by_default_and_visible_on_request(model):
    assert _min_robot_distance(robot_visible=False, model=model) < 0.1  # walks straight through
    assert _min_robot_distance(robot_visible=True, model=model) > 0.55  # goes around it


@pytest.mark.parametrize("model", ["social_force", "hrvo"])
def test_alternative_crowd_models(model):
    env = gymnasium.make("socnav_mj/Circle15-v0", robot="holonomic", crowd=model).unwrapped
    env.reset(seed=0)
    start = env.task.crowd.positions.copy()
    for _ in range(8):
        env.step(np.zeros(2, dtype=np.float32))
    moved = np.linalg.norm(env.task.crowd.positions - start, axis=1)
    assert np.all(moved > 0.5)
    assert env.task.crowd.model == model


def test_corridor_flow_lasts_the_whole_episode():
    from socnav_mj.suite import load_config, make_task

    # Drive the task directly so that a pedestrian walking into the (invisible) robot does not
    # end the run: we watch the flow for the full 30 s.
    physics, task = make_task(load_config("Corridor5", robot="holonomic"), random=3)
    with physics.reset_context():
        task.initialize_episode(physics)
    prev = task.crowd.positions.copy()
    reentries = near_robot_zone = 0
    directions_seen = set()
    for _ in range(120):
        task.before_step(np.zeros(2), physics)
        physics.step(1)
        task.after_step(physics)
        pos = task.crowd.positions
        reentries += int(np.sum(np.abs(pos[:, 1] - prev[:, 1]) > 5.0))
        in_zone = np.abs(pos[:, 1]) < 4.0
        near_robot_zone += int(np.any(in_zone))
        directions_seen |= set(np.sign(task.crowd.velocities[in_zone, 1]).astype(int).tolist())
        prev = pos.copy()
    assert reentries >= 3
    # pedestrians keep crossing the robot's route zone, in both directions, for all 30 s
    assert near_robot_zone == 120
    assert {-1, 1} <= directions_seen


def test_teleported_pedestrian_is_sensed_at_once():
    # navground refreshes its neighbour index only inside update(); the crowd must refresh it
    # after writing positions from Python, or the walker would be invisible for one step.
    crowd = Crowd(model="orca_navground")
    crowd.reset(np.array([[0.0, 0.0], [50.0, 0.0]]), np.array([[5.0, 0.0], [55.0, 0.0]]))
    crowd.step(0.25)
    crowd.teleport(1, np.array([1.5, 0.0]), np.array([-5.0, 0.0]))
    crowd.step(0.25)
    neighbors = crowd._agents[0].behavior.environment_state.neighbors
    assert len(neighbors) == 1
    np.testing.assert_allclose(neighbors[0].position, [1.5, 0.0], atol=1e-5)


def test_visible_robot_is_sensed_where_it_is_now():
    crowd = Crowd(model="orca_navground", robot_visible=True)
    crowd.reset(np.array([[0.0, 0.0]]), np.array([[5.0, 0.0]]))
    crowd.step(0.25, np.array([30.0, 0.0]), np.zeros(2))
    crowd.step(0.25, np.array([1.5, 0.0]), np.zeros(2))
    neighbors = crowd._agents[0].behavior.environment_state.neighbors
    assert len(neighbors) == 1
    np.testing.assert_allclose(neighbors[0].position, [1.5, 0.0], atol=1e-5)


def test_crowd_step_before_reset_is_an_error():
    with pytest.raises(RuntimeError, match="before Crowd.reset"):
        Crowd().step(0.25)


def test_unknown_crowd_model():
    with pytest.raises(ValueError, match="unknown crowd model"):
        Crowd(model="boids")


# -- v1: the tasks' crowd is CrowdNav's ------------------------------------------------------
DATA = Path(__file__).resolve().parent / "data"


@pytest.mark.parametrize(("task", "recording"), [
    ("Circle15", "crowdnav_circle15_cases200-249.npz"),
    ("Square30", "crowdnav_square30_cases200-249.npz"),
])
def test_v1_task_crowd_replays_crowdnav(task, recording):
    """The crowd a v1 task builds, given a recording's starts and goals, walks CrowdNav's paths
    (the thresholds of test_crowdnav_orca.py)."""
    cfg = load_config(task)
    assert cfg.version == 1 and cfg.crowd["model"] == "orca"
    _, sim = make_task(load_config(task, robot="holonomic"), random=0)
    crowd = sim.crowd
    rec = np.load(DATA / recording)
    dt, steps = float(rec["dt"]), rec["humans"].shape[1] - 1
    assert crowd.ped_radius == pytest.approx(float(rec["radius"]))
    paths = []
    for starts, goals in zip(rec["starts"], rec["goals"], strict=True):
        crowd.reset(starts, goals)
        path = [crowd.positions.copy()]
        for _ in range(steps):
            crowd.step(dt, np.zeros(2), np.zeros(2))
            path.append(crowd.positions.copy())
        paths.append(path)
    ours, theirs = np.array(paths), rec["humans"].astype(np.float64)
    dev = deviation_statistics(ours, theirs)
    assert dev["median"] <= 0.005 and dev["mean"] <= 0.10, dev
    mine, ref = (crowd_statistics(x, rec["goals"], dt) for x in (ours, theirs))
    assert 1 / 1.5 <= mine["close_pair_share"] / ref["close_pair_share"] <= 1.5, (mine, ref)
    assert mine["min_distance"] >= 0.5, mine


def _nearest_pairs(task: str, seeds: range) -> list[float]:
    """The closest pedestrian pair of every step of whole episodes (robot standing still)."""
    nearest = []
    for seed in seeds:
        physics, sim = make_task(load_config(task, robot="holonomic"), random=seed)
        with physics.reset_context():
            sim.initialize_episode(physics)
        i, j = np.triu_indices(sim.crowd.num_pedestrians, 1)
        for _ in range(sim.config.max_steps):
            sim.before_step(np.zeros(2), physics)
            physics.step(1)
            sim.after_step(physics)
            p = sim.crowd.positions
            nearest.append(float(np.linalg.norm(p[i] - p[j], axis=1).min()))
    return nearest


def test_v1_pedestrians_never_come_closer_than_half_a_metre():
    nearest = _nearest_pairs("Circle15", range(3))
    assert len(nearest) == 3 * 120
    assert min(nearest) >= 0.5
    # navground's ORCA (v0) crowds more on the same layouts: more steps with a pair < 0.6 m
    v0 = _nearest_pairs("Circle15-v0", range(3))
    assert np.mean(np.array(v0) < 0.6) > np.mean(np.array(nearest) < 0.6)


def test_v1_teleported_pedestrian_is_sensed_at_once():
    """A corridor re-entry under OrcaCrowd: the next solve sees the walker where it now is."""
    crowd = Crowd()
    crowd.reset(np.array([[0.0, 0.0], [50.0, 0.0]]), np.array([[5.0, 0.0], [55.0, 0.0]]))
    crowd.step(0.25)
    crowd.teleport(1, np.array([1.5, 0.0]), np.array([-5.0, 0.0]))
    np.testing.assert_array_equal(crowd.velocities[1], 0.0)
    crowd.step(0.25)
    assert crowd.velocities[0, 0] < 0.9  # pedestrian 0 brakes for the walker 1.25 m ahead
    assert crowd.velocities[1, 0] < 0.0  # and the walker heads for its new goal


def test_v1_uses_the_tasks_pedestrian_radius():
    crowd = make_task(load_config("Circle15", robot="holonomic"), random=0)[1].crowd
    assert crowd._orca is not None and crowd._orca.radius == crowd.ped_radius == 0.3
    crowd = Crowd(ped_radius=0.45)
    assert crowd._orca.rvo_radius == pytest.approx(0.46)


def test_navground_orca_at_its_goal_stays_finite():
    """navground's desired_velocity_towards_point at the agent's own position is garbage; the
    point target's tolerance keeps the v0 crowd off it: a pedestrian on its goal stays put."""
    crowd = Crowd(model="orca_navground")
    crowd.reset(np.array([[1.0, 2.0], [6.0, 2.0]]), np.array([[1.0, 2.0], [9.0, 2.0]]))
    for _ in range(4):
        crowd.step(0.25)
        assert np.all(np.isfinite(crowd.velocities)) and np.abs(crowd.velocities).max() <= 1.0
    np.testing.assert_allclose(crowd.positions[0], [1.0, 2.0], atol=1e-9)
