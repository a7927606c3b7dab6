"""Observation-conditioned DDPM action policy with a deterministic DDIM decoder.

This is the *frozen base policy* of DSRL: a DDPM trained by behaviour cloning (ε-prediction, T=100 steps,
cosine schedule) and decoded with K=5 DDIM steps at η=0, so that an action is a deterministic function
``a = DP(s, w)`` of the observation ``s`` and the initial noise ``w``. DSRL's noise policy outputs ``w``.
The same chain with η>0 gives per-step Gaussian log-probabilities, as DPPO needs.

Conventions (those of HuggingFace diffusers' DDPM/DDIM schedulers and of DPPO's DDIM chain):

* Schedule: ``squaredcos_cap_v2`` (Nichol & Dhariwal), β_i = min(1 − ᾱ((i+1)/T)/ᾱ(i/T), 0.999), s=0.008.
  β is computed in float64 and cast to float32, ᾱ is the float32 cumulative product, exactly as in
  diffusers' ``betas_for_alpha_bar`` / ``DDPMScheduler`` and DPPO.
* DDIM timesteps: diffusers ``DDIMScheduler`` with ``timestep_spacing="leading"``, ``steps_offset=0`` and
  ``set_alpha_to_one=True``: t_k = k·(T//K) in descending order ([80, 60, 40, 20, 0] for T=100, K=5), and
  ᾱ_prev = 1 at the last step. This is also DPPO's DDIM grid, so DPPO-style checkpoints decode the same way.
  Note the grid never visits t=T−1: ``w`` is treated as x_80 (ᾱ≈0.094), the standard "leading" behaviour.
* x0 clipping: x̂0 is clamped to [−1, 1] and, by default (``use_clipped_model_output=True``), ε is recomputed
  from the clamped x̂0, as DPPO/DSRL do. This equals diffusers ``DDIMScheduler.step(...,
  use_clipped_model_output=True)``; the two conventions differ only when the clamp is active.
* Actions are affinely normalised to [−1, 1] with stored ``action_low``/``action_high`` (identity for the
  env's [−1, 1]^2 box). The noise ``w`` and the chain live in normalised space; returned actions do not.
* Log-probabilities (η>0): each transition x_k → x_{k−1} is N(μ_θ, σ²) with the DDIM posterior std
  σ = η·sqrt((1−ᾱ_prev)/(1−ᾱ_t)·(1−ᾱ_t/ᾱ_prev)), floored at ``min_std`` (default ``MIN_STD`` = 0.1, DPPO's
  ``min_logprob_denoising_std`` default and the sampling floor of its Gym/Robomimic configs). The floor keeps
  the last step (where σ=0 because ᾱ_prev=1) a proper density. Log-probs are summed over action dims
  (DPPO averages element-wise log-probs in its loss; divide by ``action_dim`` for that).
* Network: sinusoidal t-embedding (32) → MLP(64) → 32, concatenated with a_t and cond, then 3×256 hidden
  layers. SiLU by default: torch 2.13's CPU Mish is ~10x slower than SiLU and halved batch-256 throughput.
* Speed: the encoder runs once per call, the cond/time parts of the first layer are computed once per call,
  and the η=0 step uses precomputed scalar coefficients (tests check it against ``ddim_step``/diffusers).
"""

from __future__ import annotations

import hashlib
import math
import os
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, fields, replace
from typing import Any

import torch
from torch import Tensor, nn

from socnav_mj.nets.mlp import run_sequential
from socnav_mj.nets.noise import randint, randn

__all__ = [
    "CHECKPOINT_FORMAT",
    "CHECKPOINT_VERSION",
    "MIN_STD",
    "ActionNormalizer",
    "Denoiser",
    "DiffusionConfig",
    "DiffusionPolicy",
    "cosine_beta_schedule",
    "ddim_step",
    "ddim_timesteps",
    "sinusoidal_embedding",
]

CHECKPOINT_FORMAT = "socnav_mj.diffusion"
CHECKPOINT_VERSION = 1
MIN_STD = 0.1  # DPPO min_logprob_denoising_std (baselines.md §1.2, §1.8)
_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)

Obs = Mapping[str, Tensor]


# ----------------------------------------------------------------------------------------------------------
# Schedule maths (pure functions; tested against diffusers and against closed forms)
# ----------------------------------------------------------------------------------------------------------
def cosine_beta_schedule(num_train_timesteps: int, s: float = 0.008, max_beta: float = 0.999) -> Tensor:
    """β_i of the squaredcos_cap_v2 schedule, float32 (T,). Computed in float64 like diffusers."""

    def alpha_bar(u: float) -> float:
        return math.cos((u + s) / (1.0 + s) * math.pi / 2.0) ** 2

    t = num_train_timesteps
    betas = [min(1.0 - alpha_bar((i + 1) / t) / alpha_bar(i / t), max_beta) for i in range(t)]
    return torch.tensor(betas, dtype=torch.float32)


