"""One override syntax, one method registry, checked values, seed namespaces and the DSRL presets.

Every command builds its method config the same way (baselines/<method>.toml, then `--preset NAME`,
then `--set key=value`), so these tests go through the shared pieces and through the commands.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import pytest
import torch

from socnav_mj.algos import hparams, registry
from socnav_mj.algos.dsrl import DSRLConfig
from socnav_mj.algos.hparams import HParamError, parse_set
from socnav_mj.algos.qsm import QSMConfig
from socnav_mj.algos.sac import SACConfig
from socnav_mj.cli import main
from socnav_mj.eval import suites
from socnav_mj.pipeline.common import ConfigMismatchError
from socnav_mj.pipeline.distill import DistillSpec

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = {"sac": SACConfig, "qsm": QSMConfig, "dsrl": DSRLConfig}


# ---- override syntax -----------------------------------------------------------------------------
def test_set_values_are_toml_and_bare_words_are_strings() -> None:
    assert parse_set("hidden=[64, 64]") == ("hidden", [64, 64])
    assert parse_set(" utd = 0.5 ") == ("utd", 0.5)
    assert parse_set("autotune=false") == ("autotune", False)
    assert parse_set('update_order="sac_core"') == ("update_order", "sac_core")
    assert parse_set("update_order=sac_core") == ("update_order", "sac_core")
    with pytest.raises(HParamError, match="not key=value"):
        parse_set("utd")


def test_unknown_key_names_the_key_and_lists_the_allowed_keys() -> None:
    with pytest.raises(
        HParamError, match=r"unknown dsrl hyperparameter 'utdd' \(allowed: \[.*'utd'"
    ):
        DSRLConfig.from_toml(utdd=1.0)


@pytest.mark.parametrize("name, key, value, expected", [
    ("dsrl", "utd", "abc", "float"),
    ("dsrl", "batch_size", 3.5, "int"),
    ("dsrl", "autotune", 1, "bool"),
    ("sac", "hidden", [8, "x"], "list[int]"),
    ("qsm", "beta_schedule", 3, "str"),
])  # fmt: skip
def test_wrong_type_names_key_expected_type_and_value(
    name: str, key: str, value: object, expected: str
) -> None:
    with pytest.raises(HParamError) as e:
        CONFIGS[name].from_toml(**{key: value})
    msg = str(e.value)
    assert key in msg and f"expected {expected}" in msg and repr(value) in msg, msg


def test_commands_refuse_a_bad_set_before_any_work(tmp_path: Path, capsys) -> None:
    out = tmp_path / "run"
    adapt = [
        "adapt",
        "--task",
        "Corridor5KeepRight",
        "--robot",
        "holonomic",
        "--episodes",
        "2",
        "--out",
        str(out),
        "--no-progress",
    ]
    assert main([*adapt, "--set", "utd=abc"]) == 2
    err = capsys.readouterr().err
    assert "utd = 'abc': expected float" in err and "Traceback" not in err
    assert main([*adapt, "--set", "utdd=1"]) == 2
    assert "unknown dsrl hyperparameter 'utdd' (allowed: [" in capsys.readouterr().err
    assert main([*adapt, "--set", "gamma=1.5"]) == 2
    assert "gamma = 1.5 is not allowed: must be in (0, 1]" in capsys.readouterr().err
    pretrain = ["pretrain", "--algo", "sac", "--steps", "10", "--out", str(out), "--no-progress"]
    assert main([*pretrain, "--set", "batch_size=abc"]) == 2
    assert "batch_size = 'abc': expected int" in capsys.readouterr().err
    assert main([*pretrain, "--override", "batchsize=3"]) == 2  # the deprecated alias, same checks
    assert "unknown sac hyperparameter 'batchsize'" in capsys.readouterr().err
    assert main([*pretrain, "--set", "tau=0"]) == 2
    assert "tau = 0.0 is not allowed: must be in (0, 1]" in capsys.readouterr().err
    distill = [
        "distill",
        "--data",
        str(tmp_path / "none.npz"),
        "--out",
        str(out),
        "--steps",
        "5",
        "--no-progress",
    ]
    assert main([*distill, "--set", "ema_max=1.5"]) == 2
    assert "ema_max = 1.5 is not allowed: must be in [0, 1)" in capsys.readouterr().err
    assert not out.exists()


def test_pretrain_set_and_override_are_one_option() -> None:
    from socnav_mj.cli import build_parser

    parser = build_parser()
    a = parser.parse_args(
        [
            "pretrain",
            "--algo",
            "qsm",
            "--steps",
            "5",
            "--out",
            "x",
            "--set",
            "m_q=5",
            "--override",
            "tau=0.01",
            "--preset",
            "p",
        ]
    )
    assert a.set == ["m_q=5", "tau=0.01"] and a.preset == "p"


# ---- range checks --------------------------------------------------------------------------------
@pytest.mark.parametrize("name, key, value, allowed", [
    ("dsrl", "batch_size", 0, ">= 1"),
    ("dsrl", "gamma", 0.0, "in (0, 1]"),
    ("dsrl", "gamma", 1.01, "in (0, 1]"),
    ("dsrl", "tau", 0.0, "in (0, 1]"),
    ("dsrl", "actor_lr", -3e-4, "> 0"),
    ("dsrl", "critic_lr", math.inf, "finite"),
    ("dsrl", "noise_critic_lr", math.nan, "finite"),
    ("dsrl", "utd", 0.0, "> 0"),
    ("dsrl", "update_schedule", "hourly", "one of ['step', 'episode']"),
    ("dsrl", "noise_bound", 0.0, "> 0"),
    ("dsrl", "distill_actor_fraction", 1.5, "in [0, 1]"),
    ("dsrl", "buffer_size", 100, ">= batch_size = 256"),
    ("dsrl", "hidden", [], "non-empty list"),
    ("sac", "tau", 2.0, "in (0, 1]"),
    ("sac", "target_entropy", "automatic", "one of ['auto']"),
    ("sac", "log_std_max", -30.0, "> log_std_min = -20.0"),
    ("sac", "train_freq", 0, ">= 1"),
    ("qsm", "beta_schedule", "linear", "one of ['cosine', 'vp']"),
    ("qsm", "diffusion_steps", 0, ">= 1"),
    ("qsm", "m_q", 0.0, "> 0"),
    ("qsm", "progress_shaping", -0.1, ">= 0"),
])  # fmt: skip
def test_out_of_range_names_key_value_and_allowed_range(
    name: str, key: str, value: object, allowed: str
) -> None:
    with pytest.raises(HParamError) as e:
        CONFIGS[name].from_toml(**{key: value})
    msg = str(e.value)
    assert f"{key} = " in msg and allowed in msg, msg
    assert "--set" in msg  # where the value came from


@pytest.mark.parametrize("kw, allowed", [
    ({"batch": 0}, "batch = 0 is not allowed: must be >= 1"),
    ({"lr": 0.0}, "lr = 0.0 is not allowed: must be > 0"),
    ({"betas": (0.9, 1.0)}, "every element in [0, 1)"),
    ({"val_fraction": 0.5}, "val_fraction = 0.5 is not allowed: must be in [0, 0.5)"),
    ({"warmup": -1}, "warmup = -1 is not allowed: must be >= 0"),
    ({"embed_dim": 32.0}, "embed_dim = 32.0: expected int"),
])  # fmt: skip
def test_distill_spec_checks_types_and_ranges(kw: dict, allowed: str) -> None:
    with pytest.raises(HParamError) as e:
        DistillSpec(steps=10, **kw)
    assert allowed in str(e.value) and str(e.value).startswith(next(iter(kw)))
    assert DistillSpec(steps=10, betas=[0.9, 0.99]).betas == (0.9, 0.99)


def _baselines_copy(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, name: str, old: str, new: str
) -> Path:
    for f in (ROOT / "baselines").glob("*.toml"):
        (tmp_path / f.name).write_text(f.read_text())
    path = tmp_path / f"{name}.toml"
    text = path.read_text()
    assert old in text
    path.write_text(text.replace(old, new, 1))
    monkeypatch.setattr(hparams, "baselines_dir", lambda: tmp_path)
    return path


@pytest.mark.parametrize("name, old, new, message", [
    ("dsrl", "batch_size = 256 ", 'batch_size = "256" ', "batch_size = '256': expected int"),
    ("sac", "gamma = 0.974 ", "gamma = 1.5 ", "gamma = 1.5 is not allowed: must be in (0, 1]"),
    ("qsm", "penultimate_norm = false", "penultimate_norm = 0",
     "penultimate_norm = 0: expected bool"),
])  # fmt: skip
def test_a_bad_value_in_a_baselines_toml_is_refused_at_load(
    tmp_path: Path, monkeypatch, name: str, old: str, new: str, message: str
) -> None:
    path = _baselines_copy(tmp_path, monkeypatch, name, old, new)
    with pytest.raises(HParamError) as e:
        CONFIGS[name].from_toml()
    assert str(e.value).startswith(str(path)) and message in str(e.value)


# ---- the registry --------------------------------------------------------------------------------
def test_one_registry_behind_pretrain_adapt_and_hparams() -> None:
    from socnav_mj.pipeline import adapt, pretrain

    assert {"qsm", "sac"} <= set(pretrain.ALGOS) and sorted(pretrain.ALGOS) == registry.method_names(
        "expert")
    # adapt lists every registered adaptation method (the loop refuses those it cannot feed)
    assert "dsrl" in adapt.METHODS and sorted(adapt.METHODS) == registry.method_names("adaptation")
    assert not set(pretrain.ALGOS) & set(adapt.METHODS)
    for name, (agent_cls, cfg_cls) in pretrain.ALGOS.items():
        m = registry.get_method(name)
        assert (m.agent_cls(), m.config_cls(), m.toml, m.learns_from) == (
            agent_cls,
            cfg_cls,
            name,
            "replay",
        )
    dsrl = registry.get_method("dsrl", "adaptation")
    assert dsrl.config_cls() is DSRLConfig and dsrl.needs_base and dsrl.learns_from == "replay"
    assert dsrl.presets() == ["paper_box"]
    assert adapt.METHODS["dsrl"]().config_cls is DSRLConfig
    # hparams' schema is the registry's: the DSRL file is now checked for missing keys as well
    assert hparams._schema_keys("dsrl") == {f.name for f in dataclasses.fields(DSRLConfig)}
    with pytest.raises(
        HParamError, match=r"unknown expert method 'dsrl'; choose one of \['qsm', 'sac'\]"
    ):
        registry.get_method("dsrl", "expert")
    with pytest.raises(ValueError, match="learns_from"):
        registry.Method("x", "a:B", "a:C", "x", learns_from="online", role="expert")


def test_adapt_refuses_a_rollouts_method_whose_agent_cannot_learn_from_rollouts(tmp_path: Path, monkeypatch) -> None:
    from socnav_mj.pipeline.adapt import AdaptSettings, adapt_seed

    fake = registry.Method(
        "dppo",
        "socnav_mj.algos.dsrl:DSRLConfig",
        "socnav_mj.algos.dsrl:DSRLAgent",
        "dsrl",
        learns_from="rollouts",
        role="adaptation",
        needs_base=True,
    )
    monkeypatch.setitem(registry.METHODS, "dppo", fake)
    settings = AdaptSettings(
        task="Corridor5KeepRight", method="dppo", robot="holonomic", episodes=1
    )
    # registered as a rollouts method, but its agent has no explore()/update() for rollouts:
    # refused by name before any folder exists
    with pytest.raises(ValueError, match="DSRLAgent cannot learn from rollouts: it has no agent.explore"):
        adapt_seed(settings, 0, tmp_path / "seed_0", progress=False)
    assert not (tmp_path / "seed_0").exists()
    # the command line sees the registered method too, and refuses it the same way
    assert (
        main(
            [
                "adapt",
                "--task",
                "Corridor5KeepRight",
                "--method",
                "dppo",
                "--episodes",
                "1",
                "--out",
                str(tmp_path / "cli"),
                "--no-progress",
            ]
        )
        == 2
    )
    assert not (tmp_path / "cli").exists()


# ---- seed namespaces -----------------------------------------------------------------------------
def _span(f, max_seed: int, stride: int) -> tuple[int, int]:
    return f(0, 0), f(max_seed, stride - 1)


def test_seed_formulas_keep_their_numbers() -> None:
    from socnav_mj.pipeline import adapt, collect, pretrain

    for s, k in ((0, 0), (2, 7), (5, 4999)):
        assert (
            suites.pretrain_episode_seed(s, k)
            == 2000 + s * 1_000_000 + k
            == pretrain.train_episode_seed(s, k)
        )
        assert suites.adapt_episode_seed(s, k) == 2000 + 100_000 * s + k == adapt.train_seed(s, k)
        assert (
            suites.collect_episode_seed(s, k)
            == 1_000_000_000 + s * 1_000_000 + k
            == collect.collect_seed(s, k)
        )
    assert suites.base_noise_seed(2005) == 1_000_002_012
    g = adapt.base_noise(2005)
    assert torch.equal(
        torch.randn(3, generator=g),
        torch.randn(3, generator=torch.Generator().manual_seed(1_000_002_012)),
    )
    assert pretrain.EVAL_GENERATOR_SEED == 12345
    assert (suites.DISTILL_LOSS_SEED_OFFSET, suites.DISTILL_VAL_SEED_OFFSET) == (1, 7919)


def test_seed_namespaces_are_disjoint_over_their_stated_ranges() -> None:
    spans = {
        "pretrain": _span(
            suites.pretrain_episode_seed, suites.PRETRAIN_MAX_SEED, suites.PRETRAIN_SEED_STRIDE
        ),
        "adapt": _span(suites.adapt_episode_seed, suites.ADAPT_MAX_SEED, suites.ADAPT_SEED_STRIDE),
        "collect": _span(
            suites.collect_episode_seed, suites.COLLECT_MAX_SEED, suites.COLLECT_SEED_STRIDE
        ),
    }
    evaluation = set(suites.VAL_SEEDS) | set(suites.TEST_SEEDS)
    for lo, hi in spans.values():
        assert lo > max(evaluation) and hi < 2**32  # numpy seeds
    for train in ("pretrain", "adapt"):
        assert spans[train][1] < spans["collect"][0], train
    # the stated ranges are enforced, so no seed can leave its block
    for f, max_seed, stride in (
        (suites.pretrain_episode_seed, suites.PRETRAIN_MAX_SEED, suites.PRETRAIN_SEED_STRIDE),
        (suites.adapt_episode_seed, suites.ADAPT_MAX_SEED, suites.ADAPT_SEED_STRIDE),
        (suites.collect_episode_seed, suites.COLLECT_MAX_SEED, suites.COLLECT_SEED_STRIDE),
    ):
        for s, k in ((max_seed + 1, 0), (-1, 0), (0, stride), (0, -1)):
            with pytest.raises(ValueError):
                f(s, k)
    # the one documented coincidence: both training blocks start at TRAIN_SEED_OFFSET
    for s, k in ((0, 0), (13, 42), (9_989, 99_999)):
        assert suites.adapt_episode_seed(s, k) == suites.pretrain_episode_seed(
            s // 10, 100_000 * (s % 10) + k
        )


# ---- DSRL noise box ------------------------------------------------------------------------------
def test_dsrl_default_is_the_official_box_and_init_log_std_follows_it() -> None:
    cfg = DSRLConfig.from_toml()
    assert (
        cfg.noise_bound == 1.0
        and cfg.init_log_std == 0.0
        and math.copysign(1, cfg.init_log_std) == 1
    )
    assert DSRLConfig.from_toml(noise_bound=3.0).init_log_std == -1.0986
    assert DSRLConfig.from_toml(noise_bound=2.0).init_log_std == round(-math.log(2.0), 4)
    assert DSRLConfig.from_toml(noise_bound=3.0, init_log_std=-0.5).init_log_std == -0.5
    assert DSRLConfig.from_toml(init_log_std=None).init_log_std is None


def test_an_old_pm1_run_resolves_to_the_new_default() -> None:
    """The +-1 runs were made with `--set noise_bound=1.0 --set init_log_std=0.0`; the resolved
    config (what config.json records and a resume compares) is the new default's, value for
    value."""
    old = DSRLConfig.from_toml(noise_bound=1.0, init_log_std=0.0)
    new = DSRLConfig.from_toml()
    assert old == new and json.dumps(dataclasses.asdict(old)) == json.dumps(dataclasses.asdict(new))


def test_paper_box_preset_is_the_old_default() -> None:
    paper = DSRLConfig.from_toml(preset="paper_box")
    assert (
        paper.noise_bound == 3.0 and paper.init_log_std == -1.0986
    )  # the literal old runs recorded
    assert paper == DSRLConfig.from_toml(noise_bound=3.0, init_log_std=-1.0986)
    default = DSRLConfig.from_toml()
    others = {
        f.name
        for f in dataclasses.fields(DSRLConfig)
        if getattr(paper, f.name) != getattr(default, f.name)
    }
    assert others == {"noise_bound", "init_log_std"}
    assert (
        DSRLConfig.from_toml(preset="paper_box", noise_bound=2.0).noise_bound == 2.0
    )  # --set wins
    with pytest.raises(
        HParamError, match=r"unknown dsrl preset 'paper'; .*dsrl\.toml defines \['paper_box'\]"
    ):
        DSRLConfig.from_toml(preset="paper")


def test_preset_from_the_command_line(tmp_path: Path) -> None:
    from socnav_mj.cli import build_parser
    from socnav_mj.pipeline.adapt import AdaptSettings

    a = build_parser().parse_args(
        ["adapt", "--task", "Circle15", "--out", "x", "--preset", "paper_box"]
    )
    assert a.preset == "paper_box"
    s = AdaptSettings(task="Circle15", preset="paper_box", overrides={"utd": 0.5})
    assert s.method_config().noise_bound == 3.0 and s.method_config().utd == 0.5


# ---- resume meaning ------------------------------------------------------------------------------
def _tiny_base():
    from socnav_mj.diffusion import DiffusionConfig, DiffusionPolicy
    from socnav_mj.nets import GraphEncoder

    torch.manual_seed(0)
    enc = {"robot_dim": 5, "ped_dim": 4, "embed_dim": 8, "heads": 2, "num_layers": 1}
    return DiffusionPolicy(
        GraphEncoder(**enc), 16, DiffusionConfig(hidden_dim=32), encoder_config=enc
    )


TINY = {"learning_starts": 30, "batch_size": 16, "hidden": [16, 16], "embed_dim": 8}


def test_old_runs_resume_by_their_resolved_config(tmp_path: Path) -> None:
    """A +-1 run recorded the old way (identity with the --set spelling) resumes under the new
    default without flags; a +-3 run of the old default needs --preset paper_box, and says so."""
    from socnav_mj.pipeline.adapt import AdaptSettings, adapt_seed, load_agent

    def settings(episodes: int = 1, **kw: object) -> AdaptSettings:
        return AdaptSettings(
            task="Corridor5KeepRight",
            robot="holonomic",
            episodes=episodes,
            checkpoint_every=1,
            traj_window=0,
            **kw,
        )

    def as_recorded_before(run: Path, overrides: dict) -> None:
        cfg = json.loads((run / "config.json").read_text())
        cfg["identity"].update(update_schedule=None, overrides=overrides)
        cfg["identity"].pop("preset", None)
        cfg["settings"].pop("preset", None)
        cfg["settings"]["overrides"] = overrides
        (run / "config.json").write_text(json.dumps(cfg))

    pm1 = TINY | {"noise_bound": 1.0, "init_log_std": 0.0}
    run = tmp_path / "pm1"
    adapt_seed(settings(overrides=dict(pm1)), 0, run, progress=False, base=_tiny_base())
    as_recorded_before(run, pm1)
    out = adapt_seed(
        settings(2, overrides=dict(TINY)), 0, run, resume=True, progress=False, base=_tiny_base()
    )
    assert out["episodes"] == 2

    pm3 = TINY | {"noise_bound": 3.0, "init_log_std": -1.0986}  # what the old default resolved to
    run3 = tmp_path / "pm3"
    adapt_seed(settings(overrides=dict(pm3)), 0, run3, progress=False, base=_tiny_base())
    as_recorded_before(run3, dict(TINY))
    with pytest.raises(ConfigMismatchError, match=r"noise_bound: 3\.0 -> 1\.0"):
        adapt_seed(
            settings(overrides=dict(TINY)), 0, run3, resume=True, progress=False, base=_tiny_base()
        )
    resumed = settings(2, overrides=dict(TINY), preset="paper_box")
    assert (
        adapt_seed(resumed, 0, run3, resume=True, progress=False, base=_tiny_base())["episodes"]
        == 2
    )
    # the agent of a recorded run is rebuilt from its recorded config, not from today's default,
    # also when the run predates a field (that one takes today's value)
    assert load_agent(run3, base=_tiny_base()).cfg.noise_bound == 3.0
    cfg = json.loads((run3 / "config.json").read_text())
    del cfg["method_config"]["actor_starts"]
    (run3 / "config.json").write_text(json.dumps(cfg))
    agent = load_agent(run3, base=_tiny_base())
    assert (agent.cfg.noise_bound, agent.cfg.init_log_std, agent.cfg.actor_starts) == (
        3.0,
        -1.0986,
        0,
    )
