"""DPPO (socnav_mj.algos.dppo) and the on-policy loop of `adapt` (socnav_mj.pipeline.rollouts): the
fine-tuned chain's log-probs are DDIM's Gaussians, an untouched copy gives PPO ratios of exactly 1,
PPO moves the action toward a known optimum, a killed run resumes bit-identically, and the frozen base
never changes while its copy is fine-tuned."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from run_checks import TIMING, agent_tensors, rows

from socnav_mj.algos.dppo import DPPOAgent, DPPOConfig, Rollouts, clip_schedule, gae
from socnav_mj.algos.dsrl import BaseChangedError, DSRLAgent, DSRLConfig
from socnav_mj.diffusion import DiffusionConfig, DiffusionPolicy, ddim_step
from socnav_mj.nets import GraphEncoder
from socnav_mj.pipeline import adapt as adapt_mod
from socnav_mj.pipeline.adapt import AdaptSettings, adapt_seed
from socnav_mj.pipeline.common import load_checkpoint

torch.set_num_threads(1)
N = 5
TINY = {"hidden": [16, 16], "embed_dim": 8, "episodes_per_update": 3, "minibatch_size": 64,
        "update_epochs": 2}


def tiny_base(seed: int = 0) -> DiffusionPolicy:
    torch.manual_seed(seed)
    enc = {"robot_dim": 5, "ped_dim": 4, "embed_dim": 8, "heads": 2, "num_layers": 1}
    return DiffusionPolicy(GraphEncoder(**enc), 16, DiffusionConfig(hidden_dim=32), encoder_config=enc)


def cfg(**kw: object) -> DPPOConfig:
    return DPPOConfig.from_toml(**{"hidden": [32, 32], "embed_dim": 8} | kw)


def obs_batch(n: int, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return {"robot": torch.randn(n, 5, generator=g), "pedestrians": torch.randn(n, N, 4, generator=g),
            "mask": (torch.rand(n, N, generator=g) < 0.7).float()}


def params(module: torch.nn.Module) -> torch.Tensor:
    return torch.cat([p.detach().flatten().clone() for p in module.parameters()])


def bandit(agent: DPPOAgent, obs: dict[str, torch.Tensor], target: torch.Tensor) -> Rollouts:
    """One-step episodes: reward -|a - target|^2, every step terminal."""
    a, chain, _ = agent.sample_chain(obs, agent.cfg.eta)
    n = a.shape[0]
    r = -((a - target) ** 2).sum(-1)
    one = torch.ones(n)
    return Rollouts(obs=obs, chain=chain, reward=r, next_obs=obs, terminated=one, end=one)


# --------------------------------------------------------------------------------------------- the chain
def test_chain_logprobs_are_sample_with_logprob_and_the_ddim_gaussians() -> None:
    base = tiny_base()
    obs = obs_batch(16)
    # all K steps fine-tuned: the agent's chain IS sample_with_logprob's (same draws, same weights)
    agent = DPPOAgent(base, cfg(ft_denoising_steps=5), seed=0)
    state = agent.generator.get_state()
    a, chain, logp = agent.sample_chain(obs, 1.0)
    g = torch.Generator().manual_seed(0)
    g.set_state(state)
    a2, chain2, logp2 = base.sample_with_logprob(obs, eta=1.0, generator=g, min_std=0.1,
                                                 min_sampling_std=0.1, randn_clip=3.0)
    assert torch.equal(a, a2) and torch.equal(chain, chain2) and torch.equal(logp, logp2)
    # the last K' = 2 steps: log-probs are the Gaussians of DDIM (eta = 1) under the copy, per step,
    # averaged over action dims (DPPO's convention), and the earlier steps ran on the frozen base
    agent = DPPOAgent(base, cfg(ft_denoising_steps=2), seed=0)
    _, chain, logp_sum = agent.sample_chain(obs, 1.0)
    assert chain.shape == (16, 3, 2) and logp_sum.shape == (16, 2)
    lp = agent.logprobs(obs, chain)
    cond = base.encode(obs)
    for i, k in enumerate((3, 4)):
        t = torch.full((16,), int(base.ddim_t[k]))
        eps = base.denoiser(chain[:, i], t, cond)
        mean, sigma, _ = ddim_step(chain[:, i], eps, base.ddim_ab[k], base.ddim_ab_prev[k], eta=1.0)
        std = sigma.clamp(min=0.1)
        direct = torch.distributions.Normal(mean, std).log_prob(chain[:, i + 1]).mean(-1)
        torch.testing.assert_close(lp[:, i], direct.clamp(-5.0, 2.0), atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(logp_sum[:, i] / 2, direct, atol=1e-5, rtol=1e-5)


def test_untouched_copy_gives_ratio_one_and_lr_zero_leaves_the_actor() -> None:
    agent = DPPOAgent(tiny_base(), cfg(actor_lr=0.0, minibatch_size=24, update_epochs=3), seed=0)
    ro = bandit(agent, obs_batch(100), torch.tensor([0.5, -0.5]))
    before = params(agent.actor_ft)
    info = agent.update(ro)
    assert info["ratio_mean"] == 1.0 and info["clipfrac"] == 0.0 and info["approx_kl"] == 0.0
    assert torch.equal(params(agent.actor_ft), before)
    assert info["grad_steps"] == 3 * math.ceil(100 / 24) and info["samples"] == 3 * 100 * 5


def test_clip_schedule_gae_and_config_rules() -> None:
    c = cfg()
    eps = clip_schedule(c)
    assert eps[0].item() == pytest.approx(c.clip_coef_base) and eps[-1].item() == pytest.approx(c.clip_coef)
    assert bool((eps[1:] > eps[:-1]).all())
    # two episodes: [0, 1] truncated (bootstraps from V(s'_1)), [2] terminated; GAE cut between them
    r, v, nv = torch.tensor([0.0, 1.0, 2.0]), torch.tensor([0.5, 0.5, 0.5]), torch.tensor([0.5, 3.0, 9.0])
    adv, ret = gae(r, v, nv, torch.tensor([0.0, 0.0, 1.0]), torch.tensor([0.0, 1.0, 1.0]), 0.9, 0.5)
    d1 = 1.0 + 0.9 * 3.0 - 0.5
    torch.testing.assert_close(adv, torch.tensor([0.9 * 0.5 - 0.5 + 0.45 * d1, d1, 2.0 - 0.5]))
    torch.testing.assert_close(ret, adv + v)
    with pytest.raises(ValueError, match="clip_coef"):
        cfg(clip_coef=0.001, clip_coef_base=0.01)
    with pytest.raises(ValueError, match="ft_denoising_steps"):
        DPPOAgent(tiny_base(), cfg(ft_denoising_steps=6))


def test_act_base_is_dsrls_unsteered_base() -> None:
    """Both methods' paired base references are the same episodes (same draws, same decoder)."""
    base = tiny_base()
    o = {k: v.numpy() for k, v in obs_batch(4).items()}
    a = DPPOAgent(base, cfg(), seed=0).act_base(o, torch.Generator().manual_seed(7))
    b = DSRLAgent(base, DSRLConfig.from_toml(embed_dim=8, hidden=[16, 16]), seed=0).act_base(
        o, torch.Generator().manual_seed(7))
    np.testing.assert_array_equal(a, b)


