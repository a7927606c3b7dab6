"""The device path: `--device cpu|cuda|cuda:N|auto`, generators that stay on the CPU, checkpoints
that load on any device, the device recorded but not part of a resume's identity, and the opt-in
base-feature cache (same maths as re-encoding; only the encoder's rounding differs).

CUDA tests run where torch sees a GPU (benchmarks/gpu_check.sh runs them) and skip elsewhere."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from run_checks import agent_tensors, rows

from socnav_mj.algos.dsrl import BASE_COND, NEXT_BASE_COND, DSRLAgent, DSRLConfig
from socnav_mj.algos.replay import ReplayBuffer
from socnav_mj.algos.residual import ResidualAgent, ResidualConfig
from socnav_mj.algos.runtime import (
    DeviceError,
    check_device_spelling,
    resolve_device,
    tune_allocator,
)
from socnav_mj.diffusion import DiffusionConfig, DiffusionPolicy
from socnav_mj.nets import GraphEncoder
from socnav_mj.nets.noise import rand, randint, randn, randperm
from socnav_mj.pipeline import adapt as adapt_mod
from socnav_mj.pipeline.adapt import AdaptSettings, adapt_seed, load_agent

torch.set_num_threads(1)
N = 5
CUDA = torch.cuda.is_available()
needs_cuda = pytest.mark.skipif(not CUDA, reason="needs a CUDA GPU (run benchmarks/gpu_check.sh there)")
TINY = {"learning_starts": 30, "batch_size": 16, "hidden": [16, 16], "embed_dim": 8}


def tiny_base(seed: int = 0) -> DiffusionPolicy:
    torch.manual_seed(seed)
    enc = {"robot_dim": 5, "ped_dim": 4, "embed_dim": 8, "heads": 2, "num_layers": 1}
    return DiffusionPolicy(GraphEncoder(**enc), 16, DiffusionConfig(hidden_dim=32), encoder_config=enc)


def np_obs(rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    return {"robot": rng.normal(size=(n, 5)).astype(np.float32),
            "pedestrians": rng.normal(size=(n, N, 4)).astype(np.float32),
            "mask": (rng.random((n, N)) < 0.7).astype(np.float32)}


def settings(episodes: int = 3, **kw: object) -> AdaptSettings:
    return AdaptSettings(task="Corridor5KeepRight", robot="holonomic", episodes=episodes,
                         overrides=dict(TINY), checkpoint_every=1, traj_window=0, **kw)



# ---------------------------------------------------------------------------------------------------------
# device names
# ---------------------------------------------------------------------------------------------------------
def test_device_spelling_and_resolution() -> None:
    assert check_device_spelling(" CUDA:1 ") == "cuda:1" and check_device_spelling("Auto") == "auto"
    for bad in ("gpu", "cuda:x", "tpu", "cuda:", ""):
        with pytest.raises(DeviceError, match="use cpu, cuda, cuda:N or auto"):
            check_device_spelling(bad)
    assert resolve_device("cpu") == torch.device("cpu") and resolve_device(None).type == "cpu"
    assert resolve_device("auto") == (torch.device("cuda", 0) if CUDA else torch.device("cpu"))
    if not CUDA:
        with pytest.raises(DeviceError, match="asked for, but"):
            resolve_device("cuda")
    if CUDA:
        with pytest.raises(DeviceError, match="only"):
            resolve_device(f"cuda:{torch.cuda.device_count() + 3}")


def test_adapt_device_flag_parses_any_spelling_and_refuses_a_typo() -> None:
    parser = argparse.ArgumentParser(exit_on_error=False)
    adapt_mod.register(parser.add_subparsers(dest="command"))
    base = ["adapt", "--task", "Corridor5KeepRight", "--out", "x"]
    assert parser.parse_args(base).device == "cpu"  # the default: the committed results' device
    # cuda:3 parses on a machine without it (a cluster driver prepares commands for its workers)
    assert parser.parse_args([*base, "--device", "cuda:3"]).device == "cuda:3"
    with pytest.raises((SystemExit, argparse.ArgumentError)):
        parser.parse_args([*base, "--device", "gpu"])
    if not CUDA:  # ... but a run that would train on a missing GPU is refused before any work
        with pytest.raises(DeviceError):
            AdaptSettings(task="Corridor5KeepRight", device="cuda")


@pytest.mark.parametrize("command,required", [
    ("pretrain", ["--algo", "sac", "--steps", "10", "--out", "x"]),
    ("distill", ["--data", "d", "--steps", "10", "--out", "x"]),
    ("build-base", ["--algo", "qsm", "--out", "x"]),
])
def test_every_training_command_takes_a_device(command: str, required: list[str]) -> None:
    from socnav_mj.cli import build_parser

    parser = build_parser()
    assert parser.parse_args([command, *required]).device == "cpu"
    assert parser.parse_args([command, *required, "--device", "AUTO"]).device == "auto"
    with pytest.raises(SystemExit):
        parser.parse_args([command, *required, "--device", "gpu0"])


def test_pretrain_records_the_device_outside_its_identity() -> None:
    from socnav_mj.pipeline.pretrain import RunSpec, identity, make_config, run_record

    spec = RunSpec(algo="sac", steps=10, device="auto")
    record = run_record(spec, make_config("sac", {}), None)
    assert record["device"] == "auto" and "device" not in identity(record)
    if not CUDA:
        with pytest.raises(DeviceError):
            RunSpec(algo="sac", steps=10, device="cuda")


def test_generators_stay_on_the_cpu_and_draw_the_cpu_streams() -> None:
    gen = torch.Generator().manual_seed(3)
    want = torch.randn(4, 2, generator=torch.Generator().manual_seed(3))
    assert torch.equal(randn((4, 2), gen, "cpu"), want)
    g = lambda: torch.Generator().manual_seed(5)  # noqa: E731
    assert torch.equal(rand((3,), g(), "cpu"), torch.rand(3, generator=g()))
    assert torch.equal(randint(0, 9, (3,), g(), "cpu"), torch.randint(0, 9, (3,), generator=g()))
    assert torch.equal(randperm(7, g(), "cpu"), torch.randperm(7, generator=g()))
    agent = DSRLAgent(tiny_base(), DSRLConfig.from_toml(embed_dim=8, hidden=[16, 16]), seed=0)
    assert agent.generator.device.type == "cpu" and agent.core.generator is agent.generator


def test_allocator_tuning_is_available_on_linux_and_changes_no_number() -> None:
    import sys

    before = DSRLAgent(tiny_base(), DSRLConfig.from_toml(embed_dim=8, hidden=[16, 16]), seed=0)
    obs = np_obs(np.random.default_rng(0), 3)
    a0 = before.act_with_noise(obs, deterministic=True)[0]
    assert tune_allocator() is sys.platform.startswith("linux")
    try:
        assert np.array_equal(before.act_with_noise(obs, deterministic=True)[0], a0)
    finally:
        tune_allocator()


# ---------------------------------------------------------------------------------------------------------
# the device is recorded, not part of the identity; opt-in numerics are part of it when on
# ---------------------------------------------------------------------------------------------------------
def test_device_is_recorded_but_a_resume_may_change_it(tmp_path: Path) -> None:
    d = tmp_path / "seed_0"
    adapt_seed(settings(2, device="cpu"), 0, d, progress=False, base=tiny_base())
    config = json.loads((d / "config.json").read_text())
    assert config["device"] == "cpu" and config["settings"]["device"] == "cpu"
    assert "device" not in config["identity"] and "cache_base_features" not in config["identity"]
    # "auto" is another device setting (here it resolves to the same CPU): the run resumes
    out = adapt_seed(settings(3, device="auto"), 0, d, resume=True, progress=False, base=tiny_base())
    assert out["episodes"] == 3
    agent = load_agent(d, base=tiny_base(), device="cpu")
    assert next(agent.actor.parameters()).device.type == "cpu"


def test_cache_option_is_in_the_identity_only_when_on(tmp_path: Path) -> None:
    plain, cached = settings(), settings(cache_base_features=True)
    assert "cache_base_features" not in plain.identity()
    assert cached.identity()["cache_base_features"] is True
    with pytest.raises(ValueError, match="rollouts"):
        AdaptSettings(task="Corridor5KeepRight", method="dppo", cache_base_features=True).agent_options()


# ---------------------------------------------------------------------------------------------------------
# the base-feature cache: the same maths as re-encoding
# ---------------------------------------------------------------------------------------------------------
def filled(agent: DSRLAgent | ResidualAgent, n: int = 64, seed: int = 0) -> ReplayBuffer:
    """A replay with the agent's declared extras, filled as the adaptation loop fills it."""
    rng = np.random.default_rng(seed)
    rb = ReplayBuffer(n, N, extra_dims=agent.replay_extras)
    s, s2 = np_obs(rng, n), np_obs(rng, n)
    for i in range(n):
        o, o2 = {k: v[i] for k, v in s.items()}, {k: v[i] for k, v in s2.items()}
        extras = agent.transition_extras(o, o2)
        if "base_action" in agent.replay_extras:
            extras["base_action"] = rng.uniform(-1, 1, 2)
        rb.add(o, rng.uniform(-1, 1, 2), rng.normal(), o2, rng.random() < 0.1, **extras)
    return rb


