"""Distil expert datasets into the DDPM base policy (behaviour cloning with `DiffusionPolicy.loss`).

Why these choices:
- **Pooled data** from all `--data` datasets (files or collect run folders; several expert seeds → the multi-seed base; the paper's point is
  that pooling seeds gives a more multimodal base). Datasets with different pedestrian slot counts are
  padded with absent (mask 0) slots, which the GATv2 encoder ignores.
- **Encoder**: `socnav_mj.nets.GraphEncoder` with the experts' sizes (embed 32, 2 heads, 1 layer); its
  kwargs are stored as `encoder_config`, so `socnav_mj.policies.load_base_policy` rebuilds it.
- **Optimiser**: AdamW (β 0.95/0.999, weight decay 1e-6, Diffusion Policy's settings) with linear warm-up
  and cosine decay to 0 over `steps`. The learning rate is 3e-4 instead of DP's 1e-4 because CPU runs
  here are ~10^4 steps, not DP's ~10^6.
- **EMA** (diffusers EMAModel schedule: decay = min(0.9999, 1 − (1 + step)^−0.75)); the final checkpoint
  holds the **EMA weights** (DPPO's loader prefers EMA too); `--no-ema` saves the raw weights. Both raw
  and EMA losses on a held-out split (whole episodes, `val_fraction`) are logged at every checkpoint with
  fixed timesteps/noises, so the numbers are comparable across checkpoints.
- **One run folder**: `--out` gets the final checkpoint `base.pt`, `config.json`, `loss.csv`,
  `val.csv` and `state.pt`, locked while it trains (socnav_mj.pipeline.run_folder).
- **Resumable**: `<out>/state.pt` (every `--checkpoint-every-steps` steps, every `--checkpoint-every`
  minutes, on SIGTERM/SIGINT and at the end; the run folder is locked while it trains) holds the model, EMA,
  optimiser, both torch Generators (minibatch indices and DDPM t/ε draws), the loss window and the CSV
  byte offsets, so `--resume` continues bit-identically to an uninterrupted run. `config.json` must
  match (datasets by sha256, all hyperparameters) or resume is refused.
- **Mirror augmentation** (`--mirror`, off by default, the paper does not use it): every row is also
  added reflected left <-> right (`socnav_mj.suite.mirror_observation` / `mirror_action`). Square30 and its
  reward are symmetric, so a mirrored success is an equally good demonstration. Why: each expert seed
  settles on a side of its own (QSM s0 passes an undecided head-on pedestrian on the left 98 % of the
  time), and the distilled base keeps the pooled experts' side *probabilities* but spreads the minority
  side's actions so thinly that it is no distinct mode (results/base/multimodality_probe.md). With the
  mirror, every near-symmetric state has both sides in the data in equal measure. Train and held-out
  rows stay split by whole episodes: an episode's mirror image is on the same side of the split.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch
from torch import Tensor

from socnav_mj.algos.hparams import (
    COUNT,
    LEARNING_RATE,
    Rule,
    at_least,
    check_overrides,
    interval,
    parse_sets,
    positive,
    validate_config,
)
from socnav_mj.argtypes import float_in, nonneg_int, positive_float, positive_int
from socnav_mj.diffusion import DiffusionConfig, DiffusionPolicy
from socnav_mj.eval.suites import DISTILL_LOSS_SEED_OFFSET, DISTILL_VAL_SEED_OFFSET
from socnav_mj.pipeline.collect import COLLECT_DATA, OBS_KEYS, load_dataset, sha256_file
from socnav_mj.pipeline.common import (
    ConfigMismatchError,
    PipelineError,
    RunDirError,
    csv_truncate,
    device_arg,
    package_versions,
)
from socnav_mj.pipeline.run_folder import (
    RunFolder,
    StopSignals,
    identity_diffs,
    resume_hint,
    stopped_exit,
)
from socnav_mj.policies.base import make_encoder

try:
    from tqdm.auto import tqdm
except ImportError:  # pragma: no cover
    tqdm = None

STATE_FORMAT = "socnav_mj.distill.state/1"
LOSS_COLS = ("step", "loss", "lr", "ema_decay", "wall_s")
VAL_COLS = ("step", "val_loss_raw", "val_loss_ema")
VAL_ROWS_MAX = 4096


@dataclass(frozen=True)
class DistillSpec:
    """Hyperparameters of one distillation run (all stored in config.json and the checkpoint)."""

    steps: int
    batch: int = 256
    seed: int = 0
    lr: float = 3e-4
    betas: tuple[float, float] = (0.95, 0.999)
    weight_decay: float = 1e-6
    warmup: int = 500
    ema: bool = True
    ema_power: float = 0.75
    ema_max: float = 0.9999
    checkpoint_every: int = 1000
    log_every: int = 100
    val_fraction: float = 0.05
    # Fidelity, measured (experiments/distill_fidelity.py, results/fidelity/): on Corridor5 ORCA demos a
    # 32-wide, 2-head encoder trained 20k-30k steps reproduced the demonstrator's 86 % as 14-32 %; 64 wide,
    # 4 heads and 60k steps reach 74 %. The distilled base underfits long before it overfits.
    embed_dim: int = 64
    gat_heads: int = 4
    gat_layers: int = 1
    hidden_dim: int = DiffusionConfig.hidden_dim  # the denoiser's defaults live in DiffusionConfig
    num_layers: int = DiffusionConfig.num_layers
    mirror: bool = False  # add every row reflected left <-> right (module docstring)

    #: allowed values, checked at construction (hparams.validate_config, with the field types)
    RULES: ClassVar[dict[str, Rule]] = {
        "steps": COUNT, "batch": COUNT, "seed": at_least(0), "lr": LEARNING_RATE,
        "betas": interval(0.0, 1.0, hi_open=True), "weight_decay": at_least(0), "warmup": at_least(0),
        "ema_power": positive(), "ema_max": interval(0.0, 1.0, hi_open=True),
        "checkpoint_every": COUNT, "log_every": COUNT,
        "val_fraction": interval(0.0, 0.5, hi_open=True), "embed_dim": COUNT, "gat_heads": COUNT,
        "gat_layers": COUNT, "hidden_dim": COUNT, "num_layers": COUNT,
    }  # fmt: skip

    def __post_init__(self) -> None:
        validate_config(self)  # also makes betas a tuple of floats

    def encoder_config(self) -> dict[str, Any]:
        return {"robot_dim": 5, "ped_dim": 4, "embed_dim": self.embed_dim, "heads": self.gat_heads,
                "num_layers": self.gat_layers}  # fmt: skip

    def diffusion_config(self) -> DiffusionConfig:
        return DiffusionConfig(hidden_dim=self.hidden_dim, num_layers=self.num_layers)

    def lr_at(self, step: int) -> float:
        """Linear warm-up over `warmup` steps, then cosine to 0 at `steps` (step is 0-based)."""
        if self.warmup > 0 and step < self.warmup:
            return self.lr * (step + 1) / self.warmup
        span = max(self.steps - self.warmup, 1)
        return self.lr * 0.5 * (1.0 + math.cos(math.pi * min(step - self.warmup, span) / span))

    def ema_decay(self, step: int) -> float:
        """diffusers EMAModel decay after `step` optimiser steps (1-based), update_after_step=0."""
        return max(0.0, min(self.ema_max, 1.0 - (1.0 + max(step - 1, 0)) ** -self.ema_power))


# ---------------------------------------------------------------------------------- data
@dataclass
class Pool:
    """Pooled tensors of all datasets, split into train/val rows by whole episodes."""

    obs: dict[str, Tensor]
    action: Tensor
    train_rows: Tensor  # (S_train,) int64
    val_rows: Tensor  # (S_val,) int64
    sources: list[dict[str, Any]]


def load_pool(paths: Sequence[str | Path], val_fraction: float, seed: int, mirror: bool = False) -> Pool:
    """Load, validate and pool datasets (pedestrian slots padded to the largest N).

    With `mirror`, rows S..2S-1 are rows 0..S-1 reflected left <-> right, each in its original's split.
    """
    if not paths:
        raise ValueError("distill needs at least one --data file")
    loaded = [load_dataset(p) for p in paths]
    datasets = [d for d in loaded if d.steps > 0]  # an expert that never succeeded adds nothing
    if not datasets:
        counts = ", ".join(f"{d.path}: {int(d.arrays['ep_kept'].sum())}/{d.arrays['ep_seed'].shape[0]}"
                           for d in loaded)  # fmt: skip
        raise PipelineError(f"no successful episode in any dataset (kept/tried: {counts}); "
                            "a success-only base cannot be distilled from these experts")
    n_max = max(d.num_slots for d in datasets)
    parts: dict[str, list[np.ndarray]] = {k: [] for k in (*OBS_KEYS, "action")}
    episode_ids: list[np.ndarray] = []
    sources = []
    offset = 0
    for d in datasets:
        a = d.arrays
        pad = n_max - d.num_slots
        parts["robot"].append(a["robot"])
        parts["pedestrians"].append(np.pad(a["pedestrians"], ((0, 0), (0, pad), (0, 0))))
        parts["mask"].append(np.pad(a["mask"], ((0, 0), (0, pad))))
        parts["action"].append(a["action"])
        episode_ids.append(a["episode"].astype(np.int64) + offset)
        offset += int(a["ep_seed"].shape[0])
        sources.append({"path": str(d.path), "sha256": sha256_file(d.path), "steps": d.steps,
                        "episodes_kept": int(a["ep_kept"].sum()),
                        "episodes_tried": int(a["ep_seed"].shape[0]), "task": d.metadata.get("task"),
                        "robot": d.metadata.get("robot"),
                        "experts": [{k: e.get(k) for k in ("path", "sha256", "kind", "algo", "tried",
                                                            "kept")}
                                    for e in d.metadata.get("experts", [])]})  # fmt: skip
    sources += [{"path": str(d.path), "sha256": sha256_file(d.path), "steps": 0, "episodes_kept": 0,
                 "episodes_tried": int(d.arrays["ep_seed"].shape[0]), "skipped": "no successful episode"}
                for d in loaded if d.steps == 0]  # fmt: skip
    cat = {k: torch.from_numpy(np.concatenate(v)) for k, v in parts.items()}
    episodes = np.concatenate(episode_ids)
    unique = np.unique(episodes)
    n_val = int(round(val_fraction * unique.size)) if unique.size >= 10 else 0
    rng = np.random.default_rng(seed)
    val_eps = rng.permutation(unique)[:n_val]
    is_val = np.isin(episodes, val_eps)
    train_rows, val_rows = np.flatnonzero(~is_val), np.flatnonzero(is_val)[:VAL_ROWS_MAX]
    obs, action = {k: cat[k] for k in OBS_KEYS}, cat["action"]
    if mirror:
        from socnav_mj.suite import mirror_action, mirror_observation

        n = action.shape[0]
        flipped = mirror_observation(obs)
        obs = {k: torch.cat([obs[k], flipped[k]]) for k in OBS_KEYS}
        action = torch.cat([action, mirror_action(action)])
        train_rows = np.concatenate([train_rows, train_rows + n])
        val_rows = np.concatenate([val_rows[:VAL_ROWS_MAX // 2], val_rows[:VAL_ROWS_MAX // 2] + n])
    return Pool(
        obs=obs, action=action, train_rows=torch.from_numpy(train_rows),
        val_rows=torch.from_numpy(val_rows), sources=sources,
    )  # fmt: skip


def build_policy(spec: DistillSpec) -> DiffusionPolicy:
    """A fresh DDPM policy on a GATv2 encoder, initialised from `spec.seed` (global RNG untouched)."""
    enc_cfg = spec.encoder_config()
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(spec.seed)
        encoder = make_encoder(enc_cfg)
        return DiffusionPolicy(encoder, encoder.out_dim, spec.diffusion_config(), enc_cfg)


def _rows(pool: Pool, rows: Tensor, device: torch.device | str = "cpu") -> tuple[dict[str, Tensor], Tensor]:
    """The pool's `rows` (a minibatch, gathered on the CPU where the pool lives) on `device`."""
    return ({k: v[rows].to(device, non_blocking=True) for k, v in pool.obs.items()},
            pool.action[rows].to(device, non_blocking=True))


