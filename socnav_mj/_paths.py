"""Where the package data lives, installed or in a source checkout.

`assets/`, `tasks/` and `baselines/` sit at the repository's top level (the project layout) and are
copied into the wheel as `socnav_mj/assets`, ... by the build backend. An editable install or a
plain checkout has them one folder up; this module hides the difference.
"""

from __future__ import annotations

from pathlib import Path

_PACKAGE_DIR = Path(__file__).resolve().parent


def data_dir(name: str) -> Path:
    """Return the folder `name` ('assets', 'tasks' or 'baselines'), installed or in the checkout."""
    for candidate in (_PACKAGE_DIR / name, _PACKAGE_DIR.parent / name):
        if candidate.is_dir():
            return candidate
    raise FileNotFoundError(
        f"socnav_mj data folder {name!r} not found next to the package ({_PACKAGE_DIR}) or in the "
        "source checkout; reinstall the package"
    )


ASSETS_DIR = data_dir("assets")
TASKS_DIR = data_dir("tasks")
BASELINES_DIR = data_dir("baselines")
DATA_ROOT = ASSETS_DIR.parent.resolve()  # the checkout (or installed package) that holds assets/


def portable_path(path: str | Path) -> str:
    """`path` relative to DATA_ROOT when it lies inside it, else as given.

    Shipped metadata must name files in a way that still resolves in another clone on another
    machine; an absolute path of the machine that built it would not.
    """
    try:
        return str(Path(path).resolve().relative_to(DATA_ROOT))
    except ValueError:
        return str(path)


def from_portable(path: str) -> Path:
    """The file a `portable_path()` string names (an absolute one is returned as it is)."""
    return DATA_ROOT / path
