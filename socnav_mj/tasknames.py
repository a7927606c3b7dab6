"""One recorded name per task, whatever its spelling.

Every command that takes a task accepts the forms `load_config` resolves ('Circle15',
'circle15', 'Circle15-v0', 'socnav_mj/Circle15-v0', a TOML path). Run folders, manifests and
summaries record `canonical_task` of it, so a resume spelled differently is the same run and two
spellings never make two run folders.
"""

from __future__ import annotations

import re
from pathlib import Path


def canonical_task(task: str | Path) -> str:
    """The one recorded name of a task in any spelling: 'Name-vN' with its version ('circle15' ->
    'Circle15-v1', 'socnav_mj/Circle15-v0' -> 'Circle15-v0'), a TOML path unchanged.

    The version is always written, so a record keeps meaning the dynamics it was made with when a
    newer version becomes the default. Raises `TaskConfigError` (a ValueError) naming the known
    tasks for an unknown one.
    """
    from socnav_mj.suite.config import load_config

    text = str(task)
    if text.endswith(".toml"):
        load_config(text)  # it must exist and parse
        return text
    cfg = load_config(text)
    return f"{cfg.name}-v{cfg.version}"


def recorded_task(name: str) -> str:
    """A task name read back from a run record, in `canonical_task`'s form.

    Records written before tasks had versions name the bare task ('Circle15'), which then could
    only mean v0: read that way, an old run resumes on v0 and is refused on v1.
    """
    text = str(name)
    if text.endswith(".toml") or re.search(r"-v\d+$", text):
        return text
    return f"{text}-v0"


def task_env_id(task: str | Path) -> str:
    """The gymnasium id of a registered task in any spelling ('circle15' -> its newest
    'socnav_mj/Circle15-vN')."""
    from socnav_mj.suite.config import load_config

    return load_config(str(task)).env_id