def without_cache(batch):
    """The batch as a replay without the cache returns it (the update then encodes s and s')."""
    from dataclasses import replace

    return replace(batch, extras={k: v for k, v in batch.extras.items()
                                  if k not in (BASE_COND, NEXT_BASE_COND)})


@pytest.mark.parametrize("order", ["algorithm1", "sac_core"])
def test_cached_encodings_are_the_base_encodings_and_the_update_is_the_same_maths(order: str) -> None:
    cfg = DSRLConfig.from_toml(embed_dim=8, hidden=[32, 32], batch_size=32, update_order=order)
    cached = DSRLAgent(tiny_base(), cfg, seed=0, cache_base_features=True)
    plain = DSRLAgent(tiny_base(), cfg, seed=0)
    assert cached.replay_extras == {BASE_COND: 16, NEXT_BASE_COND: 16} and plain.replay_extras == {}
    rb = filled(cached)
    batch = rb.sample(32, np.random.default_rng(1))
    with torch.no_grad():
        enc_s, enc_s2 = cached.base.encode(batch.obs), cached.base.encode(batch.next_obs)
    # stored encodings are the base's, up to the rounding of a 2-row vs a 32-row product
    torch.testing.assert_close(batch.extras[BASE_COND], enc_s, rtol=0, atol=1e-5)
    torch.testing.assert_close(batch.extras[NEXT_BASE_COND], enc_s2, rtol=0, atol=1e-5)
    # with encodings equal to the ones the plain update computes, the updates agree bit for bit
    with torch.no_grad():
        if order == "algorithm1":  # the plain update encodes [s'; s] in one 2B-row call
            both = cached.base.encode({k: torch.cat([batch.next_obs[k], batch.obs[k]]) for k in batch.obs})
            exact = {NEXT_BASE_COND: both[:32], BASE_COND: both[32:]}
        else:
            exact = {BASE_COND: enc_s, NEXT_BASE_COND: enc_s2}
    batch.extras.update(exact)
    info_c, info_p = cached.update(batch), plain.update(without_cache(batch))
    assert info_c == info_p
    for a, b in zip(cached.state_dict()["core"]["actor"].values(),
                    plain.state_dict()["core"]["actor"].values(), strict=True):
        assert torch.equal(a, b)


