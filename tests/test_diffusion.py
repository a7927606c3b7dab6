"""Tests for socnav_mj.diffusion: schedule maths, deterministic DDIM decoder, log-probs, BC, checkpoints.

Run from the repo root: ``python -m pytest tests/test_diffusion.py``. diffusers is optional (test-only);
the closed-form tests check the same maths without it.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import pytest
import torch
from torch import nn

from socnav_mj.diffusion import (
    DiffusionConfig,
    DiffusionPolicy,
    ddim_step,
    ddim_timesteps,
)

OBS_DIM = 4
COND_DIM = 16


class ToyEncoder(nn.Module):
    """Stand-in for the graph encoder: obs {"x": (B, d)} -> (B, c)."""

    def __init__(self, obs_dim: int = OBS_DIM, cond_dim: int = COND_DIM) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(obs_dim, cond_dim), nn.Mish(), nn.Linear(cond_dim, cond_dim))
        self.calls = 0

    def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        self.calls += 1
        return self.net(obs["x"])


def toy_factory(cfg: dict) -> nn.Module:
    return ToyEncoder(cfg["obs_dim"], cfg["cond_dim"])


def make_policy(seed: int = 0, config: DiffusionConfig | None = None, cond_dim: int = COND_DIM) -> DiffusionPolicy:
    torch.manual_seed(seed)
    enc_cfg = {"obs_dim": OBS_DIM, "cond_dim": cond_dim}
    return DiffusionPolicy(toy_factory(enc_cfg), cond_dim, config, encoder_config=enc_cfg)


def obs_batch(b: int, seed: int = 1) -> dict[str, torch.Tensor]:
    return {"x": torch.randn(b, OBS_DIM, generator=torch.Generator().manual_seed(seed))}


def noise_batch(b: int, seed: int = 2, scale: float = 1.0) -> torch.Tensor:
    return scale * torch.randn(b, 2, generator=torch.Generator().manual_seed(seed))


# ---------------------------------------------------------------------------------------------- schedule
def _alpha_bar_fn(u: float) -> float:
    return math.cos((u + 0.008) / 1.008 * math.pi / 2) ** 2


def test_schedule_closed_form() -> None:
    policy = make_policy()
    t_max = 100
    betas = policy.betas.double()
    expected = [min(1 - _alpha_bar_fn((i + 1) / t_max) / _alpha_bar_fn(i / t_max), 0.999) for i in range(t_max)]
    assert torch.allclose(betas, torch.tensor(expected, dtype=torch.float64), atol=1e-7)
    assert betas[-1].item() == pytest.approx(0.999, abs=1e-7)  # the cap is active only at the last step
    # ᾱ_t telescopes to alpha_bar((t+1)/T) / alpha_bar(0) wherever the cap is not active.
    ab = policy.alphas_cumprod.double()
    closed = torch.tensor([_alpha_bar_fn((t + 1) / t_max) / _alpha_bar_fn(0.0) for t in range(t_max - 1)])
    assert torch.allclose(ab[:-1], closed.double(), rtol=1e-5, atol=1e-7)
    assert ab[80].item() == pytest.approx(_alpha_bar_fn(0.81) / _alpha_bar_fn(0.0), rel=1e-5)  # top DDIM step

    assert ddim_timesteps(100, 5) == [80, 60, 40, 20, 0]
    assert ddim_timesteps(20, 8) == [14, 12, 10, 8, 6, 4, 2, 0]  # DSRL can config (algorithms.md §1.2)
    assert policy.ddim_t.tolist() == [80, 60, 40, 20, 0]
    assert torch.equal(policy.ddim_ab, policy.alphas_cumprod[[80, 60, 40, 20, 0]])
    assert torch.equal(policy.ddim_ab_prev[:-1], policy.alphas_cumprod[[60, 40, 20, 0]])
    assert policy.ddim_ab_prev[-1].item() == 1.0  # set_alpha_to_one


def test_ddim_step_closed_form() -> None:
    ab, ab_prev = torch.tensor(0.3), torch.tensor(0.8)
    # Unclipped: written-out eq. 12 of the DDIM paper with Python floats.
    x, eps = torch.tensor([0.2, -0.1]), torch.tensor([0.5, 0.3])
    mean, sigma, x0 = ddim_step(x, eps, ab, ab_prev, eta=0.0)
    for i in range(2):
        x0_i = (x[i].item() - math.sqrt(0.7) * eps[i].item()) / math.sqrt(0.3)
        assert abs(x0_i) < 1.0
        assert x0[i].item() == pytest.approx(x0_i, abs=1e-6)
        assert mean[i].item() == pytest.approx(math.sqrt(0.8) * x0_i + math.sqrt(0.2) * eps[i].item(), abs=1e-6)
    assert sigma.item() == 0.0

    # Consistency: with the true noise, DDIM moves x_t = √ᾱ x0 + √(1−ᾱ) ε to √ᾱ' x0 + √(1−ᾱ') ε.
    x0_true, eps_true = torch.tensor([0.6, -0.4]), torch.tensor([1.3, -0.7])
    x_t = math.sqrt(0.3) * x0_true + math.sqrt(0.7) * eps_true
    mean, _, _ = ddim_step(x_t, eps_true, ab, ab_prev)
    assert torch.allclose(mean, math.sqrt(0.8) * x0_true + math.sqrt(0.2) * eps_true, atol=1e-6)

    # Clipped: x̂0 = (3 − √0.7·0)/√0.3 > 1 is clamped to 1.
    x, eps = torch.tensor([3.0]), torch.tensor([0.0])
    mean_c, _, x0 = ddim_step(x, eps, ab, ab_prev, use_clipped_model_output=True)
    eps_re = (3.0 - math.sqrt(0.3) * 1.0) / math.sqrt(0.7)  # ε recomputed from the clamped x̂0 (DPPO)
    assert x0.item() == 1.0
    assert mean_c.item() == pytest.approx(math.sqrt(0.8) + math.sqrt(0.2) * eps_re, abs=1e-6)
    mean_u, _, _ = ddim_step(x, eps, ab, ab_prev, use_clipped_model_output=False)
    assert mean_u.item() == pytest.approx(math.sqrt(0.8), abs=1e-6)  # diffusers default: raw ε = 0

    # η > 0: σ = η·sqrt((1−ᾱ')/(1−ᾱ)·(1−ᾱ/ᾱ')), and the direction term shrinks to √(1−ᾱ'−σ²).
    x, eps = torch.tensor([0.2]), torch.tensor([0.5])
    mean, sigma, x0 = ddim_step(x, eps, ab, ab_prev, eta=0.5)
    sig = 0.5 * math.sqrt(0.2 / 0.7 * (1 - 0.3 / 0.8))
    assert sigma.item() == pytest.approx(sig, abs=1e-7)
    assert mean.item() == pytest.approx(math.sqrt(0.8) * x0.item() + math.sqrt(0.2 - sig**2) * 0.5, abs=1e-6)


def diffusers_decode(policy: DiffusionPolicy, ddim, obs, w: torch.Tensor) -> torch.Tensor:
    """diffusers' η=0 DDIM loop (``ddim``'s timesteps) over the policy's own network, from noise w."""
    with torch.no_grad():
        cond = policy.encode(obs)
        x = w.clone()
        for t in ddim.timesteps.tolist():
            eps = policy.denoiser(x, torch.full((len(w),), t, dtype=torch.long), cond)
            x = ddim.step(eps, t, x, eta=0.0, use_clipped_model_output=True).prev_sample
    return x


