"""Soft Actor-Critic core, written once and reused by SAC, DSRL, residual RL and Policy Decorator.

One `update(batch)` is one gradient step, in SB3's order (which DSRL's official code inherits):
  1. a_pi, log pi(a_pi|s) from the current actor (reparameterised, graph kept for step 5)
  2. temperature: L_alpha = -mean(log_alpha * stopgrad(log pi + H_target)), H_target = -|A| by default
  3. critic target y = r + gamma (1 - terminated) [min_j Qbar_j(s', a') - alpha log pi(a'|s')]
  4. critic: L_Q = 1/2 sum_j MSE(Q_j(s, a), y)
  5. actor: L_pi = mean(alpha log pi(a_pi|s) - min_j Q_j(s, g(a_pi))), critic frozen
  6. Polyak: Qbar <- (1 - tau) Qbar + tau Q
Hooks for the variants:
- `target_action_fn(batch) -> (a' (B, Ac), log pi (B,))`: what the target critic is evaluated at.
  Default a' ~ pi(.|s'). DSRL: w' ~ pi_w(.|s'), a' = DP(s', w'), log pi_w(w'|s').
- `policy_action_fn(batch, a_pi) -> critic action`: maps the actor's sample to the critic's input in
  step 5. Default identity. Residual RL: a_base + alpha_res * a_pi.
- `actor_critic`: the twin critic the actor climbs in step 5 (default: the trained critic). DSRL-NA
  passes its noise critic Q^W (trained and checkpointed by DSRL itself).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from socnav_mj.algos.replay import Batch
from socnav_mj.nets import GaussianActor, TwinQ, frozen

TargetActionFn = Callable[[Batch], tuple[Tensor, Tensor]]
PolicyActionFn = Callable[[Batch, Tensor], Tensor]


def scalars(values: dict[str, Tensor]) -> dict[str, float]:
    """0-d tensors -> Python floats with one device-to-host copy (one sync on CUDA, not one per value);
    on the CPU the same floats as `.item()` each."""
    if not values:
        return {}
    flat = torch.stack([v.detach().reshape(()) for v in values.values()]).tolist()
    return dict(zip(values, flat, strict=True))


def polyak_update(target: nn.Module, online: nn.Module, tau: float) -> None:
    """target <- (1 - tau) target + tau online, in place."""
    with torch.no_grad():
        for tp, p in zip(target.parameters(), online.parameters(), strict=True):
            tp.lerp_(p, tau)


class SACCore:
    """Twin-critic SAC with target critics, automatic entropy tuning and an actor step.

    Args:
        actor: tanh-Gaussian actor (its `action_dim` sets the default target entropy -|A|).
        critic: twin Q over (obs, critic action); its input action width may differ from the
            actor's (e.g. DSRL: actor outputs noise, Q^A takes the decoded action).
        gamma, tau: discount and Polyak rate.
        actor_lr, critic_lr, alpha_lr: Adam learning rates.
        init_alpha: initial temperature (SB3 "auto" starts at 1.0).
        autotune: learn log_alpha; otherwise alpha stays at init_alpha.
        target_entropy: defaults to -actor.action_dim.
        max_grad_norm: clip actor and critic gradients to this norm (None: no clipping).
        generator: torch RNG for the actor's samples (checkpointed with the core).
        target_action_fn, policy_action_fn, actor_critic: hooks, see module docstring.
    """

    def __init__(
        self,
        actor: GaussianActor,
        critic: TwinQ,
        *,
        gamma: float,
        tau: float,
        actor_lr: float,
        critic_lr: float,
        alpha_lr: float,
        init_alpha: float = 1.0,
        autotune: bool = True,
        target_entropy: float | None = None,
        max_grad_norm: float | None = None,
        generator: torch.Generator | None = None,
        target_action_fn: TargetActionFn | None = None,
        policy_action_fn: PolicyActionFn | None = None,
        actor_critic: TwinQ | None = None,
    ) -> None:
        self.actor, self.critic = actor, critic
        self.critic_target = copy.deepcopy(critic).requires_grad_(False)
        self.actor_critic = critic if actor_critic is None else actor_critic
        self.gamma, self.tau = gamma, tau
        self.autotune = autotune
        self.target_entropy = -float(actor.action_dim) if target_entropy is None else target_entropy
        self.max_grad_norm = max_grad_norm
        self.generator = generator
        self.target_action_fn = target_action_fn
        self.policy_action_fn = policy_action_fn
        device = next(actor.parameters()).device
        self.log_alpha = torch.tensor(math.log(init_alpha), device=device, requires_grad=autotune)
        self.actor_optim = torch.optim.Adam(actor.parameters(), lr=actor_lr)
        self.critic_optim = torch.optim.Adam(critic.parameters(), lr=critic_lr)
        self.alpha_optim = torch.optim.Adam([self.log_alpha], lr=alpha_lr) if autotune else None
        self.n_updates = 0

    @property
    def alpha(self) -> Tensor:
        return self.log_alpha.detach().exp()

    def target_action(self, batch: Batch) -> tuple[Tensor, Tensor]:
        """(a', log pi(a'|s')) for the TD target; override or pass `target_action_fn`."""
        if self.target_action_fn is not None:
            return self.target_action_fn(batch)
        return self.actor.sample(batch.next_obs, self.generator)

    def policy_action(self, batch: Batch, action: Tensor) -> Tensor:
        """Critic input for the actor's sample; identity unless `policy_action_fn` is given."""
        return action if self.policy_action_fn is None else self.policy_action_fn(batch, action)

    def _step(self, optim: torch.optim.Optimizer, loss: Tensor, module: nn.Module) -> None:
        optim.zero_grad(set_to_none=True)
        loss.backward()
        if self.max_grad_norm is not None:
            nn.utils.clip_grad_norm_(module.parameters(), self.max_grad_norm)
        optim.step()

    def update_temperature(self, log_pi: Tensor) -> Tensor:
        """One step on log alpha towards the target entropy, from an actor sample's log pi (B,);
        returns the loss (0 when alpha is fixed). Shared with DSRL's Algorithm-1 order."""
        alpha_loss = log_pi.new_zeros(())
        if self.alpha_optim is not None:
            alpha_loss = -(self.log_alpha * (log_pi.detach() + self.target_entropy)).mean()
            self.alpha_optim.zero_grad(set_to_none=True)
            alpha_loss.backward()
            self.alpha_optim.step()
        return alpha_loss

    def update(self, batch: Batch) -> dict[str, float]:
        """One SAC gradient step on `batch`; returns scalar diagnostics."""
        # 1. current-policy sample at s: a_pi (B, A_pi), log_pi (B,)
        a_pi, log_pi = self.actor.sample(batch.obs, self.generator)

        # 2. temperature
        alpha_loss = self.update_temperature(log_pi)
        alpha = self.alpha  # detached scalar, used in both losses below

        # 3. TD target, no gradients
        with torch.no_grad():
            next_a, next_log_pi = self.target_action(batch)  # (B, A_c), (B,)
            tq1, tq2 = self.critic_target(batch.next_obs, next_a)  # (B,) each
            next_v = torch.min(tq1, tq2) - alpha * next_log_pi
            y = batch.reward + self.gamma * (1.0 - batch.terminated) * next_v  # (B,)

        # 4. critics
        q1, q2 = self.critic(batch.obs, batch.action)  # (B,) each
        critic_loss = 0.5 * (F.mse_loss(q1, y) + F.mse_loss(q2, y))
        self._step(self.critic_optim, critic_loss, self.critic)

        # 5. actor (gradient reaches the actor only through a_pi; critic weights get no grads)
        with torch.no_grad():
            feats = self.actor_critic.features(batch.obs)  # encoder after the critic step
        with frozen(self.actor_critic):
            pq1, pq2 = self.actor_critic.q_from_features(feats, self.policy_action(batch, a_pi))
        actor_loss = (alpha * log_pi - torch.min(pq1, pq2)).mean()
        self._step(self.actor_optim, actor_loss, self.actor)

        # 6. target critics
        polyak_update(self.critic_target, self.critic, self.tau)
        self.n_updates += 1
        return scalars({
            "critic_loss": critic_loss,
            "actor_loss": actor_loss,
            "alpha_loss": alpha_loss,
            "alpha": alpha,
            "q_mean": (0.5 * (q1 + q2)).mean(),
            "entropy": -log_pi.mean(),
        })

    def state_dict(self) -> dict[str, Any]:
        """Networks, target critic, optimisers, log_alpha, update count and RNG state."""
        out: dict[str, Any] = {
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "critic_target": self.critic_target.state_dict(),
            "actor_optim": self.actor_optim.state_dict(),
            "critic_optim": self.critic_optim.state_dict(),
            "log_alpha": self.log_alpha.detach().clone(),
            "n_updates": self.n_updates,
        }
        if self.alpha_optim is not None:
            out["alpha_optim"] = self.alpha_optim.state_dict()
        if self.generator is not None:
            out["generator"] = self.generator.get_state()
        return out

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.actor.load_state_dict(state["actor"])
        self.critic.load_state_dict(state["critic"])
        self.critic_target.load_state_dict(state["critic_target"])
        self.actor_optim.load_state_dict(state["actor_optim"])
        self.critic_optim.load_state_dict(state["critic_optim"])
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"])
        if self.alpha_optim is not None:
            self.alpha_optim.load_state_dict(state["alpha_optim"])
        if self.generator is not None:
            self.generator.set_state(state["generator"])
        self.n_updates = int(state["n_updates"])
