"""The on-policy learner of `socnav-mj adapt`, for methods that learn from rollouts (DPPO).

It is the counterpart of adapt's replay loop, with the same interface (act / on_step / end_episode /
state_dict), so the episode loop, the paired base reference after every training episode, the
per-episode training seeds, the CSV logs and checkpoints are adapt's, unchanged:
- every training episode is collected with the method's exploration policy (`agent.explore`: the
  action and what the update needs of it, e.g. DPPO's denoising latents);
- after every `episodes_per_update` whole episodes the method's update runs on them
  (`agent.update(Rollouts)`) and the buffer is emptied.
Why whole episodes rather than every n_steps env steps: updates then fall exactly on episode
boundaries, where adapt logs a row and may checkpoint, so an update never splits an episode (no
bootstrap at an artificial cut, no half-collected episode in a checkpoint) and which episodes form
an update depends only on episode indices. A checkpoint between updates holds the episodes
collected so far (`RolloutBuffer.state_dict`), the counters and the agent's generator, so a resumed
run continues bit-identically (tests/test_dppo.py kills a run midway and compares).
CSV columns are adapt's: `updates` counts gradient (minibatch) steps as for the replay methods, the
update's diagnostics land in the row of the episode that triggered it (DPPO: critic_loss = value
loss, actor_loss = clipped surrogate, q_mean = mean V(s) of the batch); `phase` is always "learn"
and `noise_norm` stays empty (there is no warm-up and no noise policy).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import torch

from socnav_mj.algos.dppo import Rollouts
from socnav_mj.algos.replay import OBS_KEYS
from socnav_mj.pipeline.common import capture_rng, restore_rng

_FIELDS = ("chain", "reward", "terminated", "end")


class RolloutBuffer:
    """The env steps of the episodes collected since the last update, in order."""

    def __init__(self) -> None:
        self.steps: list[dict[str, np.ndarray]] = []
        self.episodes = 0

    def __len__(self) -> int:
        return len(self.steps)

    def add(self, obs: dict[str, np.ndarray], chain: np.ndarray, reward: float,
            next_obs: dict[str, np.ndarray], terminated: bool) -> None:
        step = {f"obs.{k}": np.asarray(obs[k], np.float32) for k in OBS_KEYS}
        step |= {f"next_obs.{k}": np.asarray(next_obs[k], np.float32) for k in OBS_KEYS}
        step |= {"chain": np.asarray(chain, np.float32), "reward": np.float32(reward),
                 "terminated": np.float32(terminated), "end": np.float32(0.0)}
        self.steps.append(step)

    def end_episode(self) -> None:
        if self.steps:
            self.steps[-1]["end"] = np.float32(1.0)
        self.episodes += 1

    def clear(self) -> None:
        self.steps, self.episodes = [], 0

    def _stacked(self) -> dict[str, torch.Tensor]:
        return {k: torch.from_numpy(np.stack([s[k] for s in self.steps])) for k in self.steps[0]}

    def rollouts(self) -> Rollouts:
        t = self._stacked()
        return Rollouts(obs={k: t[f"obs.{k}"] for k in OBS_KEYS}, chain=t["chain"],
                        reward=t["reward"], next_obs={k: t[f"next_obs.{k}"] for k in OBS_KEYS},
                        terminated=t["terminated"], end=t["end"])

    def state_dict(self, as_torch: bool = True) -> dict[str, Any]:
        """Every stored step as stacked tensors (weights_only-loadable) and the episode count."""
        out: dict[str, Any] = self._stacked() if self.steps else {}
        return out | {"episodes": torch.tensor(self.episodes), "size": torch.tensor(len(self.steps))}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        n = int(state["size"])
        keys = [k for k in state if k not in ("episodes", "size")]
        self.steps = [{k: state[k][i].numpy() for k in keys} for i in range(n)]
        for s in self.steps:  # scalars back as numpy scalars, as `add` stores them
            for k in ("reward", "terminated", "end"):
                s[k] = np.float32(s[k])
        self.episodes = int(state["episodes"])


class RolloutLoop:
    """State of one run seed of an on-policy method: agent, rollout buffer, counters, timers."""

    def __init__(self, agent: Any, buffer: RolloutBuffer, seed: int) -> None:
        missing = [f"agent.{m}()" for m in ("explore", "update") if not callable(getattr(agent, m, None))]
        missing += [] if hasattr(agent.cfg, "episodes_per_update") else ["cfg.episodes_per_update"]
        if missing:
            raise ValueError(f"{type(agent).__name__} cannot learn from rollouts: it has no "
                             f"{', '.join(missing)} (socnav_mj.pipeline.rollouts)")
        self.agent, self.buffer = agent, buffer
        self.cfg = agent.cfg
        self.np_rng = np.random.default_rng(seed)  # unused by DPPO; saved with the global RNGs
        self.total_steps = 0
        self.updates = 0  # gradient steps, as the replay loop counts them
        self.timers = {"env_s": 0.0, "act_s": 0.0, "update_s": 0.0}
        self.episode_diag: list[dict[str, float]] = []
        self.noise_norms: list[float] = []  # adapt's per-episode column; no noise policy here
        self.warmup_generator: torch.Generator | None = None  # set by adapt; no warm-up on-policy
        self._pending: np.ndarray | None = None  # what explore returned for the step in progress
        self.phase = "learn"  # every episode is collected by the policy being learnt

    @property
    def learning(self) -> bool:
        return True

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        t0 = time.perf_counter()
        action, self._pending = self.agent.explore(obs)
        self.timers["act_s"] += time.perf_counter() - t0
        return action

    def on_step(self, obs, action, reward, next_obs, terminated) -> None:
        self.buffer.add(obs, self._pending, reward, next_obs, terminated)
        self._pending = None
        self.total_steps += 1

    def end_episode(self, steps: int) -> None:
        self.buffer.end_episode()
        if self.buffer.episodes >= self.cfg.episodes_per_update:
            t0 = time.perf_counter()
            info = self.agent.update(self.buffer.rollouts())
            self.timers["update_s"] += time.perf_counter() - t0
            self.episode_diag.append(info)
            self.updates += int(info.get("grad_steps", 1))
            self.buffer.clear()

    def state_dict(self) -> dict[str, Any]:
        return {"total_steps": self.total_steps, "updates": self.updates,
                "timers": dict(self.timers), "rng": capture_rng(self.np_rng)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.total_steps, self.updates = int(state["total_steps"]), int(state["updates"])
        self.timers = {k: float(v) for k, v in state["timers"].items()}
        restore_rng(state["rng"], self.np_rng)