def test_matches_diffusers() -> None:
    diffusers = pytest.importorskip("diffusers")
    kw = {"num_train_timesteps": 100, "beta_schedule": "squaredcos_cap_v2", "clip_sample": True,
          "clip_sample_range": 1.0, "prediction_type": "epsilon", "thresholding": False,
          "timestep_spacing": "leading", "steps_offset": 0}
    ddpm = diffusers.DDPMScheduler(**kw)
    ddim = diffusers.DDIMScheduler(set_alpha_to_one=True, **kw)
    ddim.set_timesteps(5)
    policy = make_policy()
    assert torch.allclose(policy.betas, ddpm.betas, atol=1e-7)
    assert torch.allclose(policy.alphas_cumprod, ddpm.alphas_cumprod, atol=1e-7)
    assert ddim.timesteps.tolist() == policy.ddim_t.tolist()

    gen = torch.Generator().manual_seed(3)
    for k, t in enumerate(ddim.timesteps.tolist()):
        x = 2.0 * torch.randn(64, 2, generator=gen)
        eps = 2.0 * torch.randn(64, 2, generator=gen)  # large enough that the x0 clamp is often active
        for clipped in (True, False):
            ref = ddim.step(eps, t, x, eta=0.0, use_clipped_model_output=clipped).prev_sample
            mean, _, _ = ddim_step(x, eps, policy.ddim_ab[k], policy.ddim_ab_prev[k], 0.0, 1.0, clipped)
            assert torch.allclose(mean, ref, atol=1e-5), (t, clipped)
        z = torch.randn(64, 2, generator=gen)
        ref = ddim.step(eps, t, x, eta=0.7, use_clipped_model_output=True, variance_noise=z).prev_sample
        mean, sigma, _ = ddim_step(x, eps, policy.ddim_ab[k], policy.ddim_ab_prev[k], 0.7)
        assert torch.allclose(mean + sigma * z, ref, atol=1e-5), t

    # A whole η=0 decode through the policy's network equals diffusers' loop over the same network.
    obs, w = obs_batch(32), noise_batch(32, scale=1.5)
    assert torch.allclose(policy.sample(obs, noise=w), diffusers_decode(policy, ddim, obs, w), atol=1e-5)


