"""BasePolicy, the frozen decoder DSRL steers: a = DP(s, w) is a deterministic function of (obs, noise),
the noise matters, and nothing on the acting path can change the base's weights. Runs on a small
freshly initialised checkpoint (saved and loaded through load_base_policy) and, when it is present, on
the shipped multi-seed QSM base."""

from __future__ import annotations

from pathlib import Path

import gymnasium
import numpy as np
import pytest
import torch

import socnav_mj  # noqa: F401  (registers the env ids)
from socnav_mj.pipeline.collect import CollectSpec, _env_factory, collect, resolve_expert
from socnav_mj.pipeline.distill import DistillSpec, build_policy, distill
from socnav_mj.policies import BasePolicy, load_base_policy
from socnav_mj.policies.base import DEFAULT_BASE, shipped_base_path

torch.set_num_threads(1)


TINY = dict(embed_dim=8, hidden_dim=32, num_layers=2, batch=32, warmup=10, log_every=10, lr=2e-3)


def _tiny_checkpoint(path: Path) -> Path:
    """An untrained tiny base (weights only matter for the checksum tests)."""
    policy = build_policy(DistillSpec(steps=1, seed=3, **TINY))
    policy.save(path, {"kind": "test"})
    return path


def _tiny_trained(tmp: Path) -> Path:
    """A tiny base distilled for 100 steps from ORCA stand-in data: an untrained net's x0 saturates
    at the [-1, 1] corners for most noises, a trained one does not."""
    spec = CollectSpec(task="Circle15", robot="holonomic", num_pedestrians=5, episodes=16, num_envs=4)
    env = _env_factory(spec)()
    experts = [resolve_expert("ref:orca", env)]
    env.close()
    collect(experts, tmp / "data", spec, progress=False)
    distill([tmp / "data"], tmp / "run", DistillSpec(steps=100, **TINY), progress=False)
    return tmp / "run" / "base.pt"


@pytest.fixture(scope="module", params=["tiny", "shipped"])
def base(request, tmp_path_factory) -> BasePolicy:
    if request.param == "shipped":  # the multi-seed QSM base, or the provisional one until then
        return load_base_policy(shipped_base_path())
    return load_base_policy(_tiny_trained(tmp_path_factory.mktemp("base")))


@pytest.fixture(scope="module")
def observations() -> list[dict[str, np.ndarray]]:
    """Real observations from Square30 (30 slots) and Corridor5 (5 slots, mecanum)."""
    out = []
    for task, robot in (("Square30", "holonomic"), ("Corridor5", "mecanum")):
        env = gymnasium.make(f"socnav_mj/{task}-v0", robot=robot)
        obs, _ = env.reset(seed=1000)
        out.append(obs)
        for _ in range(3):
            obs, *_ = env.step(np.array([0.0, 0.5], np.float32))
            out.append(obs)
        env.close()
    return out


def test_same_obs_and_noise_give_the_same_action_bit_for_bit(base, observations) -> None:
    again = BasePolicy(base.policy)  # a second wrapper around the same frozen weights
    noises = np.random.default_rng(0).standard_normal((len(observations), 2)).astype(np.float32)
    for obs, w in zip(observations, noises, strict=True):
        a1, a2, a3 = base.act(obs, noise=w), base.act(obs, noise=w.copy()), again.act(obs, noise=w)
        assert a1.dtype == np.float32 and a1.shape == (2,)
        assert a1.tobytes() == a2.tobytes() == a3.tobytes()
        assert np.all(np.abs(a1) <= 1.0)


def test_different_noises_give_different_actions(base, observations) -> None:
    noises = np.random.default_rng(1).standard_normal((16, 2)).astype(np.float32)
    for obs in observations:
        actions = np.stack([base.act(obs, noise=w) for w in noises])
        assert len({a.tobytes() for a in actions}) == len(noises)


def test_batched_act_matches_single_calls(base, observations) -> None:
    obs = observations[0]
    noises = np.random.default_rng(2).standard_normal((8, 2)).astype(np.float32)
    batch = {k: np.repeat(v[None], 8, axis=0) for k, v in obs.items()}
    batched = base.act(batch, noise=noises)
    single = np.stack([base.act(obs, noise=w) for w in noises])
    np.testing.assert_allclose(batched, single, atol=1e-6)


def test_unsteered_act_uses_its_own_seeded_generator(base, observations) -> None:
    obs = observations[1]
    state = torch.get_rng_state()
    p1, p2 = BasePolicy(base.policy, seed=5), BasePolicy(base.policy, seed=5)
    s1 = [p1.act(obs) for _ in range(4)]
    s2 = [p2.act(obs) for _ in range(4)]
    assert all(a.tobytes() == b.tobytes() for a, b in zip(s1, s2, strict=True))
    assert len({a.tobytes() for a in s1}) == 4
    assert torch.equal(torch.get_rng_state(), state)  # the global RNG is not consumed


