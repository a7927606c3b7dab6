"""The learners now against the same code at an earlier git revision, in ONE process, interleaved.

The earlier revision's `socnav_mj` (with its tasks/, baselines/ and the shipped base) is exported
with `git archive` into a temporary folder and renamed `socnav_mj_rev` (every import rewritten), so
both versions load side by side; then blocks of a few calls of each case alternate over the rounds,
timed in process CPU time, and the medians give the ratios. The machine is shared: only these
in-process ratios mean something, not the absolute numbers.

Cases (shipped base, N pedestrian slots, batch 256 for updates):
  - `update_*`: a DSRL gradient step (Algorithm 1) incl. replay sampling; `rev` with glibc's
    documented default thresholds (`tune_allocator(False)`: 128 KiB, the dynamic mmap threshold
    off, as close to how it ran as one process allows) and with `tune_allocator()`; `now` exact, and with the base-feature
    cache; SB3 SAC on the flat state 5 + 4N (MlpPolicy [256, 256]) as the external reference;
  - `sample_b1`, `act_b1`, `dsrl_act_b1`: a DDIM-5 action at batch 1 (tensors in), BasePolicy.act
    (numpy in/out), DSRL's act_with_noise.
Writes benchmarks/results/before_after.json.

    python benchmarks/bench_before_after.py [--rev 61210fd] [--slots 15 5] [--rounds 8]
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_updates import sb3_sac  # noqa: E402

from socnav_mj.algos.dsrl import DSRLAgent, DSRLConfig  # noqa: E402
from socnav_mj.algos.replay import ReplayBuffer, obs_to_torch  # noqa: E402
from socnav_mj.algos.runtime import tune_allocator  # noqa: E402
from socnav_mj.policies.base import DEFAULT_BASE, load_base_policy  # noqa: E402

REV_PACKAGE = "socnav_mj_rev"
BASE_FILE = "assets/policies/base_qsm_multiseed.pt"


def export_revision(rev: str, into: Path) -> str:
    """`git archive rev` of the package and its data into `into`, the package renamed; returns the
    full commit id."""
    commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", rev], capture_output=True,
                            text=True, check=True, timeout=30).stdout.strip()
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", commit, "socnav_mj", "tasks",
                              "baselines", BASE_FILE], capture_output=True, check=True, timeout=120)
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive.stdout, check=True, timeout=120)
    (into / "socnav_mj").rename(into / REV_PACKAGE)
    word = re.compile(r"\bsocnav_mj\b(?!\.diffusion\")")  # the checkpoint format string stays
    for path in (into / REV_PACKAGE).rglob("*.py"):
        path.write_text(word.sub(REV_PACKAGE, path.read_text()))
    return commit


def random_obs(rng: np.random.Generator, n: int, slots: int) -> dict[str, np.ndarray]:
    return {"robot": rng.normal(size=(n, 5)).astype(np.float32),
            "pedestrians": rng.normal(size=(n, slots, 4)).astype(np.float32),
            "mask": (rng.random((n, slots)) < 0.7).astype(np.float32)}


def cases_for(rev_pkg: str, slots: int) -> dict[str, tuple[Callable[[], object], int, bool]]:
    """name -> (one call, calls per block, tuned allocator)."""
    rev_dsrl = importlib.import_module(f"{rev_pkg}.algos.dsrl")
    rev_replay = importlib.import_module(f"{rev_pkg}.algos.replay")
    rev_base = importlib.import_module(f"{rev_pkg}.policies.base")
    rng = np.random.default_rng(0)
    n = 2000
    s, s2 = random_obs(rng, n, slots), random_obs(rng, n, slots)
    a, r, d = rng.uniform(-1, 1, (n, 2)), rng.normal(size=n), rng.random(n) < 0.05

    def rev_load() -> Any:
        return rev_base.load_base_policy(rev_base.DEFAULT_BASE)

    old = rev_dsrl.DSRLAgent(rev_load(), rev_dsrl.DSRLConfig.from_toml(), seed=0)
    old_rb = rev_replay.ReplayBuffer(n, slots)
    old_rb.add(s, a, r, s2, d)
    new = DSRLAgent(load_base_policy(DEFAULT_BASE), DSRLConfig.from_toml(), seed=0)
    new_rb = ReplayBuffer(n, slots)
    new_rb.add(s, a, r, s2, d)
    cached = DSRLAgent(load_base_policy(DEFAULT_BASE), DSRLConfig.from_toml(), seed=0,
                       cache_base_features=True)
    enc = [cached.transition_extras({k: v[i] for k, v in s.items()}, {k: v[i] for k, v in s2.items()})
           for i in range(n)]
    cached_rb = ReplayBuffer(n, slots, extra_dims=cached.replay_extras)
    cached_rb.add(s, a, r, s2, d, **{k: np.stack([e[k] for e in enc]) for k in enc[0]})
    sb3, _ = sb3_sac(slots, "cpu", np.random.default_rng(0))

    def update(agent: Any, rb: Any) -> Callable[[], object]:
        g = np.random.default_rng(1)
        return lambda: agent.update(rb.sample(256, g))

    one = {k: v[0] for k, v in random_obs(rng, 1, slots).items()}
    w = rng.standard_normal(2).astype(np.float32)
    old_base, new_base = rev_load(), load_base_policy(DEFAULT_BASE)
    old_t, _ = rev_replay.obs_to_torch(one)
    new_t, _ = obs_to_torch(one)
    wt = torch.as_tensor(w)[None]
    if not np.array_equal(old_base.act(one, noise=w), new_base.act(one, noise=w)):
        raise SystemExit("the two revisions' bases decode differently: not the same base file?")

    def no_grad(fn: Callable[[], object]) -> Callable[[], object]:
        def run() -> object:
            with torch.no_grad():
                return fn()
        return run

    return {
        "update_rev": (update(old, old_rb), 3, False),
        "update_rev_tuned_allocator": (update(old, old_rb), 3, True),
        "update_now": (update(new, new_rb), 3, True),
        "update_now_cached": (update(cached, cached_rb), 3, True),
        "update_sb3_sac": (lambda: sb3(1), 3, True),
        "sample_b1_rev": (no_grad(lambda: old_base.policy.sample(old_t, noise=wt)), 100, True),
        "sample_b1_now": (no_grad(lambda: new_base.policy.sample(new_t, noise=wt)), 100, True),
        "act_b1_rev": (lambda: old_base.act(one, noise=w), 100, True),
        "act_b1_now": (lambda: new_base.act(one, noise=w), 100, True),
        "dsrl_act_b1_rev": (lambda: old.act_with_noise(one), 100, True),
        "dsrl_act_b1_now": (lambda: new.act_with_noise(one), 100, True),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rev", default="61210fd", help="the earlier revision (default: before the speed-ups)")
    ap.add_argument("--slots", type=int, nargs="+", default=[15, 5])
    ap.add_argument("--rounds", type=int, default=8)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "before_after.json")
    args = ap.parse_args()
    torch.set_num_threads(1)
    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        commit = export_revision(args.rev, Path(tmp))
        sys.path.insert(0, tmp)
        for slots in args.slots:
            cases = cases_for(REV_PACKAGE, slots)
            for fn, k, tuned in cases.values():  # warm-up
                tune_allocator(tuned)
                for _ in range(min(k, 5)):
                    fn()
            ms: dict[str, list[float]] = {name: [] for name in cases}
            for _ in range(args.rounds):
                for name, (fn, k, tuned) in cases.items():
                    tune_allocator(tuned)
                    c0 = time.process_time()
                    for _ in range(k):
                        fn()
                    ms[name].append(1e3 * (time.process_time() - c0) / k)
            tune_allocator()
            med = {n: round(statistics.median(v), 3) for n, v in ms.items()}
            out[f"slots_{slots}"] = {
                "cpu_ms_median": med,
                "speedup_vs_rev": {n: round(med[f"{n.rsplit('_now', 1)[0]}_rev"] / med[n], 3)
                                   for n in med if "_now" in n and not n.startswith("update")}
                | {n: round(med["update_rev"] / med[n], 3) for n in med if n.startswith("update_")},
                "update_speed_vs_sb3_sac": {n: round(med["update_sb3_sac"] / med[n], 3)
                                            for n in med if n.startswith("update_") and "sb3" not in n},
            }
            print(json.dumps({slots: out[f"slots_{slots}"]}, indent=1), flush=True)
    result = {"setup": {"rev": commit, "rounds": args.rounds, "torch_threads": 1,
                        "torch": torch.__version__, "cpu_count": os.cpu_count(),
                        "load_average_1min_at_end": os.getloadavg()[0], "clock": "process CPU time",
                        "note": "one process, cases interleaved; shared machine: read the ratios"},
              **out}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