@torch.no_grad()
def val_loss(policy: DiffusionPolicy, pool: Pool, seed: int, chunk: int = 1024) -> float | None:
    """ε-MSE on the held-out rows with a fixed generator (same t, ε every time it is called)."""
    if pool.val_rows.numel() == 0:
        return None
    gen = torch.Generator().manual_seed(seed + DISTILL_VAL_SEED_OFFSET)  # CPU: the same on any device
    device = next(policy.parameters()).device
    total, n = 0.0, 0
    for i in range(0, pool.val_rows.numel(), chunk):
        obs, act = _rows(pool, pool.val_rows[i:i + chunk], device)
        total += float(policy.loss(obs, act, generator=gen)) * act.shape[0]
        n += act.shape[0]
    return total / n


class EMA:
    """Exponential moving average of a module's floating-point parameters (diffusers schedule)."""

    def __init__(self, module: torch.nn.Module) -> None:
        self.shadow = {k: p.detach().clone() for k, p in module.named_parameters()}

    @torch.no_grad()
    def update(self, module: torch.nn.Module, decay: float) -> None:
        for k, p in module.named_parameters():
            self.shadow[k].lerp_(p.detach(), 1.0 - decay)

    def copy_to(self, module: torch.nn.Module) -> None:
        with torch.no_grad():
            for k, p in module.named_parameters():
                p.copy_(self.shadow[k])


