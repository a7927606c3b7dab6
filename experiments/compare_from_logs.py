"""Fig. per_eval_sim and the comparison tables from logs kept in `results/`, without the run folders.

    python experiments/compare_from_logs.py --episodes 200 --window 50 --out results/compare/corridor5_v0_200ep \\
        --source dsrl/Corridor5KeepRight-v0=results/compare/corridor5_keep_right_v0_200ep/logs/dsrl_ \\
        --source residual/Corridor5Area-v0=results/compare/corridor5_v0_200ep/logs/Corridor5Area-v0/residual_ ...

A run folder holds checkpoints and replay buffers that are not committed; its logs are
(`<prefix>seed_<s>_episodes.csv`, `<prefix>seed_<s>_base_episodes.csv`). This reads them, cut to the
first `--episodes` rows (a longer run's first rows are the shorter run: an extension continues bit for
bit), and writes exactly what `socnav-mj compare` writes, through the same analysis
(`socnav_mj.eval.protocol.analyse_run`) and writer (`socnav_mj.pipeline.compare.write_comparison`).
It is how one figure covers runs made by different commands (DSRL's runs in results/dsrl, the others'
in results/compare), which the DSRL rows of the keep-right comparison show to be the same runs.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path

from socnav_mj.pipeline.compare import write_comparison
from socnav_mj.tasknames import canonical_task

LOG_NAMES = {"episodes.csv": "seed_{s}_episodes.csv", "base_episodes.csv": "seed_{s}_base_episodes.csv"}


def parse_source(text: str, seeds: list[int]) -> tuple[str, str, str, list[int]]:
    """`method/task[:s1,s2]=prefix` -> (method, canonical task, prefix, seeds; default `seeds`)."""
    key, sep, prefix = text.partition("=")
    key, colon, own = key.partition(":")
    method, slash, task = key.partition("/")
    if not (sep and slash and method and task and prefix) or (colon and not own):
        raise SystemExit(f"--source {text!r}: expected METHOD/TASK[:SEEDS]=PATH_PREFIX")
    try:
        picked = [int(x) for x in own.split(",")] if colon else list(seeds)
    except ValueError:
        raise SystemExit(f"--source {text!r}: seeds must be integers, e.g. :0,1") from None
    return method, canonical_task(task), prefix, picked


def copy_head(src: Path, dst: Path, rows: int) -> int:
    """The header and the first `rows` data rows of `src` into `dst`; returns the rows copied."""
    lines = src.read_text().splitlines(keepends=True)
    dst.write_text("".join(lines[: rows + 1]))
    return len(lines[1 : rows + 1])


def seed_folder(prefix: str, seed: int, task: str, rows: int, root: Path) -> Path:
    """A folder with the two logs of one seed (cut to `rows`) and the config the analysis reads."""
    from socnav_mj.suite.config import load_config

    folder = root / f"seed_{seed}"
    folder.mkdir(parents=True)
    for name, pattern in LOG_NAMES.items():
        src = Path(prefix + pattern.format(s=seed))
        if not src.is_file():
            raise SystemExit(f"missing log {src}")
        got = copy_head(src, folder / name, rows)
        if got < rows:
            raise SystemExit(f"{src} has {got} episodes, fewer than --episodes {rows}")
    convention = load_config(task).reward.convention
    (folder / "config.json").write_text(json.dumps({"task_config": {"reward": {"convention": convention}}}))
    return folder


def main(argv: list[str] | None = None) -> int:
    from socnav_mj.eval.protocol import analyse_run

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--source", action="append", required=True, metavar="METHOD/TASK[:SEEDS]=PREFIX",
                   help="a run's logs; SEEDS (e.g. :0,1) when it has other seeds than --seeds")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--episodes", type=int, required=True)
    p.add_argument("--window", type=int, default=100)
    p.add_argument("--out", required=True)
    p.add_argument("--figure", default="per_eval_sim",
                   help="the figure's file name (real_compare for the HITL experiment)")
    args = p.parse_args(argv)
    sources = [parse_source(s, args.seeds) for s in args.source]
    methods = list(dict.fromkeys(m for m, _, _, _ in sources))
    tasks = list(dict.fromkeys(t for _, t, _, _ in sources))
    analyses: dict[str, dict[str, dict]] = {m: {} for m in methods}
    tmp = Path(tempfile.mkdtemp(prefix="compare_logs_"))
    try:
        for method, task, prefix, seeds in sources:
            run_dir = tmp / method / task
            for s in seeds:
                seed_folder(prefix, s, task, args.episodes, run_dir)
            r = analyse_run(run_dir, window=args.window, task=task, seeds=seeds)
            r["run_dir"] = prefix  # where the logs are, not the scratch copy
            analyses[method][task] = r
        all_seeds = sorted({s for *_, seeds in sources for s in seeds})
        notes = [f"{m}/{t}: seeds {seeds} only" for m, t, _, seeds in sources if seeds != all_seeds]
        result = write_comparison(Path(args.out), analyses, notes, methods, tasks, all_seeds,
                                  args.window, args.episodes, figure=args.figure)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(json.dumps({k: result[k] for k in ("figures", "orderings")}, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
