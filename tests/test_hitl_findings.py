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


def _analysis(success: list[float], nav: list[float | None]) -> dict:
    return {"diff": {"success_rate": {"mean": success}, "nav_time": {"mean": nav}}}


def test_findings_follow_the_windows(tmp_path: Path) -> None:
    kl, kr = "Corridor5KeepLeft-v0", "Corridor5KeepRight-v0"
    summary = {"tasks": [kl, kr], "episodes": 150, "window": 50, "analyses": {
        "dsrl": {kl: _analysis([0.0, -0.04, 0.06], [0.2, -0.5, None]),
                 kr: _analysis([-0.08, 0.0, 0.02], [1.4, 0.0, -1.0])},
        "policy_decorator": {kl: _analysis([-0.02, -0.20, 0.0], [0.5, 1.0, 2.0]),
                             kr: _analysis([0.0, 0.0, 0.0], [-2.0, -2.0, -2.0])}}}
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
    assert "| Corridor5KeepRight-v0 | DSRL keeps the base's success | no |" in (tmp_path / "findings.md").read_text()