@pytest.mark.parametrize("steps", [5, 20])
def test_trailing_grid_matches_diffusers(steps: int) -> None:
    """The optional "trailing" DDIM grid: diffusers' timesteps, and a whole η=0 decode equal to its loop."""
    diffusers = pytest.importorskip("diffusers")
    ddim = diffusers.DDIMScheduler(num_train_timesteps=100, beta_schedule="squaredcos_cap_v2", clip_sample=True,
                                   clip_sample_range=1.0, prediction_type="epsilon", set_alpha_to_one=True,
                                   timestep_spacing="trailing", steps_offset=0)  # fmt: skip
    ddim.set_timesteps(steps)
    assert ddim_timesteps(100, steps, "trailing") == ddim.timesteps.tolist()
    assert ddim_timesteps(100, 5, "trailing") == [99, 79, 59, 39, 19]
    policy = make_policy(config=DiffusionConfig(num_inference_steps=steps, timestep_spacing="trailing"))
    obs, w = obs_batch(32), noise_batch(32, scale=1.5)
    assert torch.allclose(policy.sample(obs, noise=w), diffusers_decode(policy, ddim, obs, w), atol=1e-5)
    with pytest.raises(ValueError, match="timestep_spacing"):
        DiffusionConfig(timestep_spacing="linspace")


def test_with_sampler_shares_the_weights_and_only_changes_the_grid() -> None:
    policy = make_policy().freeze()
    obs, w = obs_batch(16), noise_batch(16)
    torch.manual_seed(123)
    expected = torch.rand(1)
    torch.manual_seed(123)
    same = policy.with_sampler()
    assert torch.equal(torch.rand(1), expected)  # building the copy leaves the global RNG alone
    assert same.checksum() == policy.checksum() and same.frozen
    assert torch.equal(same.sample(obs, noise=w), policy.sample(obs, noise=w))
    trailing = policy.with_sampler(timestep_spacing="trailing")
    assert trailing.ddim_t.tolist() == [99, 79, 59, 39, 19] and policy.ddim_t.tolist() == [80, 60, 40, 20, 0]
    assert trailing.denoiser is policy.denoiser and trailing.encoder is policy.encoder
    assert not torch.allclose(trailing.sample(obs, noise=w), policy.sample(obs, noise=w))
    assert policy.with_sampler(num_inference_steps=20).ddim_t.tolist() == list(range(95, -1, -5))


