"""SAC expert with GATv2 encoders (CleanRL spirit: one readable file, numbers in baselines/sac.toml).

Used to build the "multi-seed SAC" base-policy data set. The update itself is `SACCore` (shared with
DSRL / residual RL / Policy Decorator); this file only wires networks, acting and checkpoints.
The training loop (elsewhere) calls `agent.act(obs)`, `replay.add(...)`,
`agent.update(replay.sample(cfg.batch_size, rng))`; before `learning_starts` it plays the
`warmup_policy` (ORCA demonstrations or uniform random actions), and it runs `gradient_steps`
updates every `train_freq` env steps.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch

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
from socnav_mj.algos.sac_core import SACCore
from socnav_mj.nets import GaussianActor, GraphEncoder, TwinQ


@dataclass(frozen=True)
class SACConfig:
    """Fields mirror baselines/sac.toml one to one (sources are given there)."""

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
    hidden: list[int]
    separate_critic_encoders: bool
    penultimate_norm: bool
    log_std_min: float
    log_std_max: float
    action_scale: float

    #: allowed values, checked when a config is built (hparams.validate_config); every other
    #: field is only type-checked (max_grad_norm <= 0 disables clipping; the loop checks
    #: warmup_policy)
    RULES: ClassVar[dict[str, Rule]] = {
        "gamma": DISCOUNT, "tau": POLYAK, "batch_size": COUNT, "actor_lr": LEARNING_RATE,
        "critic_lr": LEARNING_RATE, "alpha_lr": LEARNING_RATE, "init_alpha": positive(),
        "target_entropy": one_of("auto"), "buffer_size": COUNT, "learning_starts": at_least(0),
        "train_freq": COUNT, "gradient_steps": COUNT, "total_episodes": COUNT,
        "progress_shaping": at_least(0), "embed_dim": COUNT, "gat_heads": COUNT,
        "gat_layers": COUNT, "hidden": WIDTHS, "action_scale": positive(),
    }  # fmt: skip
    CROSS_RULES: ClassVar[tuple[tuple[str, str, str], ...]] = (
        ("buffer_size", ">=", "batch_size"), ("log_std_max", ">", "log_std_min"))

    def __post_init__(self) -> None:
        validate_config(self)

    @classmethod
    def from_toml(cls, name: str = "sac", preset: str | None = None, **overrides: Any) -> SACConfig:
        """baselines/<name>.toml, then its `[presets.<preset>]`, then `overrides`, all checked."""
        return build_config(cls, name, overrides, preset)


def make_encoder(cfg: SACConfig | Any, robot_dim: int = 5, ped_dim: int = 4) -> GraphEncoder:
    """GraphEncoder from any config with embed_dim / gat_heads / gat_layers."""
    return GraphEncoder(robot_dim, ped_dim, cfg.embed_dim, cfg.gat_heads, cfg.gat_layers)


class SACAgent:
    """Tanh-Gaussian SAC agent on dict observations.

    Args:
        config: hyperparameters (default: baselines/sac.toml).
        action_dim: |A| (2: normalised vx, vy).
        robot_dim, ped_dim: observation widths.
        seed: seeds the network initialisation (without touching the global torch RNG) and the
            agent's private torch.Generator used for every action sample.
        device: torch device.
    """

    def __init__(
        self,
        config: SACConfig | None = None,
        *,
        action_dim: int = 2,
        robot_dim: int = 5,
        ped_dim: int = 4,
        seed: int = 0,
        device: str | torch.device = "cpu",
    ) -> None:
        self.cfg = cfg = config if config is not None else SACConfig.from_toml()
        self.device = torch.device(device)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            actor = GaussianActor(
                make_encoder(cfg, robot_dim, ped_dim),
                action_dim,
                cfg.hidden,
                penultimate_norm=cfg.penultimate_norm,
                log_std_min=cfg.log_std_min,
                log_std_max=cfg.log_std_max,
                action_scale=cfg.action_scale,
            )
            critic = TwinQ(
                make_encoder(cfg, robot_dim, ped_dim),
                action_dim,
                cfg.hidden,
                penultimate_norm=cfg.penultimate_norm,
                encoder2=make_encoder(cfg, robot_dim, ped_dim)
                if cfg.separate_critic_encoders
                else None,
            )
        self.actor, self.critic = actor.to(self.device), critic.to(self.device)
        self.generator = torch.Generator().manual_seed(seed)  # on the CPU whatever the device
        self.core = SACCore(
            self.actor,
            self.critic,
            gamma=cfg.gamma,
            tau=cfg.tau,
            actor_lr=cfg.actor_lr,
            critic_lr=cfg.critic_lr,
            alpha_lr=cfg.alpha_lr,
            init_alpha=cfg.init_alpha,
            autotune=cfg.autotune,
            target_entropy=None if cfg.target_entropy == "auto" else float(cfg.target_entropy),
            max_grad_norm=cfg.max_grad_norm if cfg.max_grad_norm > 0 else None,
            generator=self.generator,
        )

    @torch.no_grad()
    def act(self, obs: dict[str, np.ndarray], deterministic: bool = False) -> np.ndarray:
        """Action(s) in [-scale, scale]: (A,) for a single obs, (n, A) for a batched one."""
        o, batched = obs_to_torch(obs, self.device)
        a, _ = self.actor.sample(o, self.generator, deterministic=deterministic)
        a = a.cpu().numpy()
        return a if batched else a[0]

    def update(self, batch: Batch) -> dict[str, float]:
        """One gradient step (see SACCore.update); returns losses and diagnostics."""
        return self.core.update(batch.to(self.device))

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume bit-exactly (replay and loop RNG are saved by the loop)."""
        return {
            "algo": "sac",
            "config": dataclasses.asdict(self.cfg),
            "core": self.core.state_dict(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if state.get("algo") != "sac":
            raise ValueError(f"not a SAC checkpoint (algo={state.get('algo')!r})")
        self.core.load_state_dict(state["core"])