def _read_loss_curve(path: Path, max_points: int = 200) -> list[list[float]]:
    if not path.exists():
        return []
    with open(path) as f:
        rows = [(int(r["step"]), float(r["loss"])) for r in csv.DictReader(f)]
    stride = max(1, math.ceil(len(rows) / max_points))
    picked = rows[::stride] + ([rows[-1]] if rows and (len(rows) - 1) % stride else [])
    return [[s, round(v, 6)] for s, v in picked]


# ---------------------------------------------------------------------------------- training
BASE_NAME = "base.pt"  # the final checkpoint in a distill run folder
#: what makes up a distill run folder's data (a fresh start into a folder holding any of it is refused)
DISTILL_DATA = ("config.json", "loss.csv", "val.csv", BASE_NAME)


def distill(
    data: Sequence[str | Path],
    out: str | Path,
    spec: DistillSpec,
    *,
    resume: bool = False,
    progress: bool = True,
    command: Sequence[str] | None = None,
    stop_after: int | None = None,
    checkpoint_minutes: float = 5.0,
    device: str | torch.device = "cpu",
) -> dict[str, Any]:
    """Train the base policy on pooled `data` in the run folder `out`; returns a summary.

    `device` (cpu, cuda, cuda:N, auto) is where the policy trains; the data stay on the CPU and one
    minibatch moves per step, the generators stay on the CPU, and the saved files load anywhere.
    It is not part of the run's config: a run may resume on another device.

    `data` are dataset files or collect run folders. The final checkpoint is `<out>/base.pt`
    (DiffusionPolicy.save). `out` is locked for the whole call and only created once the data and the
    model are built. Checkpoints (`state.pt`) every
    `spec.checkpoint_every` steps (with a held-out loss row), every `checkpoint_minutes` of wall time
    and on SIGTERM/SIGINT (then the summary has `stopped_by_signal`). `stop_after` ends this call
    after that many steps (with a checkpoint), as a kill would: tests use it to check that
    `resume=True` continues exactly.
    """
    folder = RunFolder(out, checkpoint="state.pt", data_names=DISTILL_DATA)
    try:
        return _distill(data, spec, folder, resume=resume, progress=progress, command=command,
                        stop_after=stop_after, checkpoint_minutes=checkpoint_minutes, device=device)
    finally:
        folder.release()


