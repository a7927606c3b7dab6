"""Evaluation: fixed seed suites, rollouts and CrowdNav-style metrics."""

from socnav_mj.eval.rollout import (
    Episode,
    EpisodeSeeded,
    episode_seeded,
    evaluate,
    evaluate_on_seeds,
    run_episode,
    summarize,
)
from socnav_mj.eval.suites import (
    TEST_SEEDS,
    TRAIN_SEED_OFFSET,
    VAL_SEEDS,
    parse_seeds,
    suite_seeds,
)

__all__ = [
    "TEST_SEEDS",
    "TRAIN_SEED_OFFSET",
    "VAL_SEEDS",
    "Episode",
    "EpisodeSeeded",
    "episode_seeded",
    "evaluate",
    "evaluate_on_seeds",
    "parse_seeds",
    "run_episode",
    "suite_seeds",
    "summarize",
]