# --------------------------------------------------------------------------------------------- learning
def test_ppo_moves_the_mean_action_toward_a_known_optimum() -> None:
    """Bandit: reward -|a - a*|^2, a* = (0.4, -0.4) away from the base's actions. After 6 updates of 64
    samples (384) the mean action of the trained chain (eta = 1) and of the evaluation chain (eta = 0)
    are much closer to a* (seeds 0-3 all pass; Adam then overshoots a little); the base does not move."""
    base = tiny_base()
    agent = DPPOAgent(base, cfg(actor_lr=5e-4, clip_coef=0.2, clip_coef_base=0.2, minibatch_size=32,
                                update_epochs=5, gamma_denoise=1.0), seed=0)
    test_obs = obs_batch(512, seed=99)
    target = torch.tensor([0.4, -0.4])

    def dist(eta: float) -> float:
        with torch.no_grad():
            return float((agent.sample_chain(test_obs, eta)[0].mean(0) - target).norm())

    d0, e0, checksum = dist(1.0), dist(0.0), base.checksum()
    for it in range(6):
        agent.update(bandit(agent, obs_batch(64, seed=it), target))
    assert dist(1.0) < 0.5 * d0 and dist(0.0) < 0.6 * e0, (d0, dist(1.0), e0, dist(0.0))
    assert base.checksum() == checksum


# --------------------------------------------------------------------------------------------- the loop
def settings(episodes: int = 6) -> AdaptSettings:
    return AdaptSettings(task="Corridor5KeepRight", method="dppo", robot="holonomic", episodes=episodes,
                         overrides=dict(TINY), checkpoint_every=2, traj_window=2)


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, DiffusionPolicy, dict]:
    """One uninterrupted tiny DPPO run: 6 episodes, PPO updates after episodes 3 and 6."""
    d = tmp_path_factory.mktemp("ref") / "seed_0"
    base = tiny_base()
    out = adapt_seed(settings(), 0, d, progress=False, base=base)
    return d, base, out