def test_acting_cannot_change_the_weights(base, observations) -> None:
    policy = base.policy
    before = base.checksum()
    assert policy.frozen and not policy.training
    assert all(not p.requires_grad for p in policy.parameters())
    rng = np.random.default_rng(3)
    with torch.enable_grad():
        for i in range(200):
            obs = observations[i % len(observations)]
            base.act(obs, noise=rng.standard_normal(2).astype(np.float32) * 3)
            base.act(obs)
        obs_t = {k: torch.as_tensor(v)[None] for k, v in observations[0].items()}
        out = base.act_torch(obs_t, torch.zeros(1, 2, requires_grad=True))
    assert not out.requires_grad and out.grad_fn is None
    assert all(p.grad is None for p in policy.parameters())
    policy.train()  # a parent module calling .train() must not unfreeze it
    assert not policy.training
    assert base.checksum() == before
    with pytest.raises(RuntimeError):  # no graph back to the weights, so no update is possible
        out.sum().backward()


def test_checksum_detects_a_changed_weight(tmp_path) -> None:
    base = load_base_policy(_tiny_checkpoint(tmp_path / "t.pt"))
    before = base.checksum()
    with torch.no_grad():
        next(base.policy.parameters()).view(-1)[0] += 1e-3
    assert base.checksum() != before


SHIPPED_BASES = [  # the paper's three base conditions (Sec. V-C 3); single-seed QSM: one model per expert seed
    ("base_qsm_multiseed.pt", 3), ("base_sac_multiseed.pt", 3),
    ("base_qsm_single.pt", 1), ("base_qsm_single_s1.pt", 1), ("base_qsm_single_s2.pt", 1),
    ("base_qsm_multiseed_mirror.pt", 3),  # the multi-seed QSM recipe + mirror augmentation (not in the paper)
]


def test_only_the_mirror_base_was_trained_on_mirrored_data() -> None:
    """The mirrored base differs from the paper-recipe one only by `--mirror` (same data, steps, seed)."""
    plain = load_base_policy(DEFAULT_BASE.with_name("base_qsm_multiseed.pt")).metadata
    mirrored = load_base_policy(DEFAULT_BASE.with_name("base_qsm_multiseed_mirror.pt")).metadata
    assert mirrored["spec"].pop("mirror") is True and "mirror" not in plain["spec"]
    assert mirrored["spec"] == plain["spec"]
    assert [d["sha256"] for d in mirrored["datasets"]] == [d["sha256"] for d in plain["datasets"]]
    assert mirrored["train_rows"] == 2 * plain["train_rows"]
    assert DEFAULT_BASE.name == "base_qsm_multiseed.pt"  # the default (and every DSRL result) stays the paper's


@pytest.mark.parametrize(("name", "n_experts"), SHIPPED_BASES)
def test_shipped_base_records_how_it_was_built(name: str, n_experts: int) -> None:
    path = DEFAULT_BASE.with_name(name)
    assert path.is_file(), f"{path} is not shipped (rebuild command: README, 'Base policy')"
    base = load_base_policy(path)
    meta = base.metadata
    assert meta["kind"] == "socnav_mj.base_policy" and meta["weights"] in ("ema", "raw")
    assert meta["datasets"] and all(d["sha256"] for d in meta["datasets"])
    assert path.stat().st_size < 5_000_000
    sidecar = path.with_suffix(".json")
    assert sidecar.is_file()
    import json

    info = json.loads(sidecar.read_text())
    assert info["checksum"] == base.checksum()
    assert info["rebuild_command"][:2] == ["socnav-mj", "build-base"]
    # the experts it was distilled from are shipped too (a rebuild needs no expert training), unchanged
    from socnav_mj.pipeline.build_base import from_portable
    from socnav_mj.pipeline.collect import sha256_file

    assert len(info["experts"]) == len(meta["datasets"]) == n_experts
    for expert in info["experts"]:
        assert not Path(expert["path"]).is_absolute(), "a shipped record must not name this machine's paths"
        expert_file = from_portable(expert["path"])  # "assets/policies/experts/..."
        assert expert_file.is_file(), f"{expert_file} is not shipped"
        assert sha256_file(expert_file) == expert["sha256"], f"{expert_file} differs from the expert it was built from"


def test_provisional_base_is_labelled_and_matches_its_record() -> None:
    from socnav_mj.policies.base import PROVISIONAL_BASE

    if not PROVISIONAL_BASE.is_file():
        pytest.skip("no provisional base shipped")
    import json

    base = load_base_policy(PROVISIONAL_BASE)
    info = json.loads(PROVISIONAL_BASE.with_suffix(".json").read_text())
    assert info["distill"]["checksum"] == base.checksum()
    assert "PROVISIONAL" in info["what"] and PROVISIONAL_BASE.stat().st_size < 5_000_000
    # its data came from the reference demonstrator, and the checkpoint's own metadata says so
    datasets = base.metadata["datasets"]
    assert {d["task"] for d in datasets} == {"Square30", "Corridor5", "Circle15"}
    experts = [e for d in datasets for e in d["experts"]]
    assert experts and all(e["kind"] == "reference" and e["algo"] == "orca_il" for e in experts)
    if not DEFAULT_BASE.is_file():
        with pytest.warns(UserWarning, match="provisional"):
            assert load_base_policy().checksum() == base.checksum()
