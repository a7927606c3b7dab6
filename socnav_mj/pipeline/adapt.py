"""`socnav-mj adapt`: online adaptation of the frozen base policy over training episodes.

    socnav-mj adapt --task Corridor5KeepRight --method dsrl --base assets/policies/base_qsm_multiseed.pt \\
        --robot mecanum --episodes 5000 --seeds 0 1 2 --out runs/dsrl_kr [--resume] \\
        [--update-schedule step|episode] [--set key=value ...] [--batch-seeds] [--json]

Why it looks like this:
- The paper's learning curves are the *training* episodes themselves (online learning: there is no
  separate evaluation phase), so every training episode is logged (`seed_<s>/episodes.csv`).
- The base reference is *paired*: after each training episode the unsteered base (w ~ N(0, I), its own
  per-episode noise stream) runs the same episode seed in a second env (`base_episodes.csv`). The
  protocol (socnav_mj.eval.protocol) then differences window averages over identical scenarios, which
  removes the scenario-to-scenario variance from the curves and gives the base exactly as many
  episodes as the adapted run. It costs one extra rollout without updates (~5 % of a DSRL episode).
- Warm-up episodes (the first `learning_starts` steps) play the unsteered base with the reference's
  noise stream, so they are identical to their base episodes (common random numbers).
- Episode seeds: `TRAIN_SEED_OFFSET + 100_000 * seed + episode` (>= 2000; socnav_mj.eval.suites
  holds every seed namespace), disjoint from the test
  (1000..1499) and validation (0..99) suites.
- Update schedule: "step" runs `utd` gradient steps after every env step once `learning_starts`
  transitions are stored (Algorithm 1 interleaved); "episode" runs steps x utd of them after each
  episode, as the paper's HITL runs.
- Checkpoints at episode boundaries, atomically, every `--checkpoint-every` minutes, every
  `--checkpoint-every-episodes`, on SIGTERM/SIGINT (then exit 128 + signal) and at the end: agent
  (networks, optimisers, temperature, its RNG), the replay buffer, the loop's numpy/python/torch RNG
  states, the update credit and the CSV byte offsets. A resumed run truncates the CSVs to those
  offsets and continues bit-identically (tests/test_adapt.py kills a run and compares parameters).
- The base's checksum is asserted at every checkpoint and at the end.
- `--device cpu|cuda|cuda:N|auto` (auto: CUDA when present) runs the agent and the base there; the
  env stays on the CPU and minibatches cross once per gradient step. It is recorded in config.json
  but a resume need not match it: a run may continue on another device (socnav_mj.algos.runtime).
  `--threads` (default 1) is part of what a resume must match: two threads round some products
  differently. `--cache-base-features` stores the frozen base's encoding of s and s' with each
  transition instead of re-encoding both in every gradient step (DSRL, residual RL, Policy
  Decorator); the same maths, rounded differently in the last bits (docs/performance.md), so it is
  opt-in and recorded in what a resume must match.
- `--method` picks an adaptation method of socnav_mj.algos.registry (residual RL, Policy Decorator,
  DPPO plug in there). A method that learns from replay gets the minibatches above; one that learns
  from rollouts (DPPO) collects whole episodes with its exploration policy and updates after every
  `episodes_per_update` of them (socnav_mj.pipeline.rollouts), with the same seeds, paired base
  reference, CSV columns and checkpoints. Its config is baselines/<method>.toml, then
  `--preset NAME`, then `--set key=value`; the resolved config is recorded and compared on resume
  (not the spelling of the flags).
- `--batch-seeds` trains the seeds in one process, their gradient steps stacked into one batched step
  (socnav_mj.algos.seed_stack; DSRL, residual RL, Policy Decorator): each seed keeps its agent,
  replay, RNGs, episode seeds, logs and checkpoint; its numbers equal a single run's up to last-bit
  rounding (docs/performance.md).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import io
import json
import math
import sys
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import gymnasium
import numpy as np
import torch

from socnav_mj.algos.hparams import parse_set
from socnav_mj.algos.registry import get_method, method_names
from socnav_mj.algos.replay import Batch, ReplayBuffer
from socnav_mj.argtypes import Distinct, nonneg_int, positive_float, positive_int
from socnav_mj.eval.rollout import Episode, run_episode
from socnav_mj.eval.suites import (
    ADAPT_SEED_STRIDE,
    BASE_NOISE_OFFSET,
    TEST_SEEDS,
    TRAIN_SEED_OFFSET,
    VAL_SEEDS,
    adapt_episode_seed,
    base_noise_seed,
)
from socnav_mj.pipeline.common import (
    ConfigMismatchError,
    RunDirError,
    atomic_write_json,
    capture_rng,
    device_arg,
    load_checkpoint,
    package_versions,
    restore_rng,
)
from socnav_mj.pipeline.run_folder import CsvLog, RunFolder, StopSignals, stopped_exit

CHECKPOINT_FORMAT = "socnav_mj.adapt"
CHECKPOINT_VERSION = 1
SEED_STRIDE = ADAPT_SEED_STRIDE  # episodes per run seed before the seed ranges would overlap

EPISODE_COLUMNS = [
    "episode", "env_seed", "success", "collision", "timeout", "nav_time", "return",
    "discounted_return", "violation_steps", "steps", "min_clearance", "path_length",
    "tracking_error",
]
TRAIN_COLUMNS = [
    "phase", "total_steps", "updates", "noise_norm", "critic_loss", "noise_critic_loss",
    "actor_loss", "alpha", "entropy", "q_mean", "env_s", "act_s", "update_s", "wall_s",
]
_DIAG = ("critic_loss", "noise_critic_loss", "actor_loss", "alpha", "entropy", "q_mean")
#: what makes up a seed folder's data (a fresh start into a folder holding any of it is refused)
SEED_DATA = ("config.json", "episodes.csv", "base_episodes.csv", "traj")


# ---------------------------------------------------------------------------------------------------------
# methods: the extension point
# ---------------------------------------------------------------------------------------------------------
class Adapter(Protocol):
    """What the loop needs from an online-adaptation method around a frozen base.

    Optional: `replay_extras` (name -> width) with `act_with_extras(obs, warmup_generator | None)
    -> (action, extras)`; the loop then acts through it (in warm-up with the base's noise stream)
    and stores the extras with each transition (residual RL: the base action a_base(s)).
    """

    name: str
    cfg: Any  # has batch_size, buffer_size, learning_starts, utd, update_schedule

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray: ...
    def act_base(self, obs: dict[str, np.ndarray], generator: torch.Generator | None = None) -> np.ndarray: ...
    def update(self, batch: Batch) -> dict[str, float]: ...
    def state_dict(self) -> dict[str, Any]: ...
    def load_state_dict(self, state: dict[str, Any]) -> None: ...
    def assert_base_unchanged(self) -> None: ...


@dataclass(frozen=True)
class MethodSpec:
    """How to build a method: its config (TOML, a preset, overrides) and its agent."""

    make_config: Callable[..., Any]  # (overrides, preset=None) -> checked config
    make_agent: Callable[..., Adapter]  # (base, config, seed, **runtime options) -> agent
    config_cls: type  # rebuilds a recorded config: config_cls(**config.json's method_config)
    learns_from: str = "replay"


def method_spec(name: str) -> MethodSpec:
    """The registry's adaptation method `name` (replay: `_Loop`; rollouts: `RolloutLoop`)."""
    method = get_method(name, "adaptation")
    return MethodSpec(make_config=method.make_config,
                      make_agent=lambda base, cfg, seed, **kw: method.make_agent(cfg, seed, base=base,
                                                                                 **kw),
                      config_cls=method.config_cls(), learns_from=method.learns_from)


class _MethodsView(Mapping[str, Callable[[], MethodSpec]]):
    """name -> spec factory, a live view of the registry's adaptation methods (imported on use)."""

    def __getitem__(self, name: str) -> Callable[[], MethodSpec]:
        if name not in method_names("adaptation"):
            raise KeyError(name)
        return lambda: method_spec(name)

    def __iter__(self) -> Iterator[str]:
        return iter(method_names("adaptation"))

    def __len__(self) -> int:
        return len(method_names("adaptation"))


METHODS: Mapping[str, Callable[[], MethodSpec]] = _MethodsView()


# ---------------------------------------------------------------------------------------------------------
# settings
# ---------------------------------------------------------------------------------------------------------
@dataclass
class AdaptSettings:
    """Everything that defines an adaptation run (recorded in config.json; resume must match)."""

    task: str
    method: str = "dsrl"
    base: str | None = None  # checkpoint path; None = the shipped base
    robot: str | None = "mecanum"
    dynamics: str | None = None
    episodes: int = 5000
    update_schedule: str | None = None  # None: the method config's
    overrides: dict[str, Any] = field(default_factory=dict)  # method hyperparameters (--set)
    preset: str | None = None  # a [presets.<name>] table of baselines/<method>.toml (--preset)
    paired_base: bool = True
    traj_window: int = 100  # record trajectories of the last this-many episodes
    checkpoint_minutes: float = 5.0
    checkpoint_every: int = 0  # also checkpoint every this-many episodes (0: off)
    threads: int = 1
    device: str = "cpu"  # cpu | cuda | cuda:N | auto; recorded, not part of the identity
    cache_base_features: bool = False  # replay stores the base's encodings (opt-in, see module doc)
    batch_seeds: bool = False  # one process, stacked gradient steps; recorded, not part of the identity

    def __post_init__(self) -> None:
        from socnav_mj.algos.runtime import resolve_device
        from socnav_mj.tasknames import canonical_task

        self.task = canonical_task(self.task)  # config.json's one name for any spelling
        resolve_device(self.device)  # a bad or missing device fails now, before any work

    def agent_options(self) -> dict[str, Any]:
        """What the agent is built with besides its config: the resolved device, and the feature
        cache where asked for (methods without a replay have none to cache)."""
        from socnav_mj.algos.runtime import resolve_device

        out: dict[str, Any] = {"device": resolve_device(self.device)}
        if self.cache_base_features:
            if method_spec(self.method).learns_from != "replay":
                raise ValueError(f"--cache-base-features: {self.method} learns from rollouts, it has "
                                 "no replay to store the base's encodings in")
            out["cache_base_features"] = True
        return out

    def method_overrides(self) -> dict[str, Any]:
        ov = dict(self.overrides)
        if self.update_schedule is not None:
            ov["update_schedule"] = self.update_schedule
        return ov

    def method_config(self) -> Any:
        """The checked method config: TOML, then the preset, then the overrides (`--set`)."""
        return method_spec(self.method).make_config(self.method_overrides(), self.preset)

    def identity(self) -> dict[str, Any]:
        """The fields a resumed run must share with the original (episodes may grow). The method's
        flags are left out: the resolved config they give is compared instead (method_config)."""
        d = dataclasses.asdict(self)
        for k in ("episodes", "checkpoint_minutes", "checkpoint_every", "traj_window", "device",
                  "batch_seeds", *RESOLVED_IN_METHOD_CONFIG):
            d.pop(k)
        for k, default in OPT_IN_NUMERICS.items():  # in the identity only when they change numbers,
            if d[k] == default:  # so runs recorded before these options existed still resume
                d.pop(k)
        return d


#: settings that only spell the method config: a resume compares the resolved config, so a run
#: made with `--set noise_bound=1.0 --set init_log_std=0.0` resumes under the default that
#: resolves to the same config
RESOLVED_IN_METHOD_CONFIG = ("update_schedule", "overrides", "preset")
#: settings that change a run's numbers only when set away from their default (then a resume must
#: match them; at the default they are left out of the identity, as runs recorded before they
#: existed have them)
OPT_IN_NUMERICS: dict[str, Any] = {"cache_base_features": False}


def train_seed(run_seed: int, episode: int) -> int:
    """Env seed of training episode `episode` of run seed `run_seed` (never a test/val seed)."""
    s = adapt_episode_seed(run_seed, episode)
    assert s not in TEST_SEEDS and s not in VAL_SEEDS
    return s


def base_noise(env_seed: int) -> torch.Generator:
    """The noise stream of the unsteered base on episode `env_seed` (reference runs and warm-up)."""
    return torch.Generator().manual_seed(base_noise_seed(env_seed))


_parse_override = parse_set  # `key=value`, a TOML value: the one parser of every command's --set


# ---------------------------------------------------------------------------------------------------------
# the loop
# ---------------------------------------------------------------------------------------------------------
class _SimulatedCrash(RuntimeError):
    """Raised by the test hook `crash_after` to stop a run without a final checkpoint."""


class _Loop:
    """State of one run seed: agent, replay, counters, timers; steps the env through `_Recorder`."""

    def __init__(self, agent: Adapter, replay: ReplayBuffer, seed: int,
                 update: Callable[[Batch], dict[str, float]] | None = None) -> None:
        self.agent, self.replay = agent, replay
        self.update = agent.update if update is None else update  # a batched run's: its seed group's
        self.cfg = agent.cfg
        self.np_rng = np.random.default_rng(seed)  # replay sampling
        self.total_steps = 0
        self.updates = 0
        self.update_credit = 0.0
        self.timers = {"env_s": 0.0, "act_s": 0.0, "update_s": 0.0}
        self.episode_diag: list[dict[str, float]] = []
        self.noise_norms: list[float] = []
        self.warmup_generator: torch.Generator | None = None  # set per episode by the caller
        self.step_extras: dict[str, np.ndarray] = {}  # the agent's replay extras for this step
        #: the agent's extras computed from the whole transition (e.g. the base's encodings)
        self.transition_extras = getattr(agent, "transition_extras", None)

    @property
    def learning(self) -> bool:
        return len(self.replay) >= max(self.cfg.learning_starts, self.cfg.batch_size)

    @property
    def phase(self) -> str:
        return "learn" if self.total_steps >= self.cfg.learning_starts else "warmup"

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        t0 = time.perf_counter()
        warmup = self.total_steps < self.cfg.learning_starts
        if hasattr(self.agent, "act_with_extras"):  # acts (the base alone in warm-up) and says
            # what the replay stores with the step (residual RL: the base action)
            action, self.step_extras = self.agent.act_with_extras(
                obs, self.warmup_generator if warmup else None)
        elif warmup:
            action = self.agent.act_base(obs, self.warmup_generator)  # warm-up: the unsteered base
        elif hasattr(self.agent, "act_with_noise"):
            action, w = self.agent.act_with_noise(obs)
            self.noise_norms.append(float(np.linalg.norm(w)))
        else:
            action = self.agent.act(obs)
        self.timers["act_s"] += time.perf_counter() - t0
        return action

    def run_updates(self, credit: float) -> None:
        if not self.learning:
            return
        self.update_credit += credit
        t0 = time.perf_counter()
        while self.update_credit >= 1.0 - 1e-9:
            batch = self.replay.sample(self.cfg.batch_size, self.np_rng)
            self.episode_diag.append(self.update(batch))
            self.updates += 1
            self.update_credit -= 1.0
        self.timers["update_s"] += time.perf_counter() - t0

    def on_step(self, obs, action, reward, next_obs, terminated) -> None:
        extras = self.step_extras
        if self.transition_extras is not None:
            t0 = time.perf_counter()
            extras = extras | self.transition_extras(obs, next_obs)
            self.timers["act_s"] += time.perf_counter() - t0
        self.replay.add(obs, action, reward, next_obs, terminated, **extras)
        self.total_steps += 1
        if self.cfg.update_schedule == "step":
            self.run_updates(self.cfg.utd)

    def end_episode(self, steps: int) -> None:
        if self.cfg.update_schedule == "episode":
            self.run_updates(steps * self.cfg.utd)

    def state_dict(self) -> dict[str, Any]:
        return {"total_steps": self.total_steps, "updates": self.updates,
                "update_credit": self.update_credit, "timers": dict(self.timers),
                "rng": capture_rng(self.np_rng)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.total_steps, self.updates = int(state["total_steps"]), int(state["updates"])
        self.update_credit = float(state["update_credit"])
        self.timers = {k: float(v) for k, v in state["timers"].items()}
        restore_rng(state["rng"], self.np_rng)


class _Recorder(gymnasium.Wrapper):
    """Feeds every transition of the training env to the loop, so `run_episode` (the evaluation code)
    computes the training episodes' metrics exactly as it does for the base."""

    def __init__(self, env: gymnasium.Env, loop: _Loop) -> None:
        super().__init__(env)
        self.loop = loop
        self._obs: dict[str, np.ndarray] | None = None

    def reset(self, **kwargs: Any):
        obs, info = self.env.reset(**kwargs)
        self._obs = obs
        return obs, info

    def step(self, action):
        t0 = time.perf_counter()
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.loop.timers["env_s"] += time.perf_counter() - t0
        self.loop.on_step(self._obs, action, reward, obs, terminated)
        self._obs = obs
        return obs, reward, terminated, truncated, info


class _PolicyView:
    """`act(obs)` / `reset()` adapter for `run_episode`."""

    def __init__(self, act: Callable[[dict[str, np.ndarray]], np.ndarray]) -> None:
        self.act = act

    def reset(self) -> None:
        pass


def _episode_row(episode: int, ep: Episode) -> dict[str, Any]:
    return {
        "episode": episode, "env_seed": ep.seed, "success": int(ep.success),
        "collision": int(ep.collision), "timeout": int(ep.timeout), "nav_time": ep.nav_time,
        "return": ep.ret, "discounted_return": ep.discounted_return,
        "violation_steps": ep.violation_steps, "steps": ep.steps,
        "min_clearance": ep.min_clearance, "path_length": ep.path_length,
        "tracking_error": ep.tracking_error,
    }


def _save_traj(path: Path, ep: Episode) -> None:
    buf = io.BytesIO()
    np.savez_compressed(buf, robot=ep.trajectory, pedestrians=ep.ped_trajectories,
                        seed=ep.seed, success=ep.success, collision=ep.collision,
                        violation_steps=ep.violation_steps, nav_time=ep.nav_time)
    from socnav_mj.pipeline.common import atomic_write_bytes

    atomic_write_bytes(path, buf.getvalue())


class _CsvLog(CsvLog):
    """The run folder's CSV log with floats written as `%.6g` (the logs' format since the start)."""

    def write(self, row: dict[str, Any]) -> None:
        super().write({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})


def _make_env(s: AdaptSettings) -> gymnasium.Env:
    from socnav_mj.gym import SocNavEnv

    overrides = {k: v for k, v in {"robot": s.robot, "dynamics": s.dynamics}.items() if v is not None}
    return SocNavEnv(task=s.task, **overrides)


def _rollout_learner(agent: Any, seed: int) -> tuple[Any, Any]:
    from socnav_mj.pipeline.rollouts import RolloutBuffer, RolloutLoop

    buffer = RolloutBuffer()
    return buffer, RolloutLoop(agent, buffer, seed)


def load_base(path: str | None):
    """The frozen base (`BasePolicy`); the shipped one when `path` is None."""
    from socnav_mj.policies import load_base_policy

    return load_base_policy(path)


def adapt_seed(
    settings: AdaptSettings,
    seed: int,
    run_dir: str | Path,
    *,
    resume: bool = False,
    progress: bool = True,
    base: Any = None,
    crash_after: int | None = None,
    stop: StopSignals | None = None,
    env_factory: Callable[[AdaptSettings], gymnasium.Env] | None = None,
    update_fn: Callable[[Adapter, Batch], dict[str, float]] | None = None,
) -> dict[str, Any]:
    """Train one run seed into `run_dir` (creating or resuming it); returns a small summary.

    `base` (a BasePolicy/DiffusionPolicy) skips loading `settings.base` (tests pass toy bases).
    `crash_after` (tests): raise after that many episodes are logged, without checkpointing.
    `stop`: when it has caught SIGTERM/SIGINT, the episode in progress is finished, checkpointed
    and the run returns early with `stopped_by_signal` set.
    `env_factory(settings)` builds the training env and the paired base env (default: the simulated
    task; `socnav_mj.hitl` passes envs that drive a base over a link).
    `update_fn(agent, batch)`: the gradient step instead of `agent.update(batch)` (a batched run's
    seed group, socnav_mj.algos.seed_stack).
    """
    from socnav_mj.algos.runtime import device_name, tune_allocator

    run_dir = Path(run_dir)
    make_env = env_factory or _make_env
    torch.set_num_threads(settings.threads)
    tune_allocator()  # freed tensors stay in the process: no page faults per update, same numbers
    spec = method_spec(settings.method)
    cfg = settings.method_config()
    options = settings.agent_options()
    base = base if base is not None else load_base(settings.base)
    agent = spec.make_agent(base, cfg, seed, **options)
    env = make_env(settings)
    n_slots = env.unwrapped.task.num_slots
    if spec.learns_from == "rollouts":  # on-policy: whole episodes, then an update
        replay, loop = _rollout_learner(agent, seed)
    else:
        replay = ReplayBuffer(cfg.buffer_size, n_slots, action_dim=int(env.action_space.shape[0]),
                              extra_dims=getattr(agent, "replay_extras", None))
        loop = _Loop(agent, replay, seed, None if update_fn is None else lambda b: update_fn(agent, b))
    ckpt_path = run_dir / "checkpoint.pt"
    config = {
        "settings": dataclasses.asdict(settings),
        "identity": settings.identity(),
        "seed": seed,
        "method_config": dataclasses.asdict(cfg) if dataclasses.is_dataclass(cfg) else dict(vars(cfg)),
        "base_checksum": agent.base.checksum(),
        "base_metadata": dict(getattr(agent.base, "metadata", {}) or {}),
        "task_config": _jsonable(env.unwrapped.config),
        "train_seeds": f"{TRAIN_SEED_OFFSET} + {SEED_STRIDE} * seed + episode",
        "first_train_seed": train_seed(seed, 0),
        "base_reference": "paired: unsteered base on the same episode seeds" if settings.paired_base else "none",
        "base_noise_stream": f"torch.Generator().manual_seed({BASE_NOISE_OFFSET} + env_seed)",
        "torch_threads": settings.threads,
        "device": device_name(options["device"]),  # where it ran; a resume may use another one
        "versions": package_versions(),
    }
    offsets: dict[str, int | None] = {"episodes.csv": None, "base_episodes.csv": None}
    episode = 0
    # everything above is validated and built: only now is the folder created and locked
    folder = RunFolder(run_dir, data_names=SEED_DATA).acquire()
    try:
        if folder.prepare(resume):
            old = folder.read_config()
            _check_same(old, config, run_dir)
            target, was = settings.episodes, old["settings"]["episodes"]
            if target > was:  # an extended run records its new target, and what it was before
                old["episodes_history"] = [*old.get("episodes_history", [was]), target]
                old["settings"]["episodes"] = target
                folder.write_config(old)
            state = folder.load_checkpoint(CHECKPOINT_FORMAT)
            agent.load_state_dict(state["agent"])
            replay.load_state_dict(state["replay"])
            loop.load_state_dict(state["loop"])
            episode = int(state["episode"])
            offsets = dict(state["csv_offsets"])
        else:
            folder.write_config(config)
        (run_dir / "traj").mkdir(exist_ok=True)
        log = _CsvLog(run_dir / "episodes.csv", EPISODE_COLUMNS + TRAIN_COLUMNS,
                      offsets["episodes.csv"])
        base_log = _CsvLog(run_dir / "base_episodes.csv", EPISODE_COLUMNS,
                           offsets["base_episodes.csv"])
    except BaseException:
        folder.release()
        env.close()
        raise
    train_env = _Recorder(env, loop)
    base_env = make_env(settings) if settings.paired_base else None
    policy = _PolicyView(loop.act)

    def checkpoint() -> None:
        agent.assert_base_unchanged()
        folder.save_checkpoint({
            "format": CHECKPOINT_FORMAT, "format_version": CHECKPOINT_VERSION,
            "episode": episode, "agent": agent.state_dict(),
            "replay": replay.state_dict(as_torch=True), "loop": loop.state_dict(),
            "csv_offsets": {"episodes.csv": log.offset(), "base_episodes.csv": base_log.offset()},
        })

    pbar = _progress(settings, seed, episode, progress)
    last_ckpt = time.monotonic()
    t_start = time.perf_counter() - loop.timers.get("wall_s", 0.0)
    try:
        while episode < settings.episodes:
            env_seed = train_seed(seed, episode)
            record = episode >= settings.episodes - settings.traj_window
            phase = loop.phase
            loop.episode_diag, loop.noise_norms = [], []
            # warm-up steps draw the base reference's own noise stream (common random numbers): a
            # warm-up episode *is* the base episode, so warm-up windows differ from the base by 0
            loop.warmup_generator = base_noise(env_seed)
            ep = run_episode(train_env, policy, env_seed, record=record)
            loop.end_episode(ep.steps)
            loop.timers["wall_s"] = time.perf_counter() - t_start
            diag = {k: float(np.mean([d[k] for d in loop.episode_diag if k in d]))
                    for k in _DIAG if any(k in d for d in loop.episode_diag)}
            log.write(_episode_row(episode, ep) | diag | loop.timers | {
                "phase": phase, "total_steps": loop.total_steps, "updates": loop.updates,
                "noise_norm": float(np.mean(loop.noise_norms)) if loop.noise_norms else "",
            })
            if record:
                _save_traj(run_dir / "traj" / f"adapted_{episode:05d}.npz", ep)
            if base_env is not None:
                gen = base_noise(env_seed)
                bep = run_episode(base_env, _PolicyView(lambda o, g=gen: agent.act_base(o, g)),
                                  env_seed, record=record)
                base_log.write(_episode_row(episode, bep))
                if record:
                    _save_traj(run_dir / "traj" / f"base_{episode:05d}.npz", bep)
            episode += 1
            if pbar is not None:
                pbar.update(1)
                pbar.set_postfix(succ=int(ep.success), ret=f"{ep.ret:.2f}", viol=ep.violation_steps,
                                 upd=loop.updates, refresh=False)
            if crash_after is not None and episode >= crash_after:
                raise _SimulatedCrash(f"simulated crash after episode {episode}")
            due = time.monotonic() - last_ckpt >= 60.0 * settings.checkpoint_minutes
            every = settings.checkpoint_every > 0 and episode % settings.checkpoint_every == 0
            stopping = stop is not None and stop.stop
            if due or every or stopping or episode == settings.episodes:
                checkpoint()
                last_ckpt = time.monotonic()
            if stopping:
                break
        if episode == settings.episodes and not ckpt_path.exists():
            checkpoint()
        agent.assert_base_unchanged()
    finally:
        log.close()
        base_log.close()
        env.close()
        if base_env is not None:
            base_env.close()
        if pbar is not None:
            pbar.close()
        folder.release()
    return {"seed": seed, "episodes": episode, "total_steps": loop.total_steps,
            "updates": loop.updates, **{k: round(v, 3) for k, v in loop.timers.items()},
            "base_checksum": agent.base.checksum(),
            "stopped_by_signal": stop.signum if stop is not None and episode < settings.episodes
            else None}


def load_agent(seed_dir: str | Path, base: Any = None, device: str = "cpu") -> Adapter:
    """The agent of a run seed directory as of its last checkpoint (for rendering and evaluation),
    on `device` (the CPU by default, whatever device the run trained on: checkpoints load anywhere)."""
    seed_dir = Path(seed_dir)
    config = json.loads((seed_dir / "config.json").read_text())
    settings = AdaptSettings(**(config["settings"] | {"device": device}))
    spec = method_spec(settings.method)
    cfg = _recorded_config(spec, settings, config.get("method_config"))
    options = settings.agent_options()
    agent = spec.make_agent(base if base is not None else load_base(settings.base), cfg,
                            int(config["seed"]), **options)
    agent.load_state_dict(load_checkpoint(seed_dir / "checkpoint.pt", CHECKPOINT_FORMAT)["agent"])
    return agent


def _recorded_config(spec: MethodSpec, settings: AdaptSettings,
                     recorded: dict[str, Any] | None) -> Any:
    """The run's recorded, resolved config: a default changed since the run (e.g. dsrl.toml's noise
    box) must not change the agent it rebuilds. Fields newer than the run take today's resolution
    of its settings; fields since removed are dropped."""
    if recorded is None:
        return settings.method_config()
    try:
        return spec.config_cls(**recorded)
    except TypeError:
        known = {f.name for f in dataclasses.fields(spec.config_cls)}
        return dataclasses.replace(settings.method_config(),
                                   **{k: v for k, v in recorded.items() if k in known})


def _progress(settings: AdaptSettings, seed: int, start: int, enabled: bool):
    if not enabled:
        return None
    try:
        from tqdm.auto import tqdm
    except ImportError:  # pragma: no cover
        return None
    return tqdm(total=settings.episodes, initial=start, desc=f"{settings.method} {settings.task} seed {seed}",
                unit="ep", file=sys.stderr, dynamic_ncols=True)


def _jsonable(obj: Any) -> Any:
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {k: _jsonable(v) for k, v in dataclasses.asdict(obj).items()}
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return str(obj)
    return obj if isinstance(obj, (str, int, float, bool, type(None))) else str(obj)


def _check_same(old: dict[str, Any], new: dict[str, Any], run_dir: Path) -> None:
    """Refuse to resume with other settings, hyperparameters or base (a silent mix corrupts curves)."""
    for key in ("identity", "seed", "method_config", "base_checksum"):
        a, b = json.loads(json.dumps(old.get(key))), json.loads(json.dumps(new.get(key)))
        if key == "identity" and isinstance(a, dict):  # runs recorded before these left identity
            a = {k: v for k, v in a.items() if k not in RESOLVED_IN_METHOD_CONFIG}
            if isinstance(a.get("task"), str):  # a bare name recorded before task versions meant v0
                from socnav_mj.tasknames import recorded_task

                a["task"] = recorded_task(a["task"])
        if a != b:
            if isinstance(a, dict) and isinstance(b, dict):
                diff = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
                detail = ", ".join(f"{k}: {a.get(k)!r} -> {b.get(k)!r}" for k in diff)
            else:
                detail = f"{a!r} -> {b!r}"
            raise ConfigMismatchError(f"cannot resume {run_dir}: {key} differs ({detail})")


# ---------------------------------------------------------------------------------------------------------
# all seeds + CLI
# ---------------------------------------------------------------------------------------------------------
def adapt(
    settings: AdaptSettings,
    seeds: list[int],
    out: str | Path,
    *,
    resume: bool = False,
    progress: bool = True,
    window: int = 100,
    base: Any = None,
    env_factory: Callable[[AdaptSettings], gymnasium.Env] | None = None,
) -> dict[str, Any]:
    """Run (or resume) every seed into `out/seed_<s>/`, then summarise with the paper's protocol.

    Each `seed_<s>/` is a run folder, locked while its seed trains: a second writer of that seed is
    refused at once, while other seeds of the same `out` may run in parallel processes (as
    experiments/dsrl_conventions.sh does); `out` itself is locked only while the summary is written.
    With `resume`, seeds that hold a checkpoint continue and seeds not started yet start (a
    multi-seed run killed during seed 0 resumes), but at least one seed must hold a checkpoint.
    SIGTERM/SIGINT stop after the current episode: the result then has `stopped_by_signal` and no
    analysis. With `settings.batch_seeds` the seeds train together in this process, one thread each
    taking turns, their gradient steps stacked (socnav_mj.algos.seed_stack.SeedGroup).
    """
    from socnav_mj.eval.protocol import analyse_run

    out = Path(out)
    settings.method_config()  # unknown method, bad --preset / --set: fail now
    settings.agent_options()  # a feature cache for a method without a replay: fail now
    if settings.batch_seeds:
        from socnav_mj.algos.seed_stack import stackable

        stackable(settings.method, settings.method_config())  # a method without a stacked step: now
    if env_factory is None:
        _make_env(settings).close()  # bad task/robot/dynamics: fail before --out is created
    if base is None:
        base = load_base(settings.base)  # once for all seeds (fails before any work if missing)
    runs: list[dict[str, Any]] = []
    seed_folders = {s: RunFolder(out / f"seed_{s}", data_names=SEED_DATA) for s in seeds}
    if resume and not any(f.has_checkpoint for f in seed_folders.values()):
        raise RunDirError(f"cannot --resume {out}: no seed_<s>/checkpoint.pt to resume from "
                          f"(seeds {list(seeds)}); start without --resume into an empty --out")
    with StopSignals() as stop:
        def run_seed(s: int, sf: RunFolder, update_fn: Callable[..., Any] | None = None) -> dict[str, Any]:
            return adapt_seed(settings, s, sf.path, resume=resume and bool(sf.existing_data()),
                              progress=progress, base=base, stop=stop, env_factory=env_factory,
                              update_fn=update_fn)

        if settings.batch_seeds:
            from socnav_mj.algos.seed_stack import SeedGroup, StackedUpdate

            done = SeedGroup(StackedUpdate()).run(
                {s: functools.partial(run_seed, s, sf) for s, sf in seed_folders.items()})
            runs = [done[s] for s in seed_folders]
        else:
            for s, sf in seed_folders.items():
                runs.append(run_seed(s, sf))
                if stop.stop:
                    break
    result: dict[str, Any] = {"task": settings.task, "method": settings.method, "out": str(out),
                              "runs": runs}
    if stop.stop:
        return result | {"stopped_by_signal": stop.signum}
    analysis = analyse_run(out, window=min(window, settings.episodes), task=settings.task)
    result |= {"window": analysis["window"], "final": analysis["final"], "checks": analysis["checks"]}
    with RunFolder(out).acquire(blocking=True) as folder:  # seeds of parallel processes share it
        atomic_write_json(folder.path / "adapt_summary.json", result)
    return result


def cmd_adapt(args: argparse.Namespace) -> int:
    settings = AdaptSettings(
        task=args.task, method=args.method, base=args.base, robot=args.robot, dynamics=args.dynamics,
        episodes=args.episodes, update_schedule=args.update_schedule,
        overrides=dict(parse_set(s) for s in args.set), preset=args.preset,
        paired_base=not args.no_base_reference,
        traj_window=args.traj_window, checkpoint_minutes=args.checkpoint_minutes,
        checkpoint_every=args.checkpoint_every_episodes, threads=args.threads,
        device=args.device, cache_base_features=args.cache_base_features,
        batch_seeds=args.batch_seeds,
    )
    result = adapt(settings, args.seeds, args.out, resume=args.resume,
                   progress=not args.no_progress, window=args.window)
    stopped = stopped_exit("adapt", result, "; checkpoint written", _adapt_command(args), args.json)
    if stopped is not None:
        return stopped
    if args.json:
        print(json.dumps(result))
    else:
        from socnav_mj.eval.protocol import format_final

        print(f"{settings.method} on {settings.task} ({settings.robot} robot), seeds {args.seeds}, "
              f"{settings.episodes} episodes -> {args.out}")
        print(format_final(result))
    return 0


def _adapt_command(args: argparse.Namespace) -> list[str]:
    """The `socnav-mj adapt` command line of parsed `args` (for the resume hint)."""
    cmd = ["socnav-mj", "adapt", "--task", args.task, "--method", args.method, "--robot",
           str(args.robot), "--episodes", str(args.episodes), "--seeds", *map(str, args.seeds),
           "--out", str(args.out)]
    for flag, value in (("--base", args.base), ("--dynamics", args.dynamics),
                        ("--update-schedule", args.update_schedule)):
        cmd += [flag, str(value)] if value is not None else []
    cmd += ["--preset", args.preset] * (args.preset is not None)
    cmd += [x for o in args.set for x in ("--set", o)]
    cmd += ["--window", str(args.window), "--traj-window", str(args.traj_window),
            "--checkpoint-every", str(args.checkpoint_minutes),
            "--checkpoint-every-episodes", str(args.checkpoint_every_episodes),
            "--threads", str(args.threads), "--device", args.device]
    cmd += ["--cache-base-features"] * args.cache_base_features
    cmd += ["--batch-seeds"] * args.batch_seeds
    cmd += ["--no-base-reference"] * args.no_base_reference + ["--json"] * args.json
    return cmd + ["--no-progress"] * args.no_progress


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add `adapt` to the `socnav-mj` command line."""
    p = subparsers.add_parser("adapt", help="online adaptation of the frozen base (DSRL)",
                              description=__doc__.split("\n\n")[0])
    p.add_argument("--task", required=True, help="e.g. Corridor5KeepRight, Circle15")
    p.add_argument("--method", default="dsrl", choices=sorted(METHODS))
    p.add_argument("--base", default=None, help="base policy checkpoint (default: the shipped one)")
    p.add_argument("--robot", default="mecanum", help="mecanum or holonomic")
    p.add_argument("--dynamics", default=None, help="dynamics profile, e.g. heavy_payload")
    p.add_argument("--episodes", type=positive_int, default=5000)
    p.add_argument("--seeds", type=nonneg_int, nargs="+", default=[0], action=Distinct)
    p.add_argument("--out", required=True, help="run directory (one seed_<s>/ per seed)")
    p.add_argument("--resume", action="store_true", help="continue the runs found in --out")
    p.add_argument("--update-schedule", choices=["step", "episode"], default=None,
                   help="step: utd updates per env step; episode: steps x utd after each episode")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a method hyperparameter (TOML value), e.g. --set learning_starts=500")
    p.add_argument("--preset", default=None, metavar="NAME",
                   help="apply the [presets.NAME] table of baselines/<method>.toml before --set, "
                        "e.g. --preset paper_box (DSRL: the paper's [-3, 3] noise box)")
    p.add_argument("--window", type=positive_int, default=100,
                   help="episodes per protocol window (HITL: 50)")
    p.add_argument("--no-base-reference", action="store_true",
                   help="skip the paired base episodes (then the protocol has no reference)")
    p.add_argument("--traj-window", type=nonneg_int, default=100,
                   help="record trajectories (adapted and base) of the last N episodes")
    p.add_argument("--checkpoint-every", dest="checkpoint_minutes", type=positive_float, default=5.0,
                   metavar="MINUTES", help="minutes of wall time between checkpoints (default 5)")
    p.add_argument("--checkpoint-every-episodes", type=nonneg_int, default=0, metavar="N",
                   help="also checkpoint every N episodes (0: off)")
    p.add_argument("--threads", type=positive_int, default=1,
                   help="torch CPU threads (default 1: the committed results' setting; a run is "
                        "bit-reproducible at a fixed count, and on 2 cores two 1-thread runs beat "
                        "one 2-thread run, docs/performance.md)")
    p.add_argument("--device", default="cpu", type=device_arg, metavar="cpu|cuda|cuda:N|auto",
                   help="where the agent and the base compute (auto: CUDA when present); the env "
                        "stays on the CPU. Recorded; a resume may change it")
    p.add_argument("--cache-base-features", action="store_true",
                   help="store the frozen base's encodings of s and s' in the replay instead of "
                        "re-encoding them every gradient step (DSRL, residual RL, Policy Decorator: "
                        "1.1-1.3x faster DSRL updates on Circle15, last-bit rounding differences; "
                        "docs/performance.md)")
    p.add_argument("--batch-seeds", action="store_true",
                   help="train the --seeds together in one process, their gradient steps stacked into "
                        "one batched step (DSRL, residual RL, Policy Decorator; each seed keeps its own RNGs, replay, logs and "
                        "checkpoint; equal to separate runs up to last-bit rounding, docs/performance.md)")
    p.add_argument("--json", action="store_true")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=cmd_adapt)
    return p


def main(argv: list[str] | None = None) -> int:
    """Standalone entry (`python -m socnav_mj.pipeline.adapt ...`): exactly `socnav-mj adapt ...`."""
    from socnav_mj.cli import main as cli_main

    return cli_main(["adapt", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    sys.exit(main())
