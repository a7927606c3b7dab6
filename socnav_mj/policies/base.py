"""The frozen diffusion base policy, acting on gymnasium observations.

`BasePolicy.act(obs, noise=w)` is the deterministic decoder a = π_dp(s, w) that DSRL steers: DDIM
with 5 steps and η = 0 from the initial noise w ∈ R^2. With `noise=None` it draws w ~ N(0, I)
from its own generator, which is the unsteered base policy. The wrapped `DiffusionPolicy` is
frozen on load (no gradients, eval mode) and `checksum()` lets callers prove it never changes.
It computes on the device its weights are on (`load_base_policy(device=...)`; the CPU by default):
an observation goes over as one batch, the action comes back as numpy, the noise generator stays on
the CPU (the same noise on every device).
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from socnav_mj._paths import ASSETS_DIR
from socnav_mj.algos.replay import obs_to_torch
from socnav_mj.diffusion import DiffusionPolicy
from socnav_mj.nets import GraphEncoder

#: the paper's base: multi-seed QSM experts -> success-only data -> DDPM (paper Sec. IV-B)
DEFAULT_BASE = ASSETS_DIR / "policies" / "base_qsm_multiseed.pt"
#: shipped until QSM experts that succeed in Square30 exist: the same DDPM pipeline on the
#: successful episodes of CrowdNav's imitation-learning demonstrator (ORCA, 0.15 m safety space)
#: in Square30, Corridor5 and Circle15 (assets/policies/base_provisional_orca_il.json says how)
PROVISIONAL_BASE = ASSETS_DIR / "policies" / "base_provisional_orca_il.pt"


def make_encoder(config: dict[str, Any]) -> GraphEncoder:
    """Rebuild the base policy's GATv2 encoder from its stored `encoder_config`."""
    return GraphEncoder(**config)


class BasePolicy:
    """A frozen `DiffusionPolicy` with a numpy interface for env observations."""

    name = "base"

    def __init__(self, policy: DiffusionPolicy, seed: int = 0) -> None:
        self.policy = policy.freeze()
        self.action_dim = policy.action_dim
        self.generator = torch.Generator().manual_seed(seed)
        self.metadata = dict(getattr(policy, "metadata", {}) or {})

    def reset(self) -> None:
        pass

    @property
    def device(self) -> torch.device:
        """Where the policy computes: the device of its weights."""
        return next(self.policy.parameters()).device

    @torch.no_grad()
    def act_torch(self, obs: dict[str, Tensor], noise: Tensor) -> Tensor:
        """Batched decode: obs tensors (B, ...) and noise (B, A) -> actions (B, A)."""
        return self.policy.sample(obs, noise=noise)

    @torch.inference_mode()
    def act(self, obs: dict[str, np.ndarray], noise: np.ndarray | None = None) -> np.ndarray:
        """Action(s) in [-1, 1]^A for one observation (A,) or a batch (B, A)."""
        device = self.device
        obs_t, batched = obs_to_torch(obs, device)
        batch = obs_t["robot"].shape[0]
        if noise is None:
            w = torch.randn(batch, self.action_dim, generator=self.generator)  # the CPU stream
        else:
            w = torch.as_tensor(np.asarray(noise, dtype=np.float32)).reshape(batch, self.action_dim)
        action = self.act_torch(obs_t, w.to(device)).cpu().numpy()
        return action if batched else action[0]

    def checksum(self) -> str:
        return self.policy.checksum()


def shipped_base_path() -> Path:
    """The multi-seed QSM base if it is shipped, else the provisional ORCA-demonstration base."""
    for path in (DEFAULT_BASE, PROVISIONAL_BASE):
        if path.is_file():
            return path
    raise FileNotFoundError(
        f"no base policy at {DEFAULT_BASE} (nor the provisional {PROVISIONAL_BASE}); build one with "
        "`socnav-mj build-base --algo qsm --seeds 0 1 2 --export "
        f"{DEFAULT_BASE}` or pass a path"
    )


def load_base_policy(path: str | Path | None = None, seed: int = 0,
                     device: str | torch.device = "cpu") -> BasePolicy:
    """Load a base policy checkpoint (default: the shipped base, see `shipped_base_path`) onto
    `device` (a torch device; the file loads on any device, whatever it was saved from)."""
    if path is None:
        path = shipped_base_path()
        if path == PROVISIONAL_BASE:
            warnings.warn(
                f"using the provisional base {path.name} (ORCA demonstrations, not the paper's "
                "multi-seed QSM experts, which are not trained yet)",
                stacklevel=2,
            )
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(
            f"no base policy at {path}; build one with `socnav-mj build-base` or pass a path"
        )
    policy = DiffusionPolicy.load(path, encoder_factory=make_encoder, map_location=device)
    return BasePolicy(policy, seed=seed)
