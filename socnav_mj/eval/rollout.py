"""Run a policy over fixed seeds and summarise it the way CrowdNav and the paper do.

- success / collision / timeout rates over all episodes (they sum to 1);
- navigation time: mean episode time over *successful* episodes only (CrowdNav's
  explorer.py), `None` when there is none;
- return: mean undiscounted sum of rewards (the paper plots returns), plus CrowdNav's
  discounted return with gamma^(t * dt * v_pref), gamma 0.9;
- convention violation rate: violating steps / all steps, and the share of episodes with at
  least one violation;
- velocity tracking error: mean |commanded - achieved| robot velocity (m/s), where "achieved" is
  the mean velocity over the step (displacement / dt, in the robot frame at the step's start), so
  lag and slip inside the step count; it exposes the dynamics mismatch between the ideal robot and
  the wheeled rover (the holonomic robot scores ~0).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass

import numpy as np

from socnav_mj.eval.suites import eval_noise_seed

try:
    from tqdm.auto import tqdm
except ImportError:  # pragma: no cover
    tqdm = None


@dataclass
class Episode:
    seed: int
    success: bool
    collision: bool
    timeout: bool
    nav_time: float
    steps: int
    ret: float
    discounted_return: float
    violation_steps: int
    min_clearance: float
    tracking_error: float
    path_length: float
    trajectory: np.ndarray | None = None  # (T+1, 2) robot positions, world frame
    ped_trajectories: np.ndarray | None = None  # (T+1, N, 2)


class EpisodeSeeded:
    """A stochastic policy (one drawing from a `generator`, e.g. the base's w ~ N(0, I)) whose
    generator is re-seeded from each episode's case seed (`eval_noise_seed`).

    An episode's result then depends on its seed alone, not on which episodes ran before it in
    the same process: any seed list, any order, any split gives the same per-episode results.
    """

    def __init__(self, policy) -> None:
        self.policy = policy
        self.name = getattr(policy, "name", type(policy).__name__)

    def reset(self) -> None:
        self.policy.reset()

    def seed_episode(self, env_seed: int) -> None:
        self.policy.generator.manual_seed(eval_noise_seed(env_seed))

    def act(self, obs):
        return self.policy.act(obs)


def episode_seeded(policy):
    """`policy` wrapped in `EpisodeSeeded` when it draws from a generator, else itself."""
    if isinstance(policy, EpisodeSeeded) or getattr(policy, "generator", None) is None:
        return policy
    return EpisodeSeeded(policy)


def run_episode(env, policy, seed: int, record: bool = False, gamma: float = 0.9) -> Episode:
    """One episode of `policy` (an object with `act(obs)` and `reset()`, and optionally
    `seed_episode(seed)`, called after reset) on case `seed`."""
    base = env.unwrapped
    obs, info = env.reset(seed=seed)
    policy.reset()
    if hasattr(policy, "seed_episode"):
        policy.seed_episode(seed)
    task = base.task
    dt = base.config.control_dt
    v_pref = task.max_speed
    ret = disc = 0.0
    violations = steps = 0
    track_err = 0.0
    min_clear = math.inf
    positions = [task.robot_state.position.copy()]
    peds = [task.crowd.positions.copy()] if record else None
    done = False
    while not done:
        action = policy.act(obs)
        start, yaw = task.robot_state.position.copy(), task.robot_state.yaw
        obs, reward, terminated, truncated, info = env.step(action)
        ret += reward
        disc += gamma ** (steps * dt * v_pref) * reward
        steps += 1
        violations += int(info["convention_violation"])
        min_clear = min(min_clear, info["min_clearance"])
        track_err += float(np.linalg.norm(task.command - _step_velocity(task, start, yaw, dt)))
        positions.append(task.robot_state.position.copy())
        if record:
            peds.append(task.crowd.positions.copy())
        done = terminated or truncated
    traj = np.asarray(positions)
    return Episode(
        seed=seed,
        success=bool(info["is_success"]),
        collision=bool(info["collision"]),
        timeout=bool(info["timeout"]),
        nav_time=float(info["nav_time"]),
        steps=steps,
        ret=ret,
        discounted_return=disc,
        violation_steps=violations,
        min_clearance=min_clear,
        tracking_error=track_err / max(steps, 1),
        path_length=float(np.sum(np.linalg.norm(np.diff(traj, axis=0), axis=1))),
        trajectory=traj if record else None,
        ped_trajectories=np.asarray(peds) if record else None,
    )


def _step_velocity(task, start: np.ndarray, yaw: float, dt: float) -> np.ndarray:
    """Mean velocity over the last step, in the robot frame at its start (the command's frame)."""
    vx, vy = (task.robot_state.position - start) / dt
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array((c * vx + s * vy, -s * vx + c * vy))


def evaluate(
    make_env: Callable[[], object],
    policy,
    seeds: Iterable[int],
    progress: bool = True,
    desc: str = "evaluate",
    record: bool = False,
) -> tuple[dict, list[Episode]]:
    """Run `policy` on every seed; returns (summary, episodes)."""
    env = make_env()
    seeds = list(seeds)
    it = tqdm(seeds, desc=desc, leave=False) if (progress and tqdm is not None) else seeds
    episodes = [run_episode(env, policy, s, record=record) for s in it]
    env.close()
    return summarize(episodes), episodes


def evaluate_on_seeds(
    task: str,
    policy,
    seeds: Iterable[int],
    robot: str | None = None,
    dynamics: str | None = None,
    progress: bool = True,
    desc: str = "evaluate",
    record: bool = False,
) -> tuple[dict, list[Episode]]:
    """The one evaluation path of `socnav-mj evaluate` and the experiment scripts: `policy` on
    `task` (any name form `load_config` takes) over `seeds`, a stochastic policy's noise drawn per
    episode from that episode's seed (`episode_seeded`). Returns (summary, episodes)."""
    from socnav_mj.gym import SocNavEnv

    overrides = {k: v for k, v in dict(robot=robot, dynamics=dynamics).items() if v is not None}
    SocNavEnv(task=task, **overrides).close()  # a bad task or override fails before any episode
    return evaluate(lambda: SocNavEnv(task=task, **overrides), episode_seeded(policy), seeds,
                    progress=progress, desc=desc, record=record)


def summarize(episodes: list[Episode]) -> dict:
    """CrowdNav-style summary of a list of episodes."""
    n = len(episodes)
    if n == 0:
        raise ValueError("no episodes to summarise")
    succ = [e for e in episodes if e.success]
    total_steps = sum(e.steps for e in episodes)
    return {
        "episodes": n,
        "success_rate": len(succ) / n,
        "collision_rate": sum(e.collision for e in episodes) / n,
        "timeout_rate": sum(e.timeout for e in episodes) / n,
        "nav_time": float(np.mean([e.nav_time for e in succ])) if succ else None,
        "return": float(np.mean([e.ret for e in episodes])),
        "discounted_return": float(np.mean([e.discounted_return for e in episodes])),
        "violation_rate": sum(e.violation_steps for e in episodes) / max(total_steps, 1),
        "violating_episodes": sum(e.violation_steps > 0 for e in episodes) / n,
        "tracking_error": float(np.mean([e.tracking_error for e in episodes])),
        "path_length": float(np.mean([e.path_length for e in succ])) if succ else None,
    }


def episode_record(e: Episode) -> dict:
    """A JSON-friendly per-episode record (trajectories dropped)."""
    d = asdict(e)
    d.pop("trajectory")
    d.pop("ped_trajectories")
    return d
