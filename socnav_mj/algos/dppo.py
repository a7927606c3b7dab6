"""DPPO: PPO over the denoising MDP of a diffusion policy (Ren et al. 2024, "Diffusion Policy Policy
Optimization", ICLR 2025), as an online-adaptation baseline of the paper (Sec. V-A, "direct RL").

Two-layer MDP. The outer MDP is the environment; inside every env step t the DDIM chain
w = x^K -> ... -> x^0 = a is itself an MDP whose state is (s_t, x^k), whose action is x^{k-1} and whose
policy is the Gaussian DDIM kernel p_theta(x^{k-1} | x^k, s_t) at eta = 1 (its log-density is closed
form: `DiffusionPolicy.sample_with_logprob` / `chain_logprob`). Only the last transition earns the env
reward, so every fine-tuned denoising step of env step t shares the env-step advantage A_t, weighted
by gamma_denoise^(K'-1-i) (i = 0 the noisiest fine-tuned step, i = K'-1 the step that outputs a).

What is learnt:
- a trainable *copy* of the base's noise-prediction network (its GATv2 encoder and denoiser, as DPPO
  deep-copies the whole actor) that runs the last K' = `ft_denoising_steps` DDIM steps; the K - K'
  earlier steps use the frozen original. The original is never in an optimiser, its checksum is
  asserted by the adaptation loop, and it alone plays the paired base reference (eta = 0, w ~ N(0, I));
- a state-value critic V(s): GATv2 encoder (as DSRL's critics, socnav_mj.nets) -> MLP -> 1.

One update (`update`, after `episodes_per_update` whole episodes, see socnav_mj.pipeline.rollouts):
1. V(s_t), V(s'_t) of every stored step; GAE over env steps,
   delta_t = r_t + gamma (1 - term_t) V(s'_t) - V(s_t),  A_t = delta_t + gamma lambda (1 - end_t) A_{t+1};
   returns R_t = A_t + V(s_t).
2. Old log-probs of every stored transition under the current copy (DPPO recomputes them after the
   rollout too), averaged over the action dims and clamped to [logprob_min, logprob_max].
3. `update_epochs` passes over random minibatches of `minibatch_size` env steps (all K' transitions of
   an env step in the same minibatch): advantages normalised per minibatch, then multiplied by the
   denoising discount; ratio_i = exp(logp_i - old_i); clipped surrogate with the per-step clip
   eps_i = eps_base + (eps - eps_base) (exp(r i/(K'-1)) - 1)/(exp(r) - 1) (eps_base at the noisiest step,
   eps at the last); value loss 0.5 (V - R)^2 with weight vf_coef; Adam on both. The first
   `critic_warmup_updates` updates train the critic only. A minibatch whose approx. KL
   mean((ratio - 1) - log ratio) exceeds target_kl ends the update (DPPO's early stop).
Exploration and evaluation: training episodes sample the chain at eta = 1 (std floored at
`min_sampling_std`, standard-normal draws clamped to +-randn_clip); `act` (evaluation) runs eta = 0.

Choices that differ from the reference code (irom-lab/dppo, main branch), and why:
- GAE is cut at episode ends and a time-limit end bootstraps from V of the *true* final observation.
  The reference's vectorised envs reset inside the step, so at a truncation it bootstraps from V of
  the reset observation and its GAE sum runs on into the next episode.
- Batches are whole episodes (a fixed number per update) from one env, not n_steps of n_envs
  parallel envs cut mid-episode: updates then fall on episode boundaries, where the adaptation loop
  logs and checkpoints (and no cut needs a bootstrap).
- Minibatches index env steps with all K' denoising steps inside (the main branch's semantics; the
  dev-v0.6 branch draws (env step, denoising step) pairs). Here the GATv2 encoder of the copy is the
  expensive part, and it runs once per env step for all K' transitions.
- Log-prob std floor `min_logprob_std` (DPPO's min_logprob_denoising_std, 0.1): it keeps the last
  DDIM step (sigma = 0 there) a proper density; sampling uses its own floor, as DPPO.
- One env step = one action (Ta = 1, no chunk), so gamma is per 0.25 s step (the task's discount, as
  DSRL's and the experts'), not per chunk.
- No running reward scaling (DPPO's optional reward_scale_running): the rewards are O(1) and sparse,
  the same unscaled rewards every compared method learns from; advantages are normalised anyway.
- Constant learning rates (no cosine warm-up-restart schedule) and no BC regulariser (off by default
  in the reference too).
"""