TIMESTEP_SPACINGS = ("leading", "trailing")


def ddim_timesteps(num_train_timesteps: int, num_inference_steps: int, spacing: str = "leading") -> list[int]:
    """Descending DDIM grid, as diffusers' ``DDIMScheduler.set_timesteps`` (steps_offset=0).

    "leading": t_k = k·(T//K), k = K−1..0 ([80, 60, 40, 20, 0] for T=100, K=5; DPPO's and DSRL's grid).
    "trailing": t_k = round(T − k·T/K) − 1, k = 0..K−1 ([99, 79, 59, 39, 19]): the first step starts at the
    noise level w ~ N(0, I) actually has (Lin et al. 2024, "Common diffusion noise schedules and sample
    steps are flawed", WACV 2024, Sec. 3.3).
    """
    if not 1 <= num_inference_steps <= num_train_timesteps:
        raise ValueError(f"need 1 <= num_inference_steps={num_inference_steps} <= T={num_train_timesteps}")
    if spacing == "leading":
        ratio = num_train_timesteps // num_inference_steps
        return [k * ratio for k in reversed(range(num_inference_steps))]
    if spacing == "trailing":
        ratio = num_train_timesteps / num_inference_steps
        return [int(round(num_train_timesteps - k * ratio)) - 1 for k in range(num_inference_steps)]
    raise ValueError(f"timestep_spacing must be one of {TIMESTEP_SPACINGS}, got {spacing!r}")


def ddim_step(
    x_t: Tensor,
    eps: Tensor,
    alpha_bar_t: Tensor,
    alpha_bar_prev: Tensor,
    eta: float = 0.0,
    clip_sample: float | None = 1.0,
    use_clipped_model_output: bool = True,
) -> tuple[Tensor, Tensor, Tensor]:
    """One DDIM update without the random term (DDIM paper eq. 12).

    Shapes: x_t, eps (..., A); alpha_bar_* broadcastable to x_t.
    Returns (mean (..., A), sigma (broadcast shape of alpha_bar_*), x0_hat (..., A)); x_{t−1} = mean + sigma·z.
    """
    sqrt_ab = alpha_bar_t.sqrt()
    sqrt_one_minus_ab = (1.0 - alpha_bar_t).sqrt()
    x0 = (x_t - sqrt_one_minus_ab * eps) / sqrt_ab
    if clip_sample is not None:
        x0 = x0.clamp(-clip_sample, clip_sample)
        if use_clipped_model_output:
            eps = (x_t - sqrt_ab * x0) / sqrt_one_minus_ab
    variance = (1.0 - alpha_bar_prev) / (1.0 - alpha_bar_t) * (1.0 - alpha_bar_t / alpha_bar_prev)
    sigma = eta * variance.clamp(min=0.0).sqrt()
    direction = (1.0 - alpha_bar_prev - sigma**2).clamp(min=0.0).sqrt() * eps
    mean = alpha_bar_prev.sqrt() * x0 + direction
    return mean, sigma, x0


def _ddim0_coefficients(ab: float, ab_prev: float, clipped_eps: bool) -> tuple[float, ...]:
    """Scalars (a, b, c0, c1, c2) of the η=0 DDIM step, computed in float64.

    x0 = clamp(a·x − b·ε) with a = 1/√ᾱ, b = √(1−ᾱ)/√ᾱ. Without ε recomputation x' = √ᾱ'·x0 + √(1−ᾱ')·ε;
    with it, ε' = (x − √ᾱ·x0)/√(1−ᾱ) is folded in: x' = (√ᾱ' − √(1−ᾱ')·√ᾱ/√(1−ᾱ))·x0 + √(1−ᾱ')/√(1−ᾱ)·x.
    """
    a, b = 1.0 / math.sqrt(ab), math.sqrt(1.0 - ab) / math.sqrt(ab)
    d = math.sqrt(max(1.0 - ab_prev, 0.0))
    if clipped_eps:
        return a, b, math.sqrt(ab_prev) - d * math.sqrt(ab) / math.sqrt(1.0 - ab), d / math.sqrt(1.0 - ab), 0.0
    return a, b, math.sqrt(ab_prev), 0.0, d


