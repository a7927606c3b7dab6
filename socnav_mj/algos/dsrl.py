"""DSRL with SAC in the latent noise space of a frozen diffusion policy (paper Algorithm 1, DSRL-NA).

The base diffusion policy pi_dp(s, w) (DDIM-5, eta = 0, so a deterministic function of the noise w) is
frozen. Three things are learnt (paper Sec. IV-A/C):
- the noise actor pi^w(w|s): GATv2 encoder -> MLP -> penultimate norm -> tanh-Gaussian scaled to
  w in [-b, b]^2 (b = 3 in the paper; baselines/dsrl.toml defaults to the official code's 1);
- the action critics Q^A_{1,2}(s, a): TD on the *executed* actions a = pi_dp(s, w) stored in the
  replay buffer, target y = r + gamma (1 - d) [min_i Qbar^A_i(s', a') - alpha log pi^w(w'|s')] with
  w' ~ pi^w(s') and a' = pi_dp(s', w');
- the noise critics Q^w_{1,2}(s, w): regressed on z = min_i Q^A_i(s, pi_dp(s, w)) for w ~ N(0, I)
  ("noise aliasing": noises that decode to similar actions inherit the value of executed actions).
The actor maximises min_i Q^w_i(s, w_pi) - alpha log pi^w(w_pi|s), with automatic entropy tuning.
Penultimate normalisation sits in the actor and in every critic head.

Reuse: `SACCore` holds the actor, Q^A, its target, the optimisers, log alpha and the RNG (and
checkpoints them); its `target_action_fn` hook is `DSRLAgent.target_action` and its `actor_critic`
is Q^w. `update()` below spells out one gradient step in the order of Algorithm 1 with those parts.
`update_order = "sac_core"` instead runs `SACCore.update` (SB3's order, which the official DSRL code
inherits) followed by the distillation, for comparison.

Choices the paper leaves open (values in baselines/dsrl.toml, with sources):
- Update order: Algorithm 1's, per gradient step: a' -> Q^A -> Q^w -> pi^w; then alpha, then Polyak.
  Why: the paper's pseudo-code is the specification; the actor then climbs a Q^w distilled from the
  Q^A of this very step. The official code instead does 20 (Q^A, pi) steps and then 10 Q^w steps, so
  its actor climbs a Q^w that lags by up to 20 critic steps. Temperature: SB3/SACCore compute the
  alpha loss from the same actor sample; we step alpha after the actor so that one actor sample
  serves both (alpha used in the losses is the value before its step, as in SACCore).
- Actor delay d (default 1 = Algorithm 1, every step): with d > 1 the actor and alpha step only on
  every d-th gradient step (TD3's delayed policy update), so the critics get d updates per actor
  update. Why offered: at UTD 1 the actor exploits Q^A's early errors (measured: Q^A 0.33 vs a
  Monte-Carlo 0.16 for the steered actions; 5,000 more critic-only updates brought it to 0.19).
  Likewise `actor_starts` (default 0 = Algorithm 1): that many critic-only gradient steps first, so
  the actor starts on critics that have already evaluated the base (the noise policy meanwhile stays
  at its initialisation, ~the base).
- Distillation steps per gradient step: 1 (Algorithm 1 has one Q^w update per step; the official
  code does 10 per 20 steps = 0.5). The cost is one batched decode of B noises per step.
- Q^w targets use min_i Q^A_i (Algorithm 1), not the official code's pairwise Q^W_j <- Q^A_j.
- w ~ N(0, I) for distillation is clipped to [-b, b]: the actor can only propose |w| <= b, so targets
  outside the box spend Q^w capacity where it is never queried (0.5 % of 2-D samples at b = 3). The
  official code does not clip (its actor box is [-1, 1], so most of its targets lie outside).
- Target entropy: 0 nats, the official value, in absolute terms. In this episodic task with sparse
  rewards the soft bonus -alpha log pi is paid on every step alive, so its sign decides whether
  surviving (H > 0: timeouts pay) or ending the episode early (H < 0: collisions pay) is rewarded; a
  target of 0 keeps it ~0 at equilibrium. (Shifting the official 0 by 2 log 3 for the +-3 box would
  keep the official spread relative to the box, but pays ~alpha*2.2 per step for staying alive.)
- Initial noise policy ~ the base: the actor's log-std bias starts at log(1/b), so w = b tanh(u),
  u ~ N(~0, 1/b^2), is ~N(0, I) with compressed tails (the default init, sigma = 1, gives
  3 tanh(N(0, 1)), std ~1.9, far into the base noise's tails). The first steered episodes then behave
  like the base, which is the point of performance-preserving adaptation.
- Initial temperature 0.01 and temperature lr 1e-3 (SB3/official: 1.0 and 3e-4). Rewards here are
  sparse and O(1) (Q ~ 1) and the horizon ~38 steps, so alpha H per step becomes ~38 alpha H of soft
  value for staying alive; with alpha 0.05-1 the actor went to uniform noise on the box within ~50
  updates (entropy 3.5 of the 3.58 maximum, measured), i.e. away from the base, and timeouts appeared.
  Adam moves log alpha by ~lr per update, so 3e-4 could change alpha by at most e^0.3 per 1000
  updates: entropy tuning would not act within the few thousand updates of our budget.
- gamma 0.974 per 0.25 s step (CrowdNav's 0.9 per second, as for the SAC/QSM experts that made the
  base; the official 0.99 is for 20 Hz manipulation chunks).
- UTD: 1 gradient step per environment step (SAC's default; the paper's HITL runs do "as many updates
  as steps collected" after each episode, `update_schedule = "episode"`).
- Warm-up: the first `learning_starts` environment steps play the *unsteered* base (w ~ N(0, I),
  unclipped, i.e. exactly the base policy), as the official code's `init_rollout_steps`; no uniform
  random noise (SB3's `learning_starts` path), which could leave the base's support.
- Time-limit ends bootstrap (replay stores only `terminated`); the official chunk wrapper treats them
  as terminal, an implementation quirk we do not copy.
Lean: every base call of a gradient step is ONE batched encode of [s'; s] and ONE batched decode of
[a' rows; K distillation rows] (`decode_all`: the decodes do not depend on the critics, so they can
all run before the Q^A step); the Q^A encoder features after its step are computed once and reused by
every distillation step; the actor reuses Q^w's encoder features computed once without gradients;
Adam uses the fused CPU kernel. With `cache_base_features` the encode of [s'; s] is read from the
replay instead (the base is frozen; last-bit rounding differences, so opt-in: docs/performance.md).
Device: every network on `device`, the generator on the CPU (socnav_mj.algos.runtime).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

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
from socnav_mj.algos.sac_core import SACCore, polyak_update, scalars
from socnav_mj.diffusion import DiffusionPolicy
from socnav_mj.nets import GaussianActor, GraphEncoder, TwinQ, frozen
from socnav_mj.nets.noise import randn

__all__ = ["DSRLAgent", "DSRLConfig", "BaseChangedError"]


class BaseChangedError(RuntimeError):
    """The frozen base policy's parameters changed: every DSRL result would be invalid."""