from __future__ import annotations

import copy
import dataclasses
import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch
from torch import Tensor, nn

from socnav_mj.algos.dsrl import DSRLAgent, _adam, frozen_base
from socnav_mj.algos.hparams import (
    COUNT,
    DISCOUNT,
    LEARNING_RATE,
    WIDTHS,
    Rule,
    at_least,
    build_config,
    interval,
    positive,
    validate_config,
)
from socnav_mj.algos.replay import obs_to_torch
from socnav_mj.diffusion import DiffusionPolicy
from socnav_mj.nets import GraphEncoder, mlp
from socnav_mj.nets.noise import randn, randperm

__all__ = ["DPPOAgent", "DPPOConfig", "Rollouts", "ValueCritic", "clip_schedule", "gae"]


@dataclass(frozen=True)
class DPPOConfig:
    """Fields mirror baselines/dppo.toml one to one (sources are given there)."""

    # PPO
    gamma: float
    gae_lambda: float
    gamma_denoise: float  # weight gamma_denoise^(K'-1-i) of denoising step i's advantage
    actor_lr: float
    critic_lr: float
    clip_coef: float  # eps at the last denoising step
    clip_coef_base: float  # eps at the noisiest fine-tuned step
    clip_coef_rate: float  # r of the exponential clip schedule
    vf_coef: float
    target_kl: float  # <= 0: no early stop
    max_grad_norm: float  # <= 0: off
    norm_adv: bool
    update_epochs: int
    minibatch_size: int  # env steps per minibatch
    critic_warmup_updates: int
    logprob_min: float
    logprob_max: float
    # denoising MDP
    ft_denoising_steps: int  # K': the last K' DDIM steps use the fine-tuned copy
    eta: float  # DDIM eta of the exploration chain (evaluation: 0)
    min_sampling_std: float
    min_logprob_std: float
    randn_clip: float  # <= 0: off
    # schedule (read by socnav_mj.pipeline.rollouts)
    episodes_per_update: int
    total_episodes: int
    # critic network
    embed_dim: int
    gat_heads: int
    gat_layers: int
    hidden: list[int]

    RULES: ClassVar[dict[str, Rule]] = {
        "gamma": DISCOUNT, "gae_lambda": interval(0.0, 1.0), "gamma_denoise": DISCOUNT,
        "actor_lr": Rule(lo=0.0), "critic_lr": LEARNING_RATE, "clip_coef": positive(),
        "clip_coef_base": positive(), "clip_coef_rate": positive(), "vf_coef": positive(),
        "update_epochs": COUNT, "minibatch_size": COUNT, "critic_warmup_updates": at_least(0),
        "ft_denoising_steps": COUNT, "eta": interval(0.0, 1.0, lo_open=True),
        "min_sampling_std": positive(), "min_logprob_std": positive(),
        "episodes_per_update": COUNT, "total_episodes": COUNT, "embed_dim": COUNT,
        "gat_heads": COUNT, "gat_layers": COUNT, "hidden": WIDTHS,
    }  # fmt: skip
    CROSS_RULES: ClassVar[tuple[tuple[str, str, str], ...]] = (
        ("logprob_max", ">", "logprob_min"), ("clip_coef", ">=", "clip_coef_base"))

    def __post_init__(self) -> None:
        validate_config(self)

    @classmethod
    def from_toml(cls, name: str = "dppo", preset: str | None = None, **overrides: Any) -> DPPOConfig:
        return build_config(cls, name, overrides, preset)


def clip_schedule(cfg: DPPOConfig) -> Tensor:
    """Per-denoising-step clip eps_i, i = 0 (noisiest fine-tuned step) .. K'-1 (outputs a): (K',)."""
    k = cfg.ft_denoising_steps
    if k == 1:
        return torch.tensor([cfg.clip_coef])
    i = torch.arange(k, dtype=torch.float64) / (k - 1)
    r = cfg.clip_coef_rate
    frac = (torch.exp(r * i) - 1.0) / (math.exp(r) - 1.0)
    return (cfg.clip_coef_base + (cfg.clip_coef - cfg.clip_coef_base) * frac).float()


