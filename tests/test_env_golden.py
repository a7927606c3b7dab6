"""The env step replays a recorded golden sequence bit for bit (observations, rewards, infos).

`tests/data/env_golden.npz` holds, for every case below (task version x robot x crowd
visibility), the sha256 (first 8 bytes) of each step's observation arrays, reward, end flags and
`info` values, plus the raw rewards and clearances and a few raw observations, recorded with the
env as it was before its step was vectorised. The actions come from a seeded goal-seeking policy
with noise (some components beyond [-1, 1], some commands beyond the speed disc), so the episodes
end in successes, collisions and timeouts and cross the discomfort and convention branches.

Any change to a single bit of an observation, reward or info fails here, naming the case, the
episode and the first step that differs. Regenerate only for an intended change of behaviour:

    python tests/test_env_golden.py --record
"""

from __future__ import annotations

import argparse
import hashlib
import warnings
from pathlib import Path

import numpy as np
import pytest

GOLDEN = Path(__file__).resolve().parent / "data" / "env_golden.npz"

#: (gymnasium id, robot, robot_visible, episodes, step cap per episode)
CASES: list[tuple[str, str, bool, int, int]] = [
    ("socnav_mj/Circle15-v1", "holonomic", False, 4, 120),
    ("socnav_mj/Circle15-v0", "holonomic", False, 4, 120),
    ("socnav_mj/Circle15-v1", "holonomic", True, 3, 120),
    ("socnav_mj/Circle15-v0", "holonomic", True, 3, 120),
    ("socnav_mj/Corridor5KeepLeft-v1", "holonomic", False, 4, 120),
    ("socnav_mj/Corridor5KeepLeft-v0", "holonomic", False, 4, 120),
    ("socnav_mj/Square30-v1", "holonomic", False, 4, 120),
    ("socnav_mj/Square30-v0", "holonomic", False, 4, 120),
    ("socnav_mj/Circle15-v1", "mecanum", False, 3, 120),
    ("socnav_mj/Circle15-v0", "mecanum", False, 2, 120),
    ("socnav_mj/Corridor5KeepLeft-v1", "mecanum", False, 3, 120),
    ("socnav_mj/Corridor5KeepLeft-v0", "mecanum", False, 2, 120),
    ("socnav_mj/Square30-v1", "mecanum", False, 3, 120),
    ("socnav_mj/Square30-v0", "mecanum", False, 2, 120),
]

#: the `info` keys, in the order they are hashed
INFO_KEYS = ("is_success", "collision", "timeout", "min_clearance", "convention_violation",
             "nav_time")


def case_key(env_id: str, robot: str, visible: bool) -> str:
    return f"{env_id.split('/')[1]}_{robot}{'_visible' if visible else ''}"


def policy_action(obs: dict, rng: np.random.Generator, style: int) -> np.ndarray:
    """A seeded test driver: towards the goal, pushed away from where pedestrians will be.

    Styles: 0 avoiding (2 m range, 1 s look-ahead, noise 0.1), 1 slow and short-sighted (0.6 of
    full speed, 1.5 m, no look-ahead, noise 0.3), 2 a random walk of small commands (towards
    timeouts), 3 overshooting (components beyond [-1, 1], noise 0.5).
    """
    if style == 2:
        return rng.uniform(-0.3, 0.3, 2).astype(np.float32)
    gain, reach, strength, look, noise = ((1.0, 2.0, 3.0, 1.0, 0.1), (0.6, 1.5, 1.5, 0.0, 0.3),
                                          None, (1.6, 2.0, 3.0, 0.5, 0.5))[style]
    goal = obs["robot"][:2].astype(np.float64)
    push = np.zeros(2)
    for (dx, dy, dvx, dvy), present in zip(obs["pedestrians"].astype(np.float64), obs["mask"],
                                           strict=True):
        ahead = np.array((dx + look * dvx, dy + look * dvy))
        d = float(np.hypot(*ahead))
        if present and 1e-9 < d < reach:
            push -= (reach - d) / d * ahead * strength
    direction = goal / max(float(np.hypot(*goal)), 1e-9) + push
    action = gain * direction / max(float(np.hypot(*direction)), 1e-9)
    return (action + rng.normal(0.0, noise, 2)).astype(np.float32)


