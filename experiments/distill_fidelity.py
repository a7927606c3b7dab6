"""How faithfully does DDPM distillation reproduce its demonstrator? (target: the base within 5 points).

Trains one base with `socnav_mj.pipeline.distill` on a collected dataset (architecture/steps from the
flags), then measures on the dataset's held-out episodes the open-loop action error |a_base - a_demo|
(random noise and w = 0), and closed-loop success / collision against the demonstrator on validation
seeds of a task. Writes <out>/fidelity.json.

    python experiments/distill_fidelity.py --data runs/base_orca_il/corridor5_orca_il.npz \
        --task Corridor5 --demo ref:orca_il --steps 20000 --embed-dim 64 --heads 4 --out runs/fidelity/e64
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", action="append", required=True)
    ap.add_argument("--task", default="Corridor5")
    ap.add_argument("--demo", default="ref:orca_il", help="demonstrator: ref:<name> or an expert.pt")
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--embed-dim", type=int, default=32)
    ap.add_argument("--heads", type=int, default=2)
    ap.add_argument("--gat-layers", type=int, default=1)
    ap.add_argument("--hidden", type=int, default=256)
    ap.add_argument("--layers", type=int, default=3)
    ap.add_argument("--episodes", type=int, default=50, help="closed-loop validation seeds")
    ap.add_argument("--base", default=None, help="skip training: evaluate this checkpoint")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import gymnasium
    import torch

    import socnav_mj  # noqa: F401
    from socnav_mj.eval import evaluate, suite_seeds
    from socnav_mj.pipeline.collect import resolve_expert
    from socnav_mj.pipeline.distill import DistillSpec, distill, load_pool
    from socnav_mj.policies import load_base_policy

    torch.set_num_threads(1)
    args.out.mkdir(parents=True, exist_ok=True)
    base_path = Path(args.base) if args.base else args.out / "distill" / "base.pt"
    spec = DistillSpec(steps=args.steps, embed_dim=args.embed_dim, gat_heads=args.heads,
                       gat_layers=args.gat_layers, hidden_dim=args.hidden, num_layers=args.layers)
    train_info = None
    if args.base is None:
        resume = (args.out / "distill" / "state.pt").is_file()  # --resume needs a checkpoint
        train_info = distill(args.data, args.out / "distill", spec, resume=resume,
                             progress=sys.stderr.isatty())
    base = load_base_policy(base_path, seed=0)
    pool = load_pool(args.data, spec.val_fraction, spec.seed)
    rows = pool.val_rows.numpy()
    obs = {k: v[rows].numpy() for k, v in pool.obs.items()}
    demo_a = pool.action[rows].numpy()
    err_rand = np.linalg.norm(base.act(obs) - demo_a, axis=1)
    err_zero = np.linalg.norm(base.act(obs, noise=np.zeros((len(rows), 2))) - demo_a, axis=1)

    def make_env():
        return gymnasium.make(f"socnav_mj/{args.task}-v0", robot="holonomic")

    seeds = suite_seeds("val", args.episodes)
    closed = {}
    for name, policy in (("base", base), ("demo", resolve_expert(args.demo).policy)):
        summary, _ = evaluate(make_env, policy, seeds, progress=False)
        closed[name] = {k: summary[k] for k in ("success_rate", "collision_rate", "timeout_rate",
                                                "nav_time")}  # fmt: skip
    result = {
        "data": args.data, "task": args.task, "demo": args.demo, "spec": spec.__dict__ | {"betas": list(spec.betas)},
        "val_rows": int(len(rows)),
        "open_loop_error": {"random_noise_mean": float(err_rand.mean()), "zero_noise_mean": float(err_zero.mean()),
                            "random_noise_p90": float(np.quantile(err_rand, 0.9))},
        "closed_loop": closed, "train": train_info and {k: train_info.get(k) for k in (
            "loss_final", "val_loss_ema", "wall_s", "weights", "bytes")},
    }  # fmt: skip
    (args.out / "fidelity.json").write_text(json.dumps(result, indent=2))
    print(json.dumps({"open_loop": result["open_loop_error"], "closed_loop": closed}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
