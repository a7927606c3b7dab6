"""The benchmark wing runs without torch: tasks, robots, crowd, rewards, reference policies,
evaluation and video import and run with torch made unimportable."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

#: a meta-path hook that makes every `torch` (and tensorboard) import fail, as if not installed
BLOCK_TORCH = textwrap.dedent("""\
    import sys

    class BlockTorch:
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in ("torch", "tensorboard"):
                raise ModuleNotFoundError(f"No module named {name!r} (blocked)", name=name)
            return None

    sys.meta_path.insert(0, BlockTorch())
    """)


def _run(body: str, tmp_path) -> subprocess.CompletedProcess:
    code = BLOCK_TORCH + textwrap.dedent(body)
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=300, cwd=tmp_path, check=False)


def test_the_hook_really_blocks_torch(tmp_path):
    proc = _run("import torch\n", tmp_path)
    assert proc.returncode != 0 and "blocked" in proc.stderr


def test_episode_with_the_orca_policy_without_torch(tmp_path):
    proc = _run("""
        import gymnasium
        import socnav_mj
        import socnav_mj.crowd, socnav_mj.robots, socnav_mj.rewards, socnav_mj.suite
        import socnav_mj.eval.rollout, socnav_mj.eval.suites, socnav_mj.eval.video
        from socnav_mj.eval import run_episode
        from socnav_mj.policies import make_policy

        env = gymnasium.make("socnav_mj/Circle15-v0")
        policy = make_policy("orca", env)
        obs, info = env.reset(seed=0)
        for _ in range(10):
            obs, reward, terminated, truncated, info = env.step(policy.act(obs))
        episode = run_episode(gymnasium.make("socnav_mj/Corridor5-v0", robot="holonomic"),
                              make_policy("orca", None), seed=1000)
        dm_env = socnav_mj.suite.load("square30", robot="holonomic", random=0)
        dm_env.step([1.0, 0.0]) if not dm_env.reset().last() else None
        assert "torch" not in sys.modules, sorted(m for m in sys.modules if "torch" in m)
        print("ok", episode.steps > 0)
        """, tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.split() == ["ok", "True"]


def test_base_policy_without_torch_says_what_to_install(tmp_path):
    proc = _run("""
        from socnav_mj.policies import load_base_policy
        """, tmp_path)
    assert proc.returncode != 0
    assert "pip install 'socnav_mj[learn]'" in proc.stderr.strip().splitlines()[-1]


def test_learning_stack_is_an_extra():
    tomllib = pytest.importorskip("tomllib")
    from pathlib import Path

    project = tomllib.loads(
        (Path(__file__).resolve().parents[1] / "pyproject.toml").read_text())["project"]
    core = " ".join(project["dependencies"])
    extras = project["optional-dependencies"]
    assert "torch" not in core and "tensorboard" not in core
    assert any(d.startswith("torch") for d in extras["learn"])
    assert any(d.startswith("tensorboard") for d in extras["learn"])

    def pulls_learn(requirements: list[str]) -> bool:  # "socnav_mj[learn,hitl]" pulls learn too
        return any(r.startswith("socnav_mj[") and "learn" in r[len("socnav_mj["):r.index("]")].split(",")
                   for r in requirements)

    assert pulls_learn(extras["test"]) and pulls_learn(extras["bench"])
    assert all(pulls_learn(extras[name]) for name in ("hitl", "ray"))  # both train policies
    assert not pulls_learn(["socnav_mj[hitl]"])


def test_cli_without_torch_runs_the_benchmark_and_names_the_extra(tmp_path):
    """`socnav-mj` starts without torch: benchmark commands work, learning commands say what to add."""
    proc = _run("""
        import sys
        from socnav_mj.cli import main
        assert main(["evaluate", "--task", "circle15", "--policy", "orca", "--robot", "holonomic",
                     "--episodes", "2", "--no-progress", "--json"]) == 0
        for argv in (["adapt", "--task", "Circle15", "--out", "x"], ["pretrain", "--help"],
                     ["evaluate", "--task", "Circle15", "--policy", "base", "--episodes", "1"]):
            assert main(argv) == 2, argv
        assert "torch" not in sys.modules
        """, tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    lines = [line for line in proc.stderr.splitlines() if "error:" in line]
    assert len(lines) == 3 and all("pip install 'socnav_mj[learn]'" in line for line in lines), proc.stderr
    assert "Traceback" not in proc.stderr