def test_residual_target_decodes_from_the_cached_next_encoding() -> None:
    cfg = ResidualConfig.from_toml(embed_dim=8, hidden=[32, 32], batch_size=32)
    cached = ResidualAgent(tiny_base(), cfg, seed=0, cache_base_features=True)
    plain = ResidualAgent(tiny_base(), cfg, seed=0)
    assert set(cached.replay_extras) == {"base_action", BASE_COND, NEXT_BASE_COND}
    assert plain.replay_extras == {"base_action": 2} and plain.transition_extras({}, {}) == {}
    batch = filled(cached).sample(32, np.random.default_rng(1))
    with torch.no_grad():
        batch.extras[NEXT_BASE_COND] = cached.base.encode(batch.next_obs)
    assert cached.update(batch) == plain.update(without_cache(batch))


def test_adapt_with_the_cache_resumes_bit_identically(tmp_path: Path) -> None:
    ref, d = tmp_path / "ref" / "seed_0", tmp_path / "crash" / "seed_0"
    s = settings(3, cache_base_features=True)
    adapt_seed(s, 0, ref, progress=False, base=tiny_base())
    with pytest.raises(adapt_mod._SimulatedCrash):
        adapt_seed(s, 0, d, progress=False, base=tiny_base(), crash_after=2)
    adapt_seed(s, 0, d, resume=True, progress=False, base=tiny_base())
    a, b = agent_tensors(ref), agent_tensors(d)
    assert a.keys() == b.keys() and "/replay/extra.base_cond" in a
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert rows(ref / "episodes.csv") == rows(d / "episodes.csv")
    # and a plain resume of a cached run is refused (the numbers would change mid-run)
    from socnav_mj.pipeline.common import ConfigMismatchError

    with pytest.raises(ConfigMismatchError, match="cache_base_features"):
        adapt_seed(settings(4), 0, d, resume=True, progress=False, base=tiny_base())


