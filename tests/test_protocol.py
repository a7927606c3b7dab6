"""The evaluation protocol against numbers computed by hand on tiny hand-made logs."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from socnav_mj.eval.protocol import (
    across_seeds,
    analyse_run,
    differences,
    read_log,
    seed_dirs,
    seed_of,
    summary_markdown,
    window_metrics,
)

# 6 episodes, window 3 -> 2 windows (episode 7 would start an incomplete third window)
ADAPTED = {
    "success": [1, 0, 1, 1, 1, 1, 0],
    "collision": [0, 1, 0, 0, 0, 0, 1],
    "nav_time": [10.0, 3.0, 12.0, 9.0, 9.5, 10.0, 1.0],
    "return": [1.0, -0.25, 0.5, 1.0, 0.75, 1.0, -0.25],
    "violation_steps": [0, 2, 4, 0, 0, 1, 3],
    "steps": [40, 12, 48, 36, 38, 40, 4],
}
BASE = {
    "success": [1, 0, 0, 1, 0, 1],
    "collision": [0, 1, 1, 0, 1, 0],
    "nav_time": [11.0, 2.0, 5.0, 10.0, 4.0, 12.0],
    "return": [0.5, -0.25, -0.5, 0.75, -0.25, 0.25],
    "violation_steps": [3, 1, 2, 2, 0, 4],
    "steps": [44, 8, 20, 40, 16, 48],
}


def test_window_averages_by_hand() -> None:
    w = window_metrics({k: np.array(v, float) for k, v in ADAPTED.items()}, 3)
    assert len(w["success_rate"]) == 2  # the incomplete 3rd window is dropped
    np.testing.assert_allclose(w["success_rate"], [2 / 3, 1.0])
    np.testing.assert_allclose(w["collision_rate"], [1 / 3, 0.0])
    np.testing.assert_allclose(w["nav_time"], [(10 + 12) / 2, (9 + 9.5 + 10) / 3])  # successes only
    np.testing.assert_allclose(w["return"], [(1 - 0.25 + 0.5) / 3, (1 + 0.75 + 1) / 3])
    np.testing.assert_allclose(w["violation_rate"], [6 / 100, 1 / 114])  # violating steps / steps
    np.testing.assert_allclose(w["violating_episodes"], [2 / 3, 1 / 3])


def test_nav_time_is_nan_without_success_and_differences() -> None:
    log = {k: np.array(v, float) for k, v in ADAPTED.items()}
    log["success"] = np.zeros(7)
    assert all(math.isnan(x) for x in window_metrics(log, 3)["nav_time"])
    a = window_metrics({k: np.array(v, float) for k, v in ADAPTED.items()}, 3)
    b = window_metrics({k: np.array(v, float) for k, v in BASE.items()}, 3)
    d = differences(a, b)  # paired: window minus window
    np.testing.assert_allclose(d["success_rate"], [2 / 3 - 1 / 3, 1.0 - 2 / 3])
    np.testing.assert_allclose(d["nav_time"], [11.0 - 11.0, 28.5 / 3 - 11.0])
    np.testing.assert_allclose(d["return"], [1.25 / 3 - (-0.25 / 3), 2.75 / 3 - 0.75 / 3])
    np.testing.assert_allclose(d["violation_rate"], [6 / 100 - 6 / 72, 1 / 114 - 6 / 104])
    fixed = differences(a, {k: 0.5 for k in a})  # a constant reference works too
    np.testing.assert_allclose(fixed["success_rate"], [2 / 3 - 0.5, 0.5])


def test_mean_and_sample_std_over_seeds() -> None:
    per_seed = [{"m": np.array([0.1, 0.2, 0.9])}, {"m": np.array([0.3, np.nan])}, {"m": np.array([0.5, 0.6])}]
    agg = across_seeds(per_seed)["m"]  # truncated to the 2 common windows
    np.testing.assert_allclose(agg["mean"], [0.3, 0.4])
    np.testing.assert_allclose(agg["std"], [0.2, math.sqrt(((0.2 - 0.4) ** 2 + (0.6 - 0.4) ** 2) / 1)])
    np.testing.assert_array_equal(agg["n"], [3, 2])
    single = across_seeds([{"m": np.array([0.7])}])["m"]
    assert single["std"][0] == 0.0 and single["mean"][0] == pytest.approx(0.7)


def _write(path: Path, log: dict[str, list]) -> None:
    keys = list(log)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["episode", *keys, "phase"])
        for i in range(len(log[keys[0]])):
            w.writerow([i, *(log[k][i] for k in keys), "learn"])


def test_analyse_run_directory_and_checks(tmp_path: Path) -> None:
    for s, shift in ((0, 0.0), (1, 0.25)):
        d = tmp_path / f"seed_{s}"
        d.mkdir()
        ad = dict(ADAPTED)
        ad["return"] = [r + shift for r in ADAPTED["return"]]
        _write(d / "episodes.csv", ad)
        _write(d / "base_episodes.csv", BASE)
        (d / "config.json").write_text(json.dumps({"task_config": {"reward": {"convention": "keep_right"}}}))
    r = analyse_run(tmp_path, window=3, task="Corridor5KeepRight")
    assert r["episodes"] == [3, 6] and r["n_seeds"] == 2
    d_ret = [2.75 / 3 - 0.75 / 3 + s for s in (0.0, 0.25)]
    assert r["diff"]["return"]["mean"][1] == pytest.approx(np.mean(d_ret))
    assert r["diff"]["return"]["std"][1] == pytest.approx(np.std(d_ret, ddof=1))
    assert r["final"]["violation_rate"]["adapted"] == pytest.approx(1 / 114)
    assert r["final"]["violation_rate"]["base"] == pytest.approx(6 / 104)
    c = r["checks"]
    assert c["min_window_success_diff"] == pytest.approx(1 / 3) and c["success_preserved"]
    assert c["final_violation_ratio"] == pytest.approx((1 / 114) / (6 / 104)) and c["violation_halved"]
    only_1 = analyse_run(tmp_path, window=3, seeds=[1])  # a subset of seeds, same protocol
    assert only_1["seeds"] == [1] and only_1["diff"]["return"]["mean"][1] == pytest.approx(d_ret[1])
    with pytest.raises(ValueError, match="seeds"):
        analyse_run(tmp_path, window=3, seeds=[7])
    md = summary_markdown({"Corridor5KeepRight": r})
    assert "Corridor5KeepRight" in md and "0.058 → 0.009" in md
    assert read_log(tmp_path / "seed_0" / "episodes.csv")["steps"].tolist() == ADAPTED["steps"]


def test_success_drop_beyond_five_points_fails_the_check(tmp_path: Path) -> None:
    d = tmp_path / "seed_0"
    d.mkdir()
    worse = dict(BASE)
    worse["success"] = [1, 0, 0, 0, 0, 1]  # window 2: 1/3 vs the base's 2/3
    _write(d / "episodes.csv", worse)
    _write(d / "base_episodes.csv", BASE)
    (d / "config.json").write_text(json.dumps({"task_config": {"reward": {"convention": "none"}}}))
    c = analyse_run(tmp_path, window=3)["checks"]
    assert c["min_window_success_diff"] == pytest.approx(-1 / 3) and not c["success_preserved"]
    assert not c["final_success_ok"] and "return_rises" in c


def test_base_comparison_plots_each_base_adapted_and_unsteered(tmp_path: Path, monkeypatch) -> None:
    """Fig. base_compare: per task one solid (adapted) and one dashed (paired base) line per base,
    holding the analysed window means; a base without a task's runs is skipped, not an error."""
    from socnav_mj.eval import plots

    for name, shift in (("multi", 0.0), ("single", -0.5)):
        for task in ("KR", "KL") if name == "multi" else ("KR",):
            d = tmp_path / name / task / "seed_0"
            d.mkdir(parents=True)
            _write(d / "episodes.csv", {**ADAPTED, "return": [r + shift for r in ADAPTED["return"]]})
            _write(d / "base_episodes.csv", BASE)
            (d / "config.json").write_text(json.dumps({"task_config": {"reward": {"convention": "none"}}}))
    analyses = {name: {t: analyse_run(tmp_path / name / t, window=3, task=t)
                       for t in (("KR", "KL") if name == "multi" else ("KR",))} for name in ("multi", "single")}
    figs = []
    monkeypatch.setattr(plots, "_save", lambda fig, out: figs.append(fig) or Path(out))
    plots.plot_base_comparison(analyses, tmp_path / "return.png")
    kr, kl = figs[0].axes[:2]
    solid = [ln for ln in kr.get_lines() if ln.get_linestyle() == "-"]
    dashed = [ln for ln in kr.get_lines() if ln.get_linestyle() == "--"]
    assert len(solid) == 2 and len(dashed) == 2 and len(kl.get_lines()) == 2
    np.testing.assert_allclose(solid[0].get_ydata(), analyses["multi"]["KR"]["adapted"]["return"]["mean"])
    np.testing.assert_allclose(solid[1].get_ydata(), np.array(solid[0].get_ydata()) - 0.5)
    np.testing.assert_allclose(dashed[1].get_ydata(), [-0.25 / 3, 0.75 / 3])  # BASE's window returns