def sinusoidal_embedding(t: Tensor, dim: int, max_period: float = 10000.0) -> Tensor:
    """Transformer-style embedding of integer timesteps: (B,) -> (B, dim)."""
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, dtype=torch.float32, device=t.device) / half)
    args = t.to(torch.float32)[:, None] * freqs[None, :]  # (B, half)
    return torch.cat([torch.sin(args), torch.cos(args)], dim=-1)


def _gaussian_logprob(x: Tensor, mean: Tensor, std: Tensor) -> Tensor:
    """Diagonal-Normal log-density summed over the last dim: (..., A) -> (...)."""
    z = (x - mean) / std
    return (-0.5 * z**2 - std.log() - _LOG_SQRT_2PI).sum(-1)


# ----------------------------------------------------------------------------------------------------------
# Modules
# ----------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class DiffusionConfig:
    """Architecture + sampler settings; stored in checkpoints, so keep it JSON-like."""

    action_dim: int = 2
    num_train_timesteps: int = 100
    num_inference_steps: int = 5
    hidden_dim: int = 256
    num_layers: int = 3
    time_embed_dim: int = 32
    activation: str = "silu"  # "silu" | "mish"; SiLU: Mish is ~10x slower on CPU in torch 2.13
    clip_sample: float = 1.0
    use_clipped_model_output: bool = True  # DPPO/DSRL: recompute ε from the clamped x̂0
    timestep_spacing: str = "leading"  # DDIM grid (ddim_timesteps); a sampler choice, weights unaffected
    action_low: tuple[float, ...] | None = None  # None -> (−1, …, −1)
    action_high: tuple[float, ...] | None = None  # None -> (+1, …, +1)

    def __post_init__(self) -> None:
        if self.activation not in _ACTIVATIONS:
            raise ValueError(f"activation must be one of {sorted(_ACTIVATIONS)}, got {self.activation!r}")
        ddim_timesteps(self.num_train_timesteps, self.num_inference_steps, self.timestep_spacing)  # validates
        for name in ("action_low", "action_high"):
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, tuple(float(v) for v in value))
                if len(getattr(self, name)) != self.action_dim:
                    raise ValueError(f"{name} has length {len(value)}, expected action_dim={self.action_dim}")

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> DiffusionConfig:
        known = {f.name for f in fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"unknown DiffusionConfig fields {sorted(unknown)}")
        return cls(**dict(data))


_ACTIVATIONS: dict[str, type[nn.Module]] = {"mish": nn.Mish, "silu": nn.SiLU}


class ActionNormalizer(nn.Module):
    """Affine map between env actions in [low, high] and the model's [−1, 1] (needed for x0 clipping)."""

    def __init__(self, low: Tensor, high: Tensor) -> None:
        super().__init__()
        if low.shape != high.shape or low.ndim != 1 or not bool((high > low).all()):
            raise ValueError(f"need 1-D low < high of equal shape, got low={low.tolist()} high={high.tolist()}")
        # Derived from the config, so not persistent: the config is the single source of truth.
        self.register_buffer("low", low.to(torch.float32), persistent=False)
        self.register_buffer("high", high.to(torch.float32), persistent=False)

    def normalize(self, action: Tensor) -> Tensor:
        return 2.0 * (action - self.low) / (self.high - self.low) - 1.0

    def unnormalize(self, x: Tensor) -> Tensor:
        return self.low + 0.5 * (x + 1.0) * (self.high - self.low)