def _distill(
    data: Sequence[str | Path],
    spec: DistillSpec,
    folder: RunFolder,
    *,
    resume: bool,
    progress: bool,
    command: Sequence[str] | None,
    stop_after: int | None,
    checkpoint_minutes: float,
    device: str | torch.device = "cpu",
) -> dict[str, Any]:
    """`distill` on an unlocked `folder`, which it locks once everything is validated."""
    from socnav_mj.algos.runtime import resolve_device, tune_allocator

    device = resolve_device(device)
    tune_allocator()  # freed tensors stay in the process (same numbers, no page faults per step)
    run = folder.path
    out = run / BASE_NAME
    if run.suffix == ".pt":  # the former form of --out: the checkpoint file
        raise ValueError(f"--out is distill's run folder (it gets {BASE_NAME}, state.pt and the logs), "
                         f"not a checkpoint file: got {run}; drop the .pt")
    held = [n for n in COLLECT_DATA if (run / n).exists()]
    if held:  # `--data DIR --out DIR`: the dataset's folder is not distill's
        raise RunDirError(f"{run} is a collect run folder (it holds {', '.join(held)}); give distill "
                          "a folder of its own as --out")
    pool = load_pool(data, spec.val_fraction, spec.seed, mirror=spec.mirror)
    spec_json = json.loads(json.dumps(asdict(spec)))
    if not spec.mirror:  # runs from before the flag existed keep an identical config (resumable)
        del spec_json["mirror"]
    config = {"spec": spec_json,
              "datasets": [{"sha256": s["sha256"], "steps": s["steps"]} for s in pool.sources],
              "encoder_config": spec.encoder_config(),
              "diffusion_config": json.loads(json.dumps(asdict(spec.diffusion_config())))}  # fmt: skip
    loss_csv, val_csv = run / "loss.csv", run / "val.csv"

    policy = build_policy(spec).to(device)  # initialised on the CPU: the same weights on any device
    opt = torch.optim.AdamW(policy.parameters(), lr=spec.lr, betas=spec.betas,
                            weight_decay=spec.weight_decay)  # fmt: skip
    ema = EMA(policy) if spec.ema else None
    g_data = torch.Generator().manual_seed(spec.seed)
    g_loss = torch.Generator().manual_seed(spec.seed + DISTILL_LOSS_SEED_OFFSET)
    step, wall_prev, window = 0, 0.0, [0.0, 0]
    history: list[list[float]] = []
    resumed_from = None
    folder.acquire()
    if folder.prepare(resume):
        stored = folder.read_config()
        if stored != config:
            keys = sorted(set(stored) | set(config))
            raise ConfigMismatchError(
                f"cannot resume {run}: its config.json differs from this command "
                f"({'; '.join(identity_diffs(stored, config, keys))}); pick another --out"
            )
        st = folder.load_checkpoint(STATE_FORMAT)
        policy.load_state_dict(st["model"])
        opt.load_state_dict(st["optim"])
        if ema is not None:
            ema.shadow = {k: v.to(device).clone() for k, v in st["ema"].items()}
        g_data.set_state(st["g_data"])
        g_loss.set_state(st["g_loss"])
        step, wall_prev = int(st["step"]), float(st["wall_s"])
        window = [float(st["window"][0]), int(st["window"][1])]
        history = [list(map(float, h)) for h in st["val_history"]]
        csv_truncate(loss_csv, int(st["loss_csv_bytes"]))
        csv_truncate(val_csv, int(st["val_csv_bytes"]))
        resumed_from = step
    else:
        for path, cols in ((loss_csv, LOSS_COLS), (val_csv, VAL_COLS)):
            path.write_text(",".join(cols) + "\n")
        folder.write_config(config)

    def checkpoint(val: bool = True) -> None:
        """Save state.pt; with `val`, first log the held-out losses (a timed checkpoint does not, so
        val.csv holds the same rows whatever the machine's speed)."""
        if not val:
            return save_state()
        vr = val_loss(policy, pool, spec.seed)
        ve = None
        if ema is not None and pool.val_rows.numel():
            backup = {k: p.detach().clone() for k, p in policy.named_parameters()}
            ema.copy_to(policy)
            ve = val_loss(policy, pool, spec.seed)
            with torch.no_grad():
                for k, p in policy.named_parameters():
                    p.copy_(backup[k])
        if not history or history[-1][0] != step:
            history.append([step, vr if vr is not None else float("nan"),
                            ve if ve is not None else float("nan")])  # fmt: skip
            with open(val_csv, "a") as f:
                f.write(f"{step},{_f(vr)},{_f(ve)}\n")
        save_state()

    def save_state() -> None:
        folder.save_checkpoint({
            "format": STATE_FORMAT, "step": step, "model": policy.state_dict(),
            "ema": ema.shadow if ema is not None else {}, "optim": opt.state_dict(),
            "g_data": g_data.get_state(), "g_loss": g_loss.get_state(),
            "window": [window[0], window[1]], "wall_s": wall_prev + (time.perf_counter() - t0),
            "val_history": history, "loss_csv_bytes": loss_csv.stat().st_size,
            "val_csv_bytes": val_csv.stat().st_size,
        })  # fmt: skip

    n_train = pool.train_rows.numel()
    t0 = time.perf_counter()
    end = spec.steps if stop_after is None else min(spec.steps, step + stop_after)
    bar = tqdm(total=spec.steps, initial=step, desc="distill", file=sys.stderr, leave=False,
               disable=not progress) if tqdm is not None else None  # fmt: skip
    policy.train()
    loss_f = float("nan")
    saved_at, last_ckpt = step, time.monotonic()
    with StopSignals() as stop, open(loss_csv, "a", buffering=1) as log:
        while step < end and not stop.stop:
            lr = spec.lr_at(step)
            for group in opt.param_groups:
                group["lr"] = lr
            idx = torch.randint(0, n_train, (spec.batch,), generator=g_data)
            obs, act = _rows(pool, pool.train_rows[idx], device)
            loss = policy.loss(obs, act, generator=g_loss)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            step += 1
            decay = spec.ema_decay(step)
            if ema is not None:
                ema.update(policy, decay)
            loss_f = float(loss.detach())
            if not math.isfinite(loss_f):
                raise PipelineError(f"distill loss became {loss_f} at step {step}")
            window[0] += loss_f
            window[1] += 1
            if step % spec.log_every == 0 or step == spec.steps:
                wall = wall_prev + time.perf_counter() - t0
                log.write(f"{step},{window[0] / window[1]:.6f},{lr:.6g},{decay:.6f},{wall:.2f}\n")
                window = [0.0, 0]
            if bar is not None:
                bar.update(1)
                if step % 50 == 0:
                    bar.set_postfix(loss=f"{loss_f:.4f}")
            if step % spec.checkpoint_every == 0 or step == end:
                checkpoint()
            elif time.monotonic() - last_ckpt >= 60.0 * checkpoint_minutes:
                checkpoint(val=False)
            else:
                continue
            saved_at, last_ckpt = step, time.monotonic()
        if stop.stop and saved_at != step:  # a signal: finish this step, then checkpoint
            checkpoint()
    if bar is not None:
        bar.close()
    wall_total = wall_prev + time.perf_counter() - t0
    summary: dict[str, Any] = {
        "out": str(out), "folder": str(run), "step": step, "steps": spec.steps,
        "complete": step >= spec.steps, "resumed_from": resumed_from, "wall_s": wall_total,
        "train_rows": n_train, "val_rows": int(pool.val_rows.numel()),
        "datasets": [s["path"] for s in pool.sources],
        "stopped_by_signal": stop.signum if step < spec.steps else None,
    }  # fmt: skip
    if step < spec.steps:
        return summary

    curve = _read_loss_curve(loss_csv)
    final_window = [v for s, v in curve if s > 0.9 * spec.steps] or [curve[-1][1]]
    last_val = history[-1] if history else [step, float("nan"), float("nan")]
    if ema is not None:
        ema.copy_to(policy)
    policy.eval()
    metadata = {
        "kind": "socnav_mj.base_policy", "weights": "ema" if ema is not None else "raw",
        "datasets": pool.sources, "steps": spec.steps, "batch": spec.batch,
        "spec": json.loads(json.dumps(asdict(spec))), "command": list(command) if command else None,
        "versions": package_versions(),
        "training_loss": {"first": curve[0][1] if curve else None,
                          "final": float(np.mean(final_window)), "curve": curve},
        "val_loss": {"raw": _nan_none(last_val[1]), "ema": _nan_none(last_val[2]),
                     "history": [[int(h[0]), _nan_none(h[1]), _nan_none(h[2])] for h in history]},
        "train_rows": n_train, "val_rows": int(pool.val_rows.numel()), "wall_s": wall_total,
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }  # fmt: skip
    policy.save(out, metadata)
    summary.update({"weights": metadata["weights"], "loss_first": metadata["training_loss"]["first"],
                    "loss_final": metadata["training_loss"]["final"],
                    "val_loss_raw": metadata["val_loss"]["raw"],
                    "val_loss_ema": metadata["val_loss"]["ema"], "checksum": policy.checksum(),
                    "bytes": out.stat().st_size, "steps_per_s": (step - (resumed_from or 0)) /
                    max(time.perf_counter() - t0, 1e-9)})  # fmt: skip
    return summary