#: replay extras of the base-feature cache: the base's encodings of s and of s'
BASE_COND, NEXT_BASE_COND = "base_cond", "next_base_cond"


def base_feature_extras(base: DiffusionPolicy) -> dict[str, int]:
    """The replay columns (name -> width) that hold a frozen base's encodings of s and s'."""
    return {BASE_COND: base.cond_dim, NEXT_BASE_COND: base.cond_dim}


def frozen_base(base: Any, device: torch.device) -> DiffusionPolicy:
    """The DiffusionPolicy inside `base` (a BasePolicy or the policy itself), frozen, on `device`:
    every adaptation method steers or copies it but never trains it."""
    dp = getattr(base, "policy", base)
    if not isinstance(dp, DiffusionPolicy):
        raise TypeError(f"base must be a DiffusionPolicy or BasePolicy, got {type(base).__name__}")
    return dp.freeze().to(device)


@dataclass(frozen=True)
class DSRLConfig:
    """Fields mirror baselines/dsrl.toml one to one (sources are given there)."""

    # optimisation
    gamma: float
    tau: float
    batch_size: int
    actor_lr: float
    critic_lr: float
    noise_critic_lr: float
    alpha_lr: float
    init_alpha: float
    autotune: bool
    target_entropy: float | str  # "auto" -> -|W|
    max_grad_norm: float  # <= 0: off
    # DSRL
    noise_bound: float  # w in [-b, b]^2 (paper: 3)
    distill_steps: int  # Q^w regression steps per gradient step
    clip_distill_noise: bool  # clip w ~ N(0, I) to [-b, b] for the distillation
    distill_actor_fraction: float  # share of Q^w rows whose w comes from pi^w(s) instead of N(0, I)
    update_order: str  # "algorithm1" | "sac_core"
    actor_delay: int  # the actor (and alpha) step on every actor_delay-th gradient step (TD3's d; 1 = every step)
    actor_starts: int  # gradient steps with the critics only before the first actor step (0 = Algorithm 1)
    # data / schedule (read by the adaptation loop)
    buffer_size: int
    learning_starts: int
    utd: float  # gradient steps per environment step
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
    init_log_std: float | None  # bias of the actor's log-std head at initialisation (None: default init)

    #: allowed values, checked when a config is built (hparams.validate_config); every other
    #: field is only type-checked (max_grad_norm <= 0 disables clipping)
    RULES: ClassVar[dict[str, Rule]] = {
        "gamma": DISCOUNT, "tau": POLYAK, "batch_size": COUNT, "actor_lr": LEARNING_RATE,
        "critic_lr": LEARNING_RATE, "noise_critic_lr": LEARNING_RATE, "alpha_lr": LEARNING_RATE,
        "init_alpha": positive(), "target_entropy": one_of("auto"), "noise_bound": positive(),
        "distill_steps": at_least(0), "distill_actor_fraction": interval(0.0, 1.0),
        "update_order": one_of("algorithm1", "sac_core"), "actor_delay": COUNT,
        "actor_starts": at_least(0), "buffer_size": COUNT, "learning_starts": at_least(0),
        "utd": positive(), "update_schedule": one_of("step", "episode"), "total_episodes": COUNT,
        "embed_dim": COUNT, "gat_heads": COUNT, "gat_layers": COUNT, "hidden": WIDTHS,
    }  # fmt: skip
    CROSS_RULES: ClassVar[tuple[tuple[str, str, str], ...]] = (
        ("buffer_size", ">=", "batch_size"), ("log_std_max", ">", "log_std_min"))
    #: `init_log_std = "auto"` follows the noise box (baselines/dsrl.toml says why)
    AUTO: ClassVar[dict[str, Any]] = {
        "init_log_std": lambda cfg: auto_init_log_std(cfg.noise_bound)}

    def __post_init__(self) -> None:
        validate_config(self)
        if (self.actor_delay > 1 or self.actor_starts > 0) and self.update_order == "sac_core":
            raise ValueError("actor_delay > 1 and actor_starts > 0 need update_order = 'algorithm1' "
                             "(SACCore.update steps the actor on every call)")

    @classmethod
    def from_toml(cls, name: str = "dsrl", preset: str | None = None,
                  **overrides: Any) -> DSRLConfig:
        """baselines/<name>.toml, then its `[presets.<preset>]`, then `overrides`, all checked; an
        "auto" init_log_std is derived from the resulting noise_bound."""
        return build_config(cls, name, overrides, preset)