def test_adapt_runs_dppo_with_the_paired_base_and_the_same_columns(reference) -> None:
    d, _, out = reference
    r = rows(d / "episodes.csv")
    assert [x["episode"] for x in r] == [str(i) for i in range(6)] and out["updates"] > 0
    assert all(x["phase"] == "learn" for x in r)
    assert [x["critic_loss"] != "" for x in r] == [False, False, True, False, False, True]
    assert list(r[0]) == [c for c in adapt_mod.EPISODE_COLUMNS + adapt_mod.TRAIN_COLUMNS if c not in TIMING]
    base_rows = rows(d / "base_episodes.csv")
    assert [x["env_seed"] for x in base_rows] == [x["env_seed"] for x in r]


def test_frozen_base_is_bit_identical_and_the_copy_was_fine_tuned(reference) -> None:
    d, base, out = reference
    fresh = tiny_base()
    assert out["base_checksum"] == fresh.checksum() == base.checksum()
    assert all(not p.requires_grad for p in base.parameters())
    state = load_checkpoint(d / "checkpoint.pt", adapt_mod.CHECKPOINT_FORMAT)["agent"]
    moved = [k for k, v in state["actor_ft"].items() if not torch.equal(v, fresh.state_dict()[k])]
    assert moved  # the copy learnt, the original did not
    agent = DPPOAgent(base, cfg(), seed=0)
    base_ids = {id(p) for p in base.parameters()}
    assert not any(base_ids & {id(p) for g in o.param_groups for p in g["params"]} for o in agent.optimizers())
    with torch.no_grad():  # a tampered base is detected
        next(base.parameters()).add_(1e-6)
    try:
        with pytest.raises(BaseChangedError):
            agent.assert_base_unchanged()
    finally:
        with torch.no_grad():
            next(base.parameters()).sub_(1e-6)


def test_crash_between_updates_resumes_bit_identically(reference, tmp_path: Path) -> None:
    ref, _, _ = reference
    d = tmp_path / "seed_0"
    with pytest.raises(adapt_mod._SimulatedCrash):  # dies after episode 5; last checkpoint at 4
        adapt_seed(settings(), 0, d, progress=False, base=tiny_base(), crash_after=5)
    ckpt = load_checkpoint(d / "checkpoint.pt", adapt_mod.CHECKPOINT_FORMAT)
    assert ckpt["episode"] == 4 and int(ckpt["replay"]["episodes"]) == 1  # mid-rollout checkpoint
    assert int(ckpt["replay"]["size"]) > 0
    adapt_seed(settings(), 0, d, resume=True, progress=False, base=tiny_base())
    ta, tb = agent_tensors(ref), agent_tensors(d)
    assert ta.keys() == tb.keys()
    for k in ta:
        assert torch.equal(ta[k], tb[k]), f"{k} differs after resume"
    for name in ("episodes.csv", "base_episodes.csv"):
        assert rows(ref / name) == rows(d / name), name


def test_config_is_recorded_and_load_agent_rebuilds_dppo(reference) -> None:
    d, base, _ = reference
    import json

    recorded = json.loads((d / "config.json").read_text())["method_config"]
    assert recorded == dataclasses.asdict(DPPOConfig.from_toml(**TINY))
    agent = adapt_mod.load_agent(d, base=base)
    assert isinstance(agent, DPPOAgent) and agent.n_updates == 2
    a = agent.act({k: v[0].numpy() for k, v in obs_batch(1).items()})
    assert a.shape == (2,) and np.abs(a).max() <= 1.0


def test_a_rollouts_method_without_the_rollout_interface_is_refused_before_any_file(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from socnav_mj.algos import registry

    fake = registry.Method("fake", "socnav_mj.algos.dsrl:DSRLConfig", "socnav_mj.algos.dsrl:DSRLAgent",
                           "dsrl", learns_from="rollouts", role="adaptation", needs_base=True)
    monkeypatch.setitem(registry.METHODS, "fake", fake)
    s = AdaptSettings(task="Corridor5KeepRight", method="fake", robot="holonomic", episodes=1)
    with pytest.raises(ValueError, match=r"DSRLAgent cannot learn from rollouts: .*agent.explore\(\)"):
        adapt_seed(s, 0, tmp_path / "seed_0", progress=False, base=tiny_base())
    assert not (tmp_path / "seed_0").exists()
