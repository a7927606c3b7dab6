"""One recorded name per task, whatever its spelling.

Every command that takes a task accepts the forms `load_config` resolves ('Circle15',
'circle15', 'Circle15-v0', 'socnav_mj/Circle15-v0', a TOML path). Run folders, manifests and
summaries record `canonical_task` of it, so a resume spelled differently is the same run and two
spellings never make two run folders.
"""

from __future__ import annotations

from pathlib import Path


def canonical_task(task: str | Path) -> str:
    """The task's name when the spelling means its newest version ('circle15', 'Circle15-v1'
    -> 'Circle15'), 'Name-vN' for an older registered version, a TOML path unchanged.

    Raises `TaskConfigError` (a ValueError) naming the known tasks for an unknown one.
    """
    from socnav_mj.suite.config import load_config, task_entries

    text = str(task)
    if text.endswith(".toml"):
        load_config(text)  # it must exist and parse
        return text
    cfg = load_config(text)
    newest = task_entries()[cfg.name][1]
    return cfg.name if cfg.version == newest else f"{cfg.name}-v{cfg.version}"


def task_env_id(task: str | Path) -> str:
    """The gymnasium id of a registered task in any spelling ('circle15' -> its newest
    'socnav_mj/Circle15-vN')."""
    from socnav_mj.suite.config import load_config

    return load_config(str(task)).env_id
