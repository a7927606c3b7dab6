"""dm_control suite_test.py-style checks for every task, plus gymnasium's check_env."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
from dm_env import specs
from gymnasium.utils.env_checker import check_env

import socnav_mj
from socnav_mj import suite
from socnav_mj.gym import TASK_IDS

ROBOTS = ["holonomic"]
try:
    import socnav_mj.robots.mecanum  # noqa: F401

    ROBOTS.append("mecanum")
except ImportError:  # pragma: no cover - until the rover lands
    pass


def test_all_tasks_registered():
    assert set(suite.ALL_TASKS) == set(TASK_IDS.values())
    for env_id in TASK_IDS:
        assert env_id in gymnasium.registry


@pytest.mark.parametrize("task", suite.ALL_TASKS)
def test_dm_control_specs_and_determinism(task):
    env_a = suite.load(task, robot="holonomic", random=7)
    env_b = suite.load(task, robot="holonomic", random=7)
    action_spec = env_a.action_spec()
    assert action_spec.shape == (2,)
    np.testing.assert_array_equal(action_spec.minimum, -1.0)
    np.testing.assert_array_equal(action_spec.maximum, 1.0)
    obs_spec = env_a.observation_spec()
    rng = np.random.RandomState(0)
    ts_a, ts_b = env_a.reset(), env_b.reset()
    previous = None
    for _ in range(30):
        for name, spec in obs_spec.items():
            value = ts_a.observation[name]
            spec.validate(value)
            assert np.all(np.isfinite(value)), name
        if previous is not None:  # consecutive observations must not share memory
            for name in obs_spec:
                assert not np.shares_memory(previous[name], ts_a.observation[name])
        previous = ts_a.observation
        for name in obs_spec:
            np.testing.assert_array_equal(ts_a.observation[name], ts_b.observation[name])
        assert ts_a.reward == ts_b.reward
        if ts_a.last():
            ts_a, ts_b = env_a.reset(), env_b.reset()
            continue
        action = rng.uniform(-1, 1, size=2)
        ts_a, ts_b = env_a.step(action), env_b.step(action)
        assert isinstance(ts_a.reward, float)
        assert ts_a.discount in (0.0, 1.0)


@pytest.mark.parametrize("task", suite.ALL_TASKS)
def test_initial_state_is_randomised_and_named(task):
    env = suite.load(task, robot="holonomic", random=3)
    first = env.reset().observation["pedestrians"].copy()
    second = env.reset().observation["pedestrians"].copy()
    assert not np.allclose(first, second)
    model = env.physics.model
    for kind, count in (("body", model.nbody), ("geom", model.ngeom), ("joint", model.njnt),
                        ("actuator", model.nu), ("camera", model.ncam)):
        for i in range(count):
            if kind == "body" and i == 0:
                continue  # the world body
            assert model.id2name(i, kind), f"unnamed {kind} {i}"
    assert model.ncam >= 2


@pytest.mark.parametrize("robot", ROBOTS)
@pytest.mark.parametrize("env_id", list(TASK_IDS))
def test_check_env(env_id, robot):
    env = gymnasium.make(env_id, robot=robot)
    check_env(env.unwrapped, skip_render_check=True)
    env.close()


@pytest.mark.parametrize(
    "env_id, kwargs",
    [
        ("socnav_mj/Circle15-v0", {}),
        ("socnav_mj/Corridor5-v0", {}),  # re-entries teleport pedestrians
        ("socnav_mj/Corridor5-v0", {"robot_visible": True}),
        ("socnav_mj/Circle15-v0", {"crowd": "social_force"}),
    ],
)
def test_reset_seed_reproduces_episode(env_id, kwargs):
    env = gymnasium.make(env_id, robot="holonomic", **kwargs).unwrapped
    actions = np.random.default_rng(0).uniform(-1, 1, size=(40, 2)).astype(np.float32)

    def rollout(seed):
        obs, _ = env.reset(seed=seed)
        out = [obs["pedestrians"].copy()]
        for a in actions:
            obs, r, term, trunc, _ = env.step(a)
            out.append(np.concatenate([obs["robot"], obs["pedestrians"].ravel(), [r]]))
            if term or trunc:
                break
        return out

    first = rollout(1234)
    for other in (99, 7, 3):  # other episodes in between: the world is reused, nothing may leak
        rollout(other)
    second = rollout(1234)
    fresh = gymnasium.make(env_id, robot="holonomic", **kwargs).unwrapped
    env, reused = fresh, env
    third = rollout(1234)
    env = reused
    assert len(third) == len(first)
    for a, b in zip(first, third, strict=True):
        np.testing.assert_array_equal(a, b)
    assert len(first) == len(second)
    for a, b in zip(first, second, strict=True):
        np.testing.assert_array_equal(a, b)
    assert not np.array_equal(rollout(1235)[0], first[0])


def test_observation_is_robot_frame():
    env = gymnasium.make("socnav_mj/Circle15-v0", robot="holonomic").unwrapped
    obs, _ = env.reset(seed=0)
    # At reset the robot faces its goal 8 m ahead: goal on the robot's +x axis, angle 0.
    np.testing.assert_allclose(obs["robot"][:3], [8.0, 0.0, 0.0], atol=1e-5)
    # Moving "forward" (+x in the robot frame) moves the robot towards the goal (+y world).
    obs, *_ = env.step(np.array([1.0, 0.0], dtype=np.float32))
    np.testing.assert_allclose(env.task.robot_state.position, [0.0, -3.75], atol=1e-3)
    np.testing.assert_allclose(obs["robot"][3:], [1.0, 0.0], atol=1e-3)
    # A pedestrian's observed position is its world offset rotated into the robot frame.
    rel_world = env.task.crowd.positions[0] - env.task.robot_state.position
    np.testing.assert_allclose(obs["pedestrians"][0, :2], [rel_world[1], -rel_world[0]], atol=1e-4)


def test_speed_is_clipped_to_max_speed():
    env = gymnasium.make("socnav_mj/Circle15-v0", robot="holonomic", max_speed=0.5).unwrapped
    env.reset(seed=0)
    env.step(np.array([1.0, 1.0], dtype=np.float32))
    assert np.linalg.norm(env.task.robot_state.velocity) == pytest.approx(0.5, rel=1e-3)


def test_time_limit_truncates_at_30_s():
    env = gymnasium.make("socnav_mj/Corridor5-v0", robot="holonomic", num_pedestrians=0)
    env.reset(seed=0)
    steps = 0
    while True:
        _, _, term, trunc, info = env.step(np.zeros(2, dtype=np.float32))
        steps += 1
        if term or trunc:
            break
    assert trunc and not term and info["timeout"]
    assert steps == 120 and info["nav_time"] == pytest.approx(30.0)


def test_dm_control_time_limit_is_a_truncation():
    env = suite.load("Corridor5", robot="holonomic", num_pedestrians=0, random=0)
    ts = env.reset()
    steps = 0
    while not ts.last():
        ts = env.step(np.zeros(2))
        steps += 1
    assert steps == 120 and ts.discount == 1.0


@pytest.mark.parametrize("vector_cls", [gymnasium.vector.SyncVectorEnv, gymnasium.vector.AsyncVectorEnv])
def test_vector_envs(vector_cls):
    fns = [lambda: gymnasium.make("socnav_mj/Corridor5KeepRight-v0", robot="holonomic")] * 2
    envs = vector_cls(fns)
    obs, _ = envs.reset(seed=[1, 2])
    assert obs["pedestrians"].shape == (2, 5, 4)
    for _ in range(5):
        obs, reward, term, trunc, info = envs.step(envs.action_space.sample())
    assert reward.shape == (2,) and np.all(np.isfinite(obs["robot"]))
    envs.close()


def test_spec_arrays_are_float32():
    env = suite.load("Square30", robot="holonomic", random=0)
    for spec in env.observation_spec().values():
        assert isinstance(spec, specs.Array) and spec.dtype == np.float32
    assert socnav_mj.__version__


def _reflect(points: np.ndarray, origin: np.ndarray, yaw: float, is_vector: bool) -> np.ndarray:
    """World points (or vectors) reflected across the line through `origin` along heading `yaw`."""
    c2, s2 = np.cos(2 * yaw), np.sin(2 * yaw)
    m = np.array([[c2, s2], [s2, -c2]])
    return points @ m.T if is_vector else origin + (points - origin) @ m.T


def test_mirror_observation_is_the_reflected_scene():
    """observe() of the scene reflected across the robot's heading equals mirror_observation(observe())."""
    from socnav_mj.robots.base import RobotState

    env = gymnasium.make("socnav_mj/Square30-v0", robot="holonomic").unwrapped
    env.reset(seed=3)
    for _ in range(6):
        env.step(np.array([0.6, -0.4], dtype=np.float32))
    task = env.task
    task.robot_state = RobotState(task.robot_state.position, 0.7, task.robot_state.velocity)  # yaw off-axis
    robot, peds, mask = task.observe(env.physics)
    assert abs(robot[1]) > 0.1 and abs(robot[4]) > 0.05 and np.abs(peds[:, 1]).min() > 1e-3
    p, yaw = task.robot_state.position.copy(), task.robot_state.yaw
    task.robot_state = RobotState(p, yaw, _reflect(task.robot_state.velocity, p, yaw, True))
    task.scenario.robot_goal = _reflect(np.asarray(task.scenario.robot_goal, float), p, yaw, False)
    task.crowd.positions = _reflect(task.crowd.positions, p, yaw, False)
    task.crowd.velocities = _reflect(task.crowd.velocities, p, yaw, True)
    m_robot, m_peds, m_mask = task.observe(env.physics)
    want = suite.mirror_observation({"robot": robot, "pedestrians": peds, "mask": mask})
    np.testing.assert_allclose(m_robot, want["robot"], atol=1e-4)
    np.testing.assert_allclose(m_peds, want["pedestrians"], atol=1e-4)
    np.testing.assert_array_equal(m_mask, want["mask"])
    # torch batches take the same signs
    import torch

    batch = {k: torch.as_tensor(v)[None].repeat(3, *([1] * v.ndim)) for k, v in
             {"robot": robot, "pedestrians": peds, "mask": mask}.items()}  # fmt: skip
    np.testing.assert_array_equal(suite.mirror_observation(batch)["robot"][2].numpy(), want["robot"])


