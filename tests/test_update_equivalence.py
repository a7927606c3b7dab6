"""The learners' numbers are those of the recorded reference: short deterministic update sequences of
DSRL (both update orders and the distillation variants), residual RL, Policy Decorator, DPPO, the SAC
and QSM experts, the diffusion decoder, and two whole tiny `adapt` runs, hashed bit for bit.

Why: the learners are made faster (cached base features, fused critic heads, fewer encoder passes)
under the rule that every number stays what it was wherever the maths is unchanged, and the shipped
results are exact reproductions. The digests in tests/data/update_golden.json were recorded from the
code before those changes (`python tests/test_update_equivalence.py --record` rewrites them; never
do that to make this test pass). A digest is exact only for the floating-point kernels it was
recorded with (torch version and CPU capability, stored with it); on another platform the test
compares the recorded float summaries with a relative tolerance of 1e-4 instead.
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from run_checks import TIMING

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = ROOT / "tests" / "data" / "update_golden.json"
N = 5
#: replay columns every version of the buffer stores (a later version may add cached ones)
REPLAY_KEYS = ("obs.", "next_obs.", "action", "reward", "terminated", "extra.base_action")


def platform_key() -> str:
    """The kernels a digest is exact for: torch version and the CPU instruction set it dispatches."""
    return f"torch {torch.__version__}, cpu {torch.backends.cpu.get_cpu_capability()}"


class Digest:
    """SHA-256 over named tensors and floats (exact), plus float summaries (for other platforms)."""

    def __init__(self) -> None:
        self.h = hashlib.sha256()
        self.summary: dict[str, float] = {}

    def tensor(self, name: str, t: torch.Tensor) -> None:
        t = t.detach().cpu().contiguous()
        self.h.update(f"{name}|{t.dtype}|{tuple(t.shape)}|".encode())
        self.h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
        if t.is_floating_point() and t.numel():  # summed per 3 path levels: a small file
            group = "/".join(name.split("/")[:3])
            self.summary[group] = self.summary.get(group, 0.0) + float(t.double().abs().sum())

    def tree(self, prefix: str, obj: Any) -> None:
        if isinstance(obj, torch.Tensor):
            self.tensor(prefix, obj)
        elif isinstance(obj, np.ndarray):
            self.tensor(prefix, torch.from_numpy(np.ascontiguousarray(obj)))
        elif isinstance(obj, dict):
            for k in sorted(obj, key=str):
                self.tree(f"{prefix}/{k}", obj[k])
        elif isinstance(obj, (list, tuple)):
            for i, v in enumerate(obj):
                self.tree(f"{prefix}/{i}", v)
        elif isinstance(obj, float):
            self.h.update(f"{prefix}={obj.hex()}|".encode())
            if math.isfinite(obj):
                self.summary[prefix] = obj
        else:
            self.h.update(f"{prefix}={obj!r}|".encode())

    def result(self) -> dict[str, Any]:
        return {"sha256": self.h.hexdigest(), "summary": self.summary}


# ---------------------------------------------------------------------------------------------------------
# fixtures of the scenarios (tiny, deterministic)
# ---------------------------------------------------------------------------------------------------------
def tiny_base(seed: int = 0, hidden: int = 32):
    from socnav_mj.diffusion import DiffusionConfig, DiffusionPolicy
    from socnav_mj.nets import GraphEncoder

    torch.manual_seed(seed)
    enc = {"robot_dim": 5, "ped_dim": 4, "embed_dim": 8, "heads": 2, "num_layers": 1}
    return DiffusionPolicy(GraphEncoder(**enc), 16, DiffusionConfig(hidden_dim=hidden),
                           encoder_config=enc)


def np_obs(rng: np.random.Generator, n: int, slots: int = N) -> dict[str, np.ndarray]:
    return {"robot": rng.normal(size=(n, 5)).astype(np.float32),
            "pedestrians": rng.normal(size=(n, slots, 4)).astype(np.float32),
            "mask": (rng.random((n, slots)) < 0.7).astype(np.float32)}


def filled(n: int = 200, seed: int = 0, slots: int = N, extras: dict | None = None):
    from socnav_mj.algos.replay import ReplayBuffer

    rng = np.random.default_rng(seed)
    rb = ReplayBuffer(n, slots, extra_dims={k: 2 for k in extras or {}})
    kw = {k: rng.uniform(-1, 1, (n, 2)) for k in extras or {}}
    rb.add(np_obs(rng, n, slots), rng.uniform(-1, 1, (n, 2)), rng.normal(size=n),
           np_obs(rng, n, slots), rng.random(n) < 0.1, **kw)
    return rb


SMALL = {"embed_dim": 8, "hidden": [32, 32], "batch_size": 32}


def run_replay_agent(agent: Any, rb: Any, updates: int, batch: int, d: Digest) -> None:
    """`updates` gradient steps on minibatches drawn as the adaptation loop draws them, then the
    agent's acting on a batch and on one observation; everything into the digest."""
    rng = np.random.default_rng(1)
    for i in range(updates):
        info = agent.update(rb.sample(batch, rng))
        d.tree(f"info{i}", {k: float(v) for k, v in info.items()})
    d.tree("state", agent.state_dict())
    obs = np_obs(np.random.default_rng(2), 3, rb.n_peds)
    one = {k: v[0] for k, v in obs.items()}
    if hasattr(agent, "act_with_noise"):
        d.tree("act_with_noise", [agent.act_with_noise(obs), agent.act_with_noise(one),
                                  agent.act_with_noise(obs, deterministic=True)])
    if hasattr(agent, "act_with_extras"):
        d.tree("act_with_extras", [agent.act_with_extras(obs), agent.act_with_extras(one)])
    if hasattr(agent, "act_base"):
        d.tree("act_base", [agent.act_base(obs), agent.act_base(one, torch.Generator().manual_seed(5))])
    d.tree("act", agent.act(obs))
    d.tree("state_after_acting", agent.state_dict())


