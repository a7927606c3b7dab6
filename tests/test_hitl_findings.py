"""The HITL findings check (experiments/hitl_findings.py) on analyses whose verdicts are known."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _module():
    spec = importlib.util.spec_from_file_location("hitl_findings", ROOT / "experiments" / "hitl_findings.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _analysis(success: list[float], nav: list[float | None], ret: list[float] | None = None) -> dict:
    ret = ret if ret is not None else [0.1] * len(success)
    return {"diff": {"success_rate": {"mean": success}, "nav_time": {"mean": nav},
                     "return": {"mean": ret}}}


def test_findings_follow_the_windows(tmp_path: Path) -> None:
    kl, kr = "Corridor5KeepLeft-v0", "Corridor5KeepRight-v0"
    summary = {"tasks": [kl, kr], "episodes": 150, "window": 50, "analyses": {
        "dsrl": {kl: _analysis([0.0, -0.04, 0.06], [0.2, -0.5, None], [0.1, 0.3, 0.5]),
                 kr: _analysis([-0.08, 0.0, 0.02], [1.4, 0.0, -1.0], [-0.1, 0.3, 0.5])},
        "policy_decorator": {kl: _analysis([-0.02, -0.20, 0.0], [0.5, 1.0, 2.0], [0.5, 0.5, 0.5]),
                             kr: _analysis([0.0, 0.0, 0.0], [-2.0, -2.0, -2.0], [0.1, 0.1, 0.1])}}}
    (tmp_path / "summary.json").write_text(json.dumps(summary))
    mod = _module()
    assert mod.main([str(tmp_path)]) == 0
    rows = {(r["task"], r["finding"]): r for r in json.loads((tmp_path / "findings.json").read_text())["findings"]}
    assert rows[(kl, "DSRL keeps the base's success")]["held"]
    assert not rows[(kr, "DSRL keeps the base's success")]["held"]  # -8 points
    assert rows[(kl, "DSRL keeps the navigation time")]["held"]  # a window without a success is skipped
    assert not rows[(kr, "DSRL keeps the navigation time")]["held"]  # +1.4 s
    assert rows[(kl, "Policy Decorator's success drops")]["pd_worst_success_pt"] == -20.0
    assert rows[(kl, "Policy Decorator's success drops")]["held"]
    assert (kr, "Policy Decorator's success drops") not in rows  # stated for keep-left only
    assert rows[(kl, "Policy Decorator is slower than DSRL")]["held"]
    assert not rows[(kr, "Policy Decorator is slower than DSRL")]["held"]
    assert rows[(kl, "DSRL improves the return throughout")]["held"]
    assert not rows[(kr, "DSRL improves the return throughout")]["held"]  # the first window: -0.1
    assert rows[(kl, "Policy Decorator's return higher than DSRL's")]["held"]  # 0.5 > 0.3
    assert not rows[(kr, "Policy Decorator's return higher than DSRL's")]["held"]  # 0.1 < 0.233
    assert "| Corridor5KeepRight-v0 | DSRL keeps the base's success | no |" in (tmp_path / "findings.md").read_text()


def _run_folder(root: Path, method: str, task: str, episodes: int) -> None:
    """A run folder of `hitl adapt`'s layout holding the first `episodes` rows of a committed
    simulation log (the same CSV format: the protocol's)."""
    logs = ROOT / "results" / "compare" / "sim_v0_200ep" / "logs" / "Corridor5KeepLeft-v0"
    seed = root / method / task / "seed_0"
    seed.mkdir(parents=True)
    for name in ("episodes.csv", "base_episodes.csv"):
        lines = (logs / f"policy_decorator_seed_0_{name}").read_text().splitlines()
        (seed / name).write_text("\n".join(lines[: episodes + 1]) + "\n")


def _experiment(env: dict, *args: str, timeout: int = 300):
    import subprocess

    return subprocess.run(["bash", str(ROOT / "experiments" / "hitl_experiment.sh"), *args],
                          env=env, capture_output=True, text=True, timeout=timeout)


def test_the_experiment_analyses_every_run_with_a_window_and_keeps_the_record(tmp_path: Path) -> None:
    """`hitl_experiment.sh` over partial runs: keep-left (60 and 55 episodes) and DSRL's keep-right
    (80) are analysed over the common 55; Policy Decorator's keep-right (20, under a window) is left
    out. The logs copied to OUT are the record: once the run folders are gone the analysis is the same,
    a finished run is not rerun (no stand-in is started), and a shorter rerun does not overwrite it."""
    import os
    import shutil
    import sys

    root, out = tmp_path / "runs", tmp_path / "out"
    kl, kr = "Corridor5KeepLeft-v0", "Corridor5KeepRight-v0"
    _run_folder(root, "dsrl", kl, 60)
    _run_folder(root, "policy_decorator", kl, 55)
    _run_folder(root, "dsrl", kr, 80)
    _run_folder(root, "policy_decorator", kr, 20)
    env = {**os.environ, "ROOT": str(root), "OUT": str(out), "PY": sys.executable}
    done = _experiment(env, "analyse")
    assert done.returncode == 0, done.stderr[-2000:]
    assert f"policy_decorator on {kr} left out (20 episodes" in done.stdout
    summary = json.loads((out / "summary.json").read_text())
    assert summary["episodes"] == 55 and summary["tasks"] == [kl, kr]
    assert sorted(summary["analyses"]["dsrl"]) == [kl, kr]
    assert sorted(summary["analyses"]["policy_decorator"]) == [kl]
    assert (out / "real_compare.png").is_file() and (out / "findings.md").is_file()
    findings = (out / "findings.md").read_text()
    assert f"| {kr} | DSRL keeps the base's success |" in findings
    assert f"| {kr} | Policy Decorator is slower" not in findings  # no Policy Decorator run there

    # the run folders gone: the record alone gives the same analysis; finished runs are not rerun
    shutil.rmtree(root)
    (out / "summary.json").unlink()
    again = _experiment({**env, "TASKS": kl, "EPISODES": "55"})
    assert again.returncode == 0, again.stderr[-2000:]
    assert again.stdout.count("not rerun") == 2 and not root.exists()  # no stand-in, no run folder
    assert json.loads((out / "summary.json").read_text())["episodes"] == 55

    # a shorter rerun (a new run folder) leaves the longer record as it is
    record = out / "logs" / kl / "dsrl_seed_0_episodes.csv"
    before = record.read_text()
    _run_folder(root, "dsrl", kl, 52)
    kept = _experiment({**env, "TASKS": kl}, "analyse")
    assert kept.returncode == 0, kept.stderr[-2000:]
    assert "the record is kept" in kept.stdout and record.read_text() == before

    # nothing analysable: a clear message and a failing status, no traceback
    empty = _experiment({**env, "ROOT": str(tmp_path / "none"), "OUT": str(tmp_path / "o2")}, "analyse",
                        timeout=120)
    assert empty.returncode != 0 and "no run has a window" in empty.stdout
    assert "Traceback" not in empty.stderr