# ---------------------------------------------------------------------------------------------- decoder
@pytest.mark.parametrize("clipped", [True, False])
def test_fast_decoder_equals_generic_ddim_step(clipped: bool) -> None:
    """The η=0 decoder (precomputed scalars, split first layer) equals K plain ddim_step calls."""
    policy = make_policy(config=DiffusionConfig(use_clipped_model_output=clipped))
    obs, w = obs_batch(64), noise_batch(64, scale=2.0)
    chain = policy.sample_chain(obs, noise=w)
    with torch.no_grad():
        cond, x = policy.encode(obs), w
        for k, t in enumerate(policy.ddim_t.tolist()):
            eps = policy.denoiser(x, torch.full((64,), t, dtype=torch.long), cond)
            x, _, _ = ddim_step(x, eps, policy.ddim_ab[k], policy.ddim_ab_prev[k], 0.0, 1.0, clipped)
            assert torch.allclose(chain[:, k + 1], x, atol=1e-6), k


def test_deterministic_decoder() -> None:
    policy = make_policy().freeze()
    obs, w = obs_batch(16), noise_batch(16)
    a1, a2 = policy.sample(obs, noise=w), policy.sample(obs, noise=w.clone())
    assert a1.shape == (16, 2)
    assert torch.equal(a1, a2)  # bit for bit
    assert (a1.abs() <= 1.0).all()
    a3 = policy.sample(obs, noise=noise_batch(16, seed=5))
    assert (a3 - a1).abs().max() > 1e-3
    rows = torch.cat([policy.sample({"x": obs["x"][i : i + 1]}, noise=w[i : i + 1]) for i in range(16)])
    assert torch.allclose(a1, rows, atol=1e-6, rtol=0.0)

    # noise=None draws w ~ N(0, I) from the given generator.
    g1, g2 = torch.Generator().manual_seed(7), torch.Generator().manual_seed(7)
    a_gen = policy.sample(obs, generator=g1)
    assert torch.equal(a_gen, policy.sample(obs, noise=torch.randn(16, 2, generator=g2)))
    chain = policy.sample_chain(obs, noise=w)
    assert chain.shape == (16, 6, 2)
    assert torch.equal(chain[:, 0], w)
    assert torch.allclose(chain[:, -1], a1, atol=1e-6)  # identity normaliser (up to rounding)

    with pytest.raises(ValueError, match="noise has shape"):
        policy.sample(obs, noise=torch.zeros(16, 3))


def test_frozen_time_features_are_computed_once_and_follow_new_weights() -> None:
    """A frozen base reuses its K DDIM time features (a constant of the weights) across calls; new
    weights loaded into it are picked up, and a trainable policy recomputes them every call."""
    policy = make_policy().freeze()
    obs, w = obs_batch(8), noise_batch(8)
    calls = []
    original = policy.denoiser.time_features

    def counted(t: torch.Tensor) -> torch.Tensor:
        calls.append(1)
        return original(t)

    policy.denoiser.time_features = counted  # type: ignore[method-assign]
    a = policy.sample(obs, noise=w)
    assert torch.equal(policy.sample(obs, noise=w), a) and len(calls) == 1
    other = make_policy(seed=4)
    policy.load_state_dict(other.state_dict())  # copy_ moves every weight's version on
    assert torch.equal(policy.sample(obs, noise=w), other.freeze().sample(obs, noise=w))
    assert len(calls) == 2
    trainable = make_policy()
    a_t = trainable.sample(obs, noise=w)
    with torch.no_grad():
        for p in trainable.denoiser.time_mlp.parameters():
            p.mul_(1.5)  # an optimiser step: the next decode must see it
    assert not torch.equal(trainable.sample(obs, noise=w), a_t)


