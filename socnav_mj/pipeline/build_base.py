"""`socnav-mj build-base`: pretrain → collect → distill, the paper's base-policy recipe in one command.

The paper compares three bases (Sec. V-C 3): multi-seed QSM (`--algo qsm --seeds 0 1 2`), multi-seed SAC
(`--algo sac --seeds 0 1 2`) and single-seed QSM (`--algo qsm --seeds 0`). Each stage reuses its output when
it exists, so a rerun after a kill continues where it stopped:
- experts: `assets/policies/experts/<algo>_s<seed>.pt` (or `--experts-dir`) are reused unless `--retrain`;
  otherwise `socnav_mj.pipeline.pretrain` trains `<out>/experts/<algo>_s<seed>/` (resumable);
- datasets: one collect run folder per expert, `<out>/data/<algo>_s<seed>/` (dataset.npz; resumed from
  its shards, and a finished matching one is reported instead of redone), so the single-seed base can
  share seed 0's data;
- distillation: the distill run folder `<out>/distill/` (resumed; its `base.pt` is copied to
  `<out>/base.pt`); `--export PATH` also copies it to PATH with a JSON sidecar (config, metrics, the
  command that rebuilds it).
Each stage's record holds the `socnav-mj pretrain|collect|distill` command that runs it alone.
"""

from __future__ import annotations

import importlib
import json
import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch

from socnav_mj._paths import ASSETS_DIR, from_portable, portable_path
from socnav_mj.argtypes import Distinct, nonneg_int, positive_int
from socnav_mj.pipeline.collect import (
    MANIFEST_NAME,
    CollectSpec,
    collect,
    normalize_task,
    resolve_expert,
    sha256_file,
)
from socnav_mj.pipeline.common import (
    PipelineError,
    atomic_write,
    atomic_write_json,
    device_arg,
    package_versions,
)
from socnav_mj.pipeline.distill import BASE_NAME, add_spec_args, distill, spec_flags, spec_from_args

EXPERTS_DIR = ASSETS_DIR / "policies" / "experts"


def expert_name(algo: str, seed: int) -> str:
    return f"{algo}_s{seed}"


def ensure_expert(algo: str, seed: int, *, experts_dir: Path, out: Path, task: str, robot: str,
                  steps_pretrain: int | None, retrain: bool, progress: bool,
                  device: str = "cpu") -> dict[str, Any]:
    """Path (and provenance) of expert `algo`/`seed`: the shipped file, or a pretrain run (on
    `device`)."""
    shipped = experts_dir / f"{expert_name(algo, seed)}.pt"
    if shipped.is_file() and not retrain:
        return {"path": portable_path(shipped), "source": "existing", "sha256": sha256_file(shipped)}
    if steps_pretrain is None:
        why = "--retrain was given" if shipped.is_file() else f"{shipped} does not exist"
        raise PipelineError(f"expert {expert_name(algo, seed)} must be trained ({why}): pass --steps-pretrain N")
    try:
        pretrain = importlib.import_module("socnav_mj.pipeline.pretrain")
    except ImportError as exc:
        raise PipelineError(
            f"expert {expert_name(algo, seed)} must be trained but socnav_mj.pipeline.pretrain is not "
            f"importable ({exc}); put expert checkpoints in {experts_dir} instead"
        ) from exc
    run = out / "experts" / expert_name(algo, seed)
    spec = pretrain.RunSpec(algo=algo, task=task, robot=robot, seed=seed, steps=steps_pretrain,
                            device=device)
    resume = (run / "checkpoint.pt").is_file()  # continue a killed build; --resume needs a checkpoint
    command = ["socnav-mj", "pretrain", "--algo", algo, "--task", task, "--robot", robot,
               "--seed", str(seed), "--steps", str(steps_pretrain), "--out", str(run),
               *["--resume"] * resume, *["--device", device] * (device != "cpu")]  # fmt: skip
    result = pretrain.train(spec, run, resume=resume, progress=progress, command=command)
    path = run / "expert.pt"
    if not path.is_file():
        raise PipelineError(f"pretrain finished without writing {path}")
    return {"path": portable_path(path), "source": "pretrained", "sha256": sha256_file(path),
            "pretrain": {k: result.get(k) for k in ("env_steps", "episodes", "wall_s", "last_eval")}}


