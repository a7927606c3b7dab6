"""Where does the DSRL noise actor go? Per-bin success (adapted vs paired base), mean |w|, entropy, alpha.

    python experiments/dsrl_noise_stats.py --runs runs/dsrl_v2 --bin 40 --out results/dsrl/provisional_v2_200ep/noise_stats.md

Reads every <runs>/<task>/seed_<s>/{episodes,base_episodes}.csv written by `socnav-mj adapt`.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path


def mean(xs: list[float]) -> float:
    return sum(xs) / len(xs) if xs else float("nan")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=Path, required=True)
    ap.add_argument("--bin", type=int, default=40, help="episodes per bin")
    ap.add_argument("--out", type=Path, default=None, help="markdown file (default: stdout only)")
    args = ap.parse_args(argv)
    lines = ["| task | seed | episodes | success adapted / base | mean norm of w | entropy [nats] | alpha |",
             "|---|---|---|---|---|---|---|"]  # fmt: skip
    for ep_csv in sorted(args.runs.glob("*/seed_*/episodes.csv")):
        task, seed = ep_csv.parent.parent.name, ep_csv.parent.name.removeprefix("seed_")
        rows = list(csv.DictReader(ep_csv.read_text().splitlines()))
        base = list(csv.DictReader(ep_csv.with_name("base_episodes.csv").read_text().splitlines()))
        for a in range(0, len(rows), args.bin):
            r, b = rows[a : a + args.bin], base[a : a + args.bin]

            def col(key: str, rr: list[dict[str, str]] = r) -> list[float]:
                return [float(x[key]) for x in rr if x.get(key)]

            lines.append(f"| {task} | {seed} | {a + 1}-{a + len(r)} | {mean(col('success')):.2f} / "
                         f"{mean(col('success', b)):.2f} | {mean(col('noise_norm')):.2f} | "
                         f"{mean(col('entropy')):.2f} | {mean(col('alpha')):.4f} |")  # fmt: skip
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