def test_decode_is_the_last_entry_of_the_chain() -> None:
    policy = make_policy().freeze()
    obs, w = obs_batch(16), noise_batch(16, scale=2.0)
    cond = policy.encode(obs)
    assert torch.equal(policy.decode(cond, w), policy.normalizer.unnormalize(policy.decode_chain(cond, w)[:, -1]))


def test_encoder_runs_once_per_call() -> None:
    policy = make_policy()
    obs, w = obs_batch(8), noise_batch(8)
    policy.encoder.calls = 0
    policy.sample(obs, noise=w)
    assert policy.encoder.calls == 1
    _, chain, _ = policy.sample_with_logprob(obs, noise=w, generator=torch.Generator().manual_seed(0))
    assert policy.encoder.calls == 2
    policy.chain_logprob(obs, chain)
    assert policy.encoder.calls == 3


def test_normalizer_affine() -> None:
    cfg = DiffusionConfig(action_low=(0.0, -2.0), action_high=(1.0, 2.0))
    policy = make_policy(config=cfg)
    a = torch.tensor([[0.0, -2.0], [1.0, 2.0], [0.25, 1.0]])
    x = policy.normalizer.normalize(a)
    assert torch.allclose(x, torch.tensor([[-1.0, -1.0], [1.0, 1.0], [-0.5, 0.5]]))
    assert torch.allclose(policy.normalizer.unnormalize(x), a)
    act = policy.sample(obs_batch(64), noise=noise_batch(64, scale=3.0))
    assert (act[:, 0] >= 0).all() and (act[:, 0] <= 1).all() and (act[:, 1].abs() <= 2).all()
    with pytest.raises(ValueError, match="action_low has length"):
        DiffusionConfig(action_low=(0.0,), action_high=(1.0, 1.0))


# ---------------------------------------------------------------------------------------------- log-probs
def test_logprob_matches_reevaluation() -> None:
    policy = make_policy()
    obs, w = obs_batch(32), noise_batch(32)
    action, chain, logp = policy.sample_with_logprob(obs, w, eta=1.0, generator=torch.Generator().manual_seed(0))
    assert action.shape == (32, 2) and chain.shape == (32, 6, 2) and logp.shape == (32, 5)
    assert torch.equal(chain[:, 0], w)
    assert torch.allclose(action, chain[:, -1].clamp(-1, 1), atol=1e-6)
    assert torch.isfinite(logp).all()

    re = policy.chain_logprob(obs, chain, eta=1.0)
    assert torch.allclose(re, logp, atol=1e-4)

    # Step 0 written out as an explicit Normal density (σ floored at min_std = 0.1).
    with torch.no_grad():
        cond = policy.encode(obs)
        eps = policy.denoiser(w, torch.full((32,), 80, dtype=torch.long), cond)
        mean, sigma, _ = ddim_step(w, eps, policy.ddim_ab[0], policy.ddim_ab_prev[0], 1.0)
        std = max(sigma.item(), 0.1)
        ref = torch.distributions.Normal(mean, std).log_prob(chain[:, 1]).sum(-1)
    assert torch.allclose(logp[:, 0], ref, atol=1e-4)

    # The sampler draws from the density it reports: Σ z² over the 2 action dims is χ²(2), mean 2.
    big = 2048
    _, _, logp_big = policy.sample_with_logprob(obs_batch(big), noise_batch(big), eta=1.0,
                                                generator=torch.Generator().manual_seed(1))
    for k in range(5):
        _, sigma_k, _ = ddim_step(torch.zeros(1), torch.zeros(1), policy.ddim_ab[k], policy.ddim_ab_prev[k], 1.0)
        log_std = math.log(max(sigma_k.item(), 0.1))
        sum_z2 = -2.0 * (logp_big[:, k] + 2 * log_std + math.log(2 * math.pi))
        assert sum_z2.mean().item() == pytest.approx(2.0, abs=0.2), k

    # A changed chain has a different likelihood, and the re-evaluation is differentiable (for DPPO).
    assert not torch.allclose(policy.chain_logprob(obs, chain + 0.05), logp, atol=1e-2)
    policy.chain_logprob(obs, chain).mean().backward()
    grads = [p.grad for p in policy.denoiser.parameters()]
    assert all(g is not None for g in grads) and any(g.abs().sum() > 0 for g in grads)

    # Same generator -> same chain.
    _, chain2, _ = policy.sample_with_logprob(obs, w, eta=1.0, generator=torch.Generator().manual_seed(0))
    assert torch.equal(chain, chain2)
    with pytest.raises(ValueError, match="min_std"):
        policy.sample_with_logprob(obs, w, min_std=0.0)