# ---------------------------------------------------------------------------------------------------------
# CUDA (skipped without a GPU)
# ---------------------------------------------------------------------------------------------------------
@needs_cuda
@pytest.mark.parametrize("cls,cfg_cls", [(DSRLAgent, DSRLConfig), (ResidualAgent, ResidualConfig)])
def test_cuda_agent_acts_updates_and_its_checkpoint_loads_on_the_cpu(cls, cfg_cls) -> None:
    cfg = cfg_cls.from_toml(embed_dim=8, hidden=[32, 32], batch_size=32)
    gpu = cls(tiny_base(), cfg, seed=0, device="cuda", cache_base_features=True)
    assert next(gpu.actor.parameters()).is_cuda and gpu.base.ddim_t.is_cuda
    rb = filled(gpu)
    info = gpu.update(rb.sample(32, np.random.default_rng(1)))
    assert all(np.isfinite(v) for v in info.values())
    obs = np_obs(np.random.default_rng(2), 3)
    a = gpu.act(obs)
    assert isinstance(a, np.ndarray) and a.shape == (3, 2) and np.all(np.abs(a) <= 1.0 + 1e-6)
    cpu = cls(tiny_base(), cfg, seed=0, device="cpu")
    cpu.load_state_dict(gpu.state_dict())
    for p, q in zip(gpu.actor.parameters(), cpu.actor.parameters(), strict=True):
        assert torch.equal(p.detach().cpu(), q.detach())
    np.testing.assert_allclose(cpu.act(obs, deterministic=True), gpu.act(obs, deterministic=True),
                               atol=1e-4)


@needs_cuda
def test_cuda_dppo_explores_and_updates() -> None:
    from socnav_mj.algos.dppo import DPPOAgent, DPPOConfig, Rollouts
    from socnav_mj.algos.replay import obs_to_torch

    agent = DPPOAgent(tiny_base(), DPPOConfig.from_toml(hidden=[16, 16], embed_dim=8,
                                                        minibatch_size=8), seed=0, device="cuda")
    obs, _ = obs_to_torch(np_obs(np.random.default_rng(0), 16))
    _, chain, _ = agent.sample_chain({k: v.cuda() for k, v in obs.items()}, 1.0)
    end = torch.zeros(16)
    end[-1] = 1.0
    ro = Rollouts(obs=obs, chain=chain.cpu(), reward=torch.ones(16), next_obs=obs,
                  terminated=end.clone(), end=end)
    info = agent.update(ro)
    assert info["grad_steps"] > 0 and np.isfinite(info["critic_loss"])
    a, latents = agent.explore({k: v[0].numpy() for k, v in obs.items()})
    assert a.shape == (2,) and latents.shape[-1] == 2


@needs_cuda
def test_cuda_run_resumes_on_the_cpu(tmp_path: Path) -> None:
    d = tmp_path / "seed_0"
    adapt_seed(settings(2, device="cuda"), 0, d, progress=False, base=tiny_base())
    assert json.loads((d / "config.json").read_text())["device"].startswith("cuda:0")
    out = adapt_seed(settings(3, device="cpu"), 0, d, resume=True, progress=False, base=tiny_base())
    assert out["episodes"] == 3


@needs_cuda
def test_cuda_base_policy_acts_from_numpy() -> None:
    from socnav_mj.policies.base import DEFAULT_BASE, load_base_policy

    cpu, gpu = load_base_policy(DEFAULT_BASE), load_base_policy(DEFAULT_BASE, device="cuda")
    assert gpu.device.type == "cuda" and gpu.checksum() == cpu.checksum()
    obs = {k: v[0] for k, v in np_obs(np.random.default_rng(0), 1).items()}
    w = np.array([0.3, -0.2], np.float32)
    np.testing.assert_allclose(gpu.act(obs, noise=w), cpu.act(obs, noise=w), atol=1e-4)
