"""Train one SAC or QSM expert (the data sources of the base diffusion policy), resumably.

CleanRL-style off-policy loop, in the algorithm's order:
  for each env step: a = warm-up action (first `learning_starts` steps) or agent.act(s);
  s', r, terminated, truncated = env.step(a); replay.add(s, a, r + F, s', terminated) -- a time-limit
  truncation is *not* terminal and s' is the true final observation (this env has no autoreset);
  if step > learning_starts and step % train_freq == 0: `gradient_steps` updates;
  at an episode end: log the episode, reset with the next training seed.
Two budget choices (hparams `warmup_policy`, `progress_shaping`; sources in baselines/*.toml):
- Warm-up actions come from a reference policy (default "orca_il", CrowdNav's ORCA demonstrator
  with a 0.15 m safety space) rather than uniform noise: in Square30 random play never reaches the
  goal, so a sparse-reward critic has nothing to propagate. The demonstrator only fills the replay
  (no behaviour cloning); "random" restores CleanRL's uniform actions.
- Progress shaping F = c * (d_goal(s) - d_goal(s')) is added to the reward stored in the replay
  only; logged returns and evaluations use the paper's eq. (1). It is the potential Phi = -c*d_goal
  taken with gamma = 1 (the "potential reward" of CrowdNav's successors, e.g. DS-RNN), not Ng et al.'s
  gamma*Phi(s') - Phi(s): with gamma < 1 that form pays c*(1-gamma)*d per step for standing still,
  more the farther away the robot is, and our first Square30 experts (runs/experts_v2_potential_gamma,
  20k QSM updates x 3 seeds, 0 % success) learned to run away from the crowd and time out. With
  gamma = 1 standing still earns nothing, retreating costs, and a collision forfeits the progress not
  yet made, c*d_T, besides its -0.25; the price is that it is not exactly policy-invariant.
Training episode k of seed S uses case seed TRAIN_SEED_OFFSET + S * 1_000_000 + k
(socnav_mj.eval.suites, with every other seed namespace), so runs are reproducible and never
overlap the validation (0..99) or test (1000..1499) cases.

The run folder (`--out`, socnav_mj.pipeline.run_folder) is locked for the whole run and is only
created once the env, config and agent are built. Resume is exact: a checkpoint (every
`--checkpoint-every` minutes of wall time, at the end, and on SIGTERM/SIGINT, after which the
command exits 128 + signal with the resume command on stderr) holds the agent (networks, optimisers, its torch Generator), the replay buffer, the
loop's numpy/Python/torch RNG states, counters, the log byte offsets, and the actions of the
episode in progress. Resuming resets the env with that episode's seed and replays those actions
(the simulator is deterministic; the resulting observation is checked bit for bit), truncates the
CSV logs to the checkpoint's offsets and purges later TensorBoard events, so a killed run continues
exactly as an uninterrupted one would. Evaluation runs in its own env with the agent's Generator
forked and restored, so it never perturbs training.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import random
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from socnav_mj.algos.hparams import HParamError, check_overrides, parse_sets
from socnav_mj.algos.qsm import QSMAgent
from socnav_mj.algos.registry import METHODS, get_method, method_names
from socnav_mj.algos.replay import ReplayBuffer
from socnav_mj.algos.sac import SACAgent
from socnav_mj.argtypes import nonneg_int, positive_float, positive_int
from socnav_mj.eval import TRAIN_SEED_OFFSET, evaluate, suite_seeds
from socnav_mj.eval.suites import PRETRAIN_EVAL_GENERATOR_SEED, pretrain_episode_seed
from socnav_mj.pipeline.common import (
    CheckpointError,
    PipelineError,
    atomic_torch_save,
    capture_rng,
    csv_truncate,
    device_arg,
    load_checkpoint,
    obs_to_tensors,
    package_versions,
    restore_rng,
)
from socnav_mj.pipeline.run_folder import RunFolder, StopSignals, check_identity, stopped_exit

CKPT_FORMAT = "socnav_mj.pretrain.checkpoint/1"
EXPERT_FORMAT = "socnav_mj.expert/1"
#: the experts' methods, a view of socnav_mj.algos.registry: name -> (agent class, config class)
ALGOS: dict[str, tuple[type, type]] = {
    name: (METHODS[name].agent_cls(), METHODS[name].config_cls()) for name in method_names("expert")
}
#: what makes up a pretrain run folder's data (a fresh start into a folder holding any of it is refused)
PRETRAIN_DATA = ("config.json", "progress.csv", "eval.csv", "tb", "expert.pt")
#: the fields of config.json that must match to resume a run directory (`steps` may grow)
IDENTITY_KEYS = ("algo", "task", "robot", "seed", "hparams", "eval_every", "eval_episodes")
LOSS_KEYS: dict[str, tuple[str, ...]] = {
    "sac": ("critic_loss", "actor_loss", "alpha_loss", "alpha", "q_mean", "entropy"),
    "qsm": ("critic_loss", "actor_loss", "q_mean", "grad_q_norm", "actor_lr"),
}
EPISODE_COLS = ("ep_return", "ep_len", "success", "collision", "timeout", "nav_time")
EVAL_COLS = (
    "env_steps", "episodes", "updates", "wall_s", "success_rate", "collision_rate",
    "timeout_rate", "nav_time", "return", "discounted_return", "eval_s",
)  # fmt: skip
EVAL_GENERATOR_SEED = PRETRAIN_EVAL_GENERATOR_SEED  # QSM's DDPM chain samples even when deterministic


def progress_cols(algo: str) -> tuple[str, ...]:
    return ("env_steps", "episodes", "updates", "wall_s", *EPISODE_COLS, *LOSS_KEYS[algo],
            "sps", "ups")  # fmt: skip


def train_episode_seed(seed: int, episode: int) -> int:
    """Case seed of training episode `episode` (0-based) of run seed `seed` (eval.suites)."""
    return pretrain_episode_seed(seed, episode)


def normalize_task(task: str) -> str:
    """Any spelling `load_config` takes -> the one recorded, versioned name (`canonical_task`), so a
    resume spelled differently is the same run; an unknown task is a one-line ValueError."""
    from socnav_mj.tasknames import canonical_task

    return canonical_task(task)


def make_env(task: str, robot: str) -> Any:
    import gymnasium

    import socnav_mj  # noqa: F401  (registers the ids)
    from socnav_mj.tasknames import task_env_id

    return gymnasium.make(task_env_id(task), robot=robot)


# ---------------------------------------------------------------- hyperparameter overrides


def parse_overrides(algo: str, items: Sequence[str] | Mapping[str, Any]) -> dict[str, Any]:
    """`["key=value", ...]` (`--set`, TOML values; bare words are strings) -> checked dict.

    Keys must be fields of the algorithm's config and values of the field's type (an int is taken
    for a float), so a typo cannot silently do nothing (hparams.parse_set / check_overrides, shared
    by every command). Ranges are checked when the config is built (`make_config`).
    """
    if algo not in ALGOS:
        raise PipelineError(f"unknown algo {algo!r}; choose one of {sorted(ALGOS)}")
    try:
        return check_overrides(ALGOS[algo][1], parse_sets(items), algo)
    except HParamError as e:
        raise PipelineError(str(e)) from None


def make_config(algo: str, overrides: Mapping[str, Any], preset: str | None = None) -> Any:
    """The checked config: baselines/<algo>.toml, then `[presets.<preset>]`, then `overrides`."""
    try:
        return get_method(algo, "expert").make_config(parse_overrides(algo, overrides), preset)
    except HParamError as e:
        raise PipelineError(str(e)) from None


def make_agent(algo: str, cfg: Any, seed: int, device: str | torch.device = "cpu") -> SACAgent | QSMAgent:
    agent_cls, _ = ALGOS[algo]
    return agent_cls(cfg, seed=seed, device=device)


def actor_module(agent: SACAgent | QSMAgent) -> torch.nn.Module:
    """The network that acts: the Gaussian actor (SAC) or the score network (QSM)."""
    return agent.actor if isinstance(agent, SACAgent) else agent.score_net


def make_warmup_policy(name: str, env: Any) -> Any | None:
    """The warm-up actor: None for uniform random actions, else a reference policy by name."""
    from socnav_mj.policies import SAFETY_SPACE, make_policy

    if name == "random":
        return None
    if name not in SAFETY_SPACE:
        raise PipelineError(f"unknown warmup_policy {name!r}; choose 'random' or one of "
                            f"{sorted(SAFETY_SPACE)}")  # fmt: skip
    return make_policy(name, env)


def goal_distance(obs: Mapping[str, np.ndarray]) -> float:
    """Distance to the goal from the robot-frame observation (its first two entries)."""
    return math.hypot(float(obs["robot"][0]), float(obs["robot"][1]))


def shaping_term(obs: Mapping[str, np.ndarray], next_obs: Mapping[str, np.ndarray], coef: float) -> float:
    """F = coef * (d_goal(s) - d_goal(s')): progress towards the goal (module docstring: why not
    gamma * Phi(s') - Phi(s)); 0 when coef is 0."""
    if coef == 0.0:
        return 0.0
    return coef * (goal_distance(obs) - goal_distance(next_obs))


# ---------------------------------------------------------------- run spec and records


@dataclass(frozen=True)
class RunSpec:
    """Everything that defines one pretraining run (the CLI maps onto it one to one)."""

    algo: str
    task: str = "Square30"
    robot: str = "holonomic"
    seed: int = 0
    steps: int = 30_000
    eval_every: int = 5_000  # env steps between validation evaluations; 0: only at the end
    eval_episodes: int = 50  # first E seeds of suite_seeds("val")
    checkpoint_every_s: float = 300.0  # wall seconds between checkpoints (does not change results)
    overrides: dict[str, Any] = field(default_factory=dict)
    preset: str | None = None  # [presets.<name>] of baselines/<algo>.toml, applied before overrides
    device: str = "cpu"  # cpu | cuda | cuda:N | auto: recorded, not part of the identity

    def __post_init__(self) -> None:
        from socnav_mj.algos.runtime import resolve_device

        resolve_device(self.device)  # a bad or missing device fails before any work
        if self.algo not in ALGOS:
            raise PipelineError(f"unknown algo {self.algo!r}; choose one of {sorted(ALGOS)}")
        object.__setattr__(self, "task", normalize_task(self.task))
        if self.steps <= 0 or self.eval_every < 0 or self.checkpoint_every_s <= 0:
            raise PipelineError("need steps > 0, eval_every >= 0 and checkpoint_every_s > 0")
        suite_seeds("val", self.eval_episodes) if self.eval_episodes else None


def run_record(spec: RunSpec, cfg: Any, command: Sequence[str] | None) -> dict[str, Any]:
    """The config.json content of a fresh run."""
    return {
        "algo": spec.algo,
        "task": spec.task,
        "robot": spec.robot,
        "seed": spec.seed,
        "steps": spec.steps,
        "eval_every": spec.eval_every,
        "eval_episodes": spec.eval_episodes,
        "eval_suite": "val",
        "checkpoint_every_s": spec.checkpoint_every_s,
        "overrides": dict(spec.overrides),
        "preset": spec.preset,
        "device": spec.device,  # where it trained (not part of the identity: a resume may move)
        "hparams": dataclasses.asdict(cfg),
        "train_seed_offset": TRAIN_SEED_OFFSET,
        "train_episode_seed": "train_seed_offset + seed * 1_000_000 + episode",
        "command": list(command) if command is not None else None,
        "versions": package_versions(),
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }


def identity(record: Mapping[str, Any]) -> dict[str, Any]:
    return {k: record.get(k) for k in IDENTITY_KEYS}


def check_same_run(stored: Mapping[str, Any], requested: Mapping[str, Any], source: str) -> None:
    """Raise ConfigMismatchError naming every identity field that differs (a bare task name
    recorded before task versions is read as v0)."""
    from socnav_mj.tasknames import recorded_task

    if isinstance(stored.get("task"), str):
        stored = {**stored, "task": recorded_task(stored["task"])}
    check_identity(stored, requested, IDENTITY_KEYS, source)


# ---------------------------------------------------------------- loop state


@dataclass
class LoopState:
    """Counters and accumulators of the loop (all checkpointed)."""

    env_steps: int = 0
    episodes: int = 0  # completed training episodes
    updates: int = 0
    wall_s: float = 0.0  # training wall time summed over all sessions
    ep_return: float = 0.0
    ep_len: int = 0
    ep_actions: list[np.ndarray] = field(default_factory=list)  # actions of the current episode
    last_eval_step: int = -1
    # logging window (since the last progress row)
    loss_sums: dict[str, float] = field(default_factory=dict)
    loss_count: int = 0
    win_steps: int = 0
    win_updates: int = 0
    win_wall: float = 0.0
    recent_success: list[float] = field(default_factory=list)  # last 100 episodes, display only

    def to_checkpoint(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        acts = np.asarray(self.ep_actions, np.float32).reshape(-1, 2)
        d["ep_actions"] = torch.from_numpy(acts.copy())
        return d

    @classmethod
    def from_checkpoint(cls, d: Mapping[str, Any]) -> LoopState:
        d = dict(d)
        acts = d.pop("ep_actions").numpy()
        st = cls(**d)
        st.ep_actions = [a.copy() for a in acts]
        return st


class _AgentPolicy:
    """`evaluate()` adaptor: deterministic actions of a live agent."""

    def __init__(self, agent: SACAgent | QSMAgent) -> None:
        self.agent = agent

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        return self.agent.act(obs, deterministic=True)

    def reset(self) -> None:
        pass


def _open_csv(path: Path, cols: Sequence[str], fresh: bool) -> tuple[io.TextIOWrapper, Any]:
    f = open(path, "w" if fresh else "a", newline="")  # noqa: SIM115 (kept open for the run)
    w = csv.DictWriter(f, fieldnames=list(cols), extrasaction="raise")
    if fresh:
        w.writeheader()
        f.flush()
    return f, w


def _fmt(v: Any) -> Any:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return ""
    if isinstance(v, float):
        return f"{v:.6g}"
    return v


# ---------------------------------------------------------------- the trainer


class Pretrainer:
    """One run directory: builds or restores everything, then `run()` trains to `spec.steps`."""

    def __init__(
        self,
        spec: RunSpec,
        out: str | Path,
        *,
        resume: bool = False,
        progress: bool = True,
        command: Sequence[str] | None = None,
        log: Callable[[str], None] | None = None,
    ) -> None:
        from socnav_mj.algos.runtime import resolve_device, tune_allocator

        torch.set_num_threads(1)  # 2 shared cores; also part of bit-exact reproducibility
        tune_allocator()  # freed tensors stay in the process (same numbers, no page faults)
        self.spec, self.out, self.progress = spec, Path(out), progress
        self.log = log or (lambda msg: print(msg, file=sys.stderr))
        self.cfg = make_config(spec.algo, spec.overrides, spec.preset)
        record = run_record(spec, self.cfg, command)
        self.ckpt_path = self.out / "checkpoint.pt"
        self.expert_path = self.out / "expert.pt"

        # ---- build (everything is validated before the run folder is created or touched)
        self.seed = spec.seed
        random.seed(spec.seed)
        torch.manual_seed(spec.seed)
        self.rng = np.random.default_rng(spec.seed)  # random actions and replay sampling
        self.env = make_env(spec.task, spec.robot)
        n_peds = self.env.observation_space["pedestrians"].shape[0]
        self.agent = make_agent(spec.algo, self.cfg, spec.seed, resolve_device(spec.device))
        self.replay = ReplayBuffer(self.cfg.buffer_size, n_peds)
        self.warmup = make_warmup_policy(self.cfg.warmup_policy, self.env)
        if not self.cfg.progress_shaping >= 0.0:
            raise PipelineError(f"progress_shaping must be >= 0, got {self.cfg.progress_shaping!r}")
        self.loss_keys = LOSS_KEYS[spec.algo]
        self.cols = progress_cols(spec.algo)
        self.progress_path, self.eval_path = self.out / "progress.csv", self.out / "eval.csv"

        # ---- the run folder: locked until run() ends; refused before anything is written
        self.folder = RunFolder(self.out, data_names=PRETRAIN_DATA).acquire()
        try:
            state = self._open_folder(record, resume, command)
            if state is None:
                self.st = LoopState()
                self.obs, _ = self.env.reset(seed=train_episode_seed(self.seed, 0))
                fresh, purge = True, None
                self.resumed_from = None
            else:
                self._restore(state)
                fresh, purge = False, self.st.env_steps + 1
                self.resumed_from = self.st.env_steps
            self.pf, self.pw = _open_csv(self.progress_path, self.cols, fresh)
            self.ef, self.ew = _open_csv(self.eval_path, EVAL_COLS, fresh)
            from torch.utils.tensorboard import SummaryWriter

            self.tb = SummaryWriter(str(self.out / "tb"), purge_step=purge)
        except BaseException:
            self.folder.release()
            self.env.close()
            raise
        self.last_eval: dict[str, Any] | None = state.get("last_eval") if state else None
        self._stop_signal: int | None = None

    def _open_folder(self, record: dict[str, Any], resume: bool,
                     command: Sequence[str] | None) -> dict[str, Any] | None:
        """Check the locked folder against the request, write config.json; the checkpoint or None."""
        state: dict[str, Any] | None = None
        if self.folder.prepare(resume):
            stored = self.folder.read_config()
            check_same_run(stored, record, str(self.folder.config_path))
            state = load_checkpoint(self.ckpt_path, CKPT_FORMAT)
            check_same_run(state["run"], record, str(self.ckpt_path))
            stored = dict(stored, steps=self.spec.steps)
            stored.setdefault("resumes", []).append({
                "command": list(command) if command is not None else None,
                "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                "from_env_steps": int(state["loop"]["env_steps"]),
                "versions": package_versions(),
            })  # fmt: skip
        else:
            stored = record
        self.record = stored
        self.folder.write_config(stored)
        return state

    # ---- checkpoint / restore

    def _restore(self, state: Mapping[str, Any]) -> None:
        try:
            self.agent.load_state_dict(state["agent"])
            self.replay.load_state_dict(state["replay"])
            restore_rng(state["rng"], self.rng)
            self.st = LoopState.from_checkpoint(state["loop"])
            logs = state["logs"]
        except (KeyError, TypeError, RuntimeError) as e:
            raise CheckpointError(f"checkpoint {self.ckpt_path} is incomplete or does not fit "
                                  f"this agent ({type(e).__name__}: {e})") from e  # fmt: skip
        csv_truncate(self.progress_path, int(logs["progress_csv"]))
        csv_truncate(self.eval_path, int(logs["eval_csv"]))
        # rebuild the env state of the episode in progress by replaying its actions
        obs, _ = self.env.reset(seed=train_episode_seed(self.seed, self.st.episodes))
        for a in self.st.ep_actions:
            obs, _, term, trunc, _ = self.env.step(a)
            if term or trunc:
                raise CheckpointError("replaying the current episode ended it early: the "
                                      "environment is not the one the run was trained on")  # fmt: skip
        for k, v in state["obs"].items():
            if not np.array_equal(obs[k], v.numpy()):
                raise CheckpointError(
                    f"replaying the current episode gives a different observation ({k!r}): the "
                    "environment or its version differs from the run's (see config.json versions)"
                )
        self.obs = obs

    def save_checkpoint(self, complete: bool = False) -> None:
        """Atomic checkpoint (plus expert.pt); never touches any RNG."""
        for f in (self.pf, self.ef):
            f.flush()
        self.tb.flush()
        state = {
            "format": CKPT_FORMAT,
            "run": identity(self.record),
            "agent": self.agent.state_dict(),
            "replay": self.replay.state_dict(as_torch=True),
            "rng": capture_rng(self.rng),
            "loop": self.st.to_checkpoint(),
            "obs": obs_to_tensors(self.obs),
            "logs": {"progress_csv": self.pf.tell(), "eval_csv": self.ef.tell()},
            "last_eval": self.last_eval,
            "complete": complete,
            "saved": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        }
        self.folder.save_checkpoint(state)
        self.save_expert()

    def save_expert(self) -> int:
        """The small deployable file: actor weights + config (no critic, no optimiser, no data)."""
        return atomic_torch_save(self.expert_path, {
            "format": EXPERT_FORMAT,
            "algo": self.spec.algo,
            "task": self.spec.task,
            "robot": self.spec.robot,
            "seed": self.spec.seed,
            "env_steps": self.st.env_steps,
            "updates": self.st.updates,
            "hparams": dataclasses.asdict(self.cfg),
            "actor": {k: v.detach().cpu() for k, v in actor_module(self.agent).state_dict().items()},
        })  # fmt: skip

    # ---- logging

    def _log_episode(self, info: Mapping[str, Any]) -> None:
        st = self.st
        row: dict[str, Any] = {
            "env_steps": st.env_steps, "episodes": st.episodes, "updates": st.updates,
            "wall_s": st.wall_s, "ep_return": st.ep_return, "ep_len": st.ep_len,
            "success": int(bool(info["is_success"])), "collision": int(bool(info["collision"])),
            "timeout": int(bool(info["timeout"])), "nav_time": float(info["nav_time"]),
        }  # fmt: skip
        for k in self.loss_keys:
            row[k] = st.loss_sums.get(k, math.nan) / st.loss_count if st.loss_count else None
        row["sps"] = st.win_steps / st.win_wall if st.win_wall > 0 else None
        row["ups"] = st.win_updates / st.win_wall if st.win_wall > 0 else None
        self.pw.writerow({k: _fmt(v) for k, v in row.items()})
        self.pf.flush()  # monitorable while running; a kill loses nothing the resume needs
        step = st.env_steps
        for k in ("ep_return", "ep_len", "success", "collision", "timeout"):
            self.tb.add_scalar(f"rollout/{k}", row[k], step)
        if row["success"]:
            self.tb.add_scalar("rollout/nav_time", row["nav_time"], step)
        for k in self.loss_keys:
            if row[k] is not None:
                self.tb.add_scalar(f"train/{k}", row[k], step)
        for k in ("sps", "ups"):
            if row[k] is not None:
                self.tb.add_scalar(f"time/{k}", row[k], step)
        st.recent_success = (st.recent_success + [float(row["success"])])[-100:]
        st.loss_sums, st.loss_count = {}, 0
        st.win_steps = st.win_updates = 0
        st.win_wall = 0.0

    def run_eval(self) -> dict[str, Any]:
        """Validation on the first `eval_episodes` val seeds, deterministic actions."""
        seeds = suite_seeds("val", self.spec.eval_episodes)
        gen = self.agent.generator
        saved = gen.get_state()
        gen.manual_seed(EVAL_GENERATOR_SEED)
        t0 = time.perf_counter()
        try:
            summary, _ = evaluate(lambda: make_env(self.spec.task, self.spec.robot),
                                  _AgentPolicy(self.agent), seeds, progress=False)  # fmt: skip
        finally:
            gen.set_state(saved)
        st = self.st
        row = {"env_steps": st.env_steps, "episodes": st.episodes, "updates": st.updates,
               "wall_s": st.wall_s, **{k: summary[k] for k in EVAL_COLS[4:10]},
               "eval_s": time.perf_counter() - t0}  # fmt: skip
        self.ew.writerow({k: _fmt(v) for k, v in row.items()})
        self.ef.flush()
        for k in ("success_rate", "collision_rate", "timeout_rate", "return"):
            self.tb.add_scalar(f"eval/{k}", summary[k], st.env_steps)
        if summary["nav_time"] is not None:
            self.tb.add_scalar("eval/nav_time", summary["nav_time"], st.env_steps)
        st.last_eval_step = st.env_steps
        self.last_eval = row
        return row

    # ---- main loop

    def run(self, stop: StopSignals | None = None) -> dict[str, Any]:
        """Train to `spec.steps`; SIGTERM/SIGINT end it after the current step, checkpointed.
        `stop`: signal handling already entered by the caller (released here at the end)."""
        spec, cfg, st = self.spec, self.cfg, self.st
        stop = stop if stop is not None else StopSignals().__enter__()
        from tqdm.auto import tqdm

        bar = tqdm(total=spec.steps, initial=min(st.env_steps, spec.steps), file=sys.stderr,
                   disable=not self.progress, desc=f"{spec.algo} s{spec.seed}", unit="step",
                   mininterval=1.0 if sys.stderr.isatty() else 60.0, dynamic_ncols=True)  # fmt: skip
        if self.resumed_from is not None:
            self.log(f"resumed {self.out} at env step {self.resumed_from} "
                     f"({st.episodes} episodes, {st.updates} updates)")  # fmt: skip
        last_ckpt = time.monotonic()
        t_prev = time.perf_counter()
        try:
            while st.env_steps < spec.steps and not stop.stop:
                if st.env_steps < cfg.learning_starts:
                    if self.warmup is None:
                        action = self.rng.uniform(-1.0, 1.0, 2).astype(np.float32)
                    else:
                        action = np.asarray(self.warmup.act(self.obs), np.float32)
                else:
                    action = np.asarray(self.agent.act(self.obs), np.float32)
                next_obs, reward, terminated, truncated, info = self.env.step(action)
                st.env_steps += 1
                st.win_steps += 1
                st.ep_return += float(reward)
                st.ep_len += 1
                st.ep_actions.append(action)
                # on truncation next_obs is the true final observation and terminated is False
                train_reward = float(reward) + shaping_term(self.obs, next_obs, cfg.progress_shaping)
                self.replay.add(self.obs, action, train_reward, next_obs, bool(terminated))
                self.obs = next_obs
                if st.env_steps > cfg.learning_starts and st.env_steps % cfg.train_freq == 0:
                    for _ in range(cfg.gradient_steps):
                        out = self.agent.update(self.replay.sample(cfg.batch_size, self.rng))
                        st.updates += 1
                        st.win_updates += 1
                        st.loss_count += 1
                        for k in self.loss_keys:
                            st.loss_sums[k] = st.loss_sums.get(k, 0.0) + float(out[k])
                now = time.perf_counter()
                st.wall_s += now - t_prev
                st.win_wall += now - t_prev
                t_prev = now
                if terminated or truncated:
                    st.episodes += 1
                    self._log_episode(info)
                    st.ep_return, st.ep_len, st.ep_actions = 0.0, 0, []
                    self.obs, _ = self.env.reset(seed=train_episode_seed(self.seed, st.episodes))
                    if st.recent_success:
                        bar.set_postfix(succ100=f"{np.mean(st.recent_success):.2f}",
                                        ep=st.episodes, upd=st.updates, refresh=False)  # fmt: skip
                if spec.eval_every and st.env_steps % spec.eval_every == 0 and spec.eval_episodes:
                    self.run_eval()
                    t_prev = time.perf_counter()  # evaluation time is not training time
                bar.update(1)
                if time.monotonic() - last_ckpt >= spec.checkpoint_every_s:
                    self.save_checkpoint()
                    last_ckpt = time.monotonic()
                    t_prev = time.perf_counter()
            complete = st.env_steps >= spec.steps
            if complete and spec.eval_episodes and st.last_eval_step != st.env_steps:
                self.run_eval()
            self.save_checkpoint(complete=complete)
        finally:
            bar.close()
            self.tb.close()
            self.pf.close()
            self.ef.close()
            self.env.close()
            stop.__exit__()
            self.folder.release()
        self._stop_signal = stop.signum if not complete else None
        if self._stop_signal is not None:
            self.log(f"stopped by signal {self._stop_signal} at env step {st.env_steps}; "
                     "checkpoint written")  # fmt: skip
        return self.summary(complete)

    def summary(self, complete: bool) -> dict[str, Any]:
        st = self.st
        return {
            "out": str(self.out),
            "algo": self.spec.algo,
            "task": self.spec.task,
            "robot": self.spec.robot,
            "seed": self.spec.seed,
            "complete": complete,
            "env_steps": st.env_steps,
            "episodes": st.episodes,
            "updates": st.updates,
            "wall_s": st.wall_s,
            "train_success_last100": float(np.mean(st.recent_success)) if st.recent_success else None,
            "last_eval": self.last_eval,
            "resumed_from": self.resumed_from,
            "stopped_by_signal": self._stop_signal,
            "checkpoint": str(self.ckpt_path),
            "expert": str(self.expert_path),
            "expert_bytes": self.expert_path.stat().st_size if self.expert_path.exists() else None,
        }


def train(
    spec: RunSpec,
    out: str | Path,
    *,
    resume: bool = False,
    progress: bool = True,
    command: Sequence[str] | None = None,
) -> dict[str, Any]:
    """Train (or resume) one expert in `out`; returns a JSON-friendly summary."""
    ckpt = Path(out) / "checkpoint.pt"
    if resume and ckpt.exists():
        # a finished run asked for no more steps: report it without rebuilding anything heavy
        state = load_checkpoint(ckpt, CKPT_FORMAT)
        if state.get("complete") and int(state["loop"]["env_steps"]) >= spec.steps:
            cfg_path = Path(out) / "config.json"
            if cfg_path.exists():
                check_same_run(json.loads(cfg_path.read_text()),
                               run_record(spec, make_config(spec.algo, spec.overrides, spec.preset), None),
                               str(cfg_path))  # fmt: skip
            loop = state["loop"]
            return {"out": str(out), "algo": spec.algo, "seed": spec.seed, "complete": True,
                    "env_steps": int(loop["env_steps"]), "episodes": int(loop["episodes"]),
                    "updates": int(loop["updates"]), "wall_s": float(loop["wall_s"]),
                    "last_eval": state.get("last_eval"), "already_complete": True}  # fmt: skip
    # handled from here on: a signal while the run is still being set up stops it cleanly too
    stop = StopSignals().__enter__()
    try:
        trainer = Pretrainer(spec, out, resume=resume, progress=progress, command=command)
    except BaseException:
        stop.__exit__()
        raise
    return trainer.run(stop)


# ---------------------------------------------------------------- experts


class ExpertPolicy:
    """A trained expert's actor: `act(obs, deterministic=True)`, `reset()`.

    QSM's deterministic action drops the exploration noise only (the DDPM chain is sampled with
    the policy's own Generator, seeded at load time, so an evaluation is reproducible).
    """

    def __init__(self, agent: SACAgent | QSMAgent, meta: dict[str, Any]) -> None:
        self.agent, self.meta = agent, meta
        self.algo: str = meta["algo"]

    def act(self, obs: dict[str, np.ndarray], deterministic: bool = True) -> np.ndarray:
        return self.agent.act(obs, deterministic=deterministic)

    def reset(self) -> None:
        pass


def load_expert(path: str | Path, seed: int = 0, device: str = "cpu") -> ExpertPolicy:
    """Load an `expert.pt` (or `assets/policies/experts/<algo>_s<seed>.pt`) as a policy."""
    obj = load_checkpoint(path, EXPERT_FORMAT)
    algo = obj.get("algo")
    if algo not in ALGOS:
        raise CheckpointError(f"expert {path} has unknown algo {algo!r}")
    agent_cls, cfg_cls = ALGOS[algo]
    try:
        cfg = cfg_cls(**obj["hparams"])
        agent = agent_cls(cfg, seed=seed, device=device)
        actor_module(agent).load_state_dict(obj["actor"])
    except (TypeError, KeyError, RuntimeError) as e:
        raise CheckpointError(f"expert {path} does not match the {algo} agent ({e})") from e
    actor_module(agent).eval()
    meta = {k: v for k, v in obj.items() if k not in ("actor",)}
    return ExpertPolicy(agent, meta)


# ---------------------------------------------------------------- command line


def register(sub: Any) -> None:
    """Add `socnav-mj pretrain` to the CLI's subparsers (see cli.PIPELINE_COMMANDS)."""
    pt = sub.add_parser("pretrain", help="train a SAC or QSM expert (checkpointed, resumable)")
    pt.add_argument("--algo", required=True, choices=sorted(ALGOS))
    pt.add_argument("--task", default="Square30")
    pt.add_argument("--robot", default="holonomic")
    pt.add_argument("--seed", type=nonneg_int, default=0)
    pt.add_argument("--steps", type=positive_int, required=True, help="total env steps of the run")
    pt.add_argument("--out", required=True, help="run directory")
    pt.add_argument("--resume", action="store_true",
                    help="continue the run in --out (refused if it holds no checkpoint)")
    pt.add_argument("--eval-every", type=nonneg_int, default=5000,
                    help="env steps between validation evaluations (0: only at the end)")
    pt.add_argument("--eval-episodes", type=nonneg_int, default=50, help="first E validation seeds")
    pt.add_argument("--checkpoint-every", type=positive_float, default=5.0, metavar="MINUTES",
                    help="minutes of wall time between checkpoints (default 5)")
    pt.add_argument("--set", "--override", dest="set", action="append", default=[],
                    metavar="KEY=VALUE",
                    help="override a baselines/<algo>.toml hyperparameter with a TOML value, e.g. "
                         "--set init_alpha=0.01 (--override: deprecated alias)")
    pt.add_argument("--preset", default=None,
                    help="apply the [presets.NAME] table of baselines/<algo>.toml before --set")
    pt.add_argument("--device", default="cpu", type=device_arg, metavar="cpu|cuda|cuda:N|auto",
                    help="where the agent trains (auto: CUDA when present; the env stays on the CPU); "
                         "recorded, and a resume may change it")
    pt.add_argument("--no-progress", action="store_true")
    pt.add_argument("--json", action="store_true")
    pt.set_defaults(func=cmd_pretrain)


def cmd_pretrain(args: Any) -> int:
    """`socnav-mj pretrain`: train or resume one expert, print a summary (or one JSON line)."""
    spec = RunSpec(
        algo=args.algo, task=args.task, robot=args.robot, seed=args.seed, steps=args.steps,
        eval_every=args.eval_every, eval_episodes=args.eval_episodes,
        checkpoint_every_s=60.0 * args.checkpoint_every,
        overrides=parse_overrides(args.algo, args.set), preset=args.preset, device=args.device,
    )  # fmt: skip
    command = ["socnav-mj", "pretrain", "--algo", args.algo, "--task", args.task,
               "--robot", args.robot, "--seed", str(args.seed), "--steps", str(args.steps),
               "--out", str(args.out), "--eval-every", str(args.eval_every),
               "--eval-episodes", str(args.eval_episodes),
               "--checkpoint-every", str(args.checkpoint_every)]  # fmt: skip
    command += ["--preset", args.preset] * (args.preset is not None)
    command += [x for o in args.set for x in ("--set", o)]
    command += ["--device", args.device] * (args.device != "cpu")
    command += ["--resume"] * bool(args.resume)
    result = train(spec, args.out, resume=args.resume, progress=not args.no_progress,
                   command=command)  # fmt: skip
    stopped = stopped_exit("pretrain", result,  # checkpointed but unfinished: not a success
                           f" at env step {result.get('env_steps')}; checkpoint written", command,
                           args.json)
    if stopped is not None:
        return stopped
    if args.json:
        print(json.dumps(result))
    else:
        ev = result.get("last_eval") or {}
        succ = ev.get("success_rate")
        print(f"{result['algo']} seed {result['seed']}: {result['env_steps']} env steps, "
              f"{result['episodes']} episodes, {result['updates']} updates in "
              f"{result['wall_s']:.0f} s; val success "
              f"{'-' if succ is None else f'{succ:.3f}'} -> {args.out}")
    return 0