def _f(v: float | None) -> str:
    return "" if v is None else f"{v:.6f}"


def _nan_none(v: float) -> float | None:
    return None if v is None or (isinstance(v, float) and math.isnan(v)) else float(v)


# ---------------------------------------------------------------------------------- CLI
def add_spec_args(p: Any) -> None:
    """Hyperparameter flags shared by distill and build-base."""
    p.add_argument("--batch", type=positive_int, default=DistillSpec.batch)
    p.add_argument("--lr", type=positive_float, default=DistillSpec.lr)
    p.add_argument("--warmup", type=nonneg_int, default=DistillSpec.warmup)
    p.add_argument("--checkpoint-every", dest="checkpoint_minutes", type=positive_float, default=5.0,
                   metavar="MINUTES", help="minutes of wall time between checkpoints (default 5)")
    p.add_argument("--checkpoint-every-steps", dest="checkpoint_every", type=positive_int,
                   default=DistillSpec.checkpoint_every, metavar="N",
                   help="also checkpoint (and log held-out losses) every N steps")
    p.add_argument("--val-fraction", type=float_in(0.0, 0.5, hi_open=True),
                   default=DistillSpec.val_fraction, help="held-out episodes, in [0, 0.5)")
    p.add_argument("--hidden-dim", type=positive_int, default=DistillSpec.hidden_dim,
                   help="denoiser MLP width (DiffusionConfig.hidden_dim)")
    p.add_argument("--num-layers", type=positive_int, default=DistillSpec.num_layers,
                   help="denoiser hidden layers (DiffusionConfig.num_layers)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override any other DistillSpec field with a TOML value, e.g. "
                        "--set embed_dim=32 (applied after the flags above)")
    p.add_argument("--no-ema", action="store_true", help="save the raw weights instead of the EMA")
    p.add_argument("--mirror", action="store_true",
                   help="also train on every row reflected left <-> right (not in the paper; see distill.py)")


