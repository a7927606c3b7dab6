"""`socnav-mj evaluate` on any seeds, through the one path the experiment scripts use.

The base policy's noise is re-seeded from each episode's case seed, so an episode's result
depends on its seed only: the CLI, the script and any split of the seed list agree per episode,
and they reproduce the committed base evaluation.
"""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest

from socnav_mj.cli import main
from socnav_mj.eval import parse_seeds, suite_seeds

ROOT = Path(__file__).resolve().parents[1]
COMMITTED = ROOT / "results" / "base" / "qsm_multiseed_eval.episodes.json"
#: the v0 task the committed evaluation ran on (any spelling resolves to it)
TASK = "circle15-v0"
#: the CPU vendor and torch's CPU capability of the machine that made the committed evaluation (an
#: AVX-512 Xeon). The base's float kernels differ in the last bits between instruction sets, and
#: between vendors with the same one (MKL dispatches on the vendor), and a closed-loop rover episode
#: amplifies that (seen on AVX2: the same outcomes, but 0.2 m of path, 4 mm of clearance and one
#: 0.25 s step apart over a Circle15 episode; on an AVX-512 EPYC: the same outcomes and times, 4 mm
#: of path and 2 mm of clearance apart), so the record is exact only there; elsewhere the episode's
#: outcome must be the committed one and its navigation time within two steps.
RECORDED_CPU = ("GenuineIntel", "AVX512")
OUTCOME = ("seed", "success", "collision", "timeout")


def test_parse_seeds_ranges_lists_and_order() -> None:
    assert parse_seeds(["900000:900003"]) == (900000, 900001, 900002)
    assert parse_seeds(["1", "5", "9"]) == (1, 5, 9)
    assert parse_seeds(["9", "0:2", "4294967295"]) == (9, 0, 1, 4294967295)


@pytest.mark.parametrize(
    "specs, message",
    [
        (["abc"], "bad seed spec 'abc'"),
        (["-3"], "bad seed spec '-3'"),
        (["1:2:3"], "bad seed spec '1:2:3'"),
        (["5:5"], "start must be below stop"),
        (["9:2"], "start must be below stop"),
        (["4294967296"], "at most 4294967295"),
        (["1", "0:3"], "seed 1 is given more than once"),
    ],
)
def test_bad_seed_specs_are_refused(specs: list[str], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        parse_seeds(specs)


def test_suite_episodes_go_past_the_suite_size() -> None:
    assert suite_seeds("test") == tuple(range(1000, 1500))
    assert suite_seeds("test", 600) == tuple(range(1000, 1600))
    assert suite_seeds("val", 250)[-1] == 249
    with pytest.raises(ValueError, match="use seeds"):
        suite_seeds("test", 1001)


@pytest.mark.parametrize(
    "args, message",
    [
        (["--seeds", "12:x"], "bad seed spec '12:x'"),
        (["--seeds", "7:3"], "start must be below stop"),
        (["--seeds", "3", "--suite", "val"], "either --seeds or --suite"),
        (["--seeds", "3", "--episodes", "2"], "either --seeds or --suite"),
    ],
)
def test_cli_bad_seed_specs_give_one_line(args: list[str], message: str, capsys) -> None:
    assert main(["evaluate", "--task", "Corridor5", "--policy", "straight", *args]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err and err.startswith("socnav-mj evaluate: error:")


def test_cli_any_seed_range_with_a_reference_policy(capsys) -> None:
    assert main(["evaluate", "--task", "Corridor5", "--policy", "straight", "--robot", "holonomic",
                 "--seeds", "900000:900002", "7", "--json", "--per-episode",
                 "--no-progress"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["episodes"] == 3 and out["suite"] is None
    assert [e["seed"] for e in out["per_episode"]] == [900000, 900001, 7]


def _cpu_vendor() -> str:
    """The CPU's vendor id ("GenuineIntel", "AuthenticAMD"), or "" where /proc/cpuinfo has none."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return ""
    return next((line.split(":", 1)[1].strip() for line in text.splitlines()
                 if line.startswith("vendor_id")), "")


def _script():
    spec = importlib.util.spec_from_file_location(
        "base_policy_eval", ROOT / "experiments" / "base_policy_eval.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("base_policy_eval", module)
    spec.loader.exec_module(module)
    return module


def test_cli_and_script_agree_per_episode_and_with_the_committed_run(capsys) -> None:
    """CLI on seeds [1000, 1003]; the script's path on [1003] alone: 1003 identical (its noise
    does not depend on the episodes before it), and both equal the committed records."""
    pytest.importorskip("torch")
    from socnav_mj.policies.base import DEFAULT_BASE, load_base_policy

    if not DEFAULT_BASE.is_file() or not COMMITTED.is_file():
        pytest.skip("the shipped base policy or its committed evaluation is missing")
    assert main(["evaluate", "--task", TASK, "--policy", "base", "--robot", "mecanum",
                 "--seeds", "1000", "1003", "--json", "--per-episode", "--no-progress"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["task"] == "socnav_mj/Circle15-v0"
    cli = {e["seed"]: e for e in out["per_episode"]}
    _, script = _script().run(TASK, "mecanum", load_base_policy(DEFAULT_BASE), [1003], False,
                              "script")
    assert script[0] == cli[1003]
    committed = {e["seed"]: e for e in json.loads(COMMITTED.read_text())["Circle15/mecanum"]}
    import torch

    exact = (_cpu_vendor(), torch.backends.cpu.get_cpu_capability()) == RECORDED_CPU
    for seed in (1000, 1003):
        if exact:
            assert cli[seed] == committed[seed], seed
            continue
        got, want = cli[seed], committed[seed]
        assert set(got) == set(want), seed
        assert [got[k] for k in OUTCOME] == [want[k] for k in OUTCOME], seed
        assert abs(got["nav_time"] - want["nav_time"]) <= 0.5, seed
