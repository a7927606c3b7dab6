"""DSRL (socnav_mj.algos.dsrl): the base stays frozen, one update moves every learnt network, the noise
actor stays in its box, checkpoints round-trip, and the TOML is complete."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from socnav_mj.algos.dsrl import BaseChangedError, DSRLAgent, DSRLConfig
from socnav_mj.algos.replay import ReplayBuffer
from socnav_mj.diffusion import DiffusionConfig, DiffusionPolicy
from socnav_mj.nets import GraphEncoder
from socnav_mj.policies.base import BasePolicy

N = 5
torch.set_num_threads(1)


def tiny_base(seed: int = 0) -> DiffusionPolicy:
    """A random-weight base with the real architecture, small (decodes are still in [-1, 1])."""
    torch.manual_seed(seed)
    enc = {"robot_dim": 5, "ped_dim": 4, "embed_dim": 8, "heads": 2, "num_layers": 1}
    return DiffusionPolicy(GraphEncoder(**enc), 16, DiffusionConfig(hidden_dim=32), encoder_config=enc)


def small_cfg(**kw: object) -> DSRLConfig:
    return DSRLConfig.from_toml(embed_dim=8, hidden=[32, 32], batch_size=32, **kw)


def np_obs(rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    return {
        "robot": rng.normal(size=(n, 5)).astype(np.float32),
        "pedestrians": rng.normal(size=(n, N, 4)).astype(np.float32),
        "mask": (rng.random((n, N)) < 0.7).astype(np.float32),
    }


def filled(n: int = 200, seed: int = 0) -> ReplayBuffer:
    rng = np.random.default_rng(seed)
    rb = ReplayBuffer(n, N)
    rb.add(np_obs(rng, n), rng.uniform(-1, 1, (n, 2)), rng.normal(size=n), np_obs(rng, n), rng.random(n) < 0.1)
    return rb


def params(module: torch.nn.Module) -> torch.Tensor:
    return torch.cat([p.detach().flatten().clone() for p in module.parameters()])


def test_config_matches_toml_and_validates() -> None:
    cfg = DSRLConfig.from_toml()
    assert cfg.noise_bound == 1.0 and cfg.penultimate_norm and cfg.update_order == "algorithm1"
    assert cfg.target_entropy == 0.0 and cfg.init_log_std == 0.0  # "auto" = -log(noise_bound)
    paper = DSRLConfig.from_toml(preset="paper_box")
    assert paper.noise_bound == 3.0 and paper.init_log_std == pytest.approx(-np.log(3.0), abs=1e-4)
    with pytest.raises(ValueError, match="update_order"):
        DSRLConfig.from_toml(update_order="whatever")
    with pytest.raises(ValueError, match="unknown keys"):
        from socnav_mj.algos.hparams import load_hparams

        load_hparams("dsrl", allowed={"gamma"})


@pytest.mark.parametrize("order", ["algorithm1", "sac_core"])
def test_one_update_moves_actor_and_both_critic_pairs_but_not_the_base(order: str) -> None:
    base = tiny_base()
    before_sum = base.checksum()
    before_base = params(base)
    agent = DSRLAgent(base, small_cfg(update_order=order), seed=0)
    nets = {"actor": agent.actor, "Q^A": agent.q_a, "Q^w": agent.q_w, "Qbar^A": agent.core.critic_target}
    before = {k: params(m) for k, m in nets.items()}
    log_alpha = agent.core.log_alpha.item()
    info = agent.update(filled().sample(32, np.random.default_rng(1)))
    for k, m in nets.items():
        assert not torch.equal(params(m), before[k]), f"{k} did not change"
    # both heads of each twin critic moved (not just one)
    for crit in (agent.q_a, agent.q_w):
        for head in (crit.q1, crit.q2):
            assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in head.parameters())
    assert agent.core.log_alpha.item() != log_alpha
    assert torch.equal(params(base), before_base) and base.checksum() == before_sum
    assert all(not p.requires_grad and p.grad is None for p in base.parameters())
    assert set(info) >= {"critic_loss", "noise_critic_loss", "actor_loss", "alpha", "entropy"}
    assert all(np.isfinite(v) for v in info.values())
    agent.assert_base_unchanged()


def test_actor_delay_and_actor_starts_gate_the_actor_step() -> None:
    agent = DSRLAgent(tiny_base(), small_cfg(actor_delay=3), seed=0)
    rb, rng = filled(), np.random.default_rng(1)
    moved = []
    for _ in range(6):
        actor, q_a, alpha = params(agent.actor), params(agent.q_a), agent.core.log_alpha.item()
        info = agent.update(rb.sample(32, rng))
        assert not torch.equal(params(agent.q_a), q_a)  # the critics step every time
        moved.append(not torch.equal(params(agent.actor), actor))
        assert moved[-1] == ("actor_loss" in info) == (agent.core.log_alpha.item() != alpha)
    assert moved == [True, False, False, True, False, False]
    starts = DSRLAgent(tiny_base(), small_cfg(actor_starts=2), seed=0)
    moved = []
    for _ in range(4):
        actor = params(starts.actor)
        starts.update(rb.sample(32, rng))
        moved.append(not torch.equal(params(starts.actor), actor))
    assert moved == [False, False, True, True]
    with pytest.raises(ValueError, match="actor_starts"):
        small_cfg(actor_starts=-1)
    with pytest.raises(ValueError, match="actor_delay"):
        small_cfg(actor_delay=0)
    with pytest.raises(ValueError, match="actor_delay"):
        small_cfg(actor_delay=2, update_order="sac_core")


def test_base_never_in_an_optimiser_and_checksum_guard_fires() -> None:
    base = tiny_base()
    agent = DSRLAgent(BasePolicy(base), small_cfg(), seed=0)  # BasePolicy is accepted too
    base_ids = {id(p) for p in base.parameters()}
    for opt in agent.optimizers():
        for group in opt.param_groups:
            assert not base_ids & {id(p) for p in group["params"]}
    rb, rng = filled(), np.random.default_rng(0)
    for _ in range(3):
        agent.update(rb.sample(32, rng))
    agent.assert_base_unchanged()
    with torch.no_grad():  # a tampered base must be detected (the test can fail)
        next(base.parameters()).add_(1e-6)
    with pytest.raises(BaseChangedError):
        agent.assert_base_unchanged()


def test_noise_actor_stays_in_box_for_extreme_inputs() -> None:
    agent = DSRLAgent(tiny_base(), small_cfg(), seed=0)
    rng = np.random.default_rng(0)
    for scale in (1.0, 1e3, 1e6, 1e20):
        obs = {k: torch.as_tensor(v * (scale if k != "mask" else 1.0)) for k, v in np_obs(rng, 256).items()}
        for det in (False, True):
            w, logp = agent.actor.sample(obs, agent.generator, deterministic=det)
            assert torch.isfinite(w).all() and w.abs().max() <= 3.0, (scale, det)
    # and through the numpy acting path: steered actions are the base's (in [-1, 1])
    a, w = agent.act_with_noise({k: v * 1e6 if k != "mask" else v for k, v in np_obs(rng, 64).items()})
    assert np.abs(w).max() <= 3.0 and np.abs(a).max() <= 1.0


def test_noise_critic_regresses_on_decoded_action_value() -> None:
    """Q^w is pulled towards min_i Q^A_i(s, pi_dp(s, w)): its error shrinks under distillation only."""
    agent = DSRLAgent(tiny_base(), small_cfg(), seed=0)
    batch = filled().sample(32, np.random.default_rng(0))
    w = agent.distill_noise(32)
    with torch.no_grad():
        a_w = agent.base.decode(agent.base.encode(batch.obs), w[0]).unsqueeze(0)

    def err() -> float:
        with torch.no_grad():
            z = torch.min(*agent.q_a(batch.obs, a_w[0]))
            return float(sum(torch.mean((q - z) ** 2) for q in agent.q_w(batch.obs, w[0])))

    e0 = err()
    for _ in range(30):
        agent.distill(batch.obs, w, a_w)
    assert err() < 0.5 * e0


def test_state_dict_round_trip_and_foreign_base_refused() -> None:
    base = tiny_base()
    a = DSRLAgent(base, small_cfg(), seed=0)
    rb, rng = filled(), np.random.default_rng(0)
    a.update(rb.sample(32, rng))
    state = copy.deepcopy(a.state_dict())
    b = DSRLAgent(base, small_cfg(), seed=5)
    b.load_state_dict(state)
    batch = rb.sample(32, np.random.default_rng(3))
    a.update(batch)
    b.update(batch)
    for m1, m2 in ((a.actor, b.actor), (a.q_a, b.q_a), (a.q_w, b.q_w)):
        assert torch.equal(params(m1), params(m2))
    other = DSRLAgent(tiny_base(seed=1), small_cfg(), seed=0)
    with pytest.raises(ValueError, match="another base"):
        other.load_state_dict(state)


def test_warmup_acting_is_the_unsteered_base() -> None:
    base = tiny_base()
    agent = DSRLAgent(base, small_cfg(), seed=0)
    obs = np_obs(np.random.default_rng(0), 4)
    g1, g2 = torch.Generator().manual_seed(7), torch.Generator().manual_seed(7)
    a = agent.act_base(obs, g1)
    ref = BasePolicy(base).act_torch({k: torch.as_tensor(v) for k, v in obs.items()}, torch.randn(4, 2, generator=g2))
    np.testing.assert_array_equal(a, ref.numpy())


def test_distill_actor_fraction_puts_the_actors_noises_into_the_q_w_rows() -> None:
    """With fraction f, the first f*B distillation rows are pi^w(s) samples (inside the box, and
    decoded by the base like every other row); with 0 (the paper's setting) all rows are N(0, I)."""
    batch = filled().sample(32, np.random.default_rng(0))
    for frac, n_actor in ((0.0, 0), (0.5, 16)):
        agent = DSRLAgent(tiny_base(), small_cfg(distill_actor_fraction=frac), seed=0)
        gen_state = agent.generator.get_state()
        _, _, w, a_w = agent.decode_all(batch)
        agent.generator.set_state(gen_state)  # replay the draws in decode_all's order: w', N(0, I), pi^w
        agent.actor.sample(batch.next_obs, agent.generator)
        gauss = agent.distill_noise(32)
        assert torch.equal(w[:, n_actor:], gauss[:, n_actor:])
        if n_actor:
            w_pi, _ = agent.actor.sample({k: v[:n_actor] for k, v in batch.obs.items()}, agent.generator)
            assert torch.equal(w[0, :n_actor], w_pi) and not torch.equal(w_pi, gauss[0, :n_actor])
            assert float(w_pi.abs().max()) <= agent.cfg.noise_bound
        with torch.no_grad():
            expect = agent.base.decode(agent.base.encode(batch.obs), w[0])
        assert torch.allclose(a_w[0], expect, atol=1e-6)
    with pytest.raises(ValueError, match="distill_actor_fraction"):
        small_cfg(distill_actor_fraction=1.5)


def test_zero_distillation_steps_skip_the_noise_critic() -> None:
    """distill_steps = 0 (allowed by the config) trains Q^A and the actor and leaves Q^w as it is."""
    agent = DSRLAgent(tiny_base(), small_cfg(distill_steps=0), seed=0)
    q_w = params(agent.q_w)
    info = agent.update(filled().sample(32, np.random.default_rng(1)))
    assert info["noise_critic_loss"] == 0.0 and np.isfinite(info["critic_loss"])
    assert torch.equal(params(agent.q_w), q_w)
