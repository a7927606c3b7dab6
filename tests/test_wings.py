"""The package's two wings: the benchmark never imports the learning stack.

Benchmark wing: crowd, robots, suite, gym, rewards, eval, the reference policies, rendering, paths.
Learning wing: nets, diffusion, algos, pipeline, the base policy, demo. The one sanctioned crossing
is `socnav_mj.policies`' lazy `load_base_policy` (imported on first use, with a one-line error when
torch is missing). Checked on the source, so a new import anywhere in the benchmark -- at module
level or inside a function -- fails here before it fails a user without torch.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "socnav_mj"

BENCHMARK = ["crowd", "robots", "suite", "eval", "gym.py", "rewards.py", "rendering.py", "_paths.py",
             "tasknames.py", "policies/reference.py", "policies/__init__.py"]  # fmt: skip
LEARNING = ("torch", "tensorboard", "socnav_mj.nets", "socnav_mj.diffusion", "socnav_mj.algos",
            "socnav_mj.pipeline", "socnav_mj.policies.base", "socnav_mj.demo")  # fmt: skip
#: (file, imported module) pairs allowed to cross, each a lazy import with its own error path
ALLOWED = {("policies/__init__.py", "socnav_mj.policies.base")}


def _benchmark_files() -> list[Path]:
    files = []
    for entry in BENCHMARK:
        path = PACKAGE / entry
        files += sorted(path.rglob("*.py")) if path.is_dir() else [path] if path.exists() else []
    return files


def imported_modules(source: str) -> list[str]:
    """Every module an `import` / `from ... import` / `import_module("...")` names, anywhere."""
    names = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.append(node.module)
            names += [f"{node.module}.{a.name}" for a in node.names]
        elif (isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", ""))
              == "import_module" and node.args and isinstance(node.args[0], ast.Constant)):
            names.append(str(node.args[0].value))
    return names


def _crossings(path: Path) -> list[str]:
    rel = str(path.relative_to(PACKAGE))
    return sorted({m for m in imported_modules(path.read_text())
                   if m.startswith(LEARNING) and m.split(".")[0] in ("torch", "tensorboard", "socnav_mj")
                   and (rel, m) not in ALLOWED and not any(m.startswith(a + ".") or m == a
                                                           for r, a in ALLOWED if r == rel)})  # fmt: skip


def test_the_check_sees_every_kind_of_import():
    source = ("import torch\nfrom socnav_mj.algos import dsrl\n"
              "def f():\n    import importlib\n    importlib.import_module('socnav_mj.pipeline.adapt')\n")  # fmt: skip
    names = imported_modules(source)
    assert {"torch", "socnav_mj.algos", "socnav_mj.pipeline.adapt"} <= set(names)


@pytest.mark.parametrize("path", _benchmark_files(), ids=lambda p: str(p.relative_to(PACKAGE)))
def test_benchmark_module_imports_nothing_of_the_learning_stack(path):
    assert _crossings(path) == [], f"{path.relative_to(PACKAGE)} imports the learning stack"
