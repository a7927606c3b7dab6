"""Residual RL and Policy Decorator (socnav_mj.algos.residual, socnav_mj.algos.policy_decorator): they
learn the known optimal residual of a one-step problem, resume bit-identically through the adaptation
loop, leave the base bit-identical, and Policy Decorator's bound and progressive schedule hold."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from run_checks import checkpoint_leaves, rows

from socnav_mj.algos.dsrl import DSRLConfig
from socnav_mj.algos.policy_decorator import (
    PolicyDecoratorAgent,
    PolicyDecoratorConfig,
    residual_probability,
)
from socnav_mj.algos.registry import get_method
from socnav_mj.algos.replay import ReplayBuffer, obs_to_torch
from socnav_mj.algos.residual import BASE_ACTION, ResidualAgent, ResidualConfig
from socnav_mj.diffusion import DiffusionConfig, DiffusionPolicy
from socnav_mj.nets import GraphEncoder
from socnav_mj.pipeline import adapt as adapt_mod
from socnav_mj.pipeline.adapt import AdaptSettings, adapt_seed
from socnav_mj.pipeline.common import load_checkpoint

N = 5
torch.set_num_threads(1)
AGENTS = {"residual": (ResidualAgent, ResidualConfig),
          "policy_decorator": (PolicyDecoratorAgent, PolicyDecoratorConfig)}


def tiny_base(seed: int = 0, low: tuple[float, float] | None = None,
              high: tuple[float, float] | None = None) -> DiffusionPolicy:
    """A random-weight base with the real architecture; `low`/`high` narrow its action box (its
    decodes then lie in that box whatever the weights: a base whose action is known)."""
    torch.manual_seed(seed)
    enc = {"robot_dim": 5, "ped_dim": 4, "embed_dim": 8, "heads": 2, "num_layers": 1}
    cfg = DiffusionConfig(hidden_dim=32, action_low=low, action_high=high)
    return DiffusionPolicy(GraphEncoder(**enc), 16, cfg, encoder_config=enc)


def small_cfg(method: str, **kw: object):
    return AGENTS[method][1].from_toml(**({"embed_dim": 8, "hidden": [32, 32], "batch_size": 32} | kw))


def np_obs(rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    return {
        "robot": rng.normal(size=(n, 5)).astype(np.float32),
        "pedestrians": rng.normal(size=(n, N, 4)).astype(np.float32),
        "mask": (rng.random((n, N)) < 0.7).astype(np.float32),
    }


def params(module: torch.nn.Module) -> torch.Tensor:
    return torch.cat([p.detach().flatten().clone() for p in module.parameters()])


# ------------------------------------------------------------------------------------------ configs
def test_tomls_load_share_dsrls_sac_values_and_are_range_checked() -> None:
    dsrl = DSRLConfig.from_toml()
    res, pd = ResidualConfig.from_toml(), PolicyDecoratorConfig.from_toml()
    assert res.residual_scale == 1.0 and pd.residual_scale == 0.1 and pd.progressive_steps == 5000
    shared = ("gamma", "tau", "batch_size", "actor_lr", "critic_lr", "alpha_lr", "init_alpha",
              "autotune", "target_entropy", "max_grad_norm", "buffer_size", "learning_starts", "utd",
              "update_schedule", "total_episodes", "embed_dim", "gat_heads", "gat_layers", "hidden",
              "penultimate_norm", "log_std_min", "log_std_max")
    for key in shared:  # a fair comparison: every SAC value with DSRL's role is DSRL's
        assert getattr(res, key) == getattr(dsrl, key) == getattr(pd, key), key
    for cls, bad in ((ResidualConfig, {"residual_scale": 0.0}), (ResidualConfig, {"utd": -1.0}),
                     (PolicyDecoratorConfig, {"residual_scale": 1.5}),
                     (PolicyDecoratorConfig, {"progressive_steps": 0})):
        with pytest.raises(ValueError, match=next(iter(bad))):
            cls.from_toml(**bad)
    for name in AGENTS:
        method = get_method(name, "adaptation")
        assert method.learns_from == "replay" and method.agent_cls() is AGENTS[name][0]


# ------------------------------------------------------------------------------------------ learning
@pytest.mark.parametrize("method, scale", [("residual", 1.0), ("policy_decorator", 0.6)])
def test_learns_the_known_optimal_residual_of_a_one_step_problem(method: str, scale: float) -> None:
    """One-step episodes with reward -|a - a*|^2 around a base whose actions lie in a narrow box at
    c = (0.5, -0.4): the optimal residual is a* - E[a_base | s] (= (-0.4, 0.3) here). The learned
    deterministic residual s_res tanh(mu(s)) must come within 0.08 of it per component."""
    c, target = np.array([0.5, -0.4]), np.array([0.1, -0.1])
    base = tiny_base(low=tuple(c - 0.05), high=tuple(c + 0.05))
    cls = AGENTS[method][0]
    cfg = small_cfg(method, residual_scale=scale, actor_lr=3e-3, critic_lr=3e-3, batch_size=64)
    agent = cls(base, cfg, seed=0)
    rng = np.random.default_rng(0)
    n = 1024
    obs = np_obs(rng, n)
    a_base = agent.act_base(obs, torch.Generator().manual_seed(1))  # (n, 2)
    a = np.clip(a_base + scale * rng.uniform(-1, 1, (n, 2)), -1, 1).astype(np.float32)
    reward = -np.sum((a - target) ** 2, axis=1)
    rb = ReplayBuffer(n, N, extra_dims=agent.replay_extras)
    rb.add(obs, a, reward, np_obs(rng, n), np.ones(n, bool), **{BASE_ACTION: a_base})
    for _ in range(600):
        agent.update(rb.sample(64, rng))
    test_obs = np_obs(np.random.default_rng(9), 64)
    with torch.no_grad():
        o, _ = obs_to_torch(test_obs)
        res = agent.residual(o, deterministic=True)[0].numpy()  # (64, 2) = s_res tanh(mu(s))
        mean_base = np.mean([agent.sample_base(o).numpy() for _ in range(32)], axis=0)  # (64, 2)
    err = np.abs(res - (target - mean_base))
    assert err.max() < 0.08, (err.max(), res.mean(0), (target - mean_base).mean(0))


# ------------------------------------------------------------------------------------------ loop
TINY = {"learning_starts": 30, "batch_size": 16, "hidden": [16, 16], "embed_dim": 8}


def settings(method: str, episodes: int = 6) -> AdaptSettings:
    ov = dict(TINY) | ({"progressive_steps": 200} if method == "policy_decorator" else {})
    return AdaptSettings(task="Corridor5KeepRight", method=method, robot="holonomic",
                         episodes=episodes, overrides=ov, checkpoint_every=2, traj_window=2)


@pytest.mark.parametrize("method", sorted(AGENTS))
def test_crash_and_resume_is_bit_identical_and_the_base_stays_bit_identical(method: str,
                                                                          tmp_path: Path) -> None:
    base = tiny_base()
    checksum, before = base.checksum(), params(base)
    ref = tmp_path / "ref" / "seed_0"
    out = adapt_seed(settings(method), 0, ref, progress=False, base=base)
    assert out["updates"] > 50 and out["episodes"] == 6
    assert out["base_checksum"] == checksum and torch.equal(params(base), before)
    d = tmp_path / "crashed" / "seed_0"
    with pytest.raises(adapt_mod._SimulatedCrash):  # dies after episode 5; last checkpoint at 4
        adapt_seed(settings(method), 0, d, progress=False, base=tiny_base(), crash_after=5)
    adapt_seed(settings(method), 0, d, resume=True, progress=False, base=tiny_base())
    ta, tb = (checkpoint_leaves(r, ("agent", "replay", "loop"), tensors_only=False) for r in (ref, d))
    assert ta.keys() == tb.keys()
    for k in (k for k in ta if "/timers/" not in k):  # wall-clock timers aside
        same = torch.equal(ta[k], tb[k]) if isinstance(ta[k], torch.Tensor) else ta[k] == tb[k]
        assert same, f"{k} differs after resume"
    for name in ("episodes.csv", "base_episodes.csv"):
        assert rows(ref / name) == rows(d / name), name
    # the replay holds a_base(s) per transition; warm-up steps are the base alone (a == a_base)
    replay = load_checkpoint(ref / "checkpoint.pt", adapt_mod.CHECKPOINT_FORMAT)["replay"]
    a, a_base = replay["action"], replay[f"extra.{BASE_ACTION}"]
    assert a.shape == a_base.shape and torch.equal(a[:30], a_base[:30])
    assert not torch.equal(a[30:], a_base[30:])  # afterwards the residual acts
    agent_state = load_checkpoint(ref / "checkpoint.pt", adapt_mod.CHECKPOINT_FORMAT)["agent"]
    assert agent_state["algo"] == method and agent_state["base_checksum"] == checksum
    if method == "policy_decorator":  # every training-env step counted, warm-up included
        assert agent_state["env_steps"] == sum(int(r["steps"]) for r in rows(ref / "episodes.csv"))


@pytest.mark.parametrize("method", sorted(AGENTS))
def test_warmup_is_the_unsteered_base_and_the_base_is_in_no_optimiser(method: str) -> None:
    base = tiny_base()
    agent = AGENTS[method][0](base, small_cfg(method), seed=0)
    obs = np_obs(np.random.default_rng(0), 4)
    a, extras = agent.act_with_extras(obs, torch.Generator().manual_seed(7))
    ref = base.sample({k: torch.as_tensor(v) for k, v in obs.items()},
                      torch.randn(4, 2, generator=torch.Generator().manual_seed(7)))
    np.testing.assert_array_equal(a, ref.numpy())
    np.testing.assert_array_equal(extras[BASE_ACTION], a)
    base_ids = {id(p) for p in base.parameters()}
    for opt in agent.optimizers():
        for group in opt.param_groups:
            assert not base_ids & {id(p) for p in group["params"]}
    agent.assert_base_unchanged()
    with torch.no_grad():  # a tampered base is detected
        next(base.parameters()).add_(1e-6)
    with pytest.raises(RuntimeError, match="base policy changed"):
        agent.assert_base_unchanged()


# ------------------------------------------------------------------------------------------ Policy Decorator
def test_progressive_schedule_is_exact_and_counts_every_env_step() -> None:
    h = 40
    assert [residual_probability(t, h) for t in (0, 1, 10, 39, 40, 41, 1000)] == [
        0.0, 1 / 40, 0.25, 39 / 40, 1.0, 1.0, 1.0]
    agent = PolicyDecoratorAgent(tiny_base(), small_cfg("policy_decorator", progressive_steps=h),
                                 seed=0)
    rng = np.random.default_rng(0)
    one = {k: v[0] for k, v in np_obs(rng, 1).items()}
    for t in range(50):
        assert agent.p == min(t / h, 1.0)
        gen = torch.Generator().manual_seed(t) if t < 5 else None  # warm-up steps count too
        agent.act_with_extras(one, gen)
    agent.act_with_extras(np_obs(rng, 7))  # a batch of 7 env steps
    assert agent.env_steps == 57
    state = agent.state_dict()
    other = PolicyDecoratorAgent(tiny_base(), small_cfg("policy_decorator", progressive_steps=h),
                                 seed=3)
    other.load_state_dict(state)
    assert other.env_steps == 57 and other.p == 1.0


def test_residual_bound_and_p_zero_executes_the_base_exactly() -> None:
    alpha = 0.1
    agent = PolicyDecoratorAgent(tiny_base(), small_cfg("policy_decorator"), seed=0)
    with torch.no_grad():  # a residual pushed hard against its bound
        agent.actor.mu.bias.fill_(5.0)
        agent.actor.log_std.bias.fill_(1.0)
    rng = np.random.default_rng(0)
    for scale in (1.0, 1e3, 1e6):
        obs = {k: v * (scale if k != "mask" else 1.0) for k, v in np_obs(rng, 512).items()}
        for explore in (False, True):
            agent.env_steps = 10**9  # p = 1: always applied
            a_base, res, a = agent.act_parts(obs, explore=explore)
            assert res.abs().max() <= alpha + 1e-7 and res.abs().max() > 0.09
            assert torch.equal(a, (a_base + res).clamp(-1, 1))
    agent.env_steps = 0  # p = 0: the base alone, bit for bit
    obs = np_obs(rng, 256)
    for _ in range(3):
        gen_state = agent.generator.get_state()
        a, extras = agent.act_with_extras(obs)
        agent.generator.set_state(gen_state)  # the same base noise, drawn first
        a_base = agent.act_base(obs)
        np.testing.assert_array_equal(a, a_base)
        np.testing.assert_array_equal(extras[BASE_ACTION], a_base)
        agent.env_steps = 0
    # p = 1/2: about half of the rows carry the residual
    agent.env_steps = 2500
    a_base, res, _ = agent.act_parts(np_obs(rng, 4000), explore=True)
    share = float((res.abs().sum(1) > 0).float().mean())
    assert abs(share - 0.5) < 0.04, share


@pytest.mark.parametrize("method", sorted(AGENTS))
def test_td_target_action_is_the_composite_policy_at_the_next_state(method: str) -> None:
    """a' = clip(a_base(s') + s_res r'): a fresh base sample at s' (w' ~ N(0, I)), then r' ~ pi(.|s')."""
    from socnav_mj.algos.residual import compose

    agent = AGENTS[method][0](tiny_base(), small_cfg(method, residual_scale=0.5), seed=0)
    rng = np.random.default_rng(0)
    rb = ReplayBuffer(64, N, extra_dims=agent.replay_extras)
    rb.add(np_obs(rng, 64), rng.uniform(-1, 1, (64, 2)), rng.normal(size=64), np_obs(rng, 64),
           np.zeros(64, bool), **{BASE_ACTION: rng.uniform(-1, 1, (64, 2))})
    batch = rb.sample(32, rng)
    state = agent.generator.get_state()
    a_next, logp = agent.target_action(batch)
    agent.generator.set_state(state)
    a_base = agent.sample_base(batch.next_obs)
    res, logp_ref = agent.residual(batch.next_obs)
    assert torch.equal(a_next, compose(a_base, res)) and torch.equal(logp, logp_ref)
    assert not torch.equal(a_next, res.clamp(-1, 1))  # the base action is part of it