def register(sub: Any) -> None:
    """Add `socnav-mj distill` to the CLI's subparsers (see cli.PIPELINE_COMMANDS)."""
    p = sub.add_parser("distill", help=f"DDPM imitation of collected expert data -> <out>/{BASE_NAME}")
    p.add_argument("--data", action="append", required=True, metavar="PATH",
                   help="a `socnav-mj collect` run folder (its dataset.npz) or a dataset file; repeat "
                        "to pool several experts")
    p.add_argument("--out", required=True, metavar="DIR",
                   help=f"run folder: {BASE_NAME} (final checkpoint), config.json, loss.csv, val.csv, "
                        "state.pt")
    p.add_argument("--steps", type=positive_int, required=True)
    p.add_argument("--seed", type=nonneg_int, default=0)
    p.add_argument("--run-dir", action=_RunDirGone, help=argparse.SUPPRESS)
    p.add_argument("--resume", action="store_true")
    add_spec_args(p)
    p.add_argument("--threads", type=positive_int, default=1, help="torch CPU threads")
    p.add_argument("--device", default="cpu", type=device_arg, metavar="cpu|cuda|cuda:N|auto",
                   help="where the policy trains (auto: CUDA when present); not part of the run's "
                        "config, so a resume may change it")
    p.add_argument("--stop-after", type=positive_int, default=None, help=argparse.SUPPRESS)
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_distill)


