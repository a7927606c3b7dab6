"""Q-score matching (Psenka, Escontrela, Abbeel & Ma, ICML 2024) with GATv2 encoders.

The diffusion actor is an epsilon-network eps_theta(s, a_t, t) that is *not* trained to predict noise:
it is regressed on -M_q * grad_a Q(s, a) at the noisy replay action, so each reverse DDPM step moves
the action uphill on Q. Follows the official JAX code (Alescontrela/score_matching_rl) where it
differs from the paper:
- grad_a Q is taken at the *noisy* action a_t (paper's Algorithm 1 says the clean one),
- it is the *mean* of the two critics' gradients, from the critics after this step's update,
- the target is -M_q * grad (README omits the minus sign),
- TD targets use the min of two target critics at a' = clip(DDPM(s') + N(0, 0.1^2), -1, 1); no entropy.
Deliberate differences: GATv2 encoders, 256-wide MLPs instead of 512 (CPU budget), twin critics sharing
one encoder. The beta schedule is the official "vp" (baselines/qsm.toml says why cosine is worse at
T = 5; both are available). The training loop adds two budget choices of its own (ORCA warm-up data,
potential-based progress shaping): see socnav_mj/pipeline/pretrain.py.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from socnav_mj.algos.hparams import (
    COUNT,
    DISCOUNT,
    LEARNING_RATE,
    POLYAK,
    WIDTHS,
    Rule,
    at_least,
    build_config,
    one_of,
    positive,
    validate_config,
)
from socnav_mj.algos.replay import Batch, obs_to_torch
from socnav_mj.algos.sac_core import polyak_update
from socnav_mj.nets import GraphEncoder, Obs, TwinQ, frozen, mlp
from socnav_mj.nets.noise import randint, randn


@dataclass(frozen=True)
class QSMConfig:
    """Fields mirror baselines/qsm.toml one to one (sources are given there)."""

    # optimisation
    gamma: float
    tau: float
    batch_size: int
    actor_lr: float
    critic_lr: float
    actor_lr_decay_steps: int  # cosine decay of the actor lr to 0 over this many updates; 0: off
    m_q: float
    # diffusion
    diffusion_steps: int
    beta_schedule: str  # "cosine" | "vp"
    ddpm_temperature: float
    explore_noise: float
    # data / schedule (read by the training loop)
    buffer_size: int
    learning_starts: int
    train_freq: int
    gradient_steps: int
    total_episodes: int
    warmup_policy: str  # "random" | "orca" | "orca_il": actions of the first learning_starts steps
    progress_shaping: float  # potential-based shaping coefficient (per m), training only; 0: off
    # networks
    embed_dim: int
    gat_heads: int
    gat_layers: int
    actor_hidden: list[int]
    critic_hidden: list[int]
    time_fourier_dim: int
    time_hidden: int
    fourier_std: float
    separate_critic_encoders: bool
    penultimate_norm: bool

    #: allowed values, checked when a config is built (hparams.validate_config); every other
    #: field is only type-checked (the loop checks warmup_policy)
    RULES: ClassVar[dict[str, Rule]] = {
        "gamma": DISCOUNT, "tau": POLYAK, "batch_size": COUNT, "actor_lr": LEARNING_RATE,
        "critic_lr": LEARNING_RATE, "actor_lr_decay_steps": at_least(0), "m_q": positive(),
        "diffusion_steps": COUNT, "beta_schedule": one_of("cosine", "vp"),
        "ddpm_temperature": at_least(0), "explore_noise": at_least(0), "buffer_size": COUNT,
        "learning_starts": at_least(0), "train_freq": COUNT, "gradient_steps": COUNT,
        "total_episodes": COUNT, "progress_shaping": at_least(0), "embed_dim": COUNT,
        "gat_heads": COUNT, "gat_layers": COUNT, "actor_hidden": WIDTHS, "critic_hidden": WIDTHS,
        "time_fourier_dim": at_least(2), "time_hidden": COUNT, "fourier_std": positive(),
    }  # fmt: skip
    CROSS_RULES: ClassVar[tuple[tuple[str, str, str], ...]] = (("buffer_size", ">=", "batch_size"),)

    def __post_init__(self) -> None:
        validate_config(self)

    @classmethod
    def from_toml(cls, name: str = "qsm", preset: str | None = None, **overrides: Any) -> QSMConfig:
        """baselines/<name>.toml, then its `[presets.<preset>]`, then `overrides`, all checked."""
        return build_config(cls, name, overrides, preset)


def beta_schedule(name: str, steps: int) -> Tensor:
    """beta_1..beta_T as float32 (T,).

    cosine: Nichol & Dhariwal (s = 0.008, beta capped at 0.999), as DPPO / diffusers squaredcos_cap_v2.
    vp: the official QSM default, alpha_t = exp(-b_min/T - (b_max - b_min)(2t - 1)/(2T^2)), b in [0.1, 10].
    """
    t = torch.arange(steps + 1, dtype=torch.float64) / steps
    if name == "cosine":
        abar = torch.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2
        betas = (1 - abar[1:] / abar[:-1]).clamp(max=0.999)
    elif name == "vp":
        i = torch.arange(1, steps + 1, dtype=torch.float64)
        betas = 1 - torch.exp(-0.1 / steps - 0.5 * (10.0 - 0.1) * (2 * i - 1) / steps**2)
    else:
        raise ValueError(f"unknown beta schedule {name!r} (use 'cosine' or 'vp')")
    return betas.float()


class FourierTime(nn.Module):
    """Learnable Fourier features of the raw integer step t: [cos(2 pi t W), sin(2 pi t W)]."""

    def __init__(self, dim: int, std: float) -> None:
        super().__init__()
        self.w = nn.Parameter(torch.randn(1, dim // 2) * std)

    def forward(self, t: Tensor) -> Tensor:
        f = 2 * math.pi * t.float().unsqueeze(-1) * self.w  # (B, dim/2)
        return torch.cat([f.cos(), f.sin()], dim=-1)  # (B, dim)


class ScoreNet(nn.Module):
    """eps_theta(s, a_t, t): MLP(Mish) on [encoder(s), a_t, time embedding] -> (B, A).

    Args:
        encoder: obs encoder with `out_dim` (the actor's own GraphEncoder).
        action_dim: |A|.
        hidden: MLP widths (Mish).
        time_fourier_dim: Fourier feature width (official: 64).
        time_hidden: time-MLP width; embedding = Linear(Mish(Linear(fourier))) (official: 128).
        fourier_std: std of the Fourier frequencies (official: 0.2, tuned for t in 0..T-1).
    """

    def __init__(
        self,
        encoder: nn.Module,
        action_dim: int,
        hidden: Sequence[int] = (256, 256),
        time_fourier_dim: int = 64,
        time_hidden: int = 128,
        fourier_std: float = 0.2,
    ) -> None:
        super().__init__()
        self.encoder, self.action_dim = encoder, action_dim
        self.time = nn.Sequential(
            FourierTime(time_fourier_dim, fourier_std),
            nn.Linear(time_fourier_dim, time_hidden),
            nn.Mish(),
            nn.Linear(time_hidden, time_hidden),
        )
        self.body = mlp(encoder.out_dim + action_dim + time_hidden, hidden, nn.Mish)
        self.out = nn.Linear(hidden[-1], action_dim)

    def eps_from_features(self, feat: Tensor, a_t: Tensor, t: Tensor | int) -> Tensor:
        """feat (B, F), a_t (B, A), t (B,) integer steps or one int -> eps (B, A).

        Encode once and call T times while sampling; an int t embeds the step once, not B times.
        """
        if isinstance(t, int):
            temb = self.time(torch.full((1,), t, device=feat.device)).expand(feat.shape[0], -1)
        else:
            temb = self.time(t)  # (B, time_hidden)
        return self.out(self.body(torch.cat([feat, a_t, temb], dim=-1)))

    def forward(self, obs: Obs, a_t: Tensor, t: Tensor | int) -> Tensor:
        return self.eps_from_features(self.encoder(obs), a_t, t)


class DDPM:
    """Schedule tensors and the official QSM reverse chain (sigma_t = sqrt(beta_t), clip every step)."""

    def __init__(self, betas: Tensor) -> None:
        self.steps = len(betas)
        self.betas = betas  # (T,)
        self.alphas = 1 - betas
        self.alpha_bars = torch.cumprod(self.alphas, dim=0)  # index 0 = least noisy

    def to(self, device: torch.device) -> DDPM:
        return DDPM(self.betas.to(device))

    def noise(self, a: Tensor, t: Tensor, eps: Tensor) -> Tensor:
        """Forward process a_t = sqrt(abar_t) a + sqrt(1 - abar_t) eps; a, eps (B, A), t (B,)."""
        abar = self.alpha_bars[t].unsqueeze(-1)  # (B, 1)
        return abar.sqrt() * a + (1 - abar).sqrt() * eps

    @torch.no_grad()
    def sample(
        self,
        net: ScoreNet,
        feat: Tensor,
        generator: torch.Generator | None,
        temperature: float = 1.0,
    ) -> Tensor:
        """x_{T-1} ~ N(0, I), then T reverse steps; returns actions (B, A) in [-1, 1]."""
        b, a_dim = feat.shape[0], net.action_dim
        x = randn((b, a_dim), generator, feat.device)  # (B, A)
        for t in reversed(range(self.steps)):
            eps = net.eps_from_features(feat, x, t)  # (B, A)
            x = (x - self.betas[t] / (1 - self.alpha_bars[t]).sqrt() * eps) / self.alphas[t].sqrt()
            if t > 0:
                z = randn((b, a_dim), generator, feat.device)
                x = x + self.betas[t].sqrt() * temperature * z
            x = x.clamp(-1.0, 1.0)
        return x


class QSMAgent:
    """QSM agent on dict observations, with the same act/update/state_dict interface as SACAgent.

    Args:
        config: hyperparameters (default: baselines/qsm.toml).
        action_dim: |A| (2: normalised vx, vy); actions live in [-1, 1].
        robot_dim, ped_dim: observation widths.
        seed: seeds initialisation (global torch RNG untouched) and the private torch.Generator.
        device: torch device.
    """

    def __init__(
        self,
        config: QSMConfig | None = None,
        *,
        action_dim: int = 2,
        robot_dim: int = 5,
        ped_dim: int = 4,
        seed: int = 0,
        device: str | torch.device = "cpu",
    ) -> None:
        self.cfg = cfg = config if config is not None else QSMConfig.from_toml()
        self.device = torch.device(device)

        def enc() -> GraphEncoder:
            return GraphEncoder(robot_dim, ped_dim, cfg.embed_dim, cfg.gat_heads, cfg.gat_layers)

        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            score = ScoreNet(
                enc(),
                action_dim,
                cfg.actor_hidden,
                cfg.time_fourier_dim,
                cfg.time_hidden,
                cfg.fourier_std,
            )
            critic = TwinQ(
                enc(),
                action_dim,
                cfg.critic_hidden,
                penultimate_norm=cfg.penultimate_norm,
                encoder2=enc() if cfg.separate_critic_encoders else None,
            )
        self.score_net, self.critic = score.to(self.device), critic.to(self.device)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.ddpm = DDPM(beta_schedule(cfg.beta_schedule, cfg.diffusion_steps)).to(self.device)
        self.actor_optim = torch.optim.Adam(self.score_net.parameters(), lr=cfg.actor_lr)
        self.critic_optim = torch.optim.Adam(self.critic.parameters(), lr=cfg.critic_lr)
        self.generator = torch.Generator().manual_seed(seed)  # on the CPU whatever the device
        self.n_updates = 0

    def _randn(self, *shape: int) -> Tensor:
        return randn(shape, self.generator, self.device)

    def _sample(self, obs: Obs, explore: bool) -> Tensor:
        """DDPM chain (+ N(0, explore_noise^2) when exploring), clipped to [-1, 1]; (B, A)."""
        feat = self.score_net.encoder(obs)  # (B, F), computed once for all T steps
        a = self.ddpm.sample(self.score_net, feat, self.generator, self.cfg.ddpm_temperature)
        if explore and self.cfg.explore_noise > 0:
            a = (a + self.cfg.explore_noise * self._randn(*a.shape)).clamp(-1.0, 1.0)
        return a

    @torch.no_grad()
    def act(self, obs: dict[str, np.ndarray], deterministic: bool = False) -> np.ndarray:
        """(A,) or (n, A) actions. deterministic=True drops the exploration noise only: the DDPM
        chain stays stochastic, as in the official `eval_actions`."""
        o, batched = obs_to_torch(obs, self.device)
        a = self._sample(o, explore=not deterministic).cpu().numpy()
        return a if batched else a[0]

    def _actor_lr(self) -> float:
        d = self.cfg.actor_lr_decay_steps
        if d <= 0:
            return self.cfg.actor_lr
        return self.cfg.actor_lr * 0.5 * (1 + math.cos(math.pi * min(self.n_updates, d) / d))

    def update(self, batch: Batch) -> dict[str, float]:
        """One critic step then one score-matching actor step (official `update_q`, `update_actor`)."""
        batch = batch.to(self.device)
        info = self.critic_step(batch)
        info |= self.actor_step(batch)
        self.n_updates += 1
        return info

    def critic_step(self, batch: Batch) -> dict[str, float]:
        """TD step on both critics, then Polyak. a' comes from the full stochastic reverse chain at s'
        plus exploration noise; no entropy term; only true terminals stop the bootstrap."""
        with torch.no_grad():
            next_a = self._sample(batch.next_obs, explore=True)  # (B, A)
            tq1, tq2 = self.critic_target(batch.next_obs, next_a)  # (B,) each
            y = batch.reward + self.cfg.gamma * (1.0 - batch.terminated) * torch.min(
                tq1, tq2
            )  # (B,)
        q1, q2 = self.critic(batch.obs, batch.action)  # (B,) each
        critic_loss = F.mse_loss(q1, y) + F.mse_loss(q2, y)
        self.critic_optim.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_optim.step()
        polyak_update(self.critic_target, self.critic, self.cfg.tau)
        return {"critic_loss": critic_loss.item(), "q_mean": (0.5 * (q1 + q2)).mean().item()}

    def score_matching_loss(self, batch: Batch, t: Tensor, eps: Tensor) -> tuple[Tensor, Tensor]:
        """mean ||eps_theta(s, a_t, t) + M_q * grad_a Qbar(s, a_t)||^2 at a_t = noised replay action.

        t (B,) steps, eps (B, A) forward noise; Qbar = mean of the two critics. Returns (loss, grad_q).
        """
        s, a = batch.obs, batch.action  # a: (B, A) replay actions
        a_t = self.ddpm.noise(a, t, eps).requires_grad_(True)  # (B, A)
        with torch.no_grad():
            feats = self.critic.features(
                s
            )  # critic encoder after this step's critic update, (B, F) x2
        with frozen(self.critic):
            q1, q2 = self.critic.q_from_features(feats, a_t)
            (grad_q,) = torch.autograd.grad(
                0.5 * (q1 + q2).sum(), a_t
            )  # (B, A) mean of both critics
        target = -self.cfg.m_q * grad_q  # (B, A), constant
        eps_pred = self.score_net(s, a_t.detach(), t)  # (B, A)
        return F.mse_loss(eps_pred, target), grad_q  # mean over batch and action dims

    def actor_step(self, batch: Batch) -> dict[str, float]:
        """One Adam step on the score-matching loss with fresh t ~ U{0..T-1}, eps ~ N(0, I)."""
        bsz, a_dim = batch.action.shape
        t = randint(0, self.ddpm.steps, (bsz,), self.generator, self.device)  # (B,)
        eps = self._randn(bsz, a_dim)  # (B, A)
        actor_loss, grad_q = self.score_matching_loss(batch, t, eps)
        for group in self.actor_optim.param_groups:
            group["lr"] = self._actor_lr()
        self.actor_optim.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_optim.step()
        return {
            "actor_loss": actor_loss.item(),
            "grad_q_norm": grad_q.norm(dim=-1).mean().item(),
            "actor_lr": self.actor_optim.param_groups[0]["lr"],
        }

    def state_dict(self) -> dict[str, Any]:
        return {
            "algo": "qsm",
            "config": dataclasses.asdict(self.cfg),
            "score_net": self.score_net.state_dict(),
            "critic": self.critic.state_dict(),
            "critic_target": self.critic_target.state_dict(),
            "actor_optim": self.actor_optim.state_dict(),
            "critic_optim": self.critic_optim.state_dict(),
            "n_updates": self.n_updates,
            "generator": self.generator.get_state(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if state.get("algo") != "qsm":
            raise ValueError(f"not a QSM checkpoint (algo={state.get('algo')!r})")
        self.score_net.load_state_dict(state["score_net"])
        self.critic.load_state_dict(state["critic"])
        self.critic_target.load_state_dict(state["critic_target"])
        self.actor_optim.load_state_dict(state["actor_optim"])
        self.critic_optim.load_state_dict(state["critic_optim"])
        self.n_updates = int(state["n_updates"])
        self.generator.set_state(state["generator"])
