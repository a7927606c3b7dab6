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
| base noise (evaluate) | Generator(70_000_133 + env seed)       | any evaluated seed      | noise |
| pretrain evaluation   | agent Generator(12345) in a val run    | -                       | noise |
| distill               | batches seed, DDPM draws seed + 1,     | -                       | torch |
|                       | val loss seed + 7919, split seed       |                         |       |

The val and test suites are the first 100 and 500 of CrowdNav's 1000 cases each (its case
capacity); `suite_seeds` goes on to 1000 episodes, and `parse_seeds` takes any other seeds.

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
#: the base's noise in an evaluation: Generator(offset + env seed), re-seeded every episode, so an
#: episode's result depends on its seed only (the committed base evaluations used it)
EVAL_NOISE_OFFSET = 10_000_019 * 7
#: CrowdNav's cases per suite (crowd_sim.py case_capacity of val and test)
SUITE_CAPACITY = 1000
#: numpy's RandomState takes seeds in 0..2**32 - 1
MAX_CASE_SEED = 2**32 - 1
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


def eval_noise_seed(env_seed: int) -> int:
    """Seed of the base's noise stream in an evaluation episode on case `env_seed`."""
    return EVAL_NOISE_OFFSET + int(env_seed)


def suite_seeds(name: str, episodes: int | None = None) -> tuple[int, ...]:
    """Seeds of a named suite ('test' or 'val'): the suite, or its first `episodes` cases.

    `episodes` may go past the suite's size up to CrowdNav's case capacity (1000: test case k is
    seed 1000 + k); beyond, the seeds would run into the next namespace, so `parse_seeds` is the
    way to evaluate more.
    """
    suites = {"test": TEST_SEEDS, "val": VAL_SEEDS}
    if name not in suites:
        raise ValueError(f"unknown evaluation suite {name!r}; choose one of {sorted(suites)}")
    seeds = suites[name]
    if episodes is not None:
        if not 0 < episodes <= SUITE_CAPACITY:
            raise ValueError(
                f"episodes must be in 1..{SUITE_CAPACITY} for suite {name!r} (CrowdNav's cases "
                f"{seeds[0]}..{seeds[0] + SUITE_CAPACITY - 1}), got {episodes}; "
                "use seeds (e.g. 900000:900200) for any others"
            )
        seeds = tuple(range(seeds[0], seeds[0] + episodes))
    return seeds


def parse_seeds(specs: list[str] | tuple[str, ...]) -> tuple[int, ...]:
    """Case seeds from seed specs: integers ('5') and half-open ranges ('900000:900200'), in the
    order given, each seed at most once. Raises ValueError with a one-line reason."""
    seeds: list[int] = []
    for spec in specs:
        text = str(spec).strip()
        parts = text.split(":")
        try:
            if len(parts) > 2 or not all(p.strip().isdigit() for p in parts):
                raise ValueError
            bounds = [int(p) for p in parts]
        except ValueError:
            raise ValueError(
                f"bad seed spec {text!r}: give non-negative integers (5) or ranges start:stop "
                "(900000:900200, stop excluded)"
            ) from None
        if len(bounds) == 2 and bounds[0] >= bounds[1]:
            raise ValueError(f"bad seed range {text!r}: start must be below stop (stop excluded)")
        if bounds[-1] - (len(bounds) == 2) > MAX_CASE_SEED:
            raise ValueError(f"bad seed spec {text!r}: seeds must be at most {MAX_CASE_SEED}")
        seeds.extend(range(bounds[0], bounds[1]) if len(bounds) == 2 else bounds)
    if not seeds:
        raise ValueError("no seeds given")
    if len(set(seeds)) != len(seeds):
        seen: set[int] = set()
        dup = next(s for s in seeds if s in seen or seen.add(s))
        raise ValueError(f"seed {dup} is given more than once")
    return tuple(seeds)