class _RunDirGone(argparse.Action):
    """`--run-dir` of the former CLI: a one-line error pointing at `--out` (never silently ignored,
    or logs would land somewhere the user does not expect)."""

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace,
                 values: Any, option_string: str | None = None) -> None:
        raise argparse.ArgumentError(self, f"--run-dir is gone: --out DIR is the run folder (it gets "
                                           f"{BASE_NAME}, state.pt and the logs); pass --out {values}")


def spec_from_args(args: Any, steps: int, seed: int) -> DistillSpec:
    """The spec of the flags, then `--set key=value` (checked against DistillSpec's fields)."""
    flags = dict(steps=steps, batch=args.batch, seed=seed, lr=args.lr, warmup=args.warmup,
                 ema=not args.no_ema, checkpoint_every=args.checkpoint_every,
                 val_fraction=args.val_fraction, hidden_dim=args.hidden_dim,
                 num_layers=args.num_layers, mirror=args.mirror)  # fmt: skip
    sets = check_overrides(DistillSpec, parse_sets(getattr(args, "set", None) or []), "distill")
    return DistillSpec(**(flags | sets))


def spec_flags(args: Any) -> list[str]:
    """The `add_spec_args` flags of parsed `args`, as a command line records them (size flags if not default)."""
    flags = ["--batch", str(args.batch), "--lr", str(args.lr), "--warmup", str(args.warmup),
             "--checkpoint-every", str(args.checkpoint_minutes),
             "--checkpoint-every-steps", str(args.checkpoint_every),
             "--val-fraction", str(args.val_fraction)]  # fmt: skip
    flags += ["--no-ema"] * args.no_ema + ["--mirror"] * args.mirror
    flags += [x for item in getattr(args, "set", None) or [] for x in ("--set", item)]
    for flag, value, default in (("--hidden-dim", args.hidden_dim, DistillSpec.hidden_dim),
                                 ("--num-layers", args.num_layers, DistillSpec.num_layers)):
        flags += [flag, str(value)] if value != default else []
    return flags