def step_digest(obs: dict, reward: float, terminated: bool, truncated: bool, info: dict) -> int:
    """First 8 bytes of the sha256 of everything one step returns, as an unsigned integer."""
    h = hashlib.sha256()
    for key in ("robot", "pedestrians", "mask"):
        a = obs[key]
        h.update(str((a.dtype.str, a.shape)).encode())
        h.update(np.ascontiguousarray(a).tobytes())
    h.update(np.float64(reward).tobytes())
    h.update(bytes((bool(terminated), bool(truncated))))
    for key in INFO_KEYS:
        h.update(np.float64(info[key]).tobytes())
    return int.from_bytes(h.digest()[:8], "little")


def run_case(env_id: str, robot: str, visible: bool, episodes: int, cap: int) -> dict:
    """The case's episodes: per-step digests, rewards, clearances, and a few raw observations."""
    import gymnasium

    import socnav_mj  # noqa: F401  (registers the ids)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # gymnasium: v0 is out of date
        env = gymnasium.make(env_id, robot=robot, robot_visible=visible).unwrapped
    digests, rewards, clearances, violations, lengths, ends = [], [], [], [], [], []
    raw: dict[str, np.ndarray] = {}
    for e in range(episodes):
        seed = 1000 + e
        rng = np.random.default_rng(seed)
        obs, info = env.reset(seed=seed)
        digests.append(step_digest(obs, 0.0, False, False, info))
        rewards.append(0.0)
        clearances.append(info["min_clearance"])
        violations.append(info["convention_violation"])
        if e == 0:
            raw.update({f"reset_{k}": v.copy() for k, v in obs.items()})
        steps, end = 0, "cap"
        while steps < cap:
            obs, reward, terminated, truncated, info = env.step(policy_action(obs, rng, e % 4))
            steps += 1
            digests.append(step_digest(obs, reward, terminated, truncated, info))
            rewards.append(reward)
            clearances.append(info["min_clearance"])
            violations.append(info["convention_violation"])
            if terminated or truncated:
                end = ("collision" if info["collision"] else "success" if info["is_success"]
                       else "timeout")
                break
        if e == 0:
            raw.update({f"last_{k}": v.copy() for k, v in obs.items()})
        lengths.append(steps)
        ends.append(end)
    env.close()
    return {
        "digests": np.array(digests, dtype=np.uint64),
        "rewards": np.array(rewards, dtype=np.float64),
        "clearances": np.array(clearances, dtype=np.float64),
        "violations": np.array(violations, dtype=bool),
        "lengths": np.array(lengths, dtype=np.int64),
        "ends": np.array(ends),
        **raw,
    }


def record(path: Path = GOLDEN) -> None:
    """Write the golden file from the env as it is now."""
    arrays: dict[str, np.ndarray] = {}
    for env_id, robot, visible, episodes, cap in CASES:
        key = case_key(env_id, robot, visible)
        for name, value in run_case(env_id, robot, visible, episodes, cap).items():
            arrays[f"{key}/{name}"] = value
        print(key, arrays[f"{key}/lengths"].tolist(), arrays[f"{key}/ends"].tolist())
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **arrays)


@pytest.fixture(scope="module")
def golden():
    with np.load(GOLDEN) as data:
        return {k: data[k] for k in data.files}


@pytest.mark.parametrize(("env_id", "robot", "visible", "episodes", "cap"), CASES,
                         ids=[case_key(*c[:3]) for c in CASES])