def scenario_dsrl(**cfg_kw: Any) -> Callable[[Digest], None]:
    def run(d: Digest) -> None:
        from socnav_mj.algos.dsrl import DSRLAgent, DSRLConfig

        agent = DSRLAgent(tiny_base(), DSRLConfig.from_toml(**(SMALL | cfg_kw)), seed=0)
        run_replay_agent(agent, filled(), 6, 32, d)
    return run


def scenario_dsrl_shipped(d: Digest) -> None:
    """The real sizes (embed 32, MLP 256, batch 256, DDIM 256x3) on the shipped base: the kernels a
    real run uses, which tiny sizes may not reach."""
    from socnav_mj.algos.dsrl import DSRLAgent, DSRLConfig
    from socnav_mj.policies.base import DEFAULT_BASE, load_base_policy

    agent = DSRLAgent(load_base_policy(DEFAULT_BASE), DSRLConfig.from_toml(), seed=3)
    run_replay_agent(agent, filled(600, seed=4), 2, 256, d)


def scenario_residual(method: str, **cfg_kw: Any) -> Callable[[Digest], None]:
    def run(d: Digest) -> None:
        from socnav_mj.algos.registry import get_method

        m = get_method(method, "adaptation")
        agent = m.make_agent(m.make_config(SMALL | cfg_kw), 0, base=tiny_base())
        run_replay_agent(agent, filled(extras={"base_action": 2}), 6, 32, d)
    return run


def scenario_dppo(d: Digest) -> None:
    from socnav_mj.algos.dppo import DPPOAgent, DPPOConfig, Rollouts
    from socnav_mj.algos.replay import obs_to_torch

    cfg = DPPOConfig.from_toml(hidden=[32, 32], embed_dim=8, minibatch_size=16, update_epochs=2,
                               critic_warmup_updates=0)
    agent = DPPOAgent(tiny_base(), cfg, seed=0)
    rng = np.random.default_rng(0)
    n = 40
    obs, _ = obs_to_torch(np_obs(rng, n))
    nxt, _ = obs_to_torch(np_obs(rng, n))
    _, chain, _ = agent.sample_chain(obs, cfg.eta)
    end = torch.zeros(n)
    end[[19, 39]] = 1.0
    ro = Rollouts(obs=obs, chain=chain, reward=torch.as_tensor(rng.normal(size=n), dtype=torch.float32),
                  next_obs=nxt, terminated=end.clone(), end=end)
    for i in range(2):
        d.tree(f"info{i}", agent.update(ro))
    d.tree("state", agent.state_dict())
    o = np_obs(np.random.default_rng(2), 3)
    d.tree("explore", agent.explore({k: v[0] for k, v in o.items()}))
    d.tree("act", [agent.act(o), agent.act(o, deterministic=False)])


def scenario_sac(separate: bool) -> Callable[[Digest], None]:
    def run(d: Digest) -> None:
        from socnav_mj.algos.sac import SACAgent, SACConfig

        cfg = SACConfig.from_toml(**SMALL, separate_critic_encoders=separate)
        run_replay_agent(SACAgent(cfg, seed=0), filled(), 5, 32, d)
    return run


def scenario_qsm(d: Digest) -> None:
    from socnav_mj.algos.qsm import QSMAgent, QSMConfig

    cfg = QSMConfig.from_toml(embed_dim=8, actor_hidden=[32, 32], critic_hidden=[32, 32],
                              batch_size=32)
    run_replay_agent(QSMAgent(cfg, seed=0), filled(), 4, 32, d)


def scenario_diffusion(d: Digest) -> None:
    base = tiny_base(hidden=64)
    rng = np.random.default_rng(0)
    from socnav_mj.algos.replay import obs_to_torch

    obs, _ = obs_to_torch(np_obs(rng, 64))
    one = {k: v[:1] for k, v in obs.items()}
    gen = torch.Generator().manual_seed(0)
    w = torch.randn(64, 2, generator=gen)
    d.tree("sample", [base.sample(obs, noise=w), base.sample(one, noise=w[:1]),
                      base.sample(one, generator=gen), base.sample_chain(obs, noise=w)])
    d.tree("with_logprob", list(base.sample_with_logprob(obs, w, eta=1.0, generator=gen)))
    chain = base.sample_with_logprob(obs, w, eta=1.0, generator=gen)[1]
    d.tree("chain_logprob", base.chain_logprob(obs, chain, eta=1.0))
    loss = base.loss(obs, torch.rand(64, 2, generator=gen) * 2 - 1, generator=gen)
    loss.backward()
    d.tree("loss", float(loss.detach()))
    d.tree("grads", {n: p.grad for n, p in base.named_parameters() if p.grad is not None})
    frozen = tiny_base(hidden=64).freeze()
    d.tree("frozen_b1", [frozen.sample(one, noise=w[:1]), frozen.decode(frozen.encode(obs), w)])