@pytest.mark.parametrize("robot", ROBOTS)
def test_mirrored_command_gives_the_mirrored_motion(robot):
    """The robot's dynamics are left/right symmetric: the mirrored command gives the mirrored velocity."""
    action = np.array([0.5, 0.8], dtype=np.float32)
    velocities = []
    for a in (action, suite.mirror_action(action)):
        env = gymnasium.make("socnav_mj/Circle15-v0", robot=robot, num_pedestrians=0).unwrapped
        env.reset(seed=0)
        for _ in range(4):
            obs, *_ = env.step(a)
        velocities.append(obs["robot"][3:5].copy())
    assert abs(velocities[0][1]) > 0.2  # it really moves sideways
    np.testing.assert_allclose(velocities[1], suite.mirror_action(velocities[0]), atol=2e-3)


def test_env_docstrings_document_every_section_and_override():
    from socnav_mj.gym import SocNavEnv
    from socnav_mj.suite.config import OVERRIDES

    doc = SocNavEnv.__doc__
    for section in ("Description", "Observation space", "Action space", "Rewards",
                    "Starting state", "Episode end", "Arguments", "Version history"):
        assert f"## {section}" in doc, section
    for argument in ("task", "render_mode", "render_size", *OVERRIDES):
        assert f"- `{argument}`:" in doc, argument
    for key in ("robot", "pedestrians", "mask"):
        assert f"`{key}`" in doc and f"`{key}`" in suite.SocialNavigation.__doc__
    assert "v0: initial" in doc and "v0, initial" in suite.SocialNavigation.__doc__