def test_the_step_replays_the_golden_sequence(golden, env_id, robot, visible, episodes, cap):
    key = case_key(env_id, robot, visible)
    got = run_case(env_id, robot, visible, episodes, cap)
    want_lengths = golden[f"{key}/lengths"]
    np.testing.assert_array_equal(got["lengths"], want_lengths, err_msg=f"{key}: episode lengths")
    starts = np.concatenate([[0], np.cumsum(want_lengths + 1)])
    for e in range(episodes):
        sl = slice(starts[e], starts[e + 1])
        bad = np.flatnonzero(got["digests"][sl] != golden[f"{key}/digests"][sl])
        assert not len(bad), (
            f"{key}, episode {e} (seed {1000 + e}): step {bad[0]} differs from the golden "
            f"sequence (reward {got['rewards'][sl][bad[0]]!r} vs {golden[f'{key}/rewards'][sl][bad[0]]!r}, "
            f"clearance {got['clearances'][sl][bad[0]]!r} vs "
            f"{golden[f'{key}/clearances'][sl][bad[0]]!r})")
    for name in ("rewards", "clearances", "violations"):
        np.testing.assert_array_equal(got[name], golden[f"{key}/{name}"], err_msg=f"{key}: {name}")
    assert got["ends"].tolist() == golden[f"{key}/ends"].tolist()
    for name in ("reset", "last"):
        for part in ("robot", "pedestrians", "mask"):
            np.testing.assert_array_equal(got[f"{name}_{part}"], golden[f"{key}/{name}_{part}"],
                                          err_msg=f"{key}: raw {name} {part}")


@pytest.mark.parametrize(("env_id", "robot"), [("socnav_mj/Circle15-v1", "holonomic"),
                                             ("socnav_mj/Corridor5KeepLeft-v0", "holonomic"),
                                             ("socnav_mj/Corridor5KeepLeft-v1", "mecanum")])
def test_the_dm_control_environment_replays_the_same_first_episode(golden, env_id, robot):
    """`suite.load` runs the same task hooks through `control.Environment`: its first episode
    (seed 1000) equals the gymnasium env's, digest for digest."""
    from socnav_mj import suite

    key = case_key(env_id, robot, False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = suite.load(env_id.split("/")[1], robot=robot, random=1000)
    task = env.task
    rng = np.random.default_rng(1000)
    ts = env.reset()
    digests = [step_digest(ts.observation, 0.0, False, False, task.info())]
    while not ts.last():
        ts = env.step(policy_action(ts.observation, rng, 0))
        digests.append(step_digest(ts.observation, ts.reward, task.collision or task.success,
                                   task.timeout, task.info()))
    want = golden[f"{key}/digests"][: int(golden[f"{key}/lengths"][0]) + 1]
    np.testing.assert_array_equal(np.array(digests, dtype=np.uint64), want)


def test_the_golden_episodes_cover_every_ending_and_reward_branch(golden):
    """The recording is worth replaying: it holds successes, collisions, timeouts or caps,
    discomfort rewards, convention penalties and the +1 of a success."""
    ends = np.concatenate([golden[k] for k in golden if k.endswith("/ends")]).tolist()
    assert {"success", "collision"} <= set(ends)
    rewards = np.concatenate([golden[k] for k in golden if k.endswith("/rewards")])
    assert (rewards == 1.0).any() and (rewards == -0.25).any()
    assert ((rewards < 0) & (rewards > -0.025)).any()  # discomfort, (d - 0.2) x 0.125
    for key in (k for k in golden if k.endswith("/violations")):
        assert golden[key].any() == ("KeepLeft" in key), key  # only the keep-left task has rules


def test_a_changed_bit_is_detected(golden):
    """The digest sees a one-ulp change of a single observation entry."""
    obs = {"robot": np.zeros(5, np.float32), "pedestrians": np.zeros((2, 4), np.float32),
           "mask": np.ones(2, np.float32)}
    info = dict.fromkeys(INFO_KEYS, 0.0)
    a = step_digest(obs, 0.0, False, False, info)
    obs["pedestrians"][1, 3] = np.nextafter(np.float32(0), np.float32(1))
    assert step_digest(obs, 0.0, False, False, info) != a


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--record", action="store_true", help="rewrite the golden file")
    if parser.parse_args().record:
        record()