def gae(reward: Tensor, value: Tensor, next_value: Tensor, terminated: Tensor, end: Tensor,
        gamma: float, lam: float) -> tuple[Tensor, Tensor]:
    """GAE over consecutive env steps (N,), cut where `end` (episode over), bootstrapped from
    next_value unless `terminated` (a time-limit end bootstraps). Returns (advantages, returns)."""
    delta = reward + gamma * (1.0 - terminated) * next_value - value
    adv = torch.zeros_like(reward)
    last = torch.zeros(())
    for t in range(len(reward) - 1, -1, -1):
        last = delta[t] + gamma * lam * (1.0 - end[t]) * last
        adv[t] = last
    return adv, adv + value


class ValueCritic(nn.Module):
    """V(s) = Linear(MLP(GraphEncoder(s))): (B,)."""

    def __init__(self, cfg: DPPOConfig, robot_dim: int, ped_dim: int) -> None:
        super().__init__()
        self.encoder = GraphEncoder(robot_dim, ped_dim, cfg.embed_dim, cfg.gat_heads, cfg.gat_layers)
        self.trunk = mlp(self.encoder.out_dim, cfg.hidden)
        self.out = nn.Linear(cfg.hidden[-1], 1)

    def forward(self, obs: dict[str, Tensor]) -> Tensor:
        return self.out(self.trunk(self.encoder(obs))).squeeze(-1)


@dataclass
class Rollouts:
    """Consecutive env steps of whole episodes: obs/next_obs dicts (N, ...), chain (N, K'+1, A) (the
    latents of the fine-tuned steps, normalised, unclipped), reward, terminated, end (N,) float."""

    obs: dict[str, Tensor]
    chain: Tensor
    reward: Tensor
    next_obs: dict[str, Tensor]
    terminated: Tensor
    end: Tensor

    def to(self, device: torch.device | str) -> Rollouts:
        """The same rollouts on `device` (one transfer per field; the CPU's own tensors stay as they are)."""
        def mv(d: dict[str, Tensor]) -> dict[str, Tensor]:
            return {k: v.to(device) for k, v in d.items()}

        return Rollouts(mv(self.obs), self.chain.to(device), self.reward.to(device),
                        mv(self.next_obs), self.terminated.to(device), self.end.to(device))


def _unfrozen_copy(dp: DiffusionPolicy) -> DiffusionPolicy:
    """A trainable copy of `dp` (encoder and denoiser); `dp` itself is untouched."""
    with torch.random.fork_rng(devices=[]):  # the throw-away init must not move the global RNG
        ft = DiffusionPolicy(copy.deepcopy(dp.encoder), dp.cond_dim, dp.config, dp.encoder_config)
    ft.load_state_dict(dp.state_dict())
    ft.metadata = dict(dp.metadata)
    for p in ft.parameters():
        p.requires_grad_(True)
    return ft.train(False)  # no dropout/batch-norm in eval mode, but trainable


