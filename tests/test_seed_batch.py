"""Seed-batched learners (socnav_mj.algos.seed_stack, `socnav-mj adapt --batch-seeds`): DSRL, residual
RL and Policy Decorator.

What is checked, and how close:
- a stacked gradient step of S agents equals S single `agent.update` steps: the same draws and
  maths, vmap's batched kernels round some products differently in the last bits, so the states agree
  to a max abs difference of 1e-4 after 4 steps (measured ~1e-5; Adam turns the rounding of a
  near-zero gradient into up to ~lr), every integer and RNG state exactly;
- a seed's numbers do not depend on which seeds share its steps (bit for bit), which is what keeps a
  resumed batched run exact when its seeds stopped at different points;
- a short batched `adapt` of 3 DSRL seeds (and of 2 Policy Decorator seeds) against the seeds run
  singly: every warm-up and base episode bit-identical, every learning-phase count (steps, updates,
  outcomes) identical, floats to 1e-4 relative, final parameters to 1e-3 abs (measured ~3e-5 after
  ~360 DSRL updates, ~1e-4 for Policy Decorator);
- a batched run whose seeds crash at different episodes resumes bit-identically.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from run_checks import agent_tensors, rows
from test_adapt import TINY, assert_same_run, tiny_base
from test_update_equivalence import SMALL, filled

from socnav_mj.algos.dsrl import DSRLAgent, DSRLConfig
from socnav_mj.algos.registry import get_method
from socnav_mj.algos.seed_stack import SeedGroup, StackedUpdate
from socnav_mj.pipeline import adapt as adapt_mod
from socnav_mj.pipeline.adapt import AdaptSettings, adapt, adapt_seed

SEEDS = [0, 1, 2]
#: log columns that are counts or flags (exact in a batched run) and the float ones (close)
EXACT_COLUMNS = {"episode", "env_seed", "success", "collision", "timeout", "steps", "violation_steps",
                 "phase", "total_steps", "updates"}


def state_diff(a: object, b: object, path: str = "") -> float:
    """Max abs difference of two nested states' float tensors; anything else must be equal."""
    if isinstance(a, torch.Tensor):
        assert isinstance(b, torch.Tensor) and a.shape == b.shape and a.dtype == b.dtype, path
        if a.is_floating_point():
            return float((a.double() - b.double()).abs().max()) if a.numel() else 0.0
        assert torch.equal(a, b), path
        return 0.0
    if isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), path
        return max([state_diff(a[k], b[k], f"{path}/{k}") for k in a], default=0.0)
    if isinstance(a, (list, tuple)):
        assert isinstance(b, (list, tuple)) and len(a) == len(b), path
        return max([state_diff(x, y, f"{path}/{i}") for i, (x, y) in enumerate(zip(a, b, strict=True))],
                   default=0.0)
    assert a == b, f"{path}: {a!r} != {b!r}"
    return 0.0


def agents_and_data(seeds: list[int], method: str = "dsrl", **cfg_kw: object
                    ) -> tuple[list, list, list]:
    """Agents of `method` (tiny sizes, one base), a filled replay and a sampling RNG per seed."""
    base = tiny_base()
    m = get_method(method, "adaptation")
    cfg = m.make_config(SMALL | cfg_kw)
    extras = None if method == "dsrl" else {"base_action": 2}
    return ([m.make_agent(cfg, s, base=base) for s in seeds], [filled(200, seed=s, extras=extras) for s in seeds],
            [np.random.default_rng(s) for s in seeds])


def test_a_sample_with_its_noise_given_is_the_generators_sample_bit_for_bit() -> None:
    """The stacked step draws each seed's noise first and hands it to `GaussianActor.sample`."""
    agent = DSRLAgent(tiny_base(), DSRLConfig.from_toml(**SMALL), seed=0)
    obs = filled(40).sample(32, np.random.default_rng(0)).obs
    want = agent.actor.sample(obs, torch.Generator().manual_seed(7))
    noise = torch.randn((32, agent.noise_dim), generator=torch.Generator().manual_seed(7))
    got = agent.actor.sample(obs, noise=noise)
    assert all(torch.equal(x, y) for x, y in zip(want, got, strict=True))
    other = agent.actor.sample(obs, noise=noise + 1.0)
    assert not torch.equal(other[0], want[0])  # the given noise is what it uses
    with pytest.raises(ValueError, match="deterministic"):
        agent.actor.sample(obs, deterministic=True, noise=noise)