def build_base(
    algo: str, seeds: Sequence[int], out: str | Path, *, task: str = "Square30",
    robot: str = "holonomic", steps_pretrain: int | None = None, episodes_collect: int = 5000,
    steps_distill: int = 60000, retrain: bool = False, experts_dir: str | Path = EXPERTS_DIR,
    collect_seed: int = 0, num_envs: int = 8, distill_args: Any = None, export: str | Path | None = None,
    progress: bool = True, command: Sequence[str] | None = None, num_pedestrians: int | None = None,
    device: str = "cpu",
) -> dict[str, Any]:
    """Run (or resume) the three stages; returns a summary that is also written to `<out>/build.json`.
    `device` is where pretrain and distill train (collection acts on the CPU)."""
    task = normalize_task(task)  # one recorded name for any spelling
    if algo not in ("qsm", "sac"):
        raise ValueError(f"--algo must be qsm or sac, got {algo!r}")
    if not seeds or len(set(seeds)) != len(seeds):
        raise ValueError(f"--seeds must be distinct, got {list(seeds)}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    experts = [ensure_expert(algo, s, experts_dir=Path(experts_dir), out=out, task=task, robot=robot,
                             steps_pretrain=steps_pretrain, retrain=retrain, progress=progress,
                             device=device)
               for s in seeds]  # fmt: skip
    cspec = CollectSpec(task=task, robot=robot, episodes=episodes_collect, seed=collect_seed,
                        num_envs=num_envs, num_pedestrians=num_pedestrians)  # fmt: skip
    (out / "data").mkdir(exist_ok=True)
    datasets, data_dirs = [], []
    for s, e in zip(seeds, experts, strict=True):
        run = out / "data" / expert_name(algo, s)
        resume = (run / MANIFEST_NAME).is_file()  # continue a killed build; --resume needs the manifest
        cmd = ["socnav-mj", "collect", "--expert", e["path"], "--task", task, "--robot", robot,
               "--episodes", str(episodes_collect), "--out", str(run), "--seed", str(collect_seed),
               "--envs", str(num_envs), *["--resume"] * resume]  # fmt: skip
        cmd += ["--num-pedestrians", str(num_pedestrians)] * (num_pedestrians is not None)
        summary = collect([resolve_expert(str(from_portable(e["path"])))], run, cspec,
                          progress=progress, resume=resume, command=cmd)  # fmt: skip
        if summary.get("stopped_by_signal"):
            raise PipelineError(f"collect into {run} stopped by signal {summary['stopped_by_signal']} "
                                "with its finished shards kept; rerun this build-base command to "
                                "continue")
        e["collect"] = {k: summary.get(k) for k in ("steps", "episodes_tried", "episodes_kept",
                                                     "success_rate", "collect_wall_s", "bytes")}  # fmt: skip
        datasets.append(summary["out"])  # the dataset file, as distill records it
        data_dirs.append(str(run))
    kept = sum(e["collect"]["episodes_kept"] for e in experts)
    if kept == 0:
        tried = sum(e["collect"]["episodes_tried"] for e in experts)
        atomic_write_json(out / "build.json", {
            "algo": algo, "seeds": list(seeds), "task": task, "robot": robot, "out": str(out),
            "experts": experts, "datasets": datasets, "status": "failed: no successful episode",
            "command": list(command) if command else None, "versions": package_versions()})  # fmt: skip
        raise PipelineError(
            f"the {len(experts)} {algo} experts succeeded in 0 of {tried} {task} episodes, so the "
            f"success-only dataset is empty and no base can be distilled (datasets kept in {out / 'data'}); "
            "train better experts (socnav-mj pretrain) and rerun this command"
        )
    dspec = spec_from_args(distill_args, steps_distill, 0) if distill_args is not None else None
    if dspec is None:
        from socnav_mj.pipeline.distill import DistillSpec

        dspec = DistillSpec(steps=steps_distill)
    base, drun = out / "base.pt", out / "distill"
    resume = (drun / "state.pt").is_file()
    dcmd = ["socnav-mj", "distill", *[x for d in data_dirs for x in ("--data", d)], "--out", str(drun),
            "--steps", str(steps_distill), *["--resume"] * resume,
            *(spec_flags(distill_args) if distill_args is not None else []),
            *["--device", device] * (device != "cpu")]  # fmt: skip
    minutes = getattr(distill_args, "checkpoint_minutes", 5.0)
    dres = distill(data_dirs, drun, dspec, resume=resume, progress=progress, command=dcmd,
                   checkpoint_minutes=minutes, device=device)  # fmt: skip
    if not dres["complete"]:
        raise PipelineError(f"distill in {drun} stopped at step {dres['step']}/{dres['steps']} "
                            f"(signal {dres['stopped_by_signal']}) with a checkpoint; rerun this "
                            "build-base command to continue")
    with open(drun / BASE_NAME, "rb") as src:  # the build's own copy, never half-written
        atomic_write(base, lambda f: shutil.copyfileobj(src, f))
    result = {
        "algo": algo, "seeds": list(seeds), "task": task, "robot": robot, "out": str(out),
        "base": str(base), "experts": experts, "datasets": datasets,
        "distill": {k: dres.get(k) for k in ("steps", "loss_first", "loss_final", "val_loss_raw",
                                             "val_loss_ema", "weights", "wall_s", "bytes", "checksum")},
        "command": list(command) if command else None, "versions": package_versions(),
    }  # fmt: skip
    if export is not None:
        export = Path(export)
        export.parent.mkdir(parents=True, exist_ok=True)
        with open(base, "rb") as src:  # temporary file + fsync + rename: never a half-copied export
            atomic_write(export, lambda f: shutil.copyfileobj(src, f))
        result["exported"] = str(export)
        sidecar = export.with_suffix(".json")
        previous = json.loads(sidecar.read_text()) if sidecar.exists() else {}
        atomic_write_json(sidecar, {**result, "checksum": dres.get("checksum"),
                                    "rebuild_command": result["command"],
                                    "metrics": previous.get("metrics", {})
                                    if previous.get("checksum") == dres.get("checksum") else {}})  # fmt: skip
    atomic_write_json(out / "build.json", result)
    return result