def scenario_adapt(method: str) -> Callable[[Digest], None]:
    def run(d: Digest) -> None:
        from socnav_mj.pipeline import adapt as adapt_mod
        from socnav_mj.pipeline.adapt import AdaptSettings, adapt_seed
        from socnav_mj.pipeline.common import load_checkpoint

        tiny = {"learning_starts": 30, "batch_size": 16, "hidden": [16, 16], "embed_dim": 8}
        s = AdaptSettings(task="Corridor5KeepRight", method=method, robot="holonomic", episodes=4,
                          overrides=tiny, checkpoint_every=2, traj_window=1)
        with tempfile.TemporaryDirectory() as tmp:
            run_dir = Path(tmp) / "seed_0"
            adapt_seed(s, 0, run_dir, progress=False, base=tiny_base())
            state = load_checkpoint(run_dir / "checkpoint.pt", adapt_mod.CHECKPOINT_FORMAT)
            for name in ("episodes.csv", "base_episodes.csv"):
                with open(run_dir / name, newline="") as f:
                    d.tree(name, [[v for k, v in r.items() if k not in TIMING]
                                  for r in csv.DictReader(f)])
        d.tree("agent", state["agent"])
        d.tree("replay", {k: v for k, v in state["replay"].items() if k.startswith(REPLAY_KEYS)})
        loop = {k: v for k, v in state["loop"].items() if k != "timers"}
        loop["rng"] = {k: v for k, v in loop["rng"].items() if k != "python"}  # seeded by the OS
        d.tree("loop", loop)
    return run


SCENARIOS: dict[str, Callable[[Digest], None]] = {
    "dsrl_algorithm1": scenario_dsrl(),
    "dsrl_sac_core": scenario_dsrl(update_order="sac_core"),
    "dsrl_distill2_actor_fraction_delay2": scenario_dsrl(distill_steps=2, distill_actor_fraction=0.5,
                                                         actor_delay=2, actor_starts=1),
    "dsrl_paper_box_unclipped": scenario_dsrl(noise_bound=3.0, clip_distill_noise=False),
    "dsrl_shipped_base_full_size": scenario_dsrl_shipped,
    "residual": scenario_residual("residual"),
    "policy_decorator": scenario_residual("policy_decorator", progressive_steps=3),
    "dppo": scenario_dppo,
    "sac_shared_encoder": scenario_sac(False),
    "sac_separate_encoders": scenario_sac(True),
    "qsm": scenario_qsm,
    "diffusion": scenario_diffusion,
    "adapt_dsrl": scenario_adapt("dsrl"),
    "adapt_residual": scenario_adapt("residual"),
}


def compute(name: str) -> dict[str, Any]:
    torch.set_num_threads(1)
    d = Digest()
    with torch.random.fork_rng(devices=[]):
        SCENARIOS[name](d)
    return d.result()


def _golden() -> dict[str, Any]:
    if not GOLDEN.is_file():
        pytest.fail(f"{GOLDEN.relative_to(ROOT)} is missing (it is recorded once, from the reference code)")
    return json.loads(GOLDEN.read_text())


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_numbers_equal_the_recorded_reference(name: str) -> None:
    golden = _golden()
    if name not in golden["scenarios"]:
        pytest.fail(f"scenario {name!r} has no recorded digest")
    want = golden["scenarios"][name]
    got = compute(name)
    if golden["platform"] == platform_key():
        assert got["sha256"] == want["sha256"], (
            f"{name}: the numbers changed (platform {platform_key()}); first differing summaries: "
            + ", ".join(f"{k}: {want['summary'][k]!r} -> {got['summary'].get(k)!r}"
                        for k in want["summary"] if got["summary"].get(k) != want["summary"][k])[:800])
        return
    # another CPU instruction set or torch: last-bit differences are expected, not algorithmic ones
    assert got["summary"].keys() == want["summary"].keys()
    for k, v in want["summary"].items():
        assert math.isclose(got["summary"][k], v, rel_tol=1e-4, abs_tol=1e-6), f"{name}: {k}"


def record() -> None:
    """Rewrite the golden file from the code as it is (done once, before the speed-ups)."""
    out = {"platform": platform_key(), "scenarios": {}}
    for name in SCENARIOS:
        out["scenarios"][name] = compute(name)
        print(name, out["scenarios"][name]["sha256"], flush=True)
    GOLDEN.write_text(json.dumps(out, indent=0, sort_keys=True) + "\n")


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    if sys.argv[1:] != ["--record"]:
        raise SystemExit("usage: python tests/test_update_equivalence.py --record")
    record()