CASES = {
    "dsrl": ("dsrl", {}),
    "dsrl_distill2_fraction_delay": ("dsrl", {"distill_steps": 2, "distill_actor_fraction": 0.5,
                                              "actor_delay": 2, "actor_starts": 1}),
    "dsrl_paper_box_clipped_grads": ("dsrl", {"noise_bound": 3.0, "clip_distill_noise": False,
                                              "max_grad_norm": 1.0}),
    "residual": ("residual", {}),
    "residual_fixed_alpha_clipped_grads": ("residual", {"autotune": False, "max_grad_norm": 1.0}),
    "policy_decorator": ("policy_decorator", {"progressive_steps": 3}),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_a_stacked_step_equals_single_steps(case: str) -> None:
    method, cfg_kw = CASES[case]
    single, replays, rngs = agents_and_data(SEEDS, method, **cfg_kw)
    stacked, _, rngs2 = agents_and_data(SEEDS, method, **cfg_kw)
    step = StackedUpdate()
    for _ in range(4):
        want = [a.update(rb.sample(32, g)) for a, rb, g in zip(single, replays, rngs, strict=True)]
        got = step(stacked, [rb.sample(32, g) for rb, g in zip(replays, rngs2, strict=True)])
        for w, g in zip(want, got, strict=True):
            assert w.keys() == g.keys()
            assert all(math.isclose(w[k], g[k], rel_tol=1e-4, abs_tol=1e-6) for k in w), (w, g)
    for a, b in zip(single, stacked, strict=True):
        assert state_diff(a.state_dict(), b.state_dict()) < 1e-4  # generators, counts: exact


@pytest.mark.parametrize("method", ["dsrl", "residual"])
def test_a_seeds_numbers_do_not_depend_on_the_seeds_beside_it(method: str) -> None:
    def seed0_after(group: list[int]) -> dict:
        kw = {"distill_actor_fraction": 0.25} if method == "dsrl" else {}
        agents, replays, rngs = agents_and_data(group, method, **kw)
        step = StackedUpdate()
        for _ in range(3):
            step(agents, [rb.sample(32, g) for rb, g in zip(replays, rngs, strict=True)])
        return agents[0].state_dict()

    alone, trio = seed0_after([0]), seed0_after([0, 1, 2])
    assert state_diff(alone, trio) == 0.0 and state_diff(seed0_after([0, 2]), trio) == 0.0


def settings(**kw: object) -> AdaptSettings:
    kw = {"episodes": 6} | kw
    return AdaptSettings(task="Corridor5KeepRight", robot="holonomic", overrides=dict(TINY),
                         checkpoint_every=2, traj_window=2, **kw)


@pytest.fixture(scope="module")
def batched(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One uninterrupted batched run of 3 seeds (holonomic, 6 episodes, updates from step 30)."""
    out = tmp_path_factory.mktemp("batched")
    result = adapt(settings(batch_seeds=True), SEEDS, out, progress=False, base=tiny_base())
    assert [r["episodes"] for r in result["runs"]] == [6, 6, 6] and min(r["updates"] for r in result["runs"]) > 30
    return out


def assert_close_to_single_runs(batched: Path, seeds: list[int], single_settings: AdaptSettings,
                                singles: Path) -> None:
    for s in seeds:
        single = singles / f"seed_{s}"
        adapt_seed(single_settings, s, single, progress=False, base=tiny_base())
        mine = batched / f"seed_{s}"
        assert rows(mine / "base_episodes.csv") == rows(single / "base_episodes.csv")
        got, want = rows(mine / "episodes.csv"), rows(single / "episodes.csv")
        assert len(got) == len(want) == single_settings.episodes
        for g, w in zip(got, want, strict=True):
            if w["phase"] == "warmup" or w["updates"] == "0":  # no gradient step yet: bit-identical
                assert g == w
            assert {k: g[k] for k in EXACT_COLUMNS} == {k: w[k] for k in EXACT_COLUMNS}
            for k in g.keys() - EXACT_COLUMNS:
                if w[k] != g[k]:
                    assert math.isclose(float(g[k]), float(w[k]), rel_tol=1e-4, abs_tol=1e-6), (s, k)
        a, b = agent_tensors(mine), agent_tensors(single)
        assert a.keys() == b.keys()
        assert state_diff(a, b) < 1e-3


def test_a_batched_run_matches_single_runs_of_its_seeds(batched: Path, tmp_path: Path) -> None:
    assert_close_to_single_runs(batched, SEEDS, settings(), tmp_path)


def test_a_batched_policy_decorator_run_matches_single_runs(tmp_path: Path) -> None:
    pd = {"method": "policy_decorator", "episodes": 4}
    adapt(settings(batch_seeds=True, **pd), [0, 1], tmp_path / "batched", progress=False,
          base=tiny_base())
    assert_close_to_single_runs(tmp_path / "batched", [0, 1], settings(**pd), tmp_path / "single")


def test_a_crashed_batched_run_resumes_exactly(batched: Path, tmp_path: Path) -> None:
    """The seeds die after 3, 5 and 4 episodes (checkpoints at 2, 4, 4): the resumed run restarts
    them at different points, so the stacked steps group other update counts than before."""
    folders = {s: tmp_path / f"seed_{s}" for s in SEEDS}
    crash = {0: 3, 1: 5, 2: 4}
    group = SeedGroup(StackedUpdate())
    with pytest.raises(adapt_mod._SimulatedCrash):
        group.run({s: (lambda update, s=s: adapt_seed(settings(batch_seeds=True), s, folders[s],
                                                      progress=False, base=tiny_base(),
                                                      crash_after=crash[s], update_fn=update))
                   for s in SEEDS})
    assert group.rounds > 0 and [len(rows(folders[s] / "episodes.csv")) for s in SEEDS] == [3, 5, 4]
    adapt(settings(batch_seeds=True), SEEDS, tmp_path, resume=True, progress=False, base=tiny_base())
    for s in SEEDS:
        assert_same_run(batched / f"seed_{s}", folders[s])


def test_batch_seeds_refuses_a_method_without_a_stacked_step(tmp_path: Path) -> None:
    dppo = settings(method="dppo", batch_seeds=True)
    dppo.overrides = {}
    with pytest.raises(ValueError, match="stacked"):
        adapt(dppo, SEEDS, tmp_path / "r", progress=False, base=tiny_base())
    s = settings(batch_seeds=True)
    s.overrides["update_order"] = "sac_core"
    with pytest.raises(ValueError, match="stacked"):
        adapt(s, SEEDS, tmp_path / "s", progress=False, base=tiny_base())
    assert not (tmp_path / "r").exists() and not (tmp_path / "s").exists()
