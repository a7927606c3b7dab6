"""socnav_mj: a MuJoCo social-navigation benchmark and the reference implementation of
"Performance-Preserving Online Adaptation in Social Navigation via Diffusion Steering".

Importing the package registers the gymnasium id `socnav_mj/<name>-v<version>` of every task
TOML: the built-in `tasks/*.toml` and those in the folders named by the `SOCNAV_MJ_TASKS`
environment variable (separated by `os.pathsep`). `socnav_mj.register_tasks(folder)` registers
a folder of one's own later. The benchmark (tasks, robots, crowd, reference policies,
evaluation) needs no torch; the learning stack does (`pip install 'socnav_mj[learn]'`).
"""

from __future__ import annotations

# MuJoCo and dm_control read MUJOCO_GL at import time: pick a working offscreen backend (EGL, then
# OSMesa) before anything imports them; an explicit MUJOCO_GL is kept (socnav_mj/rendering.py).
from socnav_mj.rendering import select_backend

select_backend()

__version__ = "0.1.0"

from socnav_mj.gym import TASK_IDS, register_all, register_tasks  # noqa: E402

register_all()

__all__ = ["TASK_IDS", "__version__", "register_tasks"]