def cmd_distill(args: Any) -> int:
    torch.set_num_threads(args.threads)
    spec = spec_from_args(args, args.steps, args.seed)
    command = ["socnav-mj", "distill", *[x for d in args.data for x in ("--data", d)],
               "--out", str(args.out), "--steps", str(args.steps), "--seed", str(args.seed),
               *spec_flags(args)]  # fmt: skip
    command += ["--device", args.device] * (args.device != "cpu")
    result = distill(args.data, args.out, spec, resume=args.resume,
                     progress=not args.no_progress, command=command, stop_after=args.stop_after,
                     checkpoint_minutes=args.checkpoint_minutes, device=args.device)  # fmt: skip
    stopped = stopped_exit("distill", result, f" at step {result.get('step')}; checkpoint written",
                           command, args.json)
    if stopped is not None:
        return stopped
    if args.json:
        print(json.dumps(result))
    elif result["complete"]:
        print(f"{result['out']}: {result['steps']} steps on {result['train_rows']} rows in "
              f"{result['wall_s']:.0f} s; loss {result['loss_first']:.4f} -> {result['loss_final']:.4f}, "
              f"val {result['val_loss_raw']} (raw) / {result['val_loss_ema']} (ema); "
              f"saved {result['weights']} weights ({result['bytes'] / 1e6:.2f} MB)")
    else:
        print(f"stopped at step {result['step']}/{result['steps']} (run folder {result['folder']}); "
              f"{resume_hint(command)}")
    return 0


__all__ = ["DistillSpec", "Pool", "build_policy", "distill", "load_pool", "register", "spec_flags",
           "val_loss"]