class Denoiser(nn.Module):
    """ε_θ(a_t, t, cond) = MLP([a_t ‖ temb(t) ‖ cond]) with ``num_layers`` hidden layers.

    The first Linear is stored split by input block (in_x, in_t, in_c; initialised exactly like one
    Linear on the concatenation) so a decode can compute the cond and time parts once per call instead
    of once per denoising step: ``forward_features(x_t, time_features(t) + cond_features(cond))``.
    """

    def __init__(self, action_dim: int, cond_dim: int, cfg: DiffusionConfig) -> None:
        super().__init__()
        act = _ACTIVATIONS[cfg.activation]
        e, h = cfg.time_embed_dim, cfg.hidden_dim
        self.time_embed_dim = e
        self.time_mlp = nn.Sequential(nn.Linear(e, 2 * e), act(), nn.Linear(2 * e, e))
        self.in_x = nn.Linear(action_dim, h)
        self.in_t = nn.Linear(e, h, bias=False)
        self.in_c = nn.Linear(cond_dim, h, bias=False)
        bound = 1.0 / math.sqrt(action_dim + e + cond_dim)  # nn.Linear's default for the full fan-in
        for lin in (self.in_x, self.in_t, self.in_c):
            nn.init.uniform_(lin.weight, -bound, bound)
        nn.init.uniform_(self.in_x.bias, -bound, bound)
        layers: list[nn.Module] = [act()]
        for _ in range(cfg.num_layers - 1):
            layers += [nn.Linear(h, h), act()]
        layers.append(nn.Linear(h, action_dim))
        self.trunk = nn.Sequential(*layers)

    def time_features(self, t: Tensor) -> Tensor:
        """t (N,) int64 -> first-layer contribution of the timestep (N, H)."""
        return self.in_t(self.time_mlp(sinusoidal_embedding(t, self.time_embed_dim)))

    def cond_features(self, cond: Tensor) -> Tensor:
        """cond (B, C) -> first-layer contribution of the conditioning (B, H)."""
        return self.in_c(cond)

    def forward_features(self, x_t: Tensor, features: Tensor) -> Tensor:
        """x_t (N, A), features (N, H) = time + cond parts -> ε̂ (N, A).

        Without autograd (decoding) the activations work in place on each Linear's output: the same
        numbers, one (N, H) allocation fewer per layer and step.
        """
        if torch.is_grad_enabled():
            return self.trunk(self.in_x(x_t) + features)
        h = nn.functional.linear(x_t, self.in_x.weight, self.in_x.bias).add_(features)
        return run_sequential(self.trunk, h, owned=True)  # functional, activations in place

    def forward(self, x_t: Tensor, t: Tensor, cond: Tensor) -> Tensor:
        """x_t (B, A), t (B,) int64, cond (B, C) -> ε̂ (B, A)."""
        return self.forward_features(x_t, self.time_features(t) + self.cond_features(cond))