def test_discounted_return_windows_and_check(tmp_path: Path) -> None:
    """CrowdNav reports the discounted return: windowed like `return`, checked separately, and NaN/None
    (not 0, not an error) for logs written without the column."""
    assert np.isnan(window_metrics({k: np.array(v, float) for k, v in ADAPTED.items()}, 3)["discounted_return"]).all()
    d = tmp_path / "seed_0"
    d.mkdir()
    _write(d / "episodes.csv", {**ADAPTED, "discounted_return": [0.5, -0.2, 0.3, 0.6, 0.4, 0.5, -0.2]})
    _write(d / "base_episodes.csv", {**BASE, "discounted_return": [0.3, -0.2, -0.4, 0.5, -0.2, 0.2]})
    (d / "config.json").write_text(json.dumps({"task_config": {"reward": {"convention": "none"}}}))
    r = analyse_run(tmp_path, window=3)
    np.testing.assert_allclose(r["adapted"]["discounted_return"]["mean"], [0.6 / 3, 1.5 / 3])
    c = r["checks"]
    assert c["final_discounted_return_diff"] == pytest.approx(1.5 / 3 - 0.5 / 3) and c["discounted_return_rises"]
    assert "Δ discounted return" in summary_markdown({"Circle15": r})


def test_seed_folders_sort_numerically_and_a_foreign_name_is_named(tmp_path: Path) -> None:
    for s in (10, 2, 0):
        (tmp_path / f"seed_{s}").mkdir()
        (tmp_path / f"seed_{s}" / "episodes.csv").write_text("")
    (tmp_path / "seed_1.log").write_text("")  # a log file beside the folders is not a seed
    (tmp_path / "seed_3").mkdir()  # a seed without a log yet is skipped
    assert [seed_of(d) for d in seed_dirs(tmp_path)] == [0, 2, 10]
    for bad in ("seed_x", "seed_", "run_1", "seed_-1"):
        with pytest.raises(ValueError, match=bad):
            seed_of(tmp_path / bad)