def test_small_eta_approaches_deterministic_chain() -> None:
    policy = make_policy().freeze()
    obs, w = obs_batch(32), noise_batch(32)
    det = policy.sample_chain(obs, noise=w)
    _, chain, logp = policy.sample_with_logprob(obs, w, eta=1e-4, min_std=1e-6,
                                                generator=torch.Generator().manual_seed(0))
    assert torch.allclose(chain, det, atol=1e-3)
    _, chain_big, _ = policy.sample_with_logprob(obs, w, eta=1.0, generator=torch.Generator().manual_seed(0))
    assert not torch.allclose(chain_big, det, atol=1e-2)  # so the check above is not vacuous
    assert torch.allclose(policy.chain_logprob(obs, chain, eta=1e-4, min_std=1e-6), logp, rtol=1e-3, atol=1e-2)


# ---------------------------------------------------------------------------------------------- training
def test_distillation_keeps_both_modes() -> None:
    """BC on a 50/50 mixture of a = (±0.7, 0): decoded actions must split, not average to 0.

    With this recipe, seeds 0-4 put 6-8.5 % of samples in the middle (an ideal ε gives ~0 %; the rest is
    the learned net's blur at the t=20 step, the last informative step of the leading grid), while a
    policy that averages the modes puts ~100 % there.
    """
    policy = make_policy(config=DiffusionConfig(hidden_dim=128))  # narrower than default for CPU time
    opt = torch.optim.Adam(policy.parameters(), lr=6e-3)
    steps, batch = 2000, 256
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps)
    gen = torch.Generator().manual_seed(0)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # small matmuls: one thread is faster and the same on every machine
    try:
        for _ in range(steps):
            x = torch.randn(batch, OBS_DIM, generator=gen)
            sign = torch.randint(0, 2, (batch,), generator=gen).float() * 2 - 1
            actions = torch.stack([0.7 * sign, torch.zeros(batch)], dim=-1)
            loss = policy.loss({"x": x}, actions, generator=gen)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
    finally:
        torch.set_num_threads(threads)
    assert loss.ndim == 0

    policy.freeze()
    obs = {"x": torch.randn(8, OBS_DIM, generator=gen).repeat_interleave(250, dim=0)}  # 8 obs × 250 noises
    ax = policy.sample(obs, generator=gen)[:, 0]
    pos, neg, mid = (ax > 0.3).float().mean(), (ax < -0.3).float().mean(), (ax.abs() < 0.3).float().mean()
    assert pos >= 0.25 and neg >= 0.25, (pos, neg)
    assert mid < 0.10, mid
    assert (ax[ax > 0.3] - 0.7).abs().mean() < 0.1 and (ax[ax < -0.3] + 0.7).abs().mean() < 0.1


# ---------------------------------------------------------------------------------------------- freezing
def test_freeze_and_checksum() -> None:
    policy = make_policy()
    before = policy.checksum()
    policy.freeze()
    assert policy.frozen and not policy.training
    assert all(not p.requires_grad for p in policy.parameters())
    nn.Sequential(policy).train()  # a parent switching to train mode must not unfreeze the base
    assert not policy.training and not policy.encoder.training

    obs = obs_batch(8)
    for i in range(50):
        w = noise_batch(8, seed=i).requires_grad_(True)
        act = policy.sample(obs, noise=w)
        assert not act.requires_grad and act.grad_fn is None
    policy.sample_with_logprob(obs, noise_batch(8), generator=torch.Generator().manual_seed(0))
    assert policy.checksum() == before

    with torch.no_grad():  # the checksum does see a change of a single weight
        next(policy.denoiser.parameters())[0, 0] += 1e-6
    assert policy.checksum() != before