def auto_init_log_std(noise_bound: float) -> float:
    """-log(b), rounded to 4 decimals: w = b tanh(u) with u ~ N(~0, 1/b^2) starts ~N(0, I), i.e. at
    the base. The rounding keeps the literal -1.0986 (b = 3) that runs recorded before "auto"
    existed, so they resolve to the same config; +0.0 turns -0.0 (b = 1) into 0.0."""
    return round(-math.log(noise_bound), 4) + 0.0


def _adam(params: Any, lr: float) -> torch.optim.Optimizer:
    """Adam with the fused kernel where the device supports it (CPU and CUDA in torch >= 2.4)."""
    params = list(params)
    try:
        return torch.optim.Adam(params, lr=lr, fused=True)
    except (RuntimeError, TypeError):  # pragma: no cover - old torch / exotic device
        return torch.optim.Adam(params, lr=lr)


def _encoder(cfg: DSRLConfig, robot_dim: int, ped_dim: int) -> GraphEncoder:
    return GraphEncoder(robot_dim, ped_dim, cfg.embed_dim, cfg.gat_heads, cfg.gat_layers)


class DSRLAgent:
    """Noise actor + action critics + noise critics around a frozen `DiffusionPolicy`.

    Args:
        base: the frozen base (a `DiffusionPolicy`, or a `BasePolicy` whose `.policy` is used). It is
            frozen here, kept out of every optimiser, and its checksum is recorded.
        config: hyperparameters (default: baselines/dsrl.toml).
        robot_dim, ped_dim: observation widths.
        seed: network initialisation (the global torch RNG is left alone) and the agent's private
            generator, which draws every actor sample and every distillation noise.
        device: torch device of every network (the generator stays on the CPU).
        cache_base_features: the replay stores the base's encodings of s and s' with each transition
            (`transition_extras`), and an update decodes from them instead of re-encoding s and s'
            (the base is frozen, so the encoding of a stored observation never changes). The same
            maths; the stored encodings are computed two rows at a time, the re-encoded ones 2B at a
            time, and MKL rounds those products differently in the last bits (docs/performance.md).
    """

    name = "dsrl"

    def __init__(
        self,
        base: Any,
        config: DSRLConfig | None = None,
        *,
        robot_dim: int = 5,
        ped_dim: int = 4,
        seed: int = 0,
        device: str | torch.device = "cpu",
        cache_base_features: bool = False,
    ) -> None:
        self.cfg = cfg = config if config is not None else DSRLConfig.from_toml()
        self.device = torch.device(device)
        self.base = frozen_base(base, self.device)
        self.cache_base_features = cache_base_features
        #: what the adaptation loop stores with each transition (name -> width)
        self.replay_extras = base_feature_extras(self.base) if cache_base_features else {}
        self.base_checksum = self.base.checksum()
        self.action_dim = self.noise_dim = self.base.action_dim  # w has the action's shape (Ta = 1)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            actor = GaussianActor(
                _encoder(cfg, robot_dim, ped_dim), self.noise_dim, cfg.hidden,
                penultimate_norm=cfg.penultimate_norm, log_std_min=cfg.log_std_min,
                log_std_max=cfg.log_std_max, action_scale=cfg.noise_bound,
            )
            q_a = TwinQ(_encoder(cfg, robot_dim, ped_dim), self.action_dim, cfg.hidden,
                        penultimate_norm=cfg.penultimate_norm)
            q_w = TwinQ(_encoder(cfg, robot_dim, ped_dim), self.noise_dim, cfg.hidden,
                        penultimate_norm=cfg.penultimate_norm)
            if cfg.init_log_std is not None:  # start the steered policy at the base: w ~= N(0, I)
                torch.nn.init.constant_(actor.log_std.bias, cfg.init_log_std)
                torch.nn.init.zeros_(actor.mu.bias)  # centred: |mu| <= ||W_mu|| ~ 0.04 (pnorm)
        self.actor, self.q_a, self.q_w = actor.to(self.device), q_a.to(self.device), q_w.to(self.device)
        self.generator = torch.Generator().manual_seed(seed)  # on the CPU whatever the device (runtime)
        target_entropy = -float(self.noise_dim) if cfg.target_entropy == "auto" else float(cfg.target_entropy)
        self.core = SACCore(
            self.actor, self.q_a, gamma=cfg.gamma, tau=cfg.tau, actor_lr=cfg.actor_lr,
            critic_lr=cfg.critic_lr, alpha_lr=cfg.alpha_lr, init_alpha=cfg.init_alpha,
            autotune=cfg.autotune, target_entropy=target_entropy,
            max_grad_norm=cfg.max_grad_norm if cfg.max_grad_norm > 0 else None,
            generator=self.generator, target_action_fn=self.target_action, actor_critic=self.q_w,
        )
        # fused Adam: ~3x faster steps on CPU (0.34 vs 1.0 ms for a critic); same algorithm, so the
        # SACCore optimisers are swapped for fused ones before any step (state_dicts are compatible)
        core = self.core
        core.actor_optim = _adam(self.actor.parameters(), cfg.actor_lr)
        core.critic_optim = _adam(self.q_a.parameters(), cfg.critic_lr)
        if core.alpha_optim is not None:
            core.alpha_optim = _adam([core.log_alpha], cfg.alpha_lr)
        self.q_w_optim = _adam(self.q_w.parameters(), cfg.noise_critic_lr)

    # ------------------------------------------------------------------ acting
    @torch.inference_mode()
    def act_with_noise(self, obs: dict[str, np.ndarray], deterministic: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """(a, w) for one obs ((A,), (W,)) or a batch ((n, A), (n, W)): w ~ pi^w(s), a = pi_dp(s, w).

        Deterministic: w = b tanh(mu(s)) (the official `predict_diffused(deterministic=True)`).
        """
        o, batched = obs_to_torch(obs, self.device)
        w, _ = self.actor.sample(o, self.generator, deterministic=deterministic)  # (n, W)
        a = self.base.decode(self.base.encode(o), w)  # (n, A)
        a, w = a.cpu().numpy(), w.cpu().numpy()
        return (a, w) if batched else (a[0], w[0])

    def act(self, obs: dict[str, np.ndarray], deterministic: bool = False) -> np.ndarray:
        """Steered action a = pi_dp(s, w), w ~ pi^w(s)."""
        return self.act_with_noise(obs, deterministic)[0]

    @torch.inference_mode()
    def act_base(self, obs: dict[str, np.ndarray], generator: torch.Generator | None = None) -> np.ndarray:
        """The unsteered base: a = pi_dp(s, w), w ~ N(0, I) unclipped (warm-up and reference runs)."""
        o, batched = obs_to_torch(obs, self.device)
        n = o["robot"].shape[0]
        w = randn((n, self.noise_dim), self.generator if generator is None else generator, self.device)
        a = self.base.decode(self.base.encode(o), w).cpu().numpy()
        return a if batched else a[0]

    # ------------------------------------------------------------------ the base's encodings
    @torch.inference_mode()
    def transition_extras(self, obs: dict[str, np.ndarray], next_obs: dict[str, np.ndarray]
                          ) -> dict[str, np.ndarray]:
        """What the replay stores with (s, s') beyond the transition: the base's encodings of both
        (one batch of two rows) when `cache_base_features`, else nothing."""
        if not self.cache_base_features:
            return {}
        pair = {k: np.stack([np.asarray(obs[k]), np.asarray(next_obs[k])]) for k in obs}
        o, _ = obs_to_torch(pair, self.device)
        cond = self.base.encode(o).cpu().numpy()  # (2, C)
        return {BASE_COND: cond[0], NEXT_BASE_COND: cond[1]}

    def base_cond(self, batch: Batch, which: str) -> Tensor:
        """The base's encoding of the batch's s ("obs") or s' ("next_obs"): from the replay where it
        stored them, else computed now."""
        key = BASE_COND if which == "obs" else NEXT_BASE_COND
        if key in batch.extras:
            return batch.extras[key]
        return self.base.encode(batch.obs if which == "obs" else batch.next_obs)

    # ------------------------------------------------------------------ update pieces
    @torch.no_grad()
    def target_action(self, batch: Batch) -> tuple[Tensor, Tensor]:
        """Algorithm 1 line 9: w' ~ pi^w(s') (B, W), a' = pi_dp(s', w') (B, A), one batched decode.

        The `SACCore.target_action_fn` hook (used by `update_order = "sac_core"`).
        """
        w_next, logp_next = self.actor.sample(batch.next_obs, self.generator)  # (B, W), (B,)
        a_next = self.base.decode(self.base_cond(batch, "next_obs"), w_next)  # (B, A)
        return a_next, logp_next

    @torch.no_grad()
    def distill_noise(self, batch_size: int) -> Tensor:
        """w ~ N(0, I) for the Q^w regression, (K, B, W), clipped to the actor's box if configured."""
        w = randn((self.cfg.distill_steps, batch_size, self.noise_dim), self.generator, self.device)
        b = self.cfg.noise_bound
        return w.clamp(-b, b) if self.cfg.clip_distill_noise else w

    @torch.no_grad()
    def decode_all(self, batch: Batch) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """Every base decode of one gradient step in ONE call: the target actions a' = pi_dp(s', w')
        and the K distillation actions pi_dp(s, w_k). Returns a' (B, A), log pi^w(w'|s') (B,),
        w (K, B, W), a_w (K, B, A)."""
        s, s2 = batch.obs, batch.next_obs
        b, k = s["robot"].shape[0], self.cfg.distill_steps
        w_next, logp_next = self.actor.sample(s2, self.generator)  # (B, W), (B,)
        w = self.distill_noise(b)  # (K, B, W)
        n_actor = round(self.cfg.distill_actor_fraction * b)
        if n_actor and k:  # rows where Q^w also learns Q^A at the noises the actor actually proposes
            w_pi, _ = self.actor.sample({key: v[:n_actor] for key, v in s.items()}, self.generator)
            w[:, :n_actor] = w_pi  # (n_actor, W), the same states' actor samples in every step k
        if BASE_COND in batch.extras:  # stored with the transitions: no encoder pass
            cond = torch.cat([batch.extras[NEXT_BASE_COND], batch.extras[BASE_COND]])  # (2B, C)
        else:
            cond = self.base.encode({key: torch.cat([s2[key], s[key]]) for key in s})  # (2B, C)
        rows = torch.cat([cond[:b], cond[b:].repeat(k, 1)])  # ((1+K)B, C)
        a = self.base.decode(rows, torch.cat([w_next, w.reshape(k * b, self.noise_dim)]))  # ((1+K)B, A)
        return a[:b], logp_next, w, a[b:].view(k, b, a.shape[-1])

    def distill(self, obs: dict[str, Tensor], w: Tensor, a_w: Tensor) -> float:
        """Algorithm 1 lines 12-13: regress Q^w_{1,2}(s, w_k) on z_k = min_i Q^A_i(s, a_w[k]) with
        a_w[k] = pi_dp(s, w_k), w_k ~ N(0, I); w, a_w are (K, B, W), (K, B, A). Q^A is the online
        critic after this step's update (as the official code); its encoder runs once for all K."""
        return float(self._distill(obs, w, a_w))

    def _distill(self, obs: dict[str, Tensor], w: Tensor, a_w: Tensor) -> Tensor:
        """`distill`, returning the last step's loss as a 0-d tensor (no device sync)."""
        loss = torch.zeros((), device=self.device)
        if len(w) == 0:
            return loss
        with torch.no_grad():
            feats_a = self.q_a.features(obs)  # (B, F) x 2
        for w_k, a_k in zip(w, a_w, strict=True):
            with torch.no_grad():
                z = torch.min(*self.q_a.q_from_features(feats_a, a_k))  # (B,)
            p1, p2 = self.q_w(obs, w_k)  # (B,) each
            loss = 0.5 * (F.mse_loss(p1, z) + F.mse_loss(p2, z))
            self.core._step(self.q_w_optim, loss, self.q_w)
        return loss.detach()

    # ------------------------------------------------------------------ one gradient step
    def update(self, batch: Batch) -> dict[str, float]:
        """One DSRL gradient step (Algorithm 1 lines 8-14); returns scalar diagnostics."""
        batch = batch.to(self.device)
        core, cfg = self.core, self.cfg
        if cfg.update_order == "sac_core":
            info = core.update(batch)  # alpha, y(a' via target_action), Q^A, pi^w on Q^w, Polyak
            w = self.distill_noise(batch.reward.shape[0])  # (K, B, W)
            with torch.no_grad():
                cond = self.base_cond(batch, "obs")  # (B, C)
                a_w = torch.stack([self.base.decode(cond, w_k) for w_k in w]) if len(w) else w
            info["noise_critic_loss"] = self.distill(batch.obs, w, a_w)
            return info
        s, a, r, s2, d = batch.obs, batch.action, batch.reward, batch.next_obs, batch.terminated
        alpha = core.alpha  # detached; the value before this step's temperature update

        # lines 8-10: a' = pi_dp(s', w'), w' ~ pi^w(s');  y = r + gamma (1 - d) (min_i Qbar^A_i(s', a') - alpha log pi^w(w'|s'))
        a_next, logp_next, w_dist, a_dist = self.decode_all(batch)  # (B, A), (B,), (K, B, W), (K, B, A)
        with torch.no_grad():
            next_v = torch.min(*core.critic_target(s2, a_next)) - alpha * logp_next  # (B,)
            y = r + cfg.gamma * (1.0 - d) * next_v  # (B,)

        # line 11: Q^A_i(s, a) -> y on the executed actions a (B, A)
        q1, q2 = self.q_a(s, a)  # (B,) each
        critic_loss = 0.5 * (F.mse_loss(q1, y) + F.mse_loss(q2, y))
        core._step(core.critic_optim, critic_loss, self.q_a)

        # lines 12-13: Q^w_i(s, w) -> min_i Q^A_i(s, pi_dp(s, w)), w ~ N(0, I)
        noise_critic_loss = self._distill(s, w_dist, a_dist)

        info = {"critic_loss": critic_loss, "noise_critic_loss": noise_critic_loss,
                "alpha": alpha, "q_mean": (0.5 * (q1 + q2)).mean()}
        # line 14: max E[min_i Q^w_i(s, w_pi) - alpha log pi^w(w_pi|s)], gradients only through w_pi
        # (after actor_starts critic-only steps, on every actor_delay-th step: see baselines/dsrl.toml)
        if core.n_updates >= cfg.actor_starts and core.n_updates % cfg.actor_delay == 0:
            w_pi, log_pi = self.actor.sample(s, self.generator)  # (B, W), (B,)
            with torch.no_grad():
                feats_w = self.q_w.features(s)  # Q^w encoder after the distillation
            with frozen(self.q_w):
                pq = torch.min(*self.q_w.q_from_features(feats_w, w_pi))  # (B,)
            actor_loss = (alpha * log_pi - pq).mean()
            core._step(core.actor_optim, actor_loss, self.actor)
            # temperature (SACCore's loss, on the same actor sample)
            alpha_loss = core.update_temperature(log_pi)
            info |= {"actor_loss": actor_loss, "alpha_loss": alpha_loss, "entropy": -log_pi.mean()}
        polyak_update(core.critic_target, self.q_a, cfg.tau)
        core.n_updates += 1
        return scalars(info)  # one device-to-host copy for all diagnostics

    # ------------------------------------------------------------------ base integrity, checkpoints
    def assert_base_unchanged(self) -> None:
        """Raise BaseChangedError unless the base is bit-identical to what the agent was built with."""
        now = self.base.checksum()
        if now != self.base_checksum:
            raise BaseChangedError(f"base policy changed during adaptation: {self.base_checksum} -> {now}")
        if any(p.requires_grad for p in self.base.parameters()):
            raise BaseChangedError("a base policy parameter requires gradients")

    def optimizers(self) -> list[torch.optim.Optimizer]:
        """Every optimiser the agent steps (tests check that the base is in none of them)."""
        opts = [self.core.actor_optim, self.core.critic_optim, self.q_w_optim]
        return opts + ([self.core.alpha_optim] if self.core.alpha_optim is not None else [])

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume bit-exactly (replay and loop RNG are saved by the loop)."""
        return {
            "algo": "dsrl",
            "config": dataclasses.asdict(self.cfg),
            "base_checksum": self.base_checksum,
            "core": self.core.state_dict(),
            "noise_critic": self.q_w.state_dict(),
            "noise_critic_optim": self.q_w_optim.state_dict(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if state.get("algo") != "dsrl":
            raise ValueError(f"not a DSRL checkpoint (algo={state.get('algo')!r})")
        if state["base_checksum"] != self.base_checksum:
            raise ValueError(
                "DSRL checkpoint was trained on another base policy "
                f"(checkpoint {state['base_checksum'][:12]}, loaded base {self.base_checksum[:12]})"
            )
        self.core.load_state_dict(state["core"])
        self.q_w.load_state_dict(state["noise_critic"])
        self.q_w_optim.load_state_dict(state["noise_critic_optim"])