@pytest.mark.parametrize("n", [2, 5, 15, 30, 64])
def test_compiled_observation_rows_equal_numpys_product(n):
    """`_step_jit.observe_pedestrians` rounds as `(rel @ rot).astype(float32)` did, bit for bit
    in float64 already (OpenBLAS: one FMA per product from a zero accumulator), zeros' signs
    included."""
    import math

    from numba import njit

    from socnav_mj.suite._step_jit import fma, observe_pedestrians

    @njit
    def rows64(rel, rot):  # the kernel's sums, kept in float64 for a stricter comparison
        out = np.empty_like(rel)
        for i in range(rel.shape[0]):
            for j in range(4):
                acc = 0.0
                for k in range(4):
                    acc = fma(rel[i, k], rot[k, j], acc)
                out[i, j] = acc
        return out

    rng = np.random.default_rng(n)
    for t in range(200):
        pos, vel = rng.normal(0, 3, (n, 2)), rng.normal(0, 1, (n, 2))
        p, v = rng.normal(0, 2, 2), rng.normal(0, 1, 2)
        if t % 4 == 0:
            vel[:], v[:] = 0.0, 0.0  # a reset: every relative velocity +0
        if t % 6 == 0:
            vel[0] = v  # a pedestrian moving with the robot
        c, s = math.cos(t * 0.37 - 3.0), math.sin(t * 0.37 - 3.0)
        rot = np.zeros((4, 4))
        rot[0, 0] = rot[1, 1] = rot[2, 2] = rot[3, 3] = c
        rot[1, 0] = rot[3, 2] = s
        rot[0, 1] = rot[2, 3] = -s
        rel = np.concatenate((pos - p, vel - v), axis=1)
        want = rel @ rot
        np.testing.assert_array_equal(rows64(rel, rot).view(np.int64), want.view(np.int64))
        got = observe_pedestrians(pos, vel, *p.tolist(), *v.tolist(), c, s)
        np.testing.assert_array_equal(got.view(np.int32), want.astype(np.float32).view(np.int32))