class DiffusionPolicy(nn.Module):
    """DDPM policy π(a | s) = DDIM_K(ε_θ, encoder(s), w), w ~ N(0, I) or given.

    ``encoder`` maps an observation dict to features (B, cond_dim); it is a submodule, so its weights live
    in this module's state_dict and in checkpoints. ``encoder_config`` is an opaque JSON-like dict stored in
    checkpoints so that ``load`` can rebuild the encoder with a caller-given factory.
    """

    def __init__(
        self,
        encoder: nn.Module,
        cond_dim: int,
        config: DiffusionConfig | None = None,
        encoder_config: Mapping[str, Any] | None = None,
    ) -> None:
        super().__init__()
        cfg = config if config is not None else DiffusionConfig()
        self.config = cfg
        self.cond_dim = int(cond_dim)
        self.encoder_config: dict[str, Any] = dict(encoder_config) if encoder_config is not None else {}
        self.metadata: dict[str, Any] = {}
        self._frozen = False

        self.encoder = encoder
        self.denoiser = Denoiser(cfg.action_dim, self.cond_dim, cfg)
        a = cfg.action_dim
        low = torch.tensor(cfg.action_low) if cfg.action_low is not None else -torch.ones(a)
        high = torch.tensor(cfg.action_high) if cfg.action_high is not None else torch.ones(a)
        self.normalizer = ActionNormalizer(low, high)

        # Schedule buffers are derived from the config: not persistent, not in checkpoints.
        betas = cosine_beta_schedule(cfg.num_train_timesteps)  # (T,)
        alphas_cumprod = torch.cumprod(1.0 - betas, dim=0)  # (T,) float32, as diffusers
        steps = ddim_timesteps(cfg.num_train_timesteps, cfg.num_inference_steps, cfg.timestep_spacing)  # (K,) desc
        ab_prev = [alphas_cumprod[t_next] if t_next >= 0 else torch.tensor(1.0)  # ᾱ of the next grid point
                   for t_next in [*steps[1:], -1]]
        self.register_buffer("betas", betas, persistent=False)
        self.register_buffer("alphas_cumprod", alphas_cumprod, persistent=False)
        self.register_buffer("ddim_t", torch.tensor(steps, dtype=torch.long), persistent=False)  # (K,)
        self.register_buffer("ddim_ab", alphas_cumprod[steps].clone(), persistent=False)  # (K,)
        self.register_buffer("ddim_ab_prev", torch.stack(ab_prev), persistent=False)  # (K,)
        # η=0 fast path: per-step Python floats, so a step is ~5 tensor ops (see _deterministic_step).
        self._ddim0_coeffs = [
            _ddim0_coefficients(float(ab), float(abp), cfg.use_clipped_model_output)
            for ab, abp in zip(self.ddim_ab, self.ddim_ab_prev, strict=True)
        ]
        self._time_cache: tuple[tuple[Any, ...], Tensor] | None = None  # see _time_features

    # ------------------------------------------------------------------ properties / helpers
    @property
    def action_dim(self) -> int:
        return self.config.action_dim

    @property
    def num_inference_steps(self) -> int:
        return self.config.num_inference_steps

    def encode(self, obs: Obs) -> Tensor:
        """obs -> cond (B, cond_dim). Run once per call; the K denoising steps reuse it."""
        cond = self.encoder(obs)
        if cond.ndim != 2 or cond.shape[1] != self.cond_dim:
            raise ValueError(f"encoder returned shape {tuple(cond.shape)}, expected (B, {self.cond_dim})")
        return cond

    def _check_noise(self, noise: Tensor, batch: int) -> None:
        if noise.shape != (batch, self.action_dim):
            raise ValueError(f"noise has shape {tuple(noise.shape)}, expected ({batch}, {self.action_dim})")

    def _initial_noise(self, cond: Tensor, noise: Tensor | None, generator: torch.Generator | None) -> Tensor:
        batch = cond.shape[0]
        if noise is None:
            noise = randn((batch, self.action_dim), generator, cond.device)
        self._check_noise(noise, batch)
        return noise.to(dtype=cond.dtype, device=cond.device)

    def _step_features(self, cond: Tensor) -> tuple[Tensor, Tensor]:
        """Per-call precompute: cond part (B, H) and the K DDIM time parts (K, H) of the first layer."""
        return self.denoiser.cond_features(cond), self._time_features()

    def _time_features(self) -> Tensor:
        """The K DDIM time parts (K, H) of the first layer. For frozen weights (the base of every
        adaptation method) a constant, so computed once and reused while the weights stay those it was
        computed from (the key holds each weight's storage and in-place version, which
        load_state_dict or .to() move on); weights that train (a fine-tuned copy, distillation) are
        recomputed every call, as an optimiser may change them in place. The same numbers either way."""
        params = (*self.denoiser.time_mlp.parameters(), self.denoiser.in_t.weight)
        if any(p.requires_grad for p in params):
            return self.denoiser.time_features(self.ddim_t)
        key = (self.ddim_t.device, *((p.data_ptr(), p._version, p.dtype) for p in params))
        if self._time_cache is None or self._time_cache[0] != key:
            with torch.inference_mode(False), torch.no_grad():  # a normal tensor, usable anywhere
                self._time_cache = (key, self.denoiser.time_features(self.ddim_t))
        return self._time_cache[1]

    def _step(self, x: Tensor, features: Tensor, k: int | Tensor, eta: float) -> tuple[Tensor, Tensor]:
        """DDIM step index k (0 = noisiest) on rows x (N, A) with first-layer features (N, H).

        k is an int or per-row indices (N,). Returns (mean (N, A), sigma: () or (N, 1)).
        """
        ab, ab_prev = self.ddim_ab[k], self.ddim_ab_prev[k]
        if ab.ndim == 1:  # per-row step indices (batched re-evaluation)
            ab, ab_prev = ab[:, None], ab_prev[:, None]
        eps = self.denoiser.forward_features(x, features)
        mean, sigma, _ = ddim_step(
            x, eps, ab, ab_prev, eta, self.config.clip_sample, self.config.use_clipped_model_output
        )
        return mean, sigma

    def _deterministic_step(self, x: Tensor, features: Tensor, k: int) -> Tensor:
        """``ddim_step`` at η=0 with precomputed scalars: x0 = clamp(a·x − b·ε), x' = c0·x0 + c1·x + c2·ε."""
        a, b, c0, c1, c2 = self._ddim0_coeffs[k]
        eps = self.denoiser.forward_features(x, features)
        clip = self.config.clip_sample
        x0 = torch.add(x * a, eps, alpha=-b).clamp_(-clip, clip)
        out = torch.add(x0 * c0, x, alpha=c1)
        return out if c2 == 0.0 else out.add_(eps, alpha=c2)

    # ------------------------------------------------------------------ training
    def loss(self, obs: Obs, actions: Tensor, generator: torch.Generator | None = None) -> Tensor:
        """DDPM ε-MSE with t ~ U{0..T−1}. actions (B, A) in env units, expected inside [low, high]."""
        cond = self.encode(obs)  # (B, C)
        x0 = self.normalizer.normalize(actions.to(cond.dtype))  # (B, A)
        batch = x0.shape[0]
        t = randint(0, self.config.num_train_timesteps, (batch,), generator, x0.device)
        eps = randn(x0.shape, generator, x0.device, x0.dtype)
        ab = self.alphas_cumprod[t][:, None]  # (B, 1)
        x_t = ab.sqrt() * x0 + (1.0 - ab).sqrt() * eps
        return torch.mean((self.denoiser(x_t, t, cond) - eps) ** 2)

    # ------------------------------------------------------------------ deterministic decoder (η = 0)
    @torch.no_grad()
    def decode_chain(self, cond: Tensor, noise: Tensor) -> Tensor:
        """η=0 DDIM chain from precomputed cond (B, C) and noise (B, A): (B, K+1, A), normalised units."""
        self._check_noise(noise, cond.shape[0])
        x = noise.to(dtype=cond.dtype, device=cond.device)
        cond_h, time_h = self._step_features(cond)  # (B, H), (K, H)
        chain = [x]
        for k in range(self.num_inference_steps):
            x = self._deterministic_step(x, cond_h + time_h[k], k)
            chain.append(x)
        return torch.stack(chain, dim=1)

    @torch.no_grad()
    def decode(self, cond: Tensor, noise: Tensor) -> Tensor:
        """a = DP(cond, w) for precomputed cond (B, C): (B, A) env units. Lets callers reuse one encoding.

        The chain of `decode_chain` without keeping (and stacking) its intermediate latents."""
        self._check_noise(noise, cond.shape[0])
        x = noise.to(dtype=cond.dtype, device=cond.device)
        cond_h, time_h = self._step_features(cond)  # (B, H), (K, H)
        features = cond_h.unsqueeze(1) + time_h  # (B, K, H): every step's sum in one op, same values
        for k in range(self.num_inference_steps):
            x = self._deterministic_step(x, features[:, k], k)
        return self.normalizer.unnormalize(x)

    @torch.no_grad()
    def sample(self, obs: Obs, noise: Tensor | None = None, generator: torch.Generator | None = None) -> Tensor:
        """Deterministic DDIM-K (η=0) action (B, A) in env units from noise w (B, A); w ~ N(0, I) if None."""
        cond = self.encode(obs)
        return self.decode(cond, self._initial_noise(cond, noise, generator))

    @torch.no_grad()
    def sample_chain(
        self, obs: Obs, noise: Tensor | None = None, generator: torch.Generator | None = None
    ) -> Tensor:
        """The η=0 chain behind ``sample``: (B, K+1, A) in normalised units, chain[:, 0] = w."""
        cond = self.encode(obs)
        return self.decode_chain(cond, self._initial_noise(cond, noise, generator))

    # ------------------------------------------------------------------ stochastic chain + log-probs (DPPO)
    @torch.no_grad()
    def sample_with_logprob(
        self,
        obs: Obs,
        noise: Tensor | None = None,
        eta: float = 1.0,
        generator: torch.Generator | None = None,
        min_std: float = MIN_STD,
        min_sampling_std: float | None = None,
        randn_clip: float | None = None,
        start: int = 0,
        stop: int | None = None,
    ) -> tuple[Tensor, Tensor, Tensor]:
        """Stochastic DDIM chain with per-transition log-probs.

        ``start``/``stop`` run only DDIM steps start..stop−1 from ``noise`` taken as the latent entering
        step ``start`` (a partial chain: DPPO runs its early steps with the frozen base and the rest with
        a fine-tuned copy); chain and logprobs then have stop−start (+1) entries, and ``action`` is a real
        action only when stop is K.

        Each step samples x_{k−1} = μ_θ + max(η·σ_k, min_sampling_std)·z (min_sampling_std defaults to
        min_std; DPPO's Furniture configs use 0.04 with min_std 0.1) and scores it under N(μ_θ, max(η·σ_k,
        min_std)²), exactly what ``chain_logprob`` recomputes. ``randn_clip`` clamps z as DPPO's
        ``randn_clip_value`` (3 in its fine-tune configs; off by default so the log-probs are exact).
        Returns action (B, A) env units (last chain entry clamped to [−1, 1], then unnormalised),
        chain (B, K+1, A) normalised and unclipped (chain[:, 0] = w), logprobs (B, K).
        """
        if min_std <= 0.0:
            raise ValueError(f"min_std must be > 0 (the last DDIM step has σ=0), got {min_std}")
        sampling_floor = min_std if min_sampling_std is None else min_sampling_std
        cond = self.encode(obs)
        x = self._initial_noise(cond, noise, generator)
        cond_h, time_h = self._step_features(cond)  # (B, H), (K, H)
        chain, logprobs = [x], []
        for k in range(start, self.num_inference_steps if stop is None else stop):
            mean, sigma = self._step(x, cond_h + time_h[k], k, eta)
            z = randn(x.shape, generator, x.device, x.dtype)
            if randn_clip is not None:
                z = z.clamp(-randn_clip, randn_clip)
            x = mean + sigma.clamp(min=sampling_floor) * z
            logprobs.append(_gaussian_logprob(x, mean, sigma.clamp(min=min_std).expand_as(x)))
            chain.append(x)
        chain_t = torch.stack(chain, dim=1)  # (B, K+1, A)
        action = self.normalizer.unnormalize(x.clamp(-1.0, 1.0))
        return action, chain_t, torch.stack(logprobs, dim=1)

    def chain_logprob(self, obs: Obs, chain: Tensor, eta: float = 1.0, min_std: float = MIN_STD,
                      start: int = 0) -> Tensor:
        """Log-probs (B, K) of a stored chain (B, K+1, A) under the current weights (differentiable).

        All K transitions go through the denoiser as one (B·K)-row batch; the encoder runs once.
        With ``start`` > 0 the chain holds the latents from step ``start`` on, (B, K−start+1, A), and
        the result their K−start log-probs (the partial chains of ``sample_with_logprob``).
        """
        if min_std <= 0.0:
            raise ValueError(f"min_std must be > 0 (the last DDIM step has σ=0), got {min_std}")
        k_steps, a = self.num_inference_steps - start, self.action_dim
        if chain.ndim != 3 or chain.shape[1:] != (k_steps + 1, a):
            raise ValueError(f"chain has shape {tuple(chain.shape)}, expected (B, {k_steps + 1}, {a})")
        cond = self.encode(obs)  # (B, C)
        batch = chain.shape[0]
        if cond.shape[0] != batch:
            raise ValueError(f"obs batch {cond.shape[0]} != chain batch {batch}")
        chain = chain.to(dtype=cond.dtype, device=cond.device)
        x_from = chain[:, :-1].reshape(batch * k_steps, a)  # (B·K, A)
        x_to = chain[:, 1:].reshape(batch * k_steps, a)
        idx = torch.arange(start, start + k_steps, device=cond.device).repeat(batch)  # (B·K,) step per row
        cond_h, time_h = self._step_features(cond)  # (B, H), (K, H)
        features = cond_h.repeat_interleave(k_steps, dim=0) + time_h[start:].repeat(batch, 1)  # (B·K, H)
        mean, sigma = self._step(x_from, features, idx, eta)
        logp = _gaussian_logprob(x_to, mean, sigma.clamp(min=min_std).expand_as(x_to))  # (B·K,)
        return logp.view(batch, k_steps)

    def with_sampler(self, num_inference_steps: int | None = None, timestep_spacing: str | None = None
                     ) -> DiffusionPolicy:
        """The same network (weights shared, not copied) decoded with another DDIM grid.

        For measuring what the sampler, rather than the training, does to the decoded actions
        (experiments/distill_multimodality.py); the shipped bases decode with their stored config.
        """
        cfg = replace(self.config, **{k: v for k, v in (("num_inference_steps", num_inference_steps),
                                                          ("timestep_spacing", timestep_spacing)) if v is not None})
        with torch.random.fork_rng(devices=[]):  # the throw-away denoiser init must not move the global RNG
            other = DiffusionPolicy(self.encoder, self.cond_dim, cfg, self.encoder_config)
        other.denoiser, other.normalizer = self.denoiser, self.normalizer
        other.metadata = dict(self.metadata)
        return other.freeze() if self._frozen else other

    # ------------------------------------------------------------------ freezing / identity
    def freeze(self) -> DiffusionPolicy:
        """Make this a fixed base policy: no parameter takes gradients, and eval mode sticks."""
        for p in self.parameters():
            p.requires_grad_(False)
        self._frozen = True
        return self.train(False)

    @property
    def frozen(self) -> bool:
        return self._frozen

    def train(self, mode: bool = True) -> DiffusionPolicy:
        # A parent calling .train() must not put a frozen base back in train mode (e.g. BatchNorm stats).
        return super().train(mode and not self._frozen)

    def checksum(self) -> str:
        """SHA-256 over (name, dtype, shape, bytes) of every state_dict tensor, in sorted-name order.

        Covers all parameters and persistent buffers (encoder included). The schedule and normaliser
        buffers are not in the state_dict: they are fixed by ``config``.
        """
        h = hashlib.sha256()
        for name, tensor in sorted(self.state_dict().items()):
            t = tensor.detach().cpu().contiguous()
            h.update(f"{name}|{t.dtype}|{tuple(t.shape)}|".encode())
            h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
        return h.hexdigest()

    # ------------------------------------------------------------------ checkpoints
    def save(self, path: str | os.PathLike[str], metadata: Mapping[str, Any] | None = None) -> None:
        """Write weights (encoder included), config, normaliser (in config), encoder_config and metadata.

        Written to a temporary file and renamed, so a crash never leaves a half-written checkpoint.
        Raises TypeError if metadata/encoder_config hold anything but plain containers and scalars.
        """
        meta = dict(metadata) if metadata is not None else dict(self.metadata)
        _check_plain(meta, "metadata")
        _check_plain(self.encoder_config, "encoder_config")
        payload = {
            "format": CHECKPOINT_FORMAT,
            "format_version": CHECKPOINT_VERSION,
            "config": asdict(self.config),
            "cond_dim": self.cond_dim,
            "encoder_config": self.encoder_config,
            "state_dict": {k: v.detach().cpu() for k, v in self.state_dict().items()},
            "checksum": self.checksum(),
            "metadata": meta,
        }
        from socnav_mj.pipeline.common import atomic_torch_save  # unique temporary name + fsync

        atomic_torch_save(os.fspath(path), payload)

    @classmethod
    def load(
        cls,
        path: str | os.PathLike[str],
        encoder_factory: Callable[[dict[str, Any]], nn.Module],
        map_location: str | torch.device = "cpu",
    ) -> DiffusionPolicy:
        """Rebuild a policy: ``encoder_factory(encoder_config)`` makes the encoder, then weights are loaded.

        Raises ValueError (naming the problem and the path) for a corrupt file, a file that is not a
        socnav_mj diffusion checkpoint, missing keys, an unsupported version, an architecture mismatch or a
        checksum mismatch. A missing file raises FileNotFoundError.
        """
        path = os.fspath(path)
        if not os.path.isfile(path):
            raise FileNotFoundError(f"diffusion checkpoint not found: {path}")
        try:
            ckpt = torch.load(path, map_location=map_location, weights_only=True)
        except Exception as exc:  # torch raises many types here (pickle, zip, EOF, runtime)
            first_line = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
            raise ValueError(
                f"corrupt or unreadable checkpoint {path}: torch.load(weights_only=True) failed "
                f"(truncated/damaged file, or arbitrary pickled objects, i.e. not a socnav_mj diffusion "
                f"checkpoint): {type(exc).__name__}: {first_line}"
            ) from exc
        if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT:
            found = ckpt.get("format") if isinstance(ckpt, dict) else type(ckpt).__name__
            raise ValueError(f"{path} is not a socnav_mj diffusion checkpoint (format={found!r})")
        required = ("format_version", "config", "cond_dim", "encoder_config", "state_dict", "checksum", "metadata")
        missing = [k for k in required if k not in ckpt]
        if missing:
            raise ValueError(f"diffusion checkpoint {path} is missing keys {missing}")
        if ckpt["format_version"] != CHECKPOINT_VERSION:
            raise ValueError(
                f"diffusion checkpoint {path} has format_version {ckpt['format_version']}, "
                f"this code reads {CHECKPOINT_VERSION}"
            )
        try:
            config = DiffusionConfig.from_dict(ckpt["config"])
        except (TypeError, ValueError) as exc:
            raise ValueError(f"diffusion checkpoint {path} has an invalid config: {exc}") from exc
        policy = cls(encoder_factory(dict(ckpt["encoder_config"])), int(ckpt["cond_dim"]), config,
                     ckpt["encoder_config"])
        try:
            policy.load_state_dict(ckpt["state_dict"], strict=True)
        except RuntimeError as exc:
            raise ValueError(f"architecture mismatch loading diffusion checkpoint {path}: {exc}") from exc
        if policy.checksum() != ckpt["checksum"]:
            raise ValueError(f"checksum mismatch in diffusion checkpoint {path}: weights are damaged")
        policy.metadata = dict(ckpt["metadata"])
        return policy.to(map_location)


def _check_plain(value: Any, where: str) -> None:
    """Checkpoints are read with weights_only=True, so only plain containers and scalars may go in."""
    if value is None or isinstance(value, (bool, int, float, str)):
        return
    if isinstance(value, (list, tuple)):
        for v in value:
            _check_plain(v, where)
        return
    if isinstance(value, dict):
        for k, v in value.items():
            if not isinstance(k, str):
                raise TypeError(f"{where} keys must be str, got {type(k).__name__}")
            _check_plain(v, where)
        return
    raise TypeError(f"{where} may hold only None/bool/int/float/str/list/tuple/dict, got {type(value).__name__}")
