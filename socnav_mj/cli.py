"""`socnav-mj`: the command line of the benchmark.

Every command prints a human summary, or with `--json` exactly one JSON object on stdout
(progress bars go to stderr).
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
import time

import numpy as np

from socnav_mj.argtypes import nonneg_int, positive_int
from socnav_mj.policies import LearnExtraMissingError
from socnav_mj.rendering import RenderingUnavailableError


def _make_env_factory(task: str, robot: str | None, dynamics: str | None, **extra):
    from socnav_mj.gym import SocNavEnv

    overrides = {k: v for k, v in dict(robot=robot, dynamics=dynamics, **extra).items() if v is not None}
    SocNavEnv(task=task, **overrides).close()  # fail fast on a bad task/override
    return lambda: SocNavEnv(task=task, **overrides)


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.3f}"
    return str(v)


def print_table(rows: dict[str, dict], keys: list[str], file=None) -> None:
    file = file or sys.stdout
    header = ["policy", *keys]
    lines = [header] + [[name, *(_fmt(r.get(k)) for k in keys)] for name, r in rows.items()]
    widths = [max(len(line[i]) for line in lines) for i in range(len(header))]
    for j, line in enumerate(lines):
        print("  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(line, widths, strict=True))), file=file)
        if j == 0:
            print("  ".join("-" * w for w in widths), file=file)


SUMMARY_KEYS = [
    "success_rate", "collision_rate", "timeout_rate", "nav_time", "return",
    "violation_rate", "tracking_error",
]


def cmd_evaluate(args) -> int:
    """Evaluate on a suite (its first --episodes cases) or on any --seeds, through the same
    `evaluate_on_seeds` as the experiment scripts (the base's noise re-seeded per episode)."""
    from socnav_mj.eval import evaluate_on_seeds, parse_seeds, suite_seeds
    from socnav_mj.eval.rollout import episode_record
    from socnav_mj.gym import SocNavEnv
    from socnav_mj.suite.config import load_config

    if args.seeds is not None and (args.suite is not None or args.episodes is not None):
        raise ValueError("give either --seeds or --suite [--episodes], not both")
    seeds = (parse_seeds(args.seeds) if args.seeds is not None
             else suite_seeds(args.suite or "test", args.episodes))
    overrides = {k: v for k, v in dict(robot=args.robot, dynamics=args.dynamics).items() if v}
    # one canonical name for any spelling of a registered task; a TOML path stays a path
    cfg = load_config(args.task, **overrides)
    task = args.task if str(args.task).endswith(".toml") else cfg.env_id
    results, per_episode = {}, {}
    for name in args.policy:
        env = SocNavEnv(task=task, **overrides)
        policy = _load_policy(name, env, getattr(args, "base", None))
        env.close()
        t0 = time.perf_counter()
        summary, episodes = evaluate_on_seeds(task, policy, seeds, robot=args.robot,
                                              dynamics=args.dynamics,
                                              progress=not args.no_progress, desc=name)
        summary["wall_s"] = time.perf_counter() - t0
        results[name] = summary
        per_episode[name] = [episode_record(e) for e in episodes]
    where = (f"{args.suite or 'test'} suite" if args.seeds is None else "seeds")
    meta = {
        "task": task, "robot": args.robot, "dynamics": args.dynamics,
        "suite": None if args.seeds is not None else (args.suite or "test"),
        "seeds": [seeds[0], seeds[-1]],
    }
    if args.json:
        if len(args.policy) == 1:
            out = {**meta, **results[args.policy[0]]}
            if args.per_episode:
                out["per_episode"] = per_episode[args.policy[0]]
        else:
            out = {**meta, "policies": results}
            if args.per_episode:
                out["per_episode"] = per_episode
        print(json.dumps(out))
    else:
        print(f"{task} ({args.robot or 'task default'} robot, {len(seeds)} episodes, {where} "
              f"{seeds[0]}..{seeds[-1]})")
        print_table(results, SUMMARY_KEYS)
    return 0


def _load_policy(name: str, env, base_path: str | None = None):
    """A reference policy by name, or the diffusion base policy ('base', optionally from a path)."""
    if name == "base":  # the only policy that needs the learning stack (torch)
        from socnav_mj.policies import load_base_policy

        return load_base_policy(base_path)
    from socnav_mj.policies import make_policy

    return make_policy(name, env)


def cmd_bench(args) -> int:
    from socnav_mj.bench import bench_env

    result = bench_env(args.task, args.robot, steps=args.steps, dynamics=args.dynamics)
    if args.json:
        print(json.dumps(result))
    else:
        for k, v in result.items():
            print(f"{k:>28}: {_fmt(v)}")
    return 0


def cmd_check_rendering(args) -> int:
    """Render one small frame with the selected backend (exit 2 with what to install if none)."""
    from socnav_mj.rendering import check_rendering

    backend = check_rendering()  # RenderingUnavailableError is a RuntimeError: caught in main
    print(json.dumps({"mujoco_gl": backend.name, "reason": backend.reason}) if args.json else
          f"offscreen rendering works: MUJOCO_GL={backend.name} ({backend.reason})")
    return 0


def cmd_render(args) -> int:
    from socnav_mj.eval.video import check_video_size, render_episode, write_mp4
    from socnav_mj.gym import SocNavEnv

    check_video_size(args.size, args.size)  # before the episode, not in ffmpeg after it
    overrides = {k: v for k, v in dict(robot=args.robot, dynamics=args.dynamics).items() if v}
    env = SocNavEnv(task=args.task, render_mode="rgb_array", render_size=(args.size, args.size),
                    **overrides)
    try:
        policy = _load_policy(args.policy, env, args.base)
        frames = render_episode(env, policy, seed=args.seed)
        info = env.task.info()
        path = write_mp4(args.out, frames, fps=env.metadata["render_fps"])
    finally:
        env.close()
    out = {"out": str(path), "frames": len(frames), "fps": env.metadata["render_fps"],
           "seed": args.seed, **{k: info[k] for k in ("is_success", "collision", "nav_time")}}
    print(json.dumps(out) if args.json else
          f"wrote {path}: {len(frames)} frames at {out['fps']} fps (success={info['is_success']}, "
          f"collision={info['collision']}, nav_time={info['nav_time']:.2f} s)")
    return 0


#: modules that register pipeline subcommands (collect, distill, build-base, adapt, compare, hitl)
PIPELINE_COMMANDS: list[str] = [
    "socnav_mj.pipeline.pretrain",
    "socnav_mj.pipeline.collect",
    "socnav_mj.pipeline.distill",
    "socnav_mj.pipeline.build_base",
    "socnav_mj.pipeline.adapt",
    "socnav_mj.pipeline.compare",
    "socnav_mj.hitl.cli",
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="socnav-mj", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    ev = sub.add_parser("evaluate", help="evaluate reference or learned policies on fixed seeds")
    ev.add_argument("--task", default="Circle15")
    ev.add_argument("--policy", nargs="+", default=["orca"], help="orca, straight or base")
    ev.add_argument("--episodes", type=positive_int, default=None,
                    help="first N cases of the suite (up to CrowdNav's 1000)")
    ev.add_argument("--suite", default=None,
                    help="test (seeds 1000..1499, the default) or val (0..99)")
    ev.add_argument("--seeds", nargs="+", default=None, metavar="SEED",
                    help="any case seeds instead of a suite: integers and start:stop ranges "
                         "(stop excluded), e.g. --seeds 900000:900200 or --seeds 1 5 9")
    ev.add_argument("--per-episode", action="store_true",
                    help="with --json: add every episode's record")
    ev.add_argument("--robot", default=None, help="holonomic or mecanum (default: the task's)")
    ev.add_argument("--dynamics", default=None, help="dynamics profile, e.g. heavy_payload+low_friction")
    ev.add_argument("--base", default=None, help="base policy checkpoint for --policy base")
    ev.add_argument("--json", action="store_true")
    ev.add_argument("--no-progress", action="store_true")
    ev.set_defaults(func=cmd_evaluate)

    rd = sub.add_parser("render", help="render one episode to an mp4 (top-down, trails)")
    rd.add_argument("--task", default="Circle15")
    rd.add_argument("--policy", default="orca")
    rd.add_argument("--robot", default=None)
    rd.add_argument("--dynamics", default=None)
    rd.add_argument("--base", default=None, help="base policy checkpoint for --policy base")
    rd.add_argument("--seed", type=nonneg_int, default=1000)
    rd.add_argument("--size", type=positive_int, default=480,
                    help="frame width and height in pixels")
    rd.add_argument("--out", default="episode.mp4")
    rd.add_argument("--json", action="store_true")
    rd.set_defaults(func=cmd_render)

    cr = sub.add_parser("check-rendering", help="check that offscreen rendering works here")
    cr.add_argument("--json", action="store_true")
    cr.set_defaults(func=cmd_check_rendering)

    bench = sub.add_parser("bench", help="throughput benchmarks")
    bench_sub = bench.add_subparsers(dest="what", required=True)
    be = bench_sub.add_parser("env", help="environment steps per second on one core")
    be.add_argument("--task", default="Circle15")
    be.add_argument("--robot", default=None)
    be.add_argument("--dynamics", default=None)
    be.add_argument("--steps", type=positive_int, default=5000)
    be.add_argument("--json", action="store_true")
    be.set_defaults(func=cmd_bench)

    # Pipeline stages live next to their code; each module adds its own subcommand(s) through
    # `register(subparsers)` and sets `func` on them.
    for module in PIPELINE_COMMANDS:
        try:
            importlib.import_module(module).register(sub)
        except ModuleNotFoundError as exc:
            if not (exc.name or "").split(".")[0] == "torch":
                raise
            _register_without_learning_stack(sub, module)
    return parser


def _register_without_learning_stack(sub: argparse._SubParsersAction, module: str) -> None:
    """A learning command on an install without torch: it exists, and says in one line what to add."""
    from socnav_mj.policies import LEARN_HINT

    name = module.rsplit(".", 1)[-1].replace("_", "-")
    # no option prefix: every flag the real command would take is swallowed as a plain word
    stub = sub.add_parser(name, help=f"({LEARN_HINT})", add_help=False, prefix_chars="\0")
    stub.add_argument("rest", nargs="*")

    def refuse(args: argparse.Namespace) -> int:
        print(f"socnav-mj {name}: error: {LEARN_HINT}", file=sys.stderr)
        return 2

    stub.set_defaults(func=refuse)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError, RenderingUnavailableError, LearnExtraMissingError) as exc:
        print(f"socnav-mj {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    np.set_printoptions(precision=3)
    sys.exit(main())
