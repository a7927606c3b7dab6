"""Actor and critic heads on top of an observation encoder (e.g. `GraphEncoder`).

The action dimension is a constructor argument so the same classes serve the velocity action
(a in [-1, 1]^2) and DSRL's latent-noise "action" (w in [-3, 3]^2 via `action_scale=3`).
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from contextlib import contextmanager

import torch
from torch import Tensor, nn

from .mlp import mlp, run_sequential
from .noise import randn
from .normalization import PenultimateNorm

Obs = dict[str, Tensor]
_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)


def _encoder_dim(encoder: nn.Module) -> int:
    dim = getattr(encoder, "out_dim", None)
    if not isinstance(dim, int):
        raise TypeError("encoder must expose an integer `out_dim`")
    return dim


@contextmanager
def frozen(module: nn.Module) -> Iterator[None]:
    """Temporarily stop gradients to `module`'s parameters (autograd then skips their weight grads).

    Used when a loss only needs d/d(action) through a critic (SAC actor loss, QSM's grad_a Q).
    """
    flags = [p.requires_grad for p in module.parameters()]
    for p in module.parameters():
        p.requires_grad_(False)
    try:
        yield
    finally:
        for p, f in zip(module.parameters(), flags, strict=True):
            p.requires_grad_(f)


class GaussianActor(nn.Module):
    """Tanh-squashed diagonal Gaussian policy: a = action_scale * tanh(u), u ~ N(mu(s), sigma(s)^2).

    Args:
        encoder: obs dict -> (B, encoder.out_dim) features (owned by the actor, trained by its loss).
        action_dim: |A|.
        hidden: trunk widths (ReLU).
        penultimate_norm: unit-normalise the trunk output before the mu/log_std layers, which bounds
            |mu| by ||W_mu|| + ||b_mu|| so tanh cannot saturate (paper, Sec. "Online learning").
        log_std_min, log_std_max: clamp range of log sigma (SB3/DSRL use [-20, 2]).
        action_scale: outputs lie in [-scale, scale] (DSRL noise box: 3.0).
    """

    def __init__(
        self,
        encoder: nn.Module,
        action_dim: int,
        hidden: Sequence[int] = (256, 256),
        penultimate_norm: bool = False,
        log_std_min: float = -20.0,
        log_std_max: float = 2.0,
        action_scale: float = 1.0,
    ) -> None:
        super().__init__()
        self.encoder = encoder
        self.action_dim = action_dim
        self.trunk = mlp(_encoder_dim(encoder), hidden)
        self.pnorm: nn.Module = PenultimateNorm() if penultimate_norm else nn.Identity()
        self.mu = nn.Linear(hidden[-1], action_dim)
        self.log_std = nn.Linear(hidden[-1], action_dim)
        self.log_std_min, self.log_std_max = log_std_min, log_std_max
        self.action_scale = action_scale

    def forward(self, obs: Obs) -> tuple[Tensor, Tensor]:
        """Pre-tanh mean (B, A) and clamped log std (B, A)."""
        h = self.pnorm(run_sequential(self.trunk, self.encoder(obs)))  # (B, H)
        log_std = self.log_std(h).clamp(self.log_std_min, self.log_std_max)
        return self.mu(h), log_std

    def sample(
        self, obs: Obs, generator: torch.Generator | None = None, deterministic: bool = False,
        noise: Tensor | None = None,
    ) -> tuple[Tensor, Tensor]:
        """Reparameterised action (B, A) in [-scale, scale] and its log-prob (B,).

        log pi = sum_i [log N(u_i; mu_i, sigma_i) - log(scale * (1 - tanh(u_i)^2) + 1e-6)]
        (CleanRL form; identical to SB3's for scale 1). Deterministic: a = scale * tanh(mu).
        `noise` (B, A): the N(0, 1) draw taken beforehand instead of from `generator` (the same
        numbers then, bit for bit); the seed-stacked step needs it, since vmap cannot draw per seed.
        """
        mean, log_std = self(obs)
        if noise is not None:
            if deterministic:
                raise ValueError("a deterministic sample takes no noise")
        elif deterministic:
            noise = torch.zeros_like(mean)
        else:
            noise = randn(mean.shape, generator, mean.device, mean.dtype)  # drawn on the generator's device
        u = mean + log_std.exp() * noise  # (B, A)
        y = torch.tanh(u)
        log_prob = -0.5 * noise.pow(2) - log_std - _LOG_SQRT_2PI
        log_prob = log_prob - torch.log(self.action_scale * (1.0 - y.pow(2)) + 1e-6)
        return self.action_scale * y, log_prob.sum(-1)


class TwinQ(nn.Module):
    """Two Q heads Q_j(s, a) = Linear(pnorm(MLP([f_j(s), a]))), j = 1, 2.

    Args:
        encoder: obs encoder for both heads (shared, SB3's default for SAC critics: halves the GNN
            cost). Pass `encoder2` to give Q2 its own independent encoder instead.
        action_dim: width of the action input (2 for velocities, Ta*da for DSRL noise).
        hidden: head widths (ReLU).
        penultimate_norm: unit-normalise the last hidden layer, so |Q - b| <= ||w_out||.
        encoder2: optional separate encoder for Q2.
    """

    def __init__(
        self,
        encoder: nn.Module,
        action_dim: int,
        hidden: Sequence[int] = (256, 256),
        penultimate_norm: bool = False,
        encoder2: nn.Module | None = None,
    ) -> None:
        super().__init__()
        self.encoder = encoder
        self.encoder2 = encoder2
        self.action_dim = action_dim
        dims = [_encoder_dim(encoder), _encoder_dim(encoder2 if encoder2 is not None else encoder)]
        self.q1 = self._head(dims[0] + action_dim, hidden, penultimate_norm)
        self.q2 = self._head(dims[1] + action_dim, hidden, penultimate_norm)

    @staticmethod
    def _head(in_dim: int, hidden: Sequence[int], pnorm: bool) -> nn.Sequential:
        body = mlp(in_dim, hidden)
        if pnorm:
            body.append(PenultimateNorm())
        body.append(nn.Linear(hidden[-1], 1))
        return body

    def features(self, obs: Obs) -> tuple[Tensor, Tensor]:
        """Encoder features for Q1 and Q2, each (B, F); the same tensor when the encoder is shared.

        Split out so callers can encode once and evaluate many actions (QSM's grad_a Q).
        """
        f1 = self.encoder(obs)
        return f1, (self.encoder2(obs) if self.encoder2 is not None else f1)

    def q_from_features(
        self, feats: tuple[Tensor, Tensor], action: Tensor
    ) -> tuple[Tensor, Tensor]:
        """(q1, q2), each (B,), from precomputed features and an action (B, A)."""
        x1 = torch.cat([feats[0], action], dim=-1)  # (B, F + A)
        x2 = x1 if feats[1] is feats[0] else torch.cat([feats[1], action], dim=-1)  # shared encoder: once
        return run_sequential(self.q1, x1).squeeze(-1), run_sequential(self.q2, x2).squeeze(-1)

    def forward(self, obs: Obs, action: Tensor) -> tuple[Tensor, Tensor]:
        return self.q_from_features(self.features(obs), action)
