"""Fixed evaluation suites of case seeds, as CrowdNav's (crowd_sim.py configure/reset), and every
other seed namespace of the pipeline.

CrowdNav seeds its generator with offset + case counter: validation cases are seeds 0..99 and
the 500 test cases seeds 1000..1499; training draws from 2000 upwards. `reset(seed=s)`
reproduces case s exactly, so every method sees the same episodes.

All seed formulas live here, so their disjointness is checked in one place
(tests/test_config_overrides.py). The numbers are frozen: resuming a run and reproducing a
committed result replay exactly these seeds.

| namespace             | formula                                | stated range            | kind  |
|-----------------------|----------------------------------------|-------------------------|-------|
| val                   | 0..99                                  |                         | case  |
| test                  | 1000..1499                             |                         | case  |
| pretrain episodes     | 2000 + 1_000_000 * seed + k            | seed <= 998, k < 1e6    | case  |
| adapt episodes        | 2000 + 100_000 * seed + k              | seed <= 9998, k < 1e5   | case  |
| collect episodes      | 1_000_000_000 + 1_000_000 * seed + k   | seed <= 3293, k < 1e6   | case  |
| base noise (adapt)    | Generator(1_000_000_007 + env seed)    | adapt episode seeds     | noise |
| pretrain evaluation   | agent Generator(12345) in a val run    | -                       | noise |
| distill               | batches seed, DDPM draws seed + 1,     | -                       | torch |
|                       | val loss seed + 7919, split seed       |                         |       |

"case" seeds pick scenarios (`env.reset(seed=...)`); "noise" and "torch" seeds seed a sampler and
never reach an env, so they may coincide numerically with case seeds without any effect.
The pretrain and adapt blocks coincide (both start at TRAIN_SEED_OFFSET; adapt seed s episode k
equals pretrain seed s // 10 episode 100_000 * (s % 10) + k): both are training episodes, never
evaluated, and the experts train on Square30 while adaptation runs on the online-learning tasks.
Every training and collect block is disjoint from the val and test suites, and collect is
disjoint from both training blocks.
"""

from __future__ import annotations

VAL_SEEDS: tuple[int, ...] = tuple(range(0, 100))
TEST_SEEDS: tuple[int, ...] = tuple(range(1000, 1500))
TRAIN_SEED_OFFSET = 2000

PRETRAIN_SEED_STRIDE = 1_000_000  # episodes per pretrain run seed
PRETRAIN_MAX_SEED = 998  # the largest run seed whose block stays below the collect block
ADAPT_SEED_STRIDE = 100_000  # episodes per adapt run seed
ADAPT_MAX_SEED = 9_998  # the largest run seed whose block stays below the collect block
COLLECT_SEED_OFFSET = 1_000_000_000
COLLECT_SEED_STRIDE = 1_000_000
# the largest collect seed whose block stays within numpy's 32-bit seeds
COLLECT_MAX_SEED = (2**32 - 1 - COLLECT_SEED_OFFSET) // COLLECT_SEED_STRIDE - 1
BASE_NOISE_OFFSET = 1_000_000_007  # the unsteered base's noise: Generator(offset + env seed)
PRETRAIN_EVAL_GENERATOR_SEED = 12345  # QSM's DDPM chain samples even for deterministic actions
DISTILL_LOSS_SEED_OFFSET = 1  # DDPM t / noise draws of the training loss: Generator(seed + 1)
DISTILL_VAL_SEED_OFFSET = 7919  # fixed t / noise of the held-out loss: Generator(seed + 7919)


def _block(name: str, offset: int, stride: int, max_seed: int, seed: int, episode: int) -> int:
    if not 0 <= episode < stride:
        raise ValueError(f"{name} episode index must be in 0..{stride - 1}, got {episode}")
    if not 0 <= seed <= max_seed:
        raise ValueError(f"{name} seed must be in 0..{max_seed}, got {seed}")
    return offset + stride * int(seed) + int(episode)


def pretrain_episode_seed(seed: int, episode: int) -> int:
    """Case seed of training episode `episode` (0-based) of pretrain run seed `seed`."""
    return _block("pretrain", TRAIN_SEED_OFFSET, PRETRAIN_SEED_STRIDE, PRETRAIN_MAX_SEED, seed,
                  episode)


def adapt_episode_seed(seed: int, episode: int) -> int:
    """Case seed of training episode `episode` (0-based) of adapt run seed `seed`."""
    return _block("adapt", TRAIN_SEED_OFFSET, ADAPT_SEED_STRIDE, ADAPT_MAX_SEED, seed, episode)


def collect_episode_seed(seed: int, episode: int) -> int:
    """Case seed of collection episode `episode` (0-based) under collect seed `seed`."""
    return _block("collect", COLLECT_SEED_OFFSET, COLLECT_SEED_STRIDE, COLLECT_MAX_SEED, seed,
                  episode)


def base_noise_seed(env_seed: int) -> int:
    """Seed of the unsteered base's noise stream on case `env_seed` (adapt's paired reference)."""
    return BASE_NOISE_OFFSET + int(env_seed)


def suite_seeds(name: str, episodes: int | None = None) -> tuple[int, ...]:
    """Seeds of a named suite ('test' or 'val'), optionally only the first `episodes`."""
    suites = {"test": TEST_SEEDS, "val": VAL_SEEDS}
    if name not in suites:
        raise ValueError(f"unknown evaluation suite {name!r}; choose one of {sorted(suites)}")
    seeds = suites[name]
    if episodes is not None:
        if not 0 < episodes <= len(seeds):
            raise ValueError(f"episodes must be in 1..{len(seeds)} for suite {name!r}, got {episodes}")
        seeds = seeds[:episodes]
    return seeds
