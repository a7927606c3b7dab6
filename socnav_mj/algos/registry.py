"""The one registry of learning methods: name -> config class, agent, TOML file and data source.

`pretrain` trains the experts' methods (role "expert"), `adapt` the online-adaptation methods (role
"adaptation"); both, and `hparams.load_hparams`, read this table, so a method is declared once.
`learns_from` says what a method's update consumes: "replay" (off-policy minibatches from a replay
buffer, what the current loops provide) or "rollouts" (on-policy batches of whole recent episodes,
e.g. DPPO). A loop reads it and refuses a method it cannot feed instead of assuming.
Classes are named as "module:Class" strings and imported on use, so the CLI starts fast and the
agents' modules can import `hparams` without a cycle.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any

from socnav_mj.algos.hparams import HParamError, build_config, preset_names

LEARNS_FROM = ("replay", "rollouts")
ROLES = ("expert", "adaptation")


def _load(ref: str) -> Any:
    module, _, name = ref.partition(":")
    return getattr(importlib.import_module(module), name)


@dataclass(frozen=True)
class Method:
    """One learning method. `needs_base`: the agent is built around a frozen base policy."""

    name: str
    config: str  # "module:Class" of the config dataclass (its fields = the TOML keys)
    agent: str  # "module:Class" of the agent
    toml: str  # baselines/<toml>.toml
    learns_from: str  # "replay" | "rollouts"
    role: str  # "expert" | "adaptation"
    needs_base: bool = False

    def __post_init__(self) -> None:
        if self.learns_from not in LEARNS_FROM:
            raise ValueError(f"method {self.name!r}: learns_from must be one of "
                             f"{LEARNS_FROM}, got {self.learns_from!r}")
        if self.role not in ROLES:
            raise ValueError(f"method {self.name!r}: role must be one of {ROLES}, "
                             f"got {self.role!r}")

    def config_cls(self) -> type:
        return _load(self.config)

    def agent_cls(self) -> type:
        return _load(self.agent)

    def make_config(self, overrides: dict[str, Any] | None = None,
                    preset: str | None = None) -> Any:
        """The checked config: baselines/<toml>.toml, `[presets.<preset>]`, then `overrides`."""
        return build_config(self.config_cls(), self.toml, overrides, preset, label=self.name)

    def make_agent(self, cfg: Any, seed: int, base: Any = None, **kw: Any) -> Any:
        cls = self.agent_cls()
        return cls(base, cfg, seed=seed, **kw) if self.needs_base else cls(cfg, seed=seed, **kw)

    def presets(self) -> list[str]:
        return preset_names(self.toml)


METHODS: dict[str, Method] = {
    m.name: m
    for m in (
        Method("sac", "socnav_mj.algos.sac:SACConfig", "socnav_mj.algos.sac:SACAgent", "sac",
               learns_from="replay", role="expert"),
        Method("qsm", "socnav_mj.algos.qsm:QSMConfig", "socnav_mj.algos.qsm:QSMAgent", "qsm",
               learns_from="replay", role="expert"),
        Method("dsrl", "socnav_mj.algos.dsrl:DSRLConfig", "socnav_mj.algos.dsrl:DSRLAgent", "dsrl",
               learns_from="replay", role="adaptation", needs_base=True),
        Method("residual", "socnav_mj.algos.residual:ResidualConfig",
               "socnav_mj.algos.residual:ResidualAgent", "residual",
               learns_from="replay", role="adaptation", needs_base=True),
        Method("policy_decorator", "socnav_mj.algos.policy_decorator:PolicyDecoratorConfig",
               "socnav_mj.algos.policy_decorator:PolicyDecoratorAgent", "policy_decorator",
               learns_from="replay", role="adaptation", needs_base=True),
        Method("dppo", "socnav_mj.algos.dppo:DPPOConfig", "socnav_mj.algos.dppo:DPPOAgent", "dppo",
               learns_from="rollouts", role="adaptation", needs_base=True),
    )
}


def register(method: Method) -> Method:
    """Add a method (e.g. DPPO, learns_from="rollouts"); a name is registered once."""
    if method.name in METHODS:
        raise ValueError(f"method {method.name!r} is already registered")
    METHODS[method.name] = method
    return method


def method_names(role: str | None = None) -> list[str]:
    return sorted(n for n, m in METHODS.items() if role is None or m.role == role)


def get_method(name: str, role: str | None = None) -> Method:
    """The registered method `name` (of `role`, if given), or an error listing the choices."""
    method = METHODS.get(name)
    if method is None or (role is not None and method.role != role):
        kind = f"{role} method" if role else "method"
        raise HParamError(f"unknown {kind} {name!r}; choose one of {method_names(role)}")
    return method


def method_for_toml(toml: str) -> Method | None:
    """The method whose hyperparameters live in baselines/<toml>.toml (None if none)."""
    return next((m for m in METHODS.values() if m.toml == toml), None)
