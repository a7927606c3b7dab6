"""Policy Decorator (Yuan, Mu et al., ICLR 2025): residual RL with a bounded residual and progressive
exploration, around a frozen diffusion base policy.

Two additions to plain residual RL (socnav_mj.algos.residual, whose agent this subclasses):
- bounded residual: a = clip(a_base + alpha_res * r), r = tanh(u) ~ pi_theta(.|s) in [-1, 1]^2, so the
  correction never exceeds alpha_res per component (`residual_scale`, Policy Decorator's
  `--res-scale`);
- progressive exploration: while collecting data, at env step t (steps taken before this one, warm-up
  included, as the official code's global_step) the residual is applied with probability
  p(t) = min(t / H, 1) (H = `progressive_steps`, its `--prog-explore`), else the base acts alone and
  its action is what is executed and stored. p only gates the behaviour policy: the TD target and the
  actor step always use the full residual policy, and evaluation (`act`) always applies it.
The step counter t is part of the agent's state and checkpoint; the Bernoulli draw comes from the
agent's generator (checkpointed too), so a resumed run continues bit-identically.
SAC, the critic on the executed action, the replay (a_base(s) stored, a_base(s') sampled in the
update) and the warm-up are residual RL's; values and sources in baselines/policy_decorator.toml.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch
from torch import Tensor

from socnav_mj.algos.hparams import COUNT, Rule, interval
from socnav_mj.algos.residual import ResidualAgent, ResidualConfig
from socnav_mj.nets.noise import rand

__all__ = ["PolicyDecoratorAgent", "PolicyDecoratorConfig", "residual_probability"]


@dataclass(frozen=True)
class PolicyDecoratorConfig(ResidualConfig):
    """ResidualConfig plus H; fields mirror baselines/policy_decorator.toml (sources there)."""

    progressive_steps: int  # H: env steps over which p grows linearly from 0 to 1

    RULES: ClassVar[dict[str, Rule]] = {
        **ResidualConfig.RULES,
        "residual_scale": interval(0.0, 1.0, lo_open=True),  # a bound below the action box
        "progressive_steps": COUNT,
    }
    TOML: ClassVar[str] = "policy_decorator"


def residual_probability(step: int, horizon: int) -> float:
    """p(t) = min(t / H, 1): the probability that the residual is applied at env step t."""
    return min(step / horizon, 1.0)


class PolicyDecoratorAgent(ResidualAgent):
    """`ResidualAgent` with the residual bounded by `residual_scale` and gated by p(t) while acting."""

    name = "policy_decorator"
    config_cls: ClassVar[type] = PolicyDecoratorConfig

    def __init__(self, base: Any, config: PolicyDecoratorConfig | None = None, **kw: Any) -> None:
        super().__init__(base, config, **kw)
        self.env_steps = 0  # t: training-env steps taken (every act_with_extras call, warm-up too)

    @property
    def p(self) -> float:
        """The current probability of applying the residual, p(t)."""
        return residual_probability(self.env_steps, self.cfg.progressive_steps)

    def exploration_residual(self, obs: dict[str, Tensor]) -> Tensor:
        """alpha_res * r where a Bernoulli(p(t)) draw per row says so, else exactly 0 (base alone)."""
        res = self.residual(obs)[0]  # (n, A)
        use = rand((res.shape[0], 1), self.generator, self.device) < self.p
        return torch.where(use, res, torch.zeros_like(res))

    def act_with_extras(self, obs: dict[str, np.ndarray], base_generator: torch.Generator | None = None
                        ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """As ResidualAgent's, then t advances by the number of env steps acted."""
        out = super().act_with_extras(obs, base_generator)
        self.env_steps += len(obs["robot"]) if np.ndim(obs["robot"]) == 2 else 1
        return out

    def state_dict(self) -> dict[str, Any]:
        return super().state_dict() | {"env_steps": self.env_steps}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        self.env_steps = int(state["env_steps"])
