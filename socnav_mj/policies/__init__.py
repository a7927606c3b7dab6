"""Robot policies that act from gymnasium observations: reference baselines and the base policy.

The reference policies need only navground; the diffusion base policy (`BasePolicy`,
`load_base_policy`) needs torch and is imported on first use, so the benchmark runs without the
learning stack (`pip install socnav_mj` without the `learn` extra).
"""

from __future__ import annotations

import importlib
from typing import Any

from socnav_mj.policies.reference import ORCAPolicy, StraightPolicy

REFERENCE_POLICIES = {"orca": ORCAPolicy, "orca_il": ORCAPolicy, "straight": StraightPolicy}

#: CrowdNav's imitation-learning demonstrator: ORCA with a 0.15 m safety space when the robot is
#: invisible (crowd_nav/configs/train.config, train.py); its test-time ORCA baseline uses 0
SAFETY_SPACE = {"orca": 0.0, "orca_il": 0.15}

#: one line for a learning feature used without torch installed
LEARN_HINT = "this needs the learning stack (torch): pip install 'socnav_mj[learn]'"


class LearnExtraMissingError(ImportError):
    """A learning feature was used but torch (the `learn` extra) is not installed."""


def make_policy(name: str, env=None):
    """A reference policy by name; `env` (a SocNavEnv) supplies the task's speed, timing and radii."""
    if name in SAFETY_SPACE:
        if env is None:
            return ORCAPolicy(safety_space=SAFETY_SPACE[name])
        cfg = env.unwrapped.config
        return ORCAPolicy(max_speed=env.unwrapped.task.max_speed, dt=cfg.control_dt,
                          radius=cfg.radius, ped_radius=cfg.pedestrian_radius,
                          safety_space=SAFETY_SPACE[name])
    if name == "straight":
        return StraightPolicy()
    raise ValueError(f"unknown policy {name!r}; choose one of {sorted(REFERENCE_POLICIES)}")


_LAZY = {"BasePolicy", "load_base_policy"}


def __getattr__(name: str) -> Any:
    """Import the torch-based base policy only when it is asked for."""
    if name not in _LAZY:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    try:
        module = importlib.import_module("socnav_mj.policies.base")
    except ModuleNotFoundError as exc:
        if exc.name and exc.name.split(".")[0] == "torch":
            raise LearnExtraMissingError(f"socnav_mj.policies.{name}: {LEARN_HINT}") from exc
        raise
    return getattr(module, name)


__all__ = [
    "LEARN_HINT",
    "BasePolicy",
    "LearnExtraMissingError",
    "ORCAPolicy",
    "REFERENCE_POLICIES",
    "SAFETY_SPACE",
    "StraightPolicy",
    "load_base_policy",
    "make_policy",
]
