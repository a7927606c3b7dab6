"""Residual RL around a frozen diffusion base policy: SAC learns a correction added to the base action.

Residual policy learning (Silver et al. 2018, "Residual Policy Learning"; Johannink et al. 2019,
"Residual Reinforcement Learning for Robot Control"): the executed action is

    a = clip(a_base + s_res * r, -1, 1),   a_base = pi_dp(s, w), w ~ N(0, I),   r ~ pi_theta(.|s) in [-1, 1]^2

with pi_dp the frozen base sampled exactly as the unsteered base (fresh w ~ N(0, I) every step),
pi_theta a tanh-squashed SAC Gaussian over the residual, and s_res = `residual_scale` (1 here: the
plain residual spans the whole action box; Policy Decorator bounds it, see policy_decorator.py).
Gradients flow only through pi_theta, so the base is never differentiated nor changed.

SAC (`SACCore.update`, SB3's order) in the residual MDP, with two hooks:
- critic Q(s, a) on the *executed* action a (the clipped sum), as Policy Decorator's default
  critic input "sum": two residuals that execute the same action share one value;
- actor step: `policy_action_fn(batch, r_pi) = clip(a_base(s) + s_res * r_pi)`, the critic is climbed
  at the executed action, with a_base(s) the base action stored with the transition;
- TD target: `target_action_fn(batch) = (clip(a_base(s') + s_res * r'), log pi_theta(r'|s'))` with
  r' ~ pi_theta(.|s') and a_base(s') = pi_dp(s', w'), w' ~ N(0, I) drawn in the update;
- entropy and log pi are those of the residual r (before scaling), as in Policy Decorator.

What the replay stores, and why:
- a_base(s) is stored with each transition (extra "base_action", written by the adaptation loop
  from `act_with_extras`): it is the base action the executed action was built from, so the actor
  update pairs the residual with the very base sample the critic's data came from, at no cost.
- a_base(s') is *sampled in the update* (one batched base encode + decode of the B next states per
  gradient step), not stored at collection time as Policy Decorator's code does. Why: (1) the loop
  never acts on an episode's final observation (terminal or time limit), so a stored next base action
  would need an extra base call per step anyway, and time-limit ends bootstrap here; (2) the target
  is an expectation over the composite policy at s', whose randomness includes the base's noise: a
  fresh w' per update averages over it across the many times a transition is replayed, where a stored
  one reuses one draw forever; (3) the replay then holds one extra column only.

Choices (values and sources in baselines/residual.toml):
- Start at the base (Silver et al. 2018 zero-initialise the residual's last layer): the mean head's
  weights and bias are zero, so tanh(mu) = 0 at the start; the log-std bias starts at
  `init_log_std`.
- Clipping: the executed action is clipped to the box, so the actor gets no gradient from Q through a
  residual component that already pushes the sum past the box (the executed action does not change
  there). Policy Decorator's code feeds the unclipped sum to its critic and lets the env clip.
- Warm-up: the first `learning_starts` env steps play the unsteered base alone, drawn from the loop's
  base-reference noise stream (identical to DSRL's warm-up), storing a_base = a.
Encoders, widths, optimisers (fused Adam) and checkpoints are DSRL's (socnav_mj.algos.dsrl).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch
from torch import Tensor

from socnav_mj.algos.dsrl import (
    BaseChangedError,
    DSRLAgent,
    _adam,
    _encoder,
    base_feature_extras,
    frozen_base,
)
from socnav_mj.algos.hparams import (
    COUNT,
    DISCOUNT,
    LEARNING_RATE,
    POLYAK,
    WIDTHS,
    Rule,
    at_least,
    build_config,
    interval,
    one_of,
    positive,
    validate_config,
)
from socnav_mj.algos.replay import Batch, obs_to_torch
from socnav_mj.algos.sac_core import SACCore
from socnav_mj.nets import GaussianActor, TwinQ
from socnav_mj.nets.noise import randn

__all__ = ["BaseChangedError", "ResidualAgent", "ResidualConfig", "compose"]

BASE_ACTION = "base_action"  # the replay extra: a_base(s) of each stored transition


@dataclass(frozen=True)
class ResidualConfig:
    """Fields mirror baselines/residual.toml one to one (sources are given there)."""

    # optimisation
    gamma: float
    tau: float
    batch_size: int
    actor_lr: float
    critic_lr: float
    alpha_lr: float
    init_alpha: float
    autotune: bool
    target_entropy: float | str  # "auto" -> -|A|
    max_grad_norm: float  # <= 0: off
    # residual
    residual_scale: float  # a = clip(a_base + residual_scale * r), r in [-1, 1]^2
    # data / schedule (read by the adaptation loop)
    buffer_size: int
    learning_starts: int
    utd: float
    update_schedule: str  # "step" | "episode"
    total_episodes: int
    # networks
    embed_dim: int
    gat_heads: int
    gat_layers: int
    hidden: list[int]
    penultimate_norm: bool
    log_std_min: float
    log_std_max: float
    init_log_std: float | None  # bias of the actor's log-std head at initialisation (None: default)

    RULES: ClassVar[dict[str, Rule]] = {
        "gamma": DISCOUNT, "tau": POLYAK, "batch_size": COUNT, "actor_lr": LEARNING_RATE,
        "critic_lr": LEARNING_RATE, "alpha_lr": LEARNING_RATE, "init_alpha": positive(),
        "target_entropy": one_of("auto"), "residual_scale": interval(0.0, 2.0, lo_open=True),
        "buffer_size": COUNT, "learning_starts": at_least(0), "utd": positive(),
        "update_schedule": one_of("step", "episode"), "total_episodes": COUNT,
        "embed_dim": COUNT, "gat_heads": COUNT, "gat_layers": COUNT, "hidden": WIDTHS,
    }  # fmt: skip
    CROSS_RULES: ClassVar[tuple[tuple[str, str, str], ...]] = (
        ("buffer_size", ">=", "batch_size"), ("log_std_max", ">", "log_std_min"))
    TOML: ClassVar[str] = "residual"

    def __post_init__(self) -> None:
        validate_config(self)

    @classmethod
    def from_toml(cls, name: str | None = None, preset: str | None = None, **overrides: Any) -> Any:
        """baselines/<name>.toml (default: the class's), then `[presets.<preset>]`, then overrides."""
        return build_config(cls, name or cls.TOML, overrides, preset)


def compose(a_base: Tensor, residual: Tensor) -> Tensor:
    """The executed action: the base action plus the (already scaled) residual, clipped to [-1, 1]."""
    return (a_base + residual).clamp(-1.0, 1.0)


class ResidualAgent:
    """SAC residual actor + twin critic on the executed action, around a frozen `DiffusionPolicy`.

    Args:
        base: the frozen base (a `DiffusionPolicy`, or a `BasePolicy` whose `.policy` is used); frozen
            here, kept out of every optimiser, its checksum recorded.
        config: hyperparameters (default: baselines/residual.toml).
        robot_dim, ped_dim: observation widths.
        seed: network initialisation (the global torch RNG is left alone) and the agent's private
            generator, which draws every base noise and residual sample of acting and updating.
        device: torch device.
    """

    name = "residual"
    config_cls: ClassVar[type] = ResidualConfig
    #: what the adaptation loop stores with each transition (name -> width), from `act_with_extras`
    replay_extras: ClassVar[dict[str, int]] = {BASE_ACTION: 2}

    def __init__(
        self,
        base: Any,
        config: ResidualConfig | None = None,
        *,
        robot_dim: int = 5,
        ped_dim: int = 4,
        seed: int = 0,
        device: str | torch.device = "cpu",
        cache_base_features: bool = False,
    ) -> None:
        self.cfg = cfg = config if config is not None else self.config_cls.from_toml()
        self.device = torch.device(device)
        self.base = frozen_base(base, self.device)
        self.cache_base_features = cache_base_features  # see DSRLAgent: the base's encodings of
        # s' are stored with the transitions, so the TD target's base sample decodes from them
        self.replay_extras = dict(type(self).replay_extras) | (
            base_feature_extras(self.base) if cache_base_features else {})
        self.base_checksum = self.base.checksum()
        self.action_dim = self.noise_dim = self.base.action_dim  # w has the action's shape (Ta = 1)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            actor = GaussianActor(
                _encoder(cfg, robot_dim, ped_dim), self.action_dim, cfg.hidden,
                penultimate_norm=cfg.penultimate_norm, log_std_min=cfg.log_std_min,
                log_std_max=cfg.log_std_max, action_scale=1.0,
            )
            critic = TwinQ(_encoder(cfg, robot_dim, ped_dim), self.action_dim, cfg.hidden,
                           penultimate_norm=cfg.penultimate_norm)
            torch.nn.init.zeros_(actor.mu.weight)  # residual mean 0: the policy starts at the base
            torch.nn.init.zeros_(actor.mu.bias)
            if cfg.init_log_std is not None:
                torch.nn.init.constant_(actor.log_std.bias, cfg.init_log_std)
        self.actor, self.critic = actor.to(self.device), critic.to(self.device)
        self.generator = torch.Generator().manual_seed(seed)  # on the CPU whatever the device (runtime)
        target_entropy = (-float(self.action_dim) if cfg.target_entropy == "auto"
                          else float(cfg.target_entropy))
        self.core = SACCore(
            self.actor, self.critic, gamma=cfg.gamma, tau=cfg.tau, actor_lr=cfg.actor_lr,
            critic_lr=cfg.critic_lr, alpha_lr=cfg.alpha_lr, init_alpha=cfg.init_alpha,
            autotune=cfg.autotune, target_entropy=target_entropy,
            max_grad_norm=cfg.max_grad_norm if cfg.max_grad_norm > 0 else None,
            generator=self.generator, target_action_fn=self.target_action,
            policy_action_fn=self.policy_action,
        )
        core = self.core  # fused Adam, as DSRL (same algorithm, compatible state_dicts)
        core.actor_optim = _adam(self.actor.parameters(), cfg.actor_lr)
        core.critic_optim = _adam(self.critic.parameters(), cfg.critic_lr)
        if core.alpha_optim is not None:
            core.alpha_optim = _adam([core.log_alpha], cfg.alpha_lr)

    # ------------------------------------------------------------------ the composite policy
    @torch.no_grad()
    def sample_base(self, obs: dict[str, Tensor], generator: torch.Generator | None = None,
                    cond: Tensor | None = None) -> Tensor:
        """a_base = pi_dp(s, w), w ~ N(0, I) unclipped, for a torch obs batch: (B, A); `cond`: the
        base's encoding of obs, where the caller has it."""
        n = obs["robot"].shape[0]
        gen = self.generator if generator is None else generator
        w = randn((n, self.noise_dim), gen, self.device)
        return self.base.decode(self.base.encode(obs) if cond is None else cond, w)

    def residual(self, obs: dict[str, Tensor], deterministic: bool = False) -> tuple[Tensor, Tensor]:
        """The scaled residual s_res * r (B, A), r ~ pi_theta(.|s), and log pi_theta(r|s) (B,)."""
        r, log_pi = self.actor.sample(obs, self.generator, deterministic=deterministic)
        return self.cfg.residual_scale * r, log_pi

    def exploration_residual(self, obs: dict[str, Tensor]) -> Tensor:
        """The residual executed while collecting data (Policy Decorator gates it)."""
        return self.residual(obs)[0]

    # ------------------------------------------------------------------ acting
    @torch.inference_mode()
    def act_parts(self, obs: dict[str, np.ndarray], deterministic: bool = False,
                  explore: bool = False) -> tuple[Tensor, Tensor, Tensor]:
        """(a_base, residual, a) for a numpy obs (batched as (n, A) tensors): a = clip(a_base + residual).
        `explore`: the data-collection residual (`exploration_residual`), else the policy's."""
        o, _ = obs_to_torch(obs, self.device)
        a_base = self.sample_base(o)
        res = self.exploration_residual(o) if explore else self.residual(o, deterministic)[0]
        return a_base, res, compose(a_base, res)

    def act(self, obs: dict[str, np.ndarray], deterministic: bool = False) -> np.ndarray:
        """The adapted policy (evaluation): the base sample plus the residual, always applied."""
        a = self.act_parts(obs, deterministic)[2].cpu().numpy()
        return a if np.ndim(obs["robot"]) == 2 else a[0]

    def act_with_extras(self, obs: dict[str, np.ndarray], base_generator: torch.Generator | None = None
                        ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """The training env's action and what the replay stores with it ({"base_action": a_base}).

        With `base_generator` (the loop's warm-up): the unsteered base alone, `act_base(obs,
        base_generator)` exactly, so a warm-up step is the base reference's step.
        """
        if base_generator is not None:
            a = self.act_base(obs, base_generator)
            return a, {BASE_ACTION: a}
        a_base, _, a = (t.cpu().numpy() for t in self.act_parts(obs, explore=True))
        if np.ndim(obs["robot"]) != 2:
            a_base, a = a_base[0], a[0]
        return a, {BASE_ACTION: a_base}

    #: the unsteered base, w ~ N(0, I) from `generator` (DSRL's: warm-up and reference runs)
    act_base = DSRLAgent.act_base
    #: the base's encodings of (s, s') for the replay where `cache_base_features` (DSRL's)
    transition_extras = DSRLAgent.transition_extras
    base_cond = DSRLAgent.base_cond

    # ------------------------------------------------------------------ SACCore hooks
    @torch.no_grad()
    def target_action(self, batch: Batch) -> tuple[Tensor, Tensor]:
        """a' = clip(a_base(s') + s_res r') with a fresh base sample at s' and r' ~ pi_theta(.|s');
        returns a' (B, A) and log pi_theta(r'|s') (B,)."""
        a_base = self.sample_base(batch.next_obs, cond=self.base_cond(batch, "next_obs"))
        res, log_pi = self.residual(batch.next_obs)
        return compose(a_base, res), log_pi

    def policy_action(self, batch: Batch, r_pi: Tensor) -> Tensor:
        """The critic input of the actor step: clip(a_base(s) + s_res r_pi), a_base(s) as stored."""
        return compose(batch.extras[BASE_ACTION], self.cfg.residual_scale * r_pi)

    def update(self, batch: Batch) -> dict[str, float]:
        """One SAC gradient step in the residual MDP (SACCore.update with the hooks above)."""
        return self.core.update(batch.to(self.device))

    # ------------------------------------------------------------------ base integrity, checkpoints
    assert_base_unchanged = DSRLAgent.assert_base_unchanged

    def optimizers(self) -> list[torch.optim.Optimizer]:
        """Every optimiser the agent steps (tests check that the base is in none of them)."""
        opts = [self.core.actor_optim, self.core.critic_optim]
        return opts + ([self.core.alpha_optim] if self.core.alpha_optim is not None else [])

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume bit-exactly (replay and loop RNG are saved by the loop)."""
        return {"algo": self.name, "config": dataclasses.asdict(self.cfg),
                "base_checksum": self.base_checksum, "core": self.core.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if state.get("algo") != self.name:
            raise ValueError(f"not a {self.name} checkpoint (algo={state.get('algo')!r})")
        if state["base_checksum"] != self.base_checksum:
            raise ValueError(
                f"{self.name} checkpoint was trained on another base policy "
                f"(checkpoint {state['base_checksum'][:12]}, loaded base {self.base_checksum[:12]})"
            )
        self.core.load_state_dict(state["core"])