# ---------------------------------------------------------------------------------------------- checkpoints
def test_save_load_roundtrip(tmp_path: Path) -> None:
    cfg = DiffusionConfig(hidden_dim=64, action_low=(-0.5, -1.0), action_high=(0.5, 1.0))
    policy = make_policy(config=cfg)
    path = tmp_path / "dp.pt"
    policy.save(path, metadata={"seed": 0, "dataset": "toy", "epochs": [1, 2]})
    loaded = DiffusionPolicy.load(path, toy_factory)
    assert loaded.config == cfg and loaded.cond_dim == COND_DIM
    assert loaded.metadata == {"seed": 0, "dataset": "toy", "epochs": [1, 2]}
    assert loaded.encoder_config == {"obs_dim": OBS_DIM, "cond_dim": COND_DIM}
    assert loaded.checksum() == policy.checksum()
    obs, w = obs_batch(8), noise_batch(8)
    assert torch.equal(loaded.sample(obs, noise=w), policy.sample(obs, noise=w))
    assert not os.path.exists(f"{path}.tmp")
    with pytest.raises(TypeError, match="metadata"):
        policy.save(tmp_path / "bad.pt", metadata={"obj": object()})


def test_load_errors(tmp_path: Path) -> None:
    policy = make_policy(config=DiffusionConfig(hidden_dim=32))
    good = tmp_path / "good.pt"
    policy.save(good)
    data = good.read_bytes()

    def expect(path: Path, match: str, factory=toy_factory) -> None:
        with pytest.raises(ValueError, match=match) as info:
            DiffusionPolicy.load(path, factory)
        assert str(path) in str(info.value)

    (tmp_path / "trunc.pt").write_bytes(data[: len(data) // 2])
    expect(tmp_path / "trunc.pt", "corrupt")
    (tmp_path / "noise.pt").write_bytes(os.urandom(1000))
    expect(tmp_path / "noise.pt", "corrupt")

    torch.save({"weight": torch.zeros(3)}, tmp_path / "foreign.pt")
    expect(tmp_path / "foreign.pt", "not a socnav_mj diffusion checkpoint")
    torch.save(torch.zeros(3), tmp_path / "tensor.pt")
    expect(tmp_path / "tensor.pt", "not a socnav_mj diffusion checkpoint")

    ckpt = torch.load(good, weights_only=True)
    for key, match in (("state_dict", "missing keys"), ("checksum", "missing keys")):
        broken = {k: v for k, v in ckpt.items() if k != key}
        torch.save(broken, tmp_path / f"no_{key}.pt")
        expect(tmp_path / f"no_{key}.pt", match)

    torch.save({**ckpt, "format_version": 99}, tmp_path / "v99.pt")
    expect(tmp_path / "v99.pt", "format_version")
    torch.save({**ckpt, "config": {**ckpt["config"], "bogus": 1}}, tmp_path / "cfg.pt")
    expect(tmp_path / "cfg.pt", "invalid config")
    torch.save({**ckpt, "config": {**ckpt["config"], "hidden_dim": 64}}, tmp_path / "arch.pt")
    expect(tmp_path / "arch.pt", "architecture mismatch")
    expect(good, "architecture mismatch", factory=lambda cfg: ToyEncoder(cfg["obs_dim"], 8))  # wrong encoder

    tampered = {**ckpt, "state_dict": {k: v.clone() for k, v in ckpt["state_dict"].items()}}
    next(iter(tampered["state_dict"].values())).add_(0.5)
    torch.save(tampered, tmp_path / "tampered.pt")
    expect(tmp_path / "tampered.pt", "checksum mismatch")

    with pytest.raises(FileNotFoundError):
        DiffusionPolicy.load(tmp_path / "absent.pt", toy_factory)