class DPPOAgent:
    """Fine-tuned copy of the base's last K' DDIM steps + value critic, updated by PPO.

    Args:
        base: the frozen base (a `DiffusionPolicy`, or a `BasePolicy` whose `.policy` is used).
        config: hyperparameters (default: baselines/dppo.toml).
        robot_dim, ped_dim: observation widths.
        seed: critic initialisation (the global torch RNG is left alone) and the agent's generator,
            which draws every chain noise and every minibatch permutation.
    """

    name = "dppo"

    def __init__(self, base: Any, config: DPPOConfig | None = None, *, robot_dim: int = 5,
                 ped_dim: int = 4, seed: int = 0, device: str | torch.device = "cpu") -> None:
        self.cfg = cfg = config if config is not None else DPPOConfig.from_toml()
        self.device = torch.device(device)
        self.base = frozen_base(base, self.device)
        self.base_checksum = self.base.checksum()
        k = self.base.num_inference_steps
        if cfg.ft_denoising_steps > k:
            raise ValueError(f"ft_denoising_steps = {cfg.ft_denoising_steps} exceeds the base's "
                             f"{k} DDIM steps")
        self.ft_start = k - cfg.ft_denoising_steps  # first DDIM step index run by the copy
        self.action_dim = self.base.action_dim
        self.actor_ft = _unfrozen_copy(self.base).to(self.device)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            self.critic = ValueCritic(cfg, robot_dim, ped_dim).to(self.device)
        self.generator = torch.Generator().manual_seed(seed)  # on the CPU whatever the device
        self.actor_optim = _adam(self.actor_ft.parameters(), cfg.actor_lr)
        self.critic_optim = _adam(self.critic.parameters(), cfg.critic_lr)
        self.clip = clip_schedule(cfg).to(self.device)  # (K',)
        i = torch.arange(cfg.ft_denoising_steps, dtype=torch.float32)
        self.denoise_discount = (cfg.gamma_denoise ** (cfg.ft_denoising_steps - 1 - i)).to(self.device)
        self.n_updates = 0  # PPO updates (iterations) done

    # ------------------------------------------------------------------ the chain
    def _sample_kw(self, eta: float) -> dict[str, Any]:
        cfg = self.cfg
        return {"eta": eta, "generator": self.generator, "min_std": cfg.min_logprob_std,
                "min_sampling_std": cfg.min_sampling_std if eta > 0 else 0.0,
                "randn_clip": cfg.randn_clip if cfg.randn_clip > 0 else None}

    @torch.no_grad()
    def sample_chain(self, obs: dict[str, Tensor], eta: float) -> tuple[Tensor, Tensor, Tensor]:
        """w ~ N(0, I); the K - K' first DDIM steps with the frozen base, the last K' with the copy.
        Returns action (B, A), the copy's latents (B, K'+1, A) and their log-probs (B, K') (summed
        over action dims). eta = 0 is the deterministic evaluation chain."""
        n = obs["robot"].shape[0]
        x = randn((n, self.action_dim), self.generator, self.device)
        kw = self._sample_kw(eta)
        if self.ft_start > 0:
            _, pre, _ = self.base.sample_with_logprob(obs, x, stop=self.ft_start, **kw)
            x = pre[:, -1]
        return self.actor_ft.sample_with_logprob(obs, x, start=self.ft_start, **kw)

    def logprobs(self, obs: dict[str, Tensor], chain: Tensor) -> Tensor:
        """DPPO's per-step log-prob of stored latents under the copy (differentiable): the Gaussian
        log-density averaged over action dims, clamped to [logprob_min, logprob_max]: (B, K')."""
        lp = self.actor_ft.chain_logprob(obs, chain, self.cfg.eta, self.cfg.min_logprob_std,
                                         start=self.ft_start)
        return (lp / self.action_dim).clamp(self.cfg.logprob_min, self.cfg.logprob_max)

    # ------------------------------------------------------------------ acting
    @torch.no_grad()
    def explore(self, obs: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """Training action (eta chain) and its latents (K'+1, A) for one observation."""
        o, _ = obs_to_torch(obs, self.device)
        a, chain, _ = self.sample_chain(o, self.cfg.eta)
        return a[0].cpu().numpy(), chain[0].cpu().numpy()

    @torch.no_grad()
    def act(self, obs: dict[str, np.ndarray], deterministic: bool = True) -> np.ndarray:
        """Evaluation action (eta = 0 DDIM, w ~ N(0, I)); `deterministic=False`: the training chain."""
        o, batched = obs_to_torch(obs, self.device)
        a = self.sample_chain(o, 0.0 if deterministic else self.cfg.eta)[0].cpu().numpy()
        return a if batched else a[0]

    @torch.no_grad()
    def act_base(self, obs: dict[str, np.ndarray], generator: torch.Generator | None = None) -> np.ndarray:
        """The unsteered frozen base: a = pi_dp(s, w), w ~ N(0, I) (the paired reference; drawn
        exactly as DSRLAgent.act_base, so both methods' base episodes are the same)."""
        o, batched = obs_to_torch(obs, self.device)
        n = o["robot"].shape[0]
        w = randn((n, self.action_dim), self.generator if generator is None else generator, self.device)
        a = self.base.decode(self.base.encode(o), w).cpu().numpy()
        return a if batched else a[0]

    # ------------------------------------------------------------------ one PPO update
    def update(self, ro: Rollouts) -> dict[str, float]:
        """One DPPO iteration on the rollouts of whole episodes; returns mean diagnostics."""
        cfg = self.cfg
        ro = ro.to(self.device)  # rollouts are collected on the CPU: moved once per update
        n = ro.reward.shape[0]
        with torch.no_grad():
            value, next_value = self.critic(ro.obs), self.critic(ro.next_obs)
            adv, ret = gae(ro.reward, value, next_value, ro.terminated, ro.end, cfg.gamma,
                           cfg.gae_lambda)
            old = torch.cat([self.logprobs({k: v[i] for k, v in ro.obs.items()}, ro.chain[i])
                             for i in torch.arange(n).split(cfg.minibatch_size)])  # (N, K')
        actor_on = self.n_updates >= cfg.critic_warmup_updates
        stats: dict[str, list[float]] = {k: [] for k in (
            "actor_loss", "critic_loss", "approx_kl", "clipfrac", "ratio_mean")}
        grad_steps, samples, stop = 0, 0, False
        for _ in range(cfg.update_epochs):
            perm = randperm(n, self.generator, self.device)
            for idx in perm.split(cfg.minibatch_size):
                obs = {k: v[idx] for k, v in ro.obs.items()}
                a = adv[idx]
                if cfg.norm_adv and len(idx) > 1:
                    a = (a - a.mean()) / (a.std() + 1e-8)
                a = a[:, None] * self.denoise_discount  # (M, K')
                v = self.critic(obs)
                critic_loss = 0.5 * ((v - ret[idx]) ** 2).mean()
                loss = cfg.vf_coef * critic_loss
                if actor_on:
                    log_ratio = self.logprobs(obs, ro.chain[idx]) - old[idx]  # (M, K')
                    ratio = log_ratio.exp()
                    clipped = torch.minimum(torch.maximum(ratio, 1.0 - self.clip), 1.0 + self.clip)
                    actor_loss = torch.maximum(-a * ratio, -a * clipped).mean()
                    loss = loss + actor_loss
                    with torch.no_grad():
                        approx_kl = ((ratio - 1.0) - log_ratio).mean().item()
                        stats["approx_kl"].append(approx_kl)
                        stats["clipfrac"].append(((ratio - 1.0).abs() > self.clip).float().mean().item())
                        stats["ratio_mean"].append(ratio.mean().item())
                        stats["actor_loss"].append(actor_loss.item())
                self.actor_optim.zero_grad(set_to_none=True)
                self.critic_optim.zero_grad(set_to_none=True)
                loss.backward()
                if cfg.max_grad_norm > 0:
                    nn.utils.clip_grad_norm_(self.actor_ft.parameters(), cfg.max_grad_norm)
                    nn.utils.clip_grad_norm_(self.critic.parameters(), cfg.max_grad_norm)
                if actor_on:
                    self.actor_optim.step()
                self.critic_optim.step()
                stats["critic_loss"].append(critic_loss.item())
                grad_steps += 1
                samples += len(idx) * cfg.ft_denoising_steps
                if actor_on and cfg.target_kl > 0 and approx_kl > cfg.target_kl:
                    stop = True
                    break
            if stop:
                break
        self.n_updates += 1
        info = {k: float(np.mean(v)) for k, v in stats.items() if v}
        return info | {"q_mean": value.mean().item(), "grad_steps": float(grad_steps),
                       "samples": float(samples)}

    # ------------------------------------------------------------------ base integrity, checkpoints
    assert_base_unchanged = DSRLAgent.assert_base_unchanged  # same checksum and no-grad check

    def optimizers(self) -> list[torch.optim.Optimizer]:
        return [self.actor_optim, self.critic_optim]

    def state_dict(self) -> dict[str, Any]:
        return {
            "algo": "dppo", "config": dataclasses.asdict(self.cfg), "base_checksum": self.base_checksum,
            "actor_ft": self.actor_ft.state_dict(), "critic": self.critic.state_dict(),
            "actor_optim": self.actor_optim.state_dict(), "critic_optim": self.critic_optim.state_dict(),
            "generator": self.generator.get_state(), "n_updates": self.n_updates,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if state.get("algo") != "dppo":
            raise ValueError(f"not a DPPO checkpoint (algo={state.get('algo')!r})")
        if state["base_checksum"] != self.base_checksum:
            raise ValueError("DPPO checkpoint was trained on another base policy "
                             f"(checkpoint {state['base_checksum'][:12]}, loaded base {self.base_checksum[:12]})")
        self.actor_ft.load_state_dict(state["actor_ft"])
        self.critic.load_state_dict(state["critic"])
        self.actor_optim.load_state_dict(state["actor_optim"])
        self.critic_optim.load_state_dict(state["critic_optim"])
        self.generator.set_state(state["generator"])
        self.n_updates = int(state["n_updates"])