def test_single_pedestrian_observation_is_its_relative_state():
    """One pedestrian (numpy's matrix-vector path): the row is its robot-frame relative state."""
    env = gymnasium.make("socnav_mj/Circle15-v1", robot="holonomic", num_pedestrians=1).unwrapped
    obs, _ = env.reset(seed=1)
    for _ in range(3):
        obs, *_ = env.step(np.array([0.7, 0.2], dtype=np.float32))
    task = env.task
    yaw, p, v = task.robot_state.yaw, task.robot_state.position, task.robot_state.velocity
    c, s = np.cos(yaw), np.sin(yaw)
    world = np.concatenate((task.crowd.positions[0] - p, task.crowd.velocities[0] - v))
    body = [c * world[0] + s * world[1], -s * world[0] + c * world[1],
            c * world[2] + s * world[3], -s * world[2] + c * world[3]]
    assert obs["pedestrians"].shape == (1, 4)
    np.testing.assert_allclose(obs["pedestrians"][0], body, atol=1e-5)


def test_a_diverging_physics_step_raises():
    """MuJoCo's bad-qacc warning (the gym step's divergence check) stops the episode loudly."""
    env = gymnasium.make("socnav_mj/Circle15-v1", robot="holonomic").unwrapped
    env.reset(seed=0)
    env.step(np.zeros(2, dtype=np.float32))
    env.physics.data.qfrc_applied[0] = 1e30  # an acceleration beyond MuJoCo's limit
    with pytest.raises(RuntimeError, match="diverged"):
        env.step(np.zeros(2, dtype=np.float32))
    env.physics.data.qfrc_applied[0] = 0.0
    env.reset(seed=0)  # the counter is re-read at reset: the next episode runs
    env.step(np.zeros(2, dtype=np.float32))