def register(sub: Any) -> None:
    """Add `socnav-mj build-base` to the CLI's subparsers (see cli.PIPELINE_COMMANDS)."""
    p = sub.add_parser("build-base", help="pretrain -> collect -> distill a base diffusion policy")
    p.add_argument("--algo", required=True, choices=("qsm", "sac"))
    p.add_argument("--seeds", type=nonneg_int, nargs="+", default=[0, 1, 2], action=Distinct)
    p.add_argument("--task", default="Square30")
    p.add_argument("--robot", default="holonomic")
    p.add_argument("--steps-pretrain", type=positive_int, default=None,
                   help="env steps per expert when one must be trained (missing or --retrain)")
    p.add_argument("--episodes-collect", type=positive_int, default=5000,
                   help="episodes per expert (paper: 5000)")
    p.add_argument("--steps-distill", type=positive_int, default=60000,
                   help="DDPM imitation steps (60k: see DistillSpec for the measured fidelity)")
    p.add_argument("--out", required=True, help="build directory (experts/, data/, distill/, base.pt)")
    p.add_argument("--retrain", action="store_true", help="train experts even if shipped ones exist")
    p.add_argument("--experts-dir", default=str(EXPERTS_DIR))
    p.add_argument("--collect-seed", type=nonneg_int, default=0)
    p.add_argument("--envs", type=positive_int, default=8, help="lock-stepped collection envs")
    add_spec_args(p)
    p.add_argument("--export", default=None, help="also copy base.pt here (e.g. assets/policies/...)")
    p.add_argument("--threads", type=positive_int, default=1)
    p.add_argument("--device", default="cpu", type=device_arg, metavar="cpu|cuda|cuda:N|auto",
                   help="where pretrain and distill train (auto: CUDA when present); collection acts "
                        "on the CPU")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_build_base)


def cmd_build_base(args: Any) -> int:
    torch.set_num_threads(args.threads)
    command = ["socnav-mj", "build-base", "--algo", args.algo, "--seeds", *map(str, args.seeds),
               "--task", args.task, "--robot", args.robot, "--episodes-collect",
               str(args.episodes_collect), "--steps-distill", str(args.steps_distill), "--out", args.out,
               "--collect-seed", str(args.collect_seed), "--envs", str(args.envs), *spec_flags(args)]  # fmt: skip
    command += ["--steps-pretrain", str(args.steps_pretrain)] * (args.steps_pretrain is not None)
    command += ["--retrain"] * args.retrain
    if args.experts_dir != str(EXPERTS_DIR):
        command += ["--experts-dir", args.experts_dir]
    if args.export:
        command += ["--export", args.export]
    command += ["--device", args.device] * (args.device != "cpu")
    result = build_base(
        args.algo, args.seeds, args.out, task=args.task, robot=args.robot,
        steps_pretrain=args.steps_pretrain, episodes_collect=args.episodes_collect,
        steps_distill=args.steps_distill, retrain=args.retrain, experts_dir=args.experts_dir,
        collect_seed=args.collect_seed, num_envs=args.envs, distill_args=args, export=args.export,
        progress=not args.no_progress, command=command, device=args.device,
    )  # fmt: skip
    if args.json:
        print(json.dumps(result))
    else:
        d = result["distill"]
        print(f"{args.algo} base from seeds {result['seeds']} -> {result['base']}")
        for e in result["experts"]:
            c = e["collect"]
            print(f"  {e['path']} ({e['source']}): kept {c['episodes_kept']}/{c['episodes_tried']} "
                  f"episodes, {c['steps']} steps")
        print(f"  distill: {d['steps']} steps, loss {d['loss_first']:.4f} -> {d['loss_final']:.4f}, "
              f"{d['weights']} weights, {d['bytes'] / 1e6:.2f} MB")
        if "exported" in result:
            print(f"  exported to {result['exported']}")
    return 0
